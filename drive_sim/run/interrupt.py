"""How a command ends on a signal: SIGINT (Ctrl-C), SIGTERM (``timeout``, a CI job's
cancel, ``docker stop``, systemd) and SIGHUP (the terminal closed) all end it the same
way, as an ``Interrupted`` exception raised in the main thread. So every ``finally``
and ``with`` block of the run finishes what it wrote (the recording's footer, the
partial metrics, a sweep's finished tasks) and stops what it started (the web viewer's
server, the sweep's worker processes); the command then exits with 128 + the signal's
number (SIGINT 130, SIGTERM 143, SIGHUP 129), as a shell reports a process the signal
killed.

A signal the caller ignores stays ignored (``nohup`` ignores SIGHUP; a job started with
``&`` by a non-interactive shell ignores SIGINT). Once one signal has arrived the
others are ignored until the command ends: a second Ctrl-C, or the SIGTERM a
supervisor sends after a SIGINT, must not break the files being finished (SIGKILL
still ends it at once).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

# (Windows has no SIGHUP)
SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


class Interrupted(KeyboardInterrupt):
    """A signal ended the command (a KeyboardInterrupt, so code that handles Ctrl-C
    handles every signal). What the run kept is added as notes (``add_note``)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signal.Signals(signum)


def signal_of(exc: KeyboardInterrupt) -> signal.Signals:
    """The signal that raised ``exc`` (a bare KeyboardInterrupt is SIGINT's); the exit
    code is 128 + its number."""
    return getattr(exc, "signum", signal.SIGINT)


@contextmanager
def signals_raise():
    """While inside, SIGINT, SIGTERM and SIGHUP raise ``Interrupted`` in the main thread
    (off the main thread, where handlers cannot be installed, nothing changes)."""
    previous = {}

    def handler(signum, frame):
        for s in previous:  # one interruption: what is being finished is not interrupted again
            signal.signal(s, signal.SIG_IGN)
        raise Interrupted(signum)

    if threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            if signal.getsignal(s) is not signal.SIG_IGN:
                previous[s] = signal.signal(s, handler)
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)


def ignore_signals() -> None:
    """For a worker process (a sweep's pool): SIGINT, SIGTERM and SIGHUP ignored. A
    Ctrl-C or a ``timeout`` reaches the whole process group; the main process handles it
    and stops its workers itself (SIGKILL: a task cut short is run again on resume)."""
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)
