"""The receiver's loop over frames (projected points, Table 1 geometry): the tracker's
bias-corrected speed makes the rig solver immune to a 10 % speedometer error."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.synthetic import observe
from positioning.receiver import Receiver, ReceiverConfig
from positioning.records import Fix
from positioning.tracking import TrackerParams

WARM_UP = 5  # frames (0.5 s at 10 Hz) for the tracker to learn the speedometer bias


def drive(table1, trajectory, velocity, n=50, speed_scale=1.10, solvers=("rig",)):
    _, rig, lamps = table1
    rng = np.random.default_rng(3)
    rx = Receiver(rig, lamps, ReceiverConfig(solvers=solvers, velocity=velocity))
    rig_err, kal_err, outs = [], [], []
    for k in range(n):
        frame, truth = observe(rig, lamps, trajectory, 0.1 * k, rng, noise_px=0.3, speed_scale=speed_scale)
        out = rx.process(frame.t_s, frame.detections, frame.speed_mps, frame.yaw_rate_rps)
        outs.append(out)
        assert isinstance(out.fixes["rig"], Fix), out.fixes["rig"]
        rig_err.append(np.linalg.norm(out.fixes["rig"].position_m - truth.position_m))
        kal_err.append(np.linalg.norm(out.track.position_m - truth.position_m))
    return np.array(rig_err), np.array(kal_err), outs


def test_speedometer_10pct_off_tracker_velocity(table1, straight_100kmh):
    rig_err, kal_err, outs = drive(table1, straight_100kmh, "tracker")
    p95 = np.percentile(rig_err[WARM_UP:], 95)
    # single-frame physics limit with the raw reading is ~6 cm (below); with the
    # tracker's bias-corrected speed the rig solver is back to its noise floor (~1 cm)
    assert 0.002 < p95 < 0.03, p95
    assert np.percentile(rig_err, 95) < 0.04  # warm-up included: the first frames use the raw speedometer
    assert 0.001 < np.percentile(kal_err[WARM_UP:], 95) < 0.02  # the filter smooths below the fixes
    assert outs[-1].track.speed_bias == pytest.approx(0.10, abs=0.01)  # it learned the +10 %


def test_speedometer_10pct_off_raw_reading_is_the_single_frame_limit(table1, straight_100kmh):
    rig_err, _, _ = drive(table1, straight_100kmh, "speedometer", n=30)
    # lamps are read 14-30 ms after row 0; a 2.8 m/s speed error moves the fix 4-8 cm
    assert 0.03 < np.percentile(rig_err, 95) < 0.10


def test_paper_dlt_takes_the_rig_heading_before_the_tracker_starts(table1, straight_100kmh):
    _, _, outs = drive(table1, straight_100kmh, "speedometer", n=2, solvers=("paper_dlt", "rig"))
    first = outs[0]
    # nothing is known before the first frame (the output keeps the pre-solve priors) ...
    assert first.frame.heading_rad is None
    # ... so the DLT's Delta-C took this frame's rig heading instead of failing
    assert not (hasattr(first.fixes["paper_dlt"], "kind") and first.fixes["paper_dlt"].kind == "no_prior")
    assert list(first.fixes) == ["paper_dlt", "rig"]  # reported in the configured order


def test_bad_config(table1):
    _, rig, lamps = table1
    with pytest.raises(ValueError, match="solvers: unknown solver 'magic'"):
        ReceiverConfig(solvers=("magic",))
    with pytest.raises(ValueError, match="needs \\[tracking\\] enabled"):
        Receiver(rig, lamps, ReceiverConfig(velocity="tracker"), TrackerParams(enabled=False))
    with pytest.raises(ValueError, match="fed by the 'rig' solver"):
        Receiver(rig, lamps, ReceiverConfig(solvers=("paper_dlt",)))


def test_poselib_beside_the_rig_solver(table1, straight_100kmh):
    pytest.importorskip("poselib")
    rig_err, _, outs = drive(table1, straight_100kmh, "tracker", n=12, solvers=("rig", "poselib"))
    pl = [o.fixes["poselib"] for o in outs]
    assert all(isinstance(f, Fix) and f.solver == "poselib" for f in pl), pl
    # same speed source (the tracker's) and the same Lemma 1 model: on a par with the rig
    # solver, a few cm at most (the raw speedometer in the first frames)
    _, _, lamps = table1
    assert list(outs[0].fixes) == ["rig", "poselib"]
    assert all(set(f.lamps_used) <= set(lamps.ids) for f in pl)
