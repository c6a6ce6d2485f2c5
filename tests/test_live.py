"""Live modes of ``drive-sim run``: --serve-web serves the viewer page over
127.0.0.1 and keeps serving after the drive; --spawn starts the desktop viewer
(where a display exists: a virtual X server with software Vulkan here) or says in
one line why it cannot."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from drive_sim import viewer

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "equal_heights.toml"  # straight road: quick to set up


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _ctrl_c_as_a_terminal_delivers_it() -> None:
    """The child's SIGINT as a terminal has it: a job started with `&` by a
    non-interactive shell (a CI runner) ignores SIGINT, its children inherit that, and
    Python then installs no KeyboardInterrupt handler: Ctrl-C would do nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run(*args, env=None, stdout=subprocess.PIPE, stderr=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "drive_sim.cli", "run", str(SCENARIO), "--frames", "2", "--quiet", *args],
                            stdout=stdout, stderr=stderr, text=True, cwd=ROOT,
                            env={**os.environ, "RERUN_ANALYTICS": "0", **(env or {})}, start_new_session=True,
                            preexec_fn=_ctrl_c_as_a_terminal_delivers_it)


def test_serve_web_serves_the_page_and_stops_on_ctrl_c(tmp_path):
    if not Path(viewer.rerun_cli()).exists():
        pytest.skip("the rerun CLI is not installed")
    grpc_port, web_port = viewer.free_port(), viewer.free_port()
    proc = _run("--serve-web", "--port", str(grpc_port), "--web-viewer-port", str(web_port), "--out", str(tmp_path / "d.rrd"))
    try:
        served = None
        for line in proc.stdout:  # the drive runs, then the command says where it serves
            if line.startswith("serving the drive at "):
                served = line.split()[4]
                break
        assert served == viewer.viewer_url(web_port, grpc_port), served
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as resp:
            page = resp.read().decode("utf-8", "replace")
        assert resp.status == 200 and "re_viewer" in page  # Rerun's web viewer (its wasm loader)
        assert _listening(grpc_port)  # the proxy the drive streamed to, still up for late browsers
        assert (tmp_path / "d.rrd").exists()  # teed: the file is written as in a plain run
        os.kill(proc.pid, signal.SIGINT)  # Ctrl-C
        assert proc.wait(timeout=20) == 0, proc.stderr.read()[-2000:]
        assert not _listening(web_port) and not _listening(grpc_port)  # server stopped with the command
    finally:
        viewer.stop_group(proc.pid)
        proc.wait(timeout=10)
    from rerun.chunk import RrdReader

    (bp,) = RrdReader(str(tmp_path / "d.rrd")).blueprints()  # the same blueprint in the file
    assert bp.application_id == "vlc_drive_sim"


def test_spawn_without_a_display_says_so_in_one_line(tmp_path):
    env = {k: "" for k in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = _run("--spawn", "--out", str(tmp_path / "d.rrd"), env=env)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [
        "drive-sim: error: --spawn: no display here (DISPLAY / WAYLAND_DISPLAY unset); use --serve-web and open the printed address"]
    assert not (tmp_path / "d.rrd").exists()


@pytest.mark.skipif(shutil.which("Xvfb") is None or not Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json").exists(),
                    reason="--spawn test: needs Xvfb and Mesa's software Vulkan (apt-get install xvfb mesa-vulkan-drivers)")
def test_spawn_starts_the_desktop_viewer(tmp_path):
    """A virtual X display; the viewer draws with Mesa's software Vulkan (its GL path
    lacks a texture format the viewer needs). Checked: the command exits 0 and a
    viewer listens on the port it streamed to; not checked: what the window shows."""
    psutil = pytest.importorskip("psutil")
    read_fd, write_fd = os.pipe()
    xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    os.close(write_fd)
    grpc_port = viewer.free_port()
    viewer_pid = None
    try:
        display = os.read(read_fd, 16).decode().strip()
        log = tmp_path / "run.log"  # a file, not a pipe: the detached viewer inherits it and lives on
        with log.open("w") as log_file:
            proc = _run("--spawn", "--port", str(grpc_port), "--out", str(tmp_path / "d.rrd"),
                        env={"DISPLAY": f":{display}", "WGPU_BACKEND": "vulkan"}, stdout=log_file, stderr=log_file)
            assert proc.wait(timeout=120) == 0, log.read_text()[-2000:]
        assert (tmp_path / "d.rrd").exists()
        listeners = [c.pid for c in psutil.net_connections(kind="tcp")
                     if c.status == psutil.CONN_LISTEN and c.laddr.port == grpc_port and c.pid]
        assert listeners, "no viewer listens on the port the drive streamed to"
        viewer_pid = listeners[0]
        assert "rerun" in " ".join(psutil.Process(viewer_pid).cmdline())
    finally:
        os.close(read_fd)
        if viewer_pid is not None:  # the viewer is detached (it outlives the run): stop its group by its pid
            viewer.stop_group(os.getpgid(viewer_pid))
        viewer.stop_group(xvfb.pid)
        xvfb.wait(timeout=10)


def test_connect_streams_to_a_running_viewer(tmp_path):
    """--connect to a running Rerun server (the web viewer's gRPC proxy, started here):
    the drive streams and exits 0; to a port where nothing listens: one line, exit 2.
    Checked: the stream connected and flushed without error; not checked: what a
    viewer would draw of it."""
    from drive_sim.live import Live

    grpc_port, web_port = viewer.free_port(), viewer.free_port()
    with Live("serve_web", grpc_port=grpc_port, web_port=web_port).session():
        proc = _run("--connect", f"rerun+http://127.0.0.1:{grpc_port}/proxy", "--out", str(tmp_path / "d.rrd"))
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err[-2000:]
    assert (tmp_path / "d.rrd").exists()
    proc = _run("--connect", f"rerun+http://127.0.0.1:{viewer.free_port()}/proxy", "--out", str(tmp_path / "e.rrd"))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--connect: no viewer at rerun+http://127.0.0.1:" in lines[0]
    assert not (tmp_path / "e.rrd").exists()
