"""The receiver's loop over frames (projected points, Table 1 geometry): the tracker's
bias-corrected speed makes the rig solver immune to a 10 % speedometer error."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.studies.synthetic import observe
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


def test_before_the_tracker_knows_the_bias_the_reading_is_a_prior(table1, straight_100kmh, monkeypatch):
    """The first two frames, before the tracker has learned the +10 % bias: the rig solver
    takes the reading as a prior of the spec's 10 % and solves for the speed too
    (``SPEED_PRIOR_UNTIL_TRACKED``). Measured: 1.98 and 0.71 cm; with the reading taken
    as exact (the flag off) 3.70 and 3.27 cm, the single-frame limit below."""
    from positioning import receiver as receiver_mod

    rig_err, _, _ = drive(table1, straight_100kmh, "tracker", n=3)
    assert rig_err[:2].max() < 0.025
    monkeypatch.setattr(receiver_mod, "SPEED_PRIOR_UNTIL_TRACKED", False)
    exact, _, _ = drive(table1, straight_100kmh, "tracker", n=3)
    assert exact[:2].min() > 0.03  # 2.8 m/s of speed error over 14-30 ms of rows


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


def _distorted_drive(resolution_px, ids, frames, distortion, receiver_pinhole=False):
    """Rig-solver and Kalman (fix rate, p95 [m]) and the wrong-ID fraction of the default
    drive's camera with a lens of ``distortion`` (rendered through it), straight, at
    ``resolution_px``; ``receiver_pinhole``: the receiver is told its lens is pinhole."""
    import dataclasses
    from pathlib import Path

    from drive_sim.run import loop
    from drive_sim.world import scenario as sc
    from positioning.camera import Rig, RigCamera

    s = sc.load(Path(__file__).resolve().parents[1] / "scenarios" / "default.toml").replace(
        camera__resolution_px=resolution_px, positioning__ids=ids, drive__source="straight", drive__lane_changes=(),
        drive__duration_s=None, drive__frames=frames, camera__distortion=distortion)
    rig = None
    if receiver_pinhole:
        rig = Rig(tuple(RigCamera(c.name, dataclasses.replace(c.intrinsics, distortion=(0.0,) * 5), c.vehicle_from_camera)
                        for c in s.rig_model()))
    d = loop.Drive(s, receiver_rig=rig)
    for k in range(frames):
        d.step(k)
    m = d.metrics()
    return ({n: (m["solvers"][n]["fix_rate"], m["solvers"][n]["error_m"]["p95"]) for n in ("rig", "kalman")},
            m["ids"]["used_wrong_fraction"])


LENS = (-0.08, 0.01, 0.0005, -0.0003, 0.0)  # barrel: the corners of the 36 mm-wide frame move ~2 % (tens of px)


def test_a_distorting_lens_is_undistorted_before_solving():
    """Centroids are found in the distorted image and undistorted before the solvers,
    each timed by the image row it was read at. Measured (900 x 600, truth IDs, 10
    frames): rig p95 4.12 cm through the lens against 4.15 cm without one; the same
    frames taken as pinhole 24.8 cm."""
    lens, _ = _distorted_drive((900, 600), "truth", 10, LENS)
    pinhole, _ = _distorted_drive((900, 600), "truth", 10, (0.0,) * 5)
    wrong, _ = _distorted_drive((900, 600), "truth", 10, LENS, receiver_pinhole=True)
    assert lens["rig"][0] == pinhole["rig"][0] == 1.0
    # undistorted, the lens costs nothing: within 20 % of the pinhole camera's p95 (4 cm at 900 x 600)
    assert 0.02 < lens["rig"][1] < 1.2 * pinhole["rig"][1] < 0.06
    assert wrong["rig"][1] > 4 * lens["rig"][1]  # the case is real: ignored, the lens costs 20 cm


def test_decoding_through_a_distorting_lens():
    """IDs decoded at full resolution through the lens: the stripes are read in the image,
    association works on the undistorted centroids (measured over 12 frames: first fix at
    frame 2, no wrong ID, rig p95 1.87 cm; 21.7 cm taken as pinhole)."""
    lens, wrong_ids = _distorted_drive((3600, 2400), "decode", 8, LENS)
    assert wrong_ids == 0.0
    assert lens["rig"][0] >= 0.7  # fixed from the first or second frame on
    assert 0.003 < lens["rig"][1] < 0.03  # the decoded default drive's band (README: p95 1.4 cm)
