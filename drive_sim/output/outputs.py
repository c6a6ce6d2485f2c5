"""Output paths, checked before the work: a command that cannot write its results says
so in one line naming the option and the path before it starts (``InputError``, exit
code 2), not with a traceback after it. Each check takes the words that name an output:
the command layer passes its options (``--metrics``), library code says what the file
is (``metrics``) and never invents an option.

A folder is writable when a file can be created in it: a probe file is created and
removed (``os.access`` passes folders such as ``/proc`` that take no new file). Missing
folders are created. The files themselves are written whole or not at all (a temporary
file in the same folder, then a rename): ``replacing`` here,
``positioning.obsfile.write_json_atomic``, ``positioning.textfile.write_text_atomic``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from drive_sim.errors import InputError


def _writable_folder(option: str, path: Path, folder: Path) -> None:
    """Create ``folder`` if missing and create and remove a probe file in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot create the folder {folder}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".drive-sim-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot write in {folder}: {exc.strerror or exc}") from None


def check_outputs(outputs) -> None:
    """``outputs``: (name, file path or None) pairs, e.g. ``[("--metrics", "m.json")]`` from
    the command layer or ``[("metrics", path)]`` from a library; None is an output not asked for. Each path must name a file (not a folder) in a folder
    where a file can be created; InputError (one line: option, path, why) otherwise."""
    for option, path in outputs:
        if path is None:
            continue
        path = Path(path)
        if path.is_dir():
            raise InputError(f"{option} {path}: is a folder, need a file path")
        _writable_folder(option, path, path.parent)


def check_output_dirs(outputs) -> None:
    """``outputs``: (name, folder path or None) pairs of folders a command fills. Each
    must be a folder or not exist yet, in a folder where a file can be created (the folder
    itself is not created here: some commands move it into place whole)."""
    for option, path in outputs:
        if path is None:
            continue
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise InputError(f"{option} {path}: exists and is not a folder")
        _writable_folder(option, path, path if path.is_dir() else path.parent)


def check_export_dir(path, name: str = "export folder") -> Path:
    """An export folder must be new or empty (a logged drive is never mixed with another's
    frames) in a folder we can write; InputError (one line, the folder called ``name``:
    the command layer passes its option) otherwise."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise InputError(f"{name} {path}: exists and is not an empty folder (a log is written into a new one)")
    partial = path.with_name(path.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)  # an interrupted export's leftovers
    check_output_dirs([(name, path)])
    return path


def keep_partial_metrics(exc: BaseException, path, metrics: dict, frames_done: int) -> None:
    """A run cut short (``exc``, a KeyboardInterrupt): ``metrics`` of its frames done
    written to ``path`` (None: not asked for) with ``"partial": true`` and
    ``"frames_done"``, and noted on ``exc`` (the command's last line says what was kept)."""
    if path is None:
        return
    from positioning.obsfile import write_json_atomic

    write_json_atomic(path, {**metrics, "partial": True, "frames_done": int(frames_done)})
    exc.add_note(f'the metrics of the {frames_done} frames done: {path} ("partial": true)')


@contextmanager
def replacing(path):
    """Write a file whole or not at all: yields a temporary path in ``path``'s folder
    (same suffix, so a writer that picks its format by the name picks the right one),
    renamed to ``path`` when the block ends without an exception, removed otherwise."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
        os.close(fd)
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
