"""Progress of a drive: a tqdm bar on a terminal, short lines in a log.

Piped into a CI log, a carriage-return bar writes one update per frame (thousands of
lines for a long drive); ``LineProgress`` writes one short line every
``STEP_PERCENT`` percent instead.
"""

from __future__ import annotations

import sys
import time

STEP_PERCENT = 5  # a log line every 5 % of the frames


class LineProgress:
    """``name: 35% (42/121 frames, 12 s) rig 0.4 cm`` every STEP_PERCENT percent and at the end."""

    def __init__(self, total: int, desc: str, stream):
        self.total, self.desc, self.stream = int(total), desc, stream
        self.done = 0
        self.postfix = ""
        self._next_percent = STEP_PERCENT
        self._start = time.monotonic()

    def update(self, n: int = 1) -> None:
        self.done += n
        percent = 100 * self.done // max(self.total, 1)
        if percent >= self._next_percent or self.done == self.total:
            elapsed_s = time.monotonic() - self._start
            tail = f" {self.postfix}" if self.postfix else ""
            # one write, line and newline together: print() writes them apart, and a signal
            # between the two (drive_sim.run.interrupt raises in the handler) left the
            # interruption's message on the progress line (seen in tests/test_live.py)
            self.stream.write(f"{self.desc}: {percent}% ({self.done}/{self.total} frames, {elapsed_s:.0f} s){tail}\n")
            self.stream.flush()
            self._next_percent = (percent // STEP_PERCENT + 1) * STEP_PERCENT

    def set_postfix_str(self, text: str) -> None:
        self.postfix = text

    def close(self) -> None:
        pass


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, text: str) -> None:
        pass

    def close(self) -> None:
        pass


def progress(total: int, desc: str, enabled: bool = True, stream=None):
    """A progress reporter with ``update(n)``, ``set_postfix_str(text)``, ``close()``:
    tqdm when ``stream`` (default stderr) is a terminal, LineProgress otherwise,
    nothing when not enabled."""
    stream = sys.stderr if stream is None else stream
    if not enabled:
        return _Silent()
    if stream.isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit="frame", file=stream, leave=False)
    return LineProgress(total, desc, stream)
