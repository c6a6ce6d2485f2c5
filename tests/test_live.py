"""Live modes of ``drive-sim run``: each prints where to look before the first frame;
--serve-web serves the viewer page over 127.0.0.1 while it drives and after, refuses a
busy port in one line, and however it ends (Ctrl-C, SIGTERM) leaves no process and no
port behind; --spawn starts the desktop viewer (where a display exists: a virtual X
server with software Vulkan here) or says in one line why it cannot; --connect streams
to a running viewer. A signal during the drive ends every mode with 128 + its number
and a verified partial recording (tests/test_interrupt.py: the drive without a viewer).

The commands are started as a terminal or `timeout` starts them (``drive_sim_process``,
tests/conftest.py: own process group, signals at their defaults) and signalled through
their group."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import psutil
import pytest

import browser as viewer
from drive_sim.output.live import Live, grpc_url

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "equal_heights.toml"  # straight road: quick to set up
HAS_SPAWN_VIEWER = shutil.which("Xvfb") is not None and Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json").exists()
needs_display = pytest.mark.skipif(not HAS_SPAWN_VIEWER, reason="--spawn test: needs Xvfb and Mesa's software Vulkan "
                                                                "(apt-get install xvfb mesa-vulkan-drivers)")


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _read_until(stream, prefix: str) -> tuple[str, list[str]]:
    """Lines of ``stream`` up to the first that starts with ``prefix``: (that line, the
    lines before it)."""
    before = []
    for line in stream:
        if line.startswith(prefix):
            return line.rstrip("\n"), before
        before.append(line)
    pytest.fail(f"no line starting {prefix!r}; got {before[-20:]}")


def _is_progress(line: str) -> bool:
    return "frames, " in line  # ``small: 5% (7/121 frames, 1 s)``: frames done


def test_serve_web_serves_the_page_and_stops_on_ctrl_c(tmp_path, drive_sim_process):
    grpc_port, web_port = viewer.free_port(), viewer.free_port()
    url = viewer.viewer_url(web_port, grpc_port)
    proc = drive_sim_process("run", SCENARIO, "--frames", "2", "--quiet", "--serve-web", "--port", grpc_port,
                             "--web-viewer-port", web_port, "--out", tmp_path / "d.rrd")
    assert _read_until(proc.stdout, "serving the drive at ")[0] == f"serving the drive at {url}  (open it in a browser)"
    with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=30) as resp:
        page = resp.read().decode("utf-8", "replace")
    assert resp.status == 200 and "re_viewer" in page  # Rerun's web viewer (its wasm loader)
    assert _read_until(proc.stdout, "the drive is done")[0] == f"the drive is done; still serving it at {url}  (Ctrl-C to stop)"
    assert _listening(grpc_port)  # the proxy the drive streamed to, still up for late browsers
    assert (tmp_path / "d.rrd").exists()  # teed: the file is written as in a plain run
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C after the drive: the mode's normal end
    assert proc.wait(timeout=60) == 0, proc.stderr.read()[-2000:]
    assert not _listening(web_port) and not _listening(grpc_port)  # server stopped with the command
    from rerun.chunk import RrdReader

    (bp,) = RrdReader(str(tmp_path / "d.rrd")).blueprints()  # the same blueprint in the file
    assert bp.application_id == "vlc_drive_sim"


def test_serve_web_shows_the_drive_live_and_sigterm_leaves_nothing_running(tmp_path, small_drive, drive_sim_process,
                                                                          rrd_verify):
    grpc_port, web_port = viewer.free_port(), viewer.free_port()
    proc = drive_sim_process("run", small_drive, "--serve-web", "--port", grpc_port, "--web-viewer-port", web_port,
                             "--out", tmp_path / "d.rrd", stderr=subprocess.STDOUT)
    line, before = _read_until(proc.stdout, "serving the drive at ")
    assert not any(_is_progress(b) for b in before)  # the address comes before the first frame
    with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=30) as resp:  # while it drives
        assert resp.status == 200
    _read_until(proc.stdout, "small: ")  # driving
    started = psutil.Process(proc.pid).children(recursive=True)  # the Rerun server (wrapper and binary)
    assert started
    os.killpg(proc.pid, signal.SIGTERM)  # as `timeout`, a CI cancel, docker stop and systemd send it
    rest, _ = proc.communicate(timeout=90)
    assert proc.returncode == 143, rest[-2000:]
    assert rest.strip().splitlines()[-1] == f"drive-sim: interrupted by SIGTERM; kept the recording so far: " \
                                            f"{tmp_path / 'd.partial.rrd'}"
    _, alive = psutil.wait_procs(started, timeout=30)
    assert not alive  # nothing of the run is left ...
    assert not _listening(web_port) and not _listening(grpc_port)  # ... and both ports are free
    code, out = rrd_verify(tmp_path / "d.partial.rrd")
    assert code == 0, out


@pytest.mark.parametrize("option", ["--web-viewer-port", "--port"])
def test_serve_web_refuses_a_busy_port_in_one_line(option, tmp_path, drive_sim_process):
    ports = {"--port": viewer.free_port(), "--web-viewer-port": viewer.free_port()}
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", ports[option]))
        busy.listen()
        proc = drive_sim_process("run", SCENARIO, "--serve-web", *(str(x) for kv in ports.items() for x in kv),
                                 "--out", tmp_path / "d.rrd")
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [f"drive-sim: error: --serve-web: port {ports[option]} on 127.0.0.1 is in use "
                                        f"(another viewer?); choose another with {option} PORT"]
    assert not list(tmp_path.glob("d.*"))  # refused before the drive


def test_spawn_without_a_display_says_so_in_one_line(tmp_path, drive_sim_process):
    env = {k: "" for k in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = drive_sim_process("run", SCENARIO, "--frames", "2", "--quiet", "--spawn", "--out", tmp_path / "d.rrd", env=env)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [
        "drive-sim: error: --spawn: no display here (DISPLAY / WAYLAND_DISPLAY unset); use --serve-web and open the printed address"]
    assert not (tmp_path / "d.rrd").exists()


@pytest.fixture(scope="module")
def x_display():
    """A virtual X display (Xvfb) for the desktop viewer, which draws with Mesa's
    software Vulkan (its GL path lacks a texture format the viewer needs)."""
    read_fd, write_fd = os.pipe()
    xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    os.close(write_fd)
    try:
        yield {"DISPLAY": f":{os.read(read_fd, 16).decode().strip()}", "WGPU_BACKEND": "vulkan"}
    finally:
        os.close(read_fd)
        viewer.stop_group(xvfb.pid)
        xvfb.wait(timeout=10)


def _viewer_on(port: int) -> int | None:
    """The pid of the process listening on 127.0.0.1:port (the desktop viewer), or None."""
    listeners = [c.pid for c in psutil.net_connections(kind="tcp")
                 if c.status == psutil.CONN_LISTEN and c.laddr.port == port and c.pid]
    return listeners[0] if listeners else None


@needs_display
def test_spawn_starts_the_desktop_viewer_which_stays_open_after_sigterm(tmp_path, small_drive, x_display,
                                                                       drive_sim_process, rrd_verify):
    """Checked: the command says where it streams, a viewer listens on the port it
    streamed to, SIGTERM during the drive exits 143 with a verified partial recording,
    and the viewer, the user's window, stays open (as after a finished drive); not
    checked: what the window shows."""
    grpc_port = viewer.free_port()
    log = tmp_path / "run.log"  # a file, not a pipe: the detached viewer inherits it and lives on
    with log.open("w") as log_file:
        proc = drive_sim_process("run", small_drive, "--spawn", "--port", grpc_port, "--out", tmp_path / "d.rrd",
                                 env=x_display, stdout=log_file, stderr=log_file)
    viewer_pid = None
    try:
        deadline = time.monotonic() + 180
        while not any(_is_progress(line) for line in log.read_text().splitlines()):  # driving
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
            time.sleep(0.2)
        viewer_pid = _viewer_on(grpc_port)
        assert viewer_pid, "no viewer listens on the port the drive streams to"
        assert "rerun" in " ".join(psutil.Process(viewer_pid).cmdline())
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=90) == 143, log.read_text()[-2000:]
        lines = log.read_text().strip().splitlines()
        assert f"streaming the drive to the desktop viewer at {grpc_url(grpc_port)}  (started unless one runs there)" in lines
        assert lines[-1] == f"drive-sim: interrupted by SIGTERM; kept the recording so far: {tmp_path / 'd.partial.rrd'}"
        code, out = rrd_verify(tmp_path / "d.partial.rrd")
        assert code == 0, out
        assert _viewer_on(grpc_port) == viewer_pid  # still open
    finally:
        if viewer_pid is not None:  # the viewer is detached (it outlives the run): stop its group by its pid
            viewer.stop_group(os.getpgid(viewer_pid))


def test_connect_streams_to_a_running_viewer(tmp_path, small_drive, drive_sim_process, rrd_verify):
    """--connect to a running Rerun server (the web viewer's gRPC proxy, started here):
    the drive streams and exits 0; SIGTERM during a drive: exit 143, a verified partial
    recording, the viewer (not the run's) untouched; to a port where nothing listens:
    one line, exit 2. Checked: the stream connected and flushed without error; not
    checked: what a viewer would draw of it."""
    grpc_port, web_port = viewer.free_port(), viewer.free_port()
    url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    with Live("serve_web", grpc_port=grpc_port, web_port=web_port).session():
        proc = drive_sim_process("run", SCENARIO, "--frames", "2", "--quiet", "--connect", url, "--out", tmp_path / "d.rrd")
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err[-2000:]
        assert out.splitlines()[0] == f"streaming the drive to the viewer at {url}"  # before the drive's summary
        assert (tmp_path / "d.rrd").exists()
        proc = drive_sim_process("run", small_drive, "--connect", url, "--out", tmp_path / "s.rrd", stderr=subprocess.STDOUT)
        _read_until(proc.stdout, "small: ")  # driving (a progress line, stderr merged in)
        os.killpg(proc.pid, signal.SIGTERM)
        rest, _ = proc.communicate(timeout=90)
        assert proc.returncode == 143, rest[-2000:]
        assert _listening(grpc_port)  # the viewer keeps what was streamed
    code, out = rrd_verify(tmp_path / "s.partial.rrd")
    assert code == 0, out
    proc = drive_sim_process("run", SCENARIO, "--frames", "2", "--quiet", "--connect",
                             f"rerun+http://127.0.0.1:{viewer.free_port()}/proxy", "--out", tmp_path / "e.rrd")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--connect: no viewer at rerun+http://127.0.0.1:" in lines[0]
    assert not (tmp_path / "e.rrd").exists()
