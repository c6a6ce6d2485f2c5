"""A signal ends a command as Ctrl-C does (issue 24, ``drive_sim.run.interrupt``): SIGINT,
SIGTERM and SIGHUP, each sent to the command's process group as a terminal or `timeout`
sends it, exit with 128 + the signal's number and leave what was done whole: a drive's
recording so far (``rerun rrd verify`` accepts it) and the metrics of its frames done,
a sweep's finished tasks (the same command resumes from them; its pool's workers are
gone)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import time

import numpy as np
import psutil
import pytest

from drive_sim.studies import sweep
from drive_sim.output.record import read_scalars


def _wait_for(condition, proc, what: str, timeout_s: float = 180.0) -> None:
    """Poll ``condition`` until true; fail if ``proc`` ends first or after ``timeout_s``
    (generous: a loaded 2-core machine)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc.poll() is not None:
            pytest.fail(f"ended before {what}: {proc.communicate()}")
        if time.monotonic() > deadline:
            pytest.fail(f"no {what} after {timeout_s} s")
        time.sleep(0.1)


def progress_line(proc) -> str:
    """Read the command's stderr up to its first progress line (``small: 5% (7/121
    frames, 1 s)``, printed once the frames are done): the drive is under way."""
    for line in proc.stderr:
        if "frames, " in line:
            return line
    pytest.fail(f"ended before a progress line: {proc.wait()}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_a_signal_ends_a_drive_with_its_recording_and_metrics_kept(sig, small_drive, drive_sim_process, rrd_verify,
                                                                   tmp_path):
    rrd, partial, metrics = tmp_path / "d.rrd", tmp_path / "d.partial.rrd", tmp_path / "d.json"
    proc = drive_sim_process("run", small_drive, "--out", rrd, "--metrics", metrics)
    progress_line(proc)
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err[-2000:]
    done = json.loads(metrics.read_text())["frames_done"]
    assert err.strip().splitlines()[-1] == (
        f"drive-sim: interrupted by {sig.name}; kept the recording so far: {partial}; "
        f'the metrics of the {done} frames done: {metrics} ("partial": true)')
    assert "Traceback" not in err
    assert not rrd.exists() and not rrd.with_suffix(".png").exists()  # nothing that looks complete
    code, out = rrd_verify(partial)
    assert code == 0, out
    m = json.loads(metrics.read_text())
    assert m["partial"] is True and 1 <= m["frames_done"] < 121
    assert m["frames"] in (m["frames_done"], m["frames_done"] + 1)  # + the frame the signal cut short
    frames, _ = read_scalars(partial, "metrics/detections/cam1")  # logged every frame
    # what was flushed: a prefix of the frames done, frame 0 onwards
    assert 1 <= len(frames) <= m["frames_done"] + 1
    np.testing.assert_array_equal(frames, np.arange(len(frames)))


# The quick speed sweep cut into 4-frame tasks: 42 tasks of 1-2 s on a 2-core machine
TINY_CHUNK_FRAMES = 4
TINY_SWEEP = f"""
import dataclasses, sys
from drive_sim import cli
from drive_sim.studies import sweep
sweep.SWEEPS["tiny"] = dataclasses.replace(sweep.SWEEPS["speed"], name="tiny", chunk_frames={TINY_CHUNK_FRAMES})
sys.exit(cli.main(sys.argv[1:]))
"""


def test_a_sweep_killed_halfway_resumes_from_its_finished_tasks(tmp_path, drive_sim_process, monkeypatch):
    tiny = dataclasses.replace(sweep.SWEEPS["speed"], name="tiny", chunk_frames=TINY_CHUNK_FRAMES)
    monkeypatch.setitem(sweep.SWEEPS, "tiny", tiny)
    tasks = sweep.build_tasks(tiny, quick=True)
    assert len(tasks) == 42
    out = tmp_path / "out"
    store = sweep.TaskStore(out / "tasks.partial")

    def stored() -> int:  # (files, not this process's hashes: a checkout edited meanwhile changes them)
        return len(list(store.folder.glob("*.json")))

    script = tmp_path / "tiny_sweep.py"
    script.write_text(TINY_SWEEP)
    proc = drive_sim_process("sweep", "tiny", "--quick", "--workers", "2", "--out", out, "--quiet", script=script)
    _wait_for(lambda: stored() >= 3, proc, "3 finished tasks")
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert len(workers) == 2  # the process pool
    os.killpg(proc.pid, signal.SIGTERM)  # as `timeout` sends it: the workers get it too, and ignore it
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    done = stored()
    assert 3 <= done < len(tasks)  # halfway: the rest are still to do
    assert err.strip().splitlines() == [
        f"drive-sim: interrupted by SIGTERM; kept {done} of {len(tasks)} tasks done in {store.folder} "
        "(the same command resumes from them)"]
    _, alive = psutil.wait_procs(workers, timeout=30)
    assert not alive  # the main process killed its workers

    ran = []
    run_task = sweep.run_task

    def counted(task):
        ran.append(task)
        return run_task(task)

    monkeypatch.setattr(sweep, "run_task", counted)  # (workers=1: in this process)
    meta = sweep.run_sweep("tiny", quick=True, workers=1, out_dir=out, progress=False)
    assert meta["tasks_resumed"] == done and len(ran) == len(tasks) - done  # no finished task again
    assert all(store.load(t) is None for t in ran) and not store.folder.exists()  # removed once written
    monkeypatch.setattr(sweep, "run_task", run_task)
    whole = tmp_path / "whole"
    sweep.run_sweep("tiny", quick=True, workers=2, out_dir=whole, progress=False)
    for name in ("samples.csv", "summary.csv"):  # the same files as a sweep run through
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name


def test_an_interrupted_export_keeps_the_frames_done_in_its_partial_folder(small_drive, tmp_path, monkeypatch, capsys):
    from drive_sim import cli
    from drive_sim.run import loop
    from drive_sim.run.interrupt import Interrupted

    step = loop.Drive.step

    def step_until_the_signal(self, k, rendered=None):  # SIGHUP while frame 3 is driven
        if k == 3:
            raise Interrupted(signal.SIGHUP)
        return step(self, k, rendered)

    monkeypatch.setattr(loop.Drive, "step", step_until_the_signal)
    log = tmp_path / "log"
    assert cli.main(["run", str(small_drive), "--no-record", "--quiet", "--export", str(log)]) == 129
    kept = log.with_name("log.partial")
    assert capsys.readouterr().err.splitlines() == [f"drive-sim: interrupted by SIGHUP; kept the log so far: {kept}"]
    assert not log.exists()  # a log is renamed into place only when the drive completes
    rows = (kept / "frames.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 2 and len(list((kept / "cam1").glob("*.png"))) == 3  # header, 3 frames x 2 cameras
