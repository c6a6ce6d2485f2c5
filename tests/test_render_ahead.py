"""The next frame rendered in a forked process (``drive_sim.run.render_ahead``): the same
frames as the drive's own renderer, its failures raised in the drive, and no process
left behind however the drive ends."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import psutil
import pytest

from drive_sim.run import loop
from drive_sim.run.render_ahead import RenderAhead, can_fork
from drive_sim.world import scenario as scenario_mod
from drive_sim.world.catalog import SCENARIOS_DIR

pytestmark = pytest.mark.skipif(not can_fork(), reason="no fork on this platform: the drive renders on a thread")


def _drive():
    sc = scenario_mod.load(SCENARIOS_DIR / "default.toml").replace(camera__resolution_px=(900, 600),
                                                                    faults__dropped_frames=(2,))
    return loop.Drive(sc)


def test_the_forked_process_renders_the_drives_own_frames():
    """Frame by frame (the first rendered before the fork, the rest in the child; a
    dropped frame is None) the process's frames are the thread's to the bit, and the
    images are the drive's own arrays (the shared slot is reused for the next frame)."""
    drive = _drive()
    got = []
    with RenderAhead(drive, process=True) as ahead:
        assert ahead.process and ahead._child.is_alive()
        for k in range(5):
            ahead.request(k)
            got.append(ahead.result())
        child = ahead._child
    assert not child.is_alive()
    assert got[2] is None
    for k, frame in enumerate(got):
        want = drive.render_frame(k)
        if want is None:
            assert frame is None
            continue
        images, truth, _ = frame
        assert images.keys() == want[0].keys()
        for name, img in images.items():
            assert img.flags.owndata and img.flags.writeable
            np.testing.assert_array_equal(img, want[0][name])
        assert truth == want[1]
    assert any(np.any(img) for f in got if f for img in f[0].values())  # lamps were drawn


def test_a_render_that_fails_in_the_process_is_raised_in_the_drive():
    drive = _drive()

    def render_frame(k):
        if k == 3:
            raise ValueError("lamp 7 has no position")
        return loop.Drive.render_frame(drive, k)

    drive.render_frame = render_frame  # inherited by the forked child
    with RenderAhead(drive, process=True) as ahead:
        ahead.request(1)
        assert ahead.result() is not None
        ahead.request(3)
        with pytest.raises(RuntimeError, match=r"rendering frame 3 failed in the render process:(.|\n)*"
                                               r"ValueError: lamp 7 has no position"):
            ahead.result()


def test_a_drive_killed_outright_leaves_no_render_process(small_drive, drive_sim_process):
    """SIGKILL to the drive (no handler runs): its render process sees the pipe close and ends."""
    proc = drive_sim_process("run", small_drive, "--no-record")
    for line in proc.stderr:  # a progress line: the drive is under way, its render process running
        if "frames, " in line:
            break
    children = psutil.Process(proc.pid).children(recursive=True)
    assert children, "no render process"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    _, alive = psutil.wait_procs(children, timeout=20)
    assert not alive, [p.pid for p in alive]


def test_a_drive_that_stops_mid_render_gets_no_traceback_from_the_process(capfd):
    """The drive closes (an interruption) while its process still renders the next frame:
    the process finds the pipe closed when it answers and ends quietly."""
    drive = _drive()

    def render_frame(k):
        time.sleep(1.0)
        return loop.Drive.render_frame(drive, k)

    drive.render_frame = render_frame
    ahead = RenderAhead(drive, process=True)
    ahead.request(1)
    time.sleep(0.2)  # the child is inside the render
    child = ahead._child
    ahead._conn.close()  # as an interrupted drive's exit closes it, before the answer
    child.join(timeout=20)
    assert not child.is_alive() and child.exitcode == 0
    ahead._slot.close()
    assert "Traceback" not in capfd.readouterr().err
