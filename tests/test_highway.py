"""highway-env trajectory source: determinism, the frame adapter, lane changes, speed."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from drive_sim.world import scenario as scenario_mod
from drive_sim.world.highway import world_from_highway
from drive_sim.world.road import build_world


def _scenario(seed=3, **drive):
    table = {"source": "highway-env", "speed_kmh": 72.0, "frames": 21, "frame_rate_hz": 10.0,
             "lanes": 3, "lane": 1, "vehicles": 0}
    table.update(drive)
    return scenario_mod.from_dict({"seed": seed, "drive": table, "positioning": {"ids": "truth"}})


@pytest.fixture(scope="module")
def lane_change_world():
    """100 km/h, 12 s, ten vehicles; lane 1 -> 2 (right) at 1 s, back to 1 at 6.5 s."""
    sc = _scenario(speed_kmh=100.0, frames=121, vehicles=10,
                   lane_changes=[{"at_s": 1.0, "lane": 2}, {"at_s": 6.5, "lane": 1}])
    return sc, build_world(sc)


def test_same_seed_gives_identical_samples(lane_change_world):
    sc, world = lane_change_world
    again = build_world(sc)
    t = np.linspace(0.0, 12.0, 777)
    for a, b in zip(world.trajectory.sample(t), again.trajectory.sample(t)):
        assert np.array_equal(a, b)
    assert np.array_equal(world.traffic.positions_m, again.traffic.positions_m)
    other = build_world(_scenario(seed=4, speed_kmh=100.0, frames=121, vehicles=10))
    assert not np.allclose(other.traffic.positions_m, world.traffic.positions_m)


def test_adapter_maps_axes_by_hand():
    # highway-env (x along, y right of travel, heading +x -> +y) to world (X right, Y forward)
    p, h, v, w = world_from_highway(np.array([[105.0, 8.0]]), np.array([0.1]), x0_hw=100.0,
                                    road_centre_y_hw=4.0, start_y_m=20.0,
                                    velocity_hw=np.array([[20.0, 2.0]]), yaw_rate_hw=np.array([0.1]))
    np.testing.assert_allclose(p, [[4.0, 25.0, 0.0]])  # 4 m right of the centre, 5 m on
    np.testing.assert_allclose(h, [-0.1])  # turning right is clockwise: negative heading
    np.testing.assert_allclose(v, [[2.0, 20.0, 0.0]])  # 20 m/s forward, drifting right
    np.testing.assert_allclose(w, [-0.1])


def test_straight_20mps_for_2s_is_40m_along_y():
    sc = _scenario(start_y_m=10.0)  # 72 km/h = 20 m/s, no traffic, no lane change
    world = build_world(sc)
    p, h = world.trajectory.sample(np.array([0.0, 2.0]))
    v, w = world.trajectory.velocity(np.array([0.0, 2.0]))
    np.testing.assert_allclose(p[:, 1], [10.0, 50.0], atol=1e-6)  # 20 m/s x 2 s = 40 m
    np.testing.assert_allclose(p[:, 0], 0.0, atol=1e-9)  # middle lane of 3 is at X = 0
    np.testing.assert_allclose(h, 0.0, atol=1e-12)
    np.testing.assert_allclose(v, [[0.0, 20.0, 0.0]] * 2, atol=1e-9)
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    assert world.lane_centres_x_m == (-4.0, 0.0, 4.0)


def test_lane_change_moves_one_lane_right_and_yaw_rate_agrees(lane_change_world):
    sc, world = lane_change_world
    t = np.arange(0.0, 12.0, 0.005)
    p, h = world.trajectory.sample(t)
    _, w = world.trajectory.velocity(t)
    x_at = lambda ts: p[np.searchsorted(t, ts), 0]  # noqa: E731
    assert abs(x_at(0.9)) < 1e-6  # in lane 1 (X = 0) before the command
    # one lane width (4 m) to the right, +X, and back: 99 % of the move takes ~5.3 s
    assert abs(x_at(6.4) - 4.0) < 0.05
    assert abs(x_at(11.9)) < 0.05
    # Turning right first: heading goes negative (clockwise), and the yaw rate integrates
    # to the heading (same sign convention; 5 ms trapezoids across the 20 ms sub-step where
    # the yaw rate bends fastest: a few 1e-4 rad)
    assert h[np.searchsorted(t, 1.5)] < -0.02
    assert w[np.searchsorted(t, 1.2)] < -0.05
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    np.testing.assert_allclose(integral, h - h[0], atol=5e-4)
    # Softened controller: peak yaw rate like a real lane change (0.1-0.3 rad/s), and the
    # steering lag keeps the yaw acceleration finite (measured peaks 0.12 rad/s, 0.62 rad/s^2)
    assert 0.1 < np.abs(w).max() < 0.3
    ts = world.trajectory.t_s  # the highway-env sub-steps (20 ms)
    _, w_steps = world.trajectory.velocity(ts)
    assert np.abs(np.diff(w_steps) / np.diff(ts)).max() < 1.0


def test_speed_holds_the_scenario_speed(lane_change_world):
    _, world = lane_change_world
    v, _ = world.trajectory.velocity(np.arange(0.0, 12.0, 0.01))
    # rear-axle speed is v cos(slip), slip < 0.1 rad in a lane change: within 0.1 %
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 100 / 3.6, rtol=1e-3)


def test_trajectory_is_continuous_and_covers_the_last_readout(lane_change_world):
    sc, world = lane_change_world
    t_last = (sc.drive.n_frames - 1) * sc.drive.frame_interval_s
    assert world.trajectory.t_s[-1] >= t_last + sc.camera.readout_time_s + sc.camera.exposure_s
    t = np.arange(0.0, t_last + 0.06, 1e-3)
    p, h = world.trajectory.sample(t)
    # 1 ms apart at 27.8 m/s: steps of 2.78 cm, never a jump
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(steps, 100 / 3.6 * 1e-3, rtol=0.01)
    assert np.abs(np.diff(h)).max() < 1e-3


def test_traffic_is_sampled_per_frame_on_the_lanes(lane_change_world):
    sc, world = lane_change_world
    tr = world.traffic
    assert tr.positions_m.shape == (sc.drive.n_frames, 10, 3)
    assert tr.headings_rad.shape == (sc.drive.n_frames, 10)
    np.testing.assert_allclose(tr.t_s, np.arange(sc.drive.n_frames) * 0.1)
    # at t = 0 every vehicle is on a lane centre, ahead of the ego (create_random)
    np.testing.assert_allclose(np.min(np.abs(tr.positions_m[0, :, :1] - np.array(world.lane_centres_x_m)), axis=1), 0.0, atol=1e-9)
    assert np.all(tr.positions_m[0, :, 1] > 0.0)


def test_static_vehicle_is_refused_by_the_simulator_but_parked_by_the_world():
    from drive_sim.world import highway

    with pytest.raises(ValueError, match="speed_kmh > 0"):
        highway.simulate(_scenario(speed_kmh=0.0))

    sc = _scenario(speed_kmh=0.0)
    world = build_world(sc)  # a parked car on its lane centre, no traffic
    s0, s1 = world.trajectory.state(0.0), world.trajectory.state(1.0)
    assert s0.position_m == pytest.approx(s1.position_m)
    assert s0.position_m[0] == pytest.approx(world.lane_centres_x_m[sc.drive.lane])


def test_lane_change_waits_for_a_gap_and_nobody_crashes():
    # Dense traffic (20 vehicles), a two-lane request: taken one lane at a time, when safe.
    sc = _scenario(seed=2, speed_kmh=100.0, frames=201, vehicles=20,
                   lane_changes=[{"at_s": 3.0, "lane": 2}, {"at_s": 12.0, "lane": 0}])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a crash or an unreached lane would warn
        world = build_world(sc)
    p, _ = world.trajectory.sample(np.array([11.9, 19.9]))
    np.testing.assert_allclose(p[:, 0], [0.0, -4.0], atol=0.05)  # seed 2 waits for lane 2, gets lane 0


def test_a_speed_change_brakes_the_ego_from_100_toward_60_kmh():
    """[drive] speed_changes set highway-env's cruise target: its speed loop (a = KP_A (v0 - v),
    KP_A = 1/0.6 s) clipped at ACC_MAX = 6 m/s^2 brakes at 6 m/s^2 while more than 3.6 m/s
    above the target, then closes the rest in time constant 0.6 s without overshoot
    (measured: 100 -> 60 km/h, 6.0 m/s^2 for 1.25 s, under 61 km/h 2.8 s after the command)."""
    from highway_env.vehicle.behavior import IDMVehicle

    at_s, v0, v1 = 2.0, 100.0 / 3.6, 60.0 / 3.6
    world = build_world(_scenario(speed_kmh=100.0, frames=61, speed_changes=[{"at_s": at_s, "speed_kmh": 60.0}]))
    t = np.arange(0.0, 6.0, 0.1)
    v = np.linalg.norm(world.trajectory.velocity(t)[0], axis=1)
    before, after = v[t < at_s - 1e-9], v[t >= at_s - 1e-9]
    np.testing.assert_allclose(before, v0, atol=1e-6)  # cruising at 100 km/h until the command
    decel = -np.diff(after) / 0.1
    assert np.all(decel >= -1e-6)  # braking only: the speed never rises again
    assert decel.max() <= IDMVehicle.ACC_MAX + 0.05  # no harder than highway-env's limit (6 m/s^2)
    # the first second brakes at the limit (the loop asks for 1/0.6 x 11.1 = 18.5 m/s^2): 6 m/s^2 +-2 %
    assert v0 - v[np.isclose(t, at_s + 1.0)][0] == pytest.approx(IDMVehicle.ACC_MAX * 1.0, rel=0.02)
    # toward 60 km/h, not through it: above 59.9 km/h throughout, within 0.5 km/h 3.9 s after
    assert after.min() > v1 - 0.1 / 3.6 and v[-1] - v1 < 0.5 / 3.6


def test_a_speed_change_with_a_rate_brakes_at_that_rate():
    """rate_mps2 ramps the cruise target: the speed loop (time constant 0.6 s) follows a
    ramp of 3 m/s^2 with a lag, so the ego brakes at 3 m/s^2 once the lag has built up
    (2 s after the command) until the ramp ends, never harder; 100 -> 60 km/h at 3 m/s^2
    is 3.7 s of ramp (measured: 3.00 m/s^2 from 1.5 s on, at most 3.01)."""
    at_s, v0, v1, rate = 1.0, 100.0 / 3.6, 60.0 / 3.6, 3.0
    world = build_world(_scenario(speed_kmh=100.0, frames=81,
                                  speed_changes=[{"at_s": at_s, "speed_kmh": 60.0, "rate_mps2": rate}]))
    t = np.arange(0.0, 8.0, 0.1)
    v = np.linalg.norm(world.trajectory.velocity(t)[0], axis=1)
    decel = -np.diff(v) / 0.1
    assert decel.max() <= rate + 0.05  # never harder than the rate asked for (the cap is 6)
    steady = (t[1:] > at_s + 2.0) & (t[1:] < at_s + (v0 - v1) / rate)  # the lag built up, the ramp not over
    np.testing.assert_allclose(decel[steady], rate, atol=0.1)
    assert abs(v[-1] - v1) < 0.5 / 3.6 and v.min() > v1 - 0.1 / 3.6  # at 60 km/h in the end, not through it
