"""Frames, camera model, lamp map, trajectories and the rolling-shutter truth
projection: hand-computable cases and seeded round trips."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.camera.projection import project_rolling
from drive_sim.world.trajectory import ConstantTurn, SampledTrajectory
from positioning import geometry
from positioning.camera import CameraIntrinsics, RigCamera
from positioning.lamps import LampMap


def test_heading_convention():
    # heading +90 deg (CCW seen from above) turns the forward axis from +Y to -X
    R = geometry.world_from_vehicle(np.zeros(3), np.pi / 2)[:3, :3]
    assert np.allclose(R @ [0, 1, 0], [-1, 0, 0])
    assert geometry.heading_of(R) == pytest.approx(np.pi / 2)


def test_mount_rotation_axes():
    # level camera: optical axis along vehicle +y, image down = vehicle -z, image right = +x
    R = geometry.mount_rotation(0.0)
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0])
    assert np.allclose(R @ [0, 1, 0], [0, 0, -1])
    assert np.allclose(R @ [1, 0, 0], [1, 0, 0])
    # pitch up 5 deg tilts the optical axis up by 5 deg
    axis = geometry.mount_rotation(5.0) @ [0, 0, 1]
    assert np.degrees(np.arctan2(axis[2], axis[1])) == pytest.approx(5.0)


def test_rodrigues_round_trip(rng):
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, 3.0) / np.linalg.norm(w)  # below pi, where axis-angle is unique
        assert np.allclose(geometry.vector_from_rotation(geometry.rotation_from_vector(w)), w, atol=1e-9)


def test_pinhole_hand_computed():
    intr = CameraIntrinsics.from_sensor((36, 24), (3600, 2400), 35, 0.05, 1 / 2000)
    # a point 1 m right and 0.5 m down at 10 m: u = 3500 * 0.1 + 1799.5, v = 3500 * 0.05 + 1199.5
    uv = intr.project(np.array([[1.0, 0.5, 10.0], [0.0, 0.0, -1.0]]))
    assert uv[0] == pytest.approx([2149.5, 1374.5])
    assert np.all(np.isnan(uv[1]))  # behind the camera
    rays = intr.rays(uv[:1])
    assert rays[0] == pytest.approx([0.1, 0.05, 1.0])


def test_rig_camera_projection_round_trip(rng):
    intr = CameraIntrinsics.from_sensor((36, 24), (3600, 2400), 35, 0.05, 1 / 2000)
    cam = RigCamera.mounted("c", intr, (0.5, 1.0, 1.3), (5.0, 0.0, 0.0))
    T = geometry.world_from_vehicle([1.0, 20.0, 0.0], 0.1)
    world_from_camera = T @ cam.vehicle_from_camera
    pts_cam = np.c_[rng.uniform(-5, 5, (10, 2)), rng.uniform(10, 80, 10)]
    pts_world = geometry.apply(world_from_camera, pts_cam)
    assert np.allclose(cam.project_world(T, pts_world), intr.project(pts_cam))


def test_lamp_map_rows_and_corners():
    lamps = LampMap.rows((-5.0, 5.0), 25.0, 7.0, 0.0, 4, 0.3, 4096.0)
    assert len(lamps) == 8 and list(lamps.ids) == list(range(1, 9))
    assert np.allclose(lamps.position_of([5]), [[5.0, 0.0, 7.0]])
    c = lamps.corners_m()
    assert c.shape == (8, 4, 3)
    assert np.allclose(c[0].max(0) - c[0].min(0), [0.3, 0.3, 0.0])  # 30 cm square, horizontal
    with pytest.raises(KeyError):
        lamps.index_of([99])
    with pytest.raises(ValueError):
        LampMap([1, 1], np.zeros((2, 3)), 0.3, 1.0)


def test_constant_turn_hand_computed():
    # 20 m/s for 2 s straight ahead is 40 m along +Y
    assert ConstantTurn(speed_mps=20.0).state(2.0).position_m == pytest.approx([0, 40, 0])
    # a quarter circle: radius v / w = 10 m; after pi/2 / w seconds at (-10, 10)
    tr = ConstantTurn(speed_mps=10.0, yaw_rate_rps=1.0)
    s = tr.state(np.pi / 2)
    assert s.position_m == pytest.approx([-10, 10, 0], abs=1e-9)
    assert s.heading_rad == pytest.approx(np.pi / 2)
    assert s.velocity_mps == pytest.approx([-10, 0, 0], abs=1e-9)


def test_sampled_trajectory_matches_closed_form():
    tr = ConstantTurn(speed_mps=27.8, yaw_rate_rps=0.2)
    t = np.linspace(0, 2, 21)
    p, h = tr.sample(t)
    v, w = tr.velocity(t)
    sampled = SampledTrajectory(t, p, v, h, w)
    tq = np.linspace(0.01, 1.99, 57)
    # cubic Hermite on 0.1 s samples of a 0.2 rad/s arc: error well below 1 mm
    assert np.abs(sampled.sample(tq)[0] - tr.sample(tq)[0]).max() < 1e-3


def test_project_rolling_static_equals_pinhole(table1):
    _, rig, lamps = table1
    cam = rig.cameras[0]
    tr = ConstantTurn(speed_mps=0.0)
    uv, t = project_rolling(cam, tr, lamps.positions_m, 0.0)
    assert np.allclose(uv, cam.project_world(tr.world_from_vehicle(0.0)[0], lamps.positions_m), equal_nan=True)


def test_project_rolling_fixed_point(table1, straight_100kmh):
    # each point is where the pinhole puts it at the time of its own row (Lemma 1)
    _, rig, lamps = table1
    cam = rig.cameras[0]
    uv, t = project_rolling(cam, straight_100kmh, lamps.positions_m, 0.3)
    ok = cam.intrinsics.in_image(uv)
    assert ok.sum() >= 6
    for p, (u, v), ti in zip(lamps.positions_m[ok], uv[ok], t[ok]):
        assert ti == pytest.approx(0.3 + v * cam.intrinsics.row_time_s, abs=1e-12)
        again = cam.project_world(straight_100kmh.world_from_vehicle(ti)[0], p[None])[0]
        assert again == pytest.approx([u, v], abs=1e-6)
    # and it differs from the frame-start projection by the car's motion: lamps seen
    # lower in the image were seen later, from closer (the paper's "closer" artifact)
    uv0 = cam.project_world(straight_100kmh.world_from_vehicle(0.3)[0], lamps.positions_m[ok])
    assert np.abs(uv[ok] - uv0).max() > 1.0
