"""Output paths, checked before the work: a run that cannot write its results says so
in one line before it starts, not with a traceback after it (``InputError``)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from drive_sim.errors import InputError


def check_export_dir(path) -> Path:
    """An export folder must be new or empty (a logged drive is never mixed with another's
    frames) in a folder we can write; InputError (one line) otherwise."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise InputError(f"--export {path}: exists and is not an empty folder (a log is written into a new one)")
    partial = path.with_name(path.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)  # an interrupted export's leftovers
    check_outputs([path / "frames.csv"])
    if path.exists():
        path.rmdir()  # renamed into place when the drive completes
    return path


def check_outputs(paths) -> None:
    """Every output path must be a file path in a folder we can write (created if
    missing); raise InputError (one line) otherwise."""
    for path in map(Path, paths):
        if path.is_dir():
            raise InputError(f"{path}: is a directory, need a file path")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{path}: cannot create its folder: {exc.strerror}") from None
        if not os.access(path.parent, os.W_OK):
            raise InputError(f"{path}: folder is not writable")
