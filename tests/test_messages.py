"""Messages typed where they are made; a condition that repeats every frame is logged
when it starts and stops and counted, not written once per frame."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.run.messages import Message, Repeats


def test_level_is_given_not_guessed():
    assert Message.warn("frame 3: paper_dlt: degenerate: coplanar").level == "WARN"
    # the text says "error", the level is what its maker gave
    assert Message.info("error bars drawn").level == "INFO"
    with pytest.raises(ValueError, match="unknown message level"):
        Message("DEBUGGY", "x")


def test_repeating_condition_logged_at_start_and_stop():
    rep = Repeats()
    high = Message.warn("paper_dlt: high_residual", key="paper_dlt/high_residual")
    note = Message.info("cam1: blob matches no lamp")
    logged = []
    on = [True, True, True, False, True]  # frames 0-2 on, 3 off, 4 on again
    for k, flag in enumerate(on):
        logged.append([m.text for m in rep.frame(k, [high, note] if flag else [note])])
    assert logged[0][0] == "cam1: blob matches no lamp"  # one-off messages always pass
    assert logged[0][1].startswith("paper_dlt: high_residual [starts")
    assert logged[1] == logged[2] == ["cam1: blob matches no lamp"]  # repeats are only counted
    assert logged[3][1] == "paper_dlt/high_residual stopped: 3 frames, 0-2"
    assert logged[4][1].startswith("paper_dlt: high_residual [starts")
    assert rep.counts == {"paper_dlt/high_residual": 4}
    assert [m.text for m in rep.finish(4)] == ["paper_dlt/high_residual still on at the end: 1 frames, 4-4"]


def test_recording_log_view_is_readable(tmp_path):
    """The gated paper_dlt fails on most frames of the default drive: the log carries
    its start and its end, the count is a time series."""
    from rerun.chunk import RrdReader

    import test_record as T
    from drive_sim.output.record import Recorder, read_scalars

    frames = 6
    sc = T.small_scenario(frames=frames, every_n=100)
    lamps, rig, world = T._parts(sc)
    path = tmp_path / "d.rrd"
    with Recorder(path, sc, lamps, rig, world) as rec:
        for k in range(frames):
            step = T.fake_step(k, sc, world, rig, lamps)
            failing = k < 4
            step.messages = [Message.warn(f"frame {k}: paper_dlt: high_residual: RMS 200 px", key="paper_dlt/high_residual")] * failing
            rec.log_step(step)
    chunks = RrdReader(str(path)).stream().filter(content="/log", is_static=False, components=["TextLog:text", "TextLog:level"]).to_chunks()
    rows = []
    for chunk in chunks:
        batch = chunk.to_record_batch()
        rows += list(zip(batch.column("frame").to_pylist(), batch.column("TextLog:text").to_pylist(),
                         batch.column("TextLog:level").to_pylist()))
    rows = sorted((f, t[0], lv[0]) for f, t, lv in rows)
    assert [(f, lv) for f, _, lv in rows] == [(0, "WARN"), (4, "INFO")]  # not 4 WARN lines
    assert "high_residual stopped: 4 frames, 0-3" in rows[1][1]
    frames_logged, count = read_scalars(path, "metrics/repeats/paper_dlt/high_residual")
    np.testing.assert_array_equal(frames_logged, np.arange(frames))
    np.testing.assert_array_equal(count, [1, 2, 3, 4, 4, 4])
