"""The receiver's text files: written whole or not at all (``write_text_atomic``: camera,
rig, lamp and log files), CSV tables read with one-line errors naming the file, the line
and the column (``read_csv``, ``csv_number``: lamps.csv, a logged drive's tables)."""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from pathlib import Path


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same folder and
    a rename: a reader sees the old file or the new one, never half of one. OSError
    (the folder is missing or not writable) leaves nothing behind."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_csv(path: str | Path, required: tuple[str, ...], optional: tuple[str, ...] | None, error: type,
             comments: bool = False) -> list[tuple[int, dict[str, str]]]:
    """(line number, {column: stripped cell}) of every row of a CSV file after its header.

    required : columns it must have; optional : the others it may have (None: any)
    error : the ValueError type raised, one line ``<file>: line <n>: <column>: <what>``:
        a file that cannot be read, a missing header or column, an unknown or repeated
        column, a row of another length than the header
    comments : lines starting with ``#`` are skipped too (blank lines always are)
    """
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise error(f"{where}: file: not a text file") from None
    except OSError as exc:
        raise error(f"{where}: file: cannot read: {exc.strerror or exc}") from None
    rows = [(k + 1, [c.strip() for c in r]) for k, r in enumerate(csv.reader(io.StringIO(text)))]
    rows = [(k, r) for k, r in rows if any(r) and not (comments and r[0].startswith("#"))]
    if not rows:
        raise error(f"{where}: line 1: header: missing (need {','.join(required)})")
    head_line, header = rows[0]
    for column in header:
        if optional is not None and column not in required + optional:
            raise error(f"{where}: line {head_line}: {column or '(empty)'}: unknown column "
                        f"(have {', '.join(required + optional)})")
        if header.count(column) > 1:
            raise error(f"{where}: line {head_line}: {column}: column given twice")
    for column in required:
        if column not in header:
            raise error(f"{where}: line {head_line}: {column}: missing column (need {','.join(required)})")
    out = []
    for line, cells in rows[1:]:
        if len(cells) != len(header):
            raise error(f"{where}: line {line}: {header[min(len(cells), len(header) - 1)]}: needs "
                        f"{len(header)} values ({','.join(header)}), got {len(cells)}")
        out.append((line, dict(zip(header, cells))))
    return out


def csv_number(text: str, where: str, column: str, error: type, empty_ok: bool = False,
               whole: bool = False) -> float | int | None:
    """A CSV cell as a finite number (``whole``: an integer; 3.0 is 3), ``error`` (one
    line ``<where>: <column>: <what>``) otherwise; an empty cell is None with ``empty_ok``."""
    if text == "":
        if empty_ok:
            return None
        raise error(f"{where}: {column}: missing value")
    try:
        x = float(text)
    except ValueError:
        raise error(f"{where}: {column}: needs a number, got {text!r}") from None
    if not math.isfinite(x):
        raise error(f"{where}: {column}: needs a finite number, got {text!r}")
    if whole:
        if not x.is_integer():
            raise error(f"{where}: {column}: needs a whole number, got {text!r}")
        return int(x)
    return x
