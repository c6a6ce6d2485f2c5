"""DLT solvers: projected-point round trips (drive_sim.studies.synthetic) on the Table 1 scene.

Run with ``-s`` to see the measured error percentiles and singular values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_sim.world import scenario as scenario_mod
from drive_sim.studies.synthetic import observe
from drive_sim.world.trajectory import ConstantTurn
from positioning import dlt, geometry, solvers
from positioning.dlt import DltOptions
from positioning.camera import Rig, RigCamera
from positioning.lamps import LampMap
from positioning.records import ObservationFrame

# Both cameras at 1.3 m: with every lamp at 7 m every effective point is in one plane.
EQUAL_HEIGHTS = (scenario_mod.RigEntry("cam1", (0.5, 1.0, 1.3)), scenario_mod.RigEntry("cam2", (-0.5, 2.0, 1.3)))


def _rig(entries):
    return scenario_mod.Scenario.paper().replace(rig=entries).rig_model()


def _frames(rig, lamps, traj, n, noise_px, speed_scale, seed=0, t0_s=0.5, dt_s=0.037):
    """n frames 0.037 s apart (1.03 m at 100 km/h: the vehicle passes a lamp spacing)."""
    rng = np.random.default_rng(seed)
    return [observe(rig, lamps, traj, t0_s + k * dt_s, rng, noise_px=noise_px, speed_scale=speed_scale) for k in range(n)]


def _errors(solver, frames, rig, lamps, **options):
    """Position errors [m] of the fixes and the failure kinds."""
    errs, kinds = [], []
    for frame, truth in frames:
        fix = solvers.solve(solver, frame, rig, lamps, solvers.options_for(solver, **options) if options else None)
        if fix.ok:
            errs.append(np.linalg.norm(fix.position_m - truth.position_m))
        else:
            kinds.append(fix.kind)
    return np.array(errs), kinds


# --- paper_dlt -----------------------------------------------------------------------

@pytest.mark.parametrize("noise_px", [0.0, 0.3])
def test_paper_dlt_equal_heights_is_degenerate(table1, straight_100kmh, noise_px):
    _, _, lamps = table1
    rig = _rig(EQUAL_HEIGHTS)
    for frame, _ in _frames(rig, lamps, straight_100kmh, 5, noise_px, 1.1):
        for name in ("paper_dlt", "paper_dlt_uncompensated"):
            fix = solvers.solve(name, frame, rig, lamps)
            assert not fix.ok and fix.kind == "degenerate", fix
            assert "coplanar" in fix.reason


def test_paper_dlt_equal_heights_design_matrix_null_space(table1, straight_100kmh):
    """The 4-D null space of DESIGN.md, seen in the singular values (noise-free)."""
    _, _, lamps = table1
    rig = _rig(EQUAL_HEIGHTS)
    (frame, _), = _frames(rig, lamps, straight_100kmh, 1, 0.0, 1.0)
    obs = dlt._observations(frame, rig, lamps, [0, 1], dlt._velocity(frame), frame.heading_rad)
    used = dlt.select_paper(obs)
    _, sv = dlt.dlt_matrix(used.pixel_c1, used.point_eff)
    rel = sv / sv[0]
    print("\nequal heights, noise-free: sigma_k/sigma_1 =", np.array2string(rel, precision=2))
    assert rel[7] > 1e-4  # 8 well-determined directions ...
    assert np.all(rel[8:] < 1e-12)  # ... and a 4-D null space (sigma_9..sigma_12 = 0)


def test_paper_dlt_nearly_coplanar_is_degenerate(table1, straight_100kmh):
    """Equal heights and lamps scattered by 1 mm in height (a survey): not exactly
    coplanar, so only the design-matrix / calibration tests can catch it."""
    _, _, lamps = table1
    rng = np.random.default_rng(5)
    z = rng.normal(0.0, 0.001, len(lamps))
    rough = LampMap(lamps.ids, lamps.positions_m + np.c_[np.zeros((len(lamps), 2)), z], 0.3, 4096.0)
    rig = _rig(EQUAL_HEIGHTS)
    errs, kinds = _errors("paper_dlt", _frames(rig, rough, straight_100kmh, 20, 0.3, 1.1), rig, rough)
    assert len(errs) == 0 and set(kinds) == {"degenerate"}


def test_paper_dlt_noise_free_round_trip(table1, straight_100kmh):
    """Exact speed, no noise: compensation removes the rolling shutter exactly."""
    _, rig, lamps = table1
    for frame, truth in _frames(rig, lamps, straight_100kmh, 8, 0.0, 1.0):
        fix = dlt.solve_paper_dlt(frame, rig, lamps, DltOptions(compensation=True, max_rms_px=math.inf))
        assert fix.ok, fix
        assert np.linalg.norm(fix.position_m - truth.position_m) < 1e-3
        assert np.allclose(fix.rotation, truth.world_from_vehicle[:3, :3], atol=1e-5)
        assert abs(fix.heading_rad - truth.heading_rad) < 1e-5
        assert fix.reprojection_rms_px < 1e-2
        assert fix.n_observations == 6 and len(fix.lamps_used) == 6
        # without compensation: 100 km/h x ~25 ms of readout is decimetres to metres
        plain = dlt.solve_paper_dlt(frame, rig, lamps, DltOptions(compensation=False, max_rms_px=math.inf))
        assert plain.ok and np.linalg.norm(plain.position_m - truth.position_m) > 0.1


def test_paper_dlt_error_band(table1, straight_100kmh):
    """Table 1 drive, 0.3 px noise, speedometer 10 % high, 50 frames (DESIGN.md: the
    fused DLT is poorly conditioned with a 0.3 m camera height difference)."""
    _, rig, lamps = table1
    frames = _frames(rig, lamps, straight_100kmh, 50, 0.3, 1.1)
    out = {}
    for name in ("paper_dlt", "paper_dlt_uncompensated"):
        errs, kinds = _errors(name, frames, rig, lamps, max_rms_px=math.inf)  # the paper's method ungated
        p50, p95 = np.percentile(errs, [50, 95])
        out[name] = (p50, p95)
        print(f"\n{name}: {len(errs)}/50 fixes, p50 {p50:.2f} m, p95 {p95:.2f} m, failures {kinds}")
        assert set(kinds) <= {"degenerate"} and len(errs) >= 40
        # metre-level, as measured (1.3 / 3.1 m compensated, 1.3 / 3.7 m not); never km
        assert 0.3 < p50 < 3.0 and p95 < 10.0
        # with its default gate the DLT keeps only the fixes that reproject (few here)
        gated, gated_kinds = _errors(name, frames, rig, lamps)
        assert set(gated_kinds) <= {"degenerate", "high_residual"}
        assert len(gated) == 0 or np.max(gated) < 0.5  # what passes the 10 px gate is not metres off
    # noise-free with the 10 % speed error: compensation still helps (decimetres -> cm)
    clean = _frames(rig, lamps, straight_100kmh, 10, 0.0, 1.1)
    comp, _ = _errors("paper_dlt", clean, rig, lamps, max_rms_px=math.inf)
    plain, _ = _errors("paper_dlt_uncompensated", clean, rig, lamps, max_rms_px=math.inf)
    print(f"noise-free, speed 10 % high: compensated p50 {np.median(comp):.3f} m, uncompensated {np.median(plain):.3f} m")
    assert np.median(comp) < 0.5 * np.median(plain)


def test_paper_dlt_other_intrinsics_and_mounting(table1, straight_100kmh):
    """Camera 2 with another focal length and mounting: its pixels are re-imaged into
    camera 1's K and orientation, and the round trip stays exact."""
    sc, rig, lamps = table1
    intr2 = scenario_mod.CameraConfig(focal_length_mm=28.0).intrinsics()
    cam2 = RigCamera.mounted("cam2", intr2, (-0.5, 2.0, 1.6), pose_deg=(8.0, 3.0, 1.0))
    rig2 = Rig((rig.cameras[0], cam2))
    for frame, truth in _frames(rig2, lamps, straight_100kmh, 4, 0.0, 1.0):
        fix = dlt.solve_paper_dlt(frame, rig2, lamps)
        assert fix.ok, fix
        assert np.linalg.norm(fix.position_m - truth.position_m) < 1e-3


def test_paper_dlt_velocity_and_heading(table1):
    """A car driving at heading 30 deg: dC and dc rotate with it."""
    _, rig, lamps = table1
    traj = ConstantTurn(start_m=(3.0, 40.0, 0.0), speed_mps=20.0, heading0_rad=np.radians(10.0))
    for frame, truth in _frames(rig, lamps, traj, 4, 0.0, 1.0, t0_s=0.0, dt_s=0.1):
        fix = dlt.solve_paper_dlt(frame, rig, lamps)
        assert fix.ok, fix
        assert np.linalg.norm(fix.position_m - truth.position_m) < 1e-3
        assert abs(fix.heading_rad - truth.heading_rad) < 1e-5


def test_paper_dlt_failures(table1, straight_100kmh):
    _, rig, lamps = table1
    (frame, _), = _frames(rig, lamps, straight_100kmh, 1, 0.3, 1.0)
    no_heading = ObservationFrame(frame.t_s, frame.detections, speed_mps=frame.speed_mps)
    assert dlt.solve_paper_dlt(no_heading, rig, lamps).kind == "no_prior"
    no_speed = ObservationFrame(frame.t_s, frame.detections, heading_rad=0.0)
    assert dlt.solve_paper_dlt(no_speed, rig, lamps).kind == "no_prior"
    assert dlt.solve_paper_dlt(no_speed, rig, lamps, DltOptions(compensation=False, max_rms_px=math.inf)).ok
    assert dlt.solve_paper_dlt(frame, Rig(rig.cameras[:1]), lamps).kind == "unsupported"
    few = ObservationFrame(frame.t_s, frame.detections[:2], frame.speed_mps, frame.heading_rad)
    assert dlt.solve_paper_dlt(few, rig, lamps).kind == "too_few_lamps"


def test_select_paper_one_copy_per_lamp_nearest_first(table1, straight_100kmh):
    _, rig, lamps = table1
    (frame, truth), = _frames(rig, lamps, straight_100kmh, 1, 0.0, 1.0)
    obs = dlt._observations(frame, rig, lamps, [0, 1], dlt._velocity(frame), frame.heading_rad)
    used = dlt.select_paper(obs, max_lamps=6)
    ids = used.lamp_id.tolist()
    assert len(ids) == len(set(ids)) == 6
    assert set(used.camera.tolist()) == {0, 1}  # both cameras contribute
    # the six are the nearest lamps ahead of the vehicle (ranked by ray elevation)
    ahead = [int(i) for i in lamps.ids if lamps.position_of([i])[0][1] > truth.position_m[1] + 5]
    dist = {i: np.linalg.norm(lamps.position_of([i])[0][:2] - truth.position_m[:2]) for i in ahead}
    seen = set(obs.lamp_id.tolist())
    nearest = sorted((i for i in dist if i in seen), key=dist.get)[:6]
    assert set(ids) == set(nearest)
    # with all lamps each still contributes once
    every = dlt.select_paper(obs, max_lamps=None)
    assert len(every) == len(set(obs.lamp_id.tolist()))


# --- single-camera dlt -------------------------------------------------------------

def test_dlt_two_collinear_rows_is_degenerate(table1, straight_100kmh):
    _, rig, lamps = table1
    for frame, _ in _frames(rig, lamps, straight_100kmh, 3, 0.3, 1.0):
        fix = dlt.solve_dlt(frame, rig, lamps)
        assert not fix.ok and fix.kind == "degenerate" and "coplanar" in fix.reason


def test_dlt_single_row_is_degenerate(table1, straight_100kmh):
    _, rig, lamps = table1
    row = LampMap.rows(rows_x_m=(5.0,))
    (frame, _), = _frames(rig, row, straight_100kmh, 1, 0.0, 1.0)
    fix = dlt.solve_dlt(frame, rig, row)
    assert fix.kind == "degenerate" and "collinear" in fix.reason


def _cloud(rng, n=20):
    """Lamps scattered in a 3-D volume 15-60 m ahead (non-coplanar)."""
    pos = np.c_[rng.uniform(-8, 8, n), rng.uniform(15, 60, n), rng.uniform(2, 9, n)]
    return LampMap(np.arange(1, n + 1), pos, 0.3, 4096.0)


def test_dlt_point_cloud_recovers_pose(table1):
    _, rig, _ = table1
    rng = np.random.default_rng(1)
    cloud = _cloud(rng)
    static = ConstantTurn(start_m=(0.5, 2.0, 0.0), heading0_rad=0.05)
    frame, truth = observe(rig, cloud, static, 0.0, rng, noise_px=0.0)
    fix = dlt.solve_dlt(frame, rig, cloud)
    assert fix.ok and fix.n_observations >= 15  # the ones in view
    assert np.linalg.norm(fix.position_m - truth.position_m) < 1e-6
    assert np.allclose(fix.rotation, truth.world_from_vehicle[:3, :3], atol=1e-8)
    # camera 2 alone gives the same vehicle pose
    fix2 = dlt.solve_dlt(frame, rig, cloud, DltOptions(compensation=False, camera="cam2"))
    assert np.linalg.norm(fix2.position_m - truth.position_m) < 1e-6
    # 0.3 px noise: centimetres (20 points, 15-60 m)
    errs = []
    for _ in range(20):
        frame, truth = observe(rig, cloud, static, 0.0, rng, noise_px=0.3)
        errs.append(np.linalg.norm(dlt.solve_dlt(frame, rig, cloud, DltOptions(compensation=False, max_rms_px=math.inf)).position_m - truth.position_m))
    print(f"\ndlt on a point cloud, 0.3 px: p50 {np.median(errs) * 100:.1f} cm, max {np.max(errs) * 100:.1f} cm")
    assert 0.002 < np.median(errs) < 0.3


def test_dlt_moving_with_compensation(table1, straight_100kmh):
    _, rig, _ = table1
    rng = np.random.default_rng(2)
    cloud = _cloud(rng)
    moving = ConstantTurn(start_m=(0.0, -20.0, 0.0), speed_mps=100 / 3.6)
    frame, truth = observe(rig, cloud, moving, 0.5, rng, noise_px=0.0)
    comp = dlt.solve_dlt(frame, rig, cloud, DltOptions(compensation=True))
    plain = dlt.solve_dlt(frame, rig, cloud, DltOptions(compensation=False, max_rms_px=math.inf))
    assert np.linalg.norm(comp.position_m - truth.position_m) < 1e-6
    assert np.linalg.norm(plain.position_m - truth.position_m) > 0.05


def test_dlt_failures(table1):
    _, rig, _ = table1
    rng = np.random.default_rng(3)
    cloud = _cloud(rng, 5)
    frame, _ = observe(rig, cloud, ConstantTurn(), 0.0, rng, noise_px=0.0)
    assert dlt.solve_dlt(frame, rig, cloud).kind == "too_few_lamps"
    assert dlt.solve_dlt(frame, rig, cloud, DltOptions(compensation=False, camera="nope")).kind == "unsupported"
    bare = ObservationFrame(frame.t_s, frame.detections)  # no speedometer, no heading
    assert dlt.solve_dlt(bare, rig, cloud, DltOptions(compensation=True)).kind == "no_prior"


def test_camera_from_projection_hand_made():
    K = np.array([[3500.0, 0.0, 1799.5], [0.0, 3500.0, 1199.5], [0.0, 0.0, 1.0]])
    R = geometry.rotation_x(0.2) @ geometry.rotation_z(-0.4)
    C = np.array([1.0, -2.0, 1.5])
    P = 0.01 * K @ np.hstack([R, (-R @ C)[:, None]])
    R_est, C_est, aniso = dlt.camera_from_projection(-P, K)  # the sign of P is free
    assert np.allclose(R_est, R) and np.allclose(C_est, C) and abs(aniso - 1) < 1e-12


def test_thickest_is_the_svd_pick():
    """_thickest (eigenvalue estimates, the SVD among the near-best) picks the point set
    the SVD of every set picks, exact ties included: without compensation each lamp's
    two copies differ by the same dC, and on a regular lamp grid choices tie exactly."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        sets = rng.normal(size=(16, 6, 3)) * [30.0, 100.0, rng.uniform(0.01, 2.0)]
        i, j, k = rng.choice(16, 3, replace=False)
        sets[j] = sets[i]  # a tie, bit for bit
        sets[k] = sets[i] * [-1.0, 1.0, 1.0]  # a tie in exact arithmetic (a mirror image)
        assert dlt._thickest(sets) == int(np.argmax(dlt._thickness(sets)))
