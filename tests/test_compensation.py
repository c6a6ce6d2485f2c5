"""positioning.compensation against hand-computable cases and against the simulator's
independent truth projection (drive_sim.camera.projection: the physics it approximates)."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.camera.projection import project_rolling
from drive_sim.world.trajectory import ConstantTurn
from positioning import compensation, geometry


def test_row_times_and_straight_shift_by_hand():
    # Table 1: 2400 rows in 0.05 s -> row 1200 is seen 25 ms after row 0
    dt = compensation.row_times_s([0.0, 1200.0, 2400.0], 0.05 / 2400)
    np.testing.assert_allclose(dt, [0.0, 0.025, 0.05])
    # 100 km/h along +Y for 25 ms is 0.694 m: the lamp looks 0.694 m nearer (Lemma 1)
    v = compensation.velocity_along(0.0, 100 / 3.6)
    np.testing.assert_allclose(v, [0.0, 100 / 3.6, 0.0], atol=1e-12)
    X = np.array([[5.0, 30.0, 7.0]] * 3)
    np.testing.assert_allclose(compensation.shift_lamps(X, dt, v)[:, 1], 30.0 - dt * 100 / 3.6)
    # heading 90 deg (CCW): driving along -X
    np.testing.assert_allclose(compensation.velocity_along(np.pi / 2, 2.0), [-2.0, 0.0, 0.0], atol=1e-12)


def test_turn_displacement_is_the_arc_to_second_order():
    # a car at 25 m/s turning at 0.2 rad/s for 50 ms: exact arc vs the second-order model
    v, w, t = 25.0, 0.2, np.array([0.05])
    exact = np.array([v / w * (np.cos(w * t[0]) - 1.0), v / w * np.sin(w * t[0]), 0.0])  # from heading 0
    dp = compensation.displacement_m(t, [0.0, v, 0.0], w)[0]
    # what is left is the third-order term v w^2 t^3 / 6 = 2.1e-5 m (along the road)
    assert 1.5e-5 < np.linalg.norm(dp - exact) < 3e-5
    assert dp[0] < 0  # CCW turn from +Y goes towards -X
    assert compensation.displacement_m(t, [0.0, v, 0.0], 0.0)[0, 0] == 0.0


@pytest.mark.parametrize("yaw_rate_rps", [0.0, 0.2])
def test_shifted_lamps_reproduce_the_rolling_shutter_projection(table1, yaw_rate_rps):
    """Lemma 1 (with the turn) turns the rolling-shutter image into a global-shutter one:
    lamps shifted by the compensation, projected from the t_s pose, land where the
    independent fixed-point projection of drive_sim puts them."""
    _, rig, lamps = table1
    traj = ConstantTurn(start_m=(0.5, 3.0, 0.0), speed_mps=100 / 3.6, heading0_rad=0.01, yaw_rate_rps=yaw_rate_rps)
    t_s = 0.2
    truth = traj.state(t_s)
    for cam in rig:
        uv, _ = project_rolling(cam, traj, lamps.positions_m, t_s)
        ok = cam.intrinsics.in_image(uv)
        assert ok.sum() >= 6
        dt = compensation.row_times_s(uv[ok, 1], cam.intrinsics.row_time_s)
        shifted = compensation.shift_lamps(lamps.positions_m[ok], dt, truth.velocity_mps, yaw_rate_rps, truth.position_m)
        uv_gs = cam.project_world(truth.world_from_vehicle, shifted)
        uv_plain = cam.project_world(truth.world_from_vehicle, lamps.positions_m[ok])
        err = np.linalg.norm(uv_gs - uv[ok], axis=1)
        # the constant-turn model is the trajectory itself to second order: far below the
        # 0.3 px centroid noise; without the shift the image is several px off
        assert err.max() < 0.01, err.max()
        assert np.linalg.norm(uv_plain - uv[ok], axis=1).max() > 2.0


def test_turn_anchor_matters_little():
    # an anchor 1 m off moves a shifted lamp by ~ w dt x 1 m (6 mm at 0.2 rad/s, 30 ms)
    X, dt, v = np.array([[5.0, 40.0, 7.0]]), np.array([0.03]), np.array([0.0, 27.8, 0.0])
    a = compensation.shift_lamps(X, dt, v, 0.2, anchor_m=[0.0, 0.0, 0.0])
    b = compensation.shift_lamps(X, dt, v, 0.2, anchor_m=[1.0, 0.0, 0.0])
    assert 0.003 < np.linalg.norm(a - b) < 0.01
    assert np.allclose(geometry.check_points(a), a)
