"""Rerun's own viewer processes, started and stopped: the ``rerun`` CLI of this
environment, free ports on 127.0.0.1, waiting for a port, stopping a process group, the
web viewer's page URL (the live modes, ``drive_sim.output.live``; the browser harness
``tools/browser.py``)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import sys
import time
import urllib.parse
from pathlib import Path


def rerun_cli() -> str:
    """The ``rerun`` executable of this environment (installed with rerun-sdk)."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else (shutil.which("rerun") or str(beside))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout_s: float) -> None:
    """Wait until something accepts connections on 127.0.0.1:port."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout_s} s")


def stop_group(pid: int, timeout_s: float = 10.0) -> None:
    """Stop the process group led by ``pid`` (a process started with
    ``start_new_session=True``): SIGTERM, then SIGKILL after ``timeout_s``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pid, sig)
        except ProcessLookupError:
            return
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                os.killpg(pid, 0)
            except ProcessLookupError:
                return
            try:
                os.waitpid(pid, os.WNOHANG)  # reap our own child so the group can vanish
            except ChildProcessError:
                pass
            time.sleep(0.05)


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's page, told to read the gRPC server and to draw with WebGL."""
    proxy = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    return f"http://127.0.0.1:{web_port}/?url={proxy}&renderer=webgl"
