"""positioning.locate: one photo, any pose (rendered photos with a known pose)."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.camera import still
from positioning import geometry, locate
from positioning.calibration import CameraCalibration
from positioning.camera import CameraIntrinsics
from positioning.lamps import LampMap
from positioning.vlc.packet import ManchesterPacket

# A phone: 1/2.3"-like 5.6 x 4.2 mm sensor at 4000 x 3000 px, 4.3 mm lens (3071 px),
# 30 ms readout (10 us a row), 1/20000 s, f/2, a barrel-distorted lens.
PHONE = CameraIntrinsics.from_sensor((5.6, 4.2), (4000, 3000), 4.3, 0.03, 1 / 20000, 100.0, 2.0, 2.2,
                                     distortion=(-0.10, 0.04, 0.0005, -0.0003, -0.005))
PACKET = ManchesterPacket(chip_s=4 * PHONE.row_time_s)  # chips of 4 rows (docs/tones_eval.py)
TONES_HZ = tuple(float(round(1000 * 10 ** (k / 13))) for k in range(5, 14))  # 2.4-10 kHz, 19 % apart
# the pose: 0.3 m above the floor, face up, turned 20 deg and tilted 8 deg
WORLD_FROM_PHONE = geometry.transform(geometry.rotation_x(np.radians(8.0)) @ geometry.rotation_z(np.radians(20.0)),
                                      (0.1, 0.2, 0.3))


def ceiling(ids=None) -> LampMap:
    """The paper's section 5 room, larger: 7 x 7 LEDs 0.6 m apart on a 2.5 m ceiling, 12 cm
    square faces (about 200 px from the floor: a whole 54-chip packet of 4 rows shows),
    an 'on' grey of about 200 at the phone's exposure; every lamp a tone of TONES_HZ."""
    pos = np.array([(x, y, 2.5) for x in np.arange(-3, 4) * 0.6 for y in np.arange(-3, 4) * 0.6])
    n = len(pos)
    lum = (200 / 118) ** 2.2 * 12.5 * PHONE.f_number ** 2 / PHONE.iso / PHONE.exposure_s  # grey 200 [cd/m^2]
    lamps = LampMap(np.arange(n), pos, 0.12, lum, frequencies_hz=np.array(TONES_HZ)[np.arange(n) % len(TONES_HZ)])
    if ids is None:
        return lamps
    k = lamps.index_of(ids)
    return LampMap(lamps.ids[k], lamps.positions_m[k], 0.12, lum, frequencies_hz=lamps.frequencies_hz[k])


@pytest.fixture(scope="module")
def shots():
    lamps = ceiling()
    return {scheme: still.render_still(PHONE, WORLD_FROM_PHONE, lamps, scheme, seed=1, packet=PACKET, off_level=0.2)
            for scheme in ("manchester", "tones")}


@pytest.mark.parametrize("scheme", ["manchester", "tones"])
def test_phone_under_a_ceiling_rig_to_a_millimetre(shots, scheme):
    shot = shots[scheme]
    res = locate.locate(shot.image, CameraCalibration("phone", PHONE), ceiling(), scheme, PACKET)
    assert res.status == "ok", res.reason
    err = np.linalg.norm(res.pose.position_m - WORLD_FROM_PHONE[:3, 3])
    # 17 lamps of ~200 px, 0.1 px RMS: measured 0.7 mm (both schemes); the acceptance is 1 cm
    assert err < 0.003
    assert len(res.lamps_used) >= 12
    angle = np.degrees(np.linalg.norm(geometry.vector_from_rotation(res.pose.rotation.T @ WORLD_FROM_PHONE[:3, :3])))
    assert angle < 0.05  # [deg]
    # the covariance at the stated 1 px is conservative against the 0.1 px RMS measured:
    # 0.5-1.7 mm per axis, above the error
    sd = np.sqrt(np.diag(res.covariance_m2))
    assert 2e-4 < sd.min() and sd.max() < 5e-3
    assert {r.reason for r in res.rejected} <= {"edge", "undecoded"}  # lamps cut by the frame are not used


def test_phone_under_three_lamps_is_ambiguous_with_the_true_pose_among_the_candidates():
    lamps = ceiling([24, 25, 31])  # three lamps in view, not in a line
    shot = still.render_still(PHONE, WORLD_FROM_PHONE, lamps, "manchester", seed=2, packet=PACKET, off_level=0.2)
    res = locate.locate(shot.image, CameraCalibration("phone", PHONE), lamps, "manchester", PACKET)
    assert res.status == "ambiguous" and res.pose is None
    assert 2 <= len(res.candidates) <= 4
    errors = [np.linalg.norm(c.position_m - WORLD_FROM_PHONE[:3, 3]) for c in res.candidates]
    # P3P of the three decoded centroids (0.1 px): the true one within a few mm, the others metres away
    assert min(errors) < 0.01
    assert sorted(errors)[1] > 0.1
    assert res.to_json()["position_m"] is None and len(res.to_json()["candidates"]) == len(res.candidates)


def _truth_sightings(intr, T, lamps, noise_px, rng, codes=None):
    uv = intr.distort(intr.project(geometry.apply(geometry.invert(T), lamps.positions_m)))
    ok = intr.in_image(uv, 5)
    uv = uv + rng.normal(0, noise_px, uv.shape)
    key = lamps.ids if codes is None else codes
    return [locate.Sighting(tuple(uv[k]), tuple(int(i) for i in lamps.ids[key == key[k]])) for k in np.flatnonzero(ok)]


def test_two_blobs_naming_one_lamp_are_a_conflict_the_other_lamps_decide(rng):
    lamps = ceiling()
    found = _truth_sightings(PHONE, WORLD_FROM_PHONE, lamps, 0.2, rng)
    real = found[3]
    fake = locate.Sighting((real.pixel_px[0] + 400.0, real.pixel_px[1] - 300.0), real.lamp_ids)
    res = locate.solve_pose(found + [fake], PHONE, lamps)
    assert res.status == "ok"
    assert len(res.conflicts) == 1 and res.conflicts[0].used_px == real.pixel_px  # told apart by the geometry
    assert np.linalg.norm(res.pose.position_m - WORLD_FROM_PHONE[:3, 3]) < 0.003
    # four lamps, two of them claiming one: the other three cannot decide, neither is used
    few = found[:4]
    res = locate.solve_pose(few + [locate.Sighting(fake.pixel_px, few[0].lamp_ids)], PHONE, lamps)
    assert res.conflicts and res.conflicts[0].used_px is None
    assert res.status in ("ambiguous", "too_few_lamps")  # three lamps left at most: never a silent pick
    assert not any(u.lamp_id == few[0].lamp_ids[0] for u in res.lamps_used)


def test_no_lamps_and_lamps_in_a_line():
    assert locate.solve_pose([], PHONE, ceiling()).status == "too_few_lamps"
    lamps = ceiling()
    row = [k for k in range(len(lamps)) if lamps.positions_m[k, 0] == 0.0]  # one line of the grid
    line = LampMap(lamps.ids[row], lamps.positions_m[row], 0.12, 1.0)
    found = _truth_sightings(PHONE, WORLD_FROM_PHONE, line, 0.0, np.random.default_rng(0))
    assert len(found) >= 4
    res = locate.solve_pose(found, PHONE, line)
    assert res.status in ("degenerate", "too_few_lamps") and res.pose is None


def test_a_car_camera_looking_ahead_at_100_kmh_rolling_shutter_and_repeated_codes(rng):
    """The car camera of scenarios/default.toml (cam1: Table 1 optics, pitched up 5 deg,
    1.3 m high) at 100 km/h along the default street (two rows of lamps 25 m apart, 7 m
    high), lamps named by their 6-bit codes (id mod 64: codes repeat on 80 lamps, the
    geometry picks the lamp). The pixels are the renderer's truth (rolling shutter and
    lens) with 0.3 px noise: a single car frame's lamp faces are 3-40 rows tall, too few
    for the photo decoder to read a tone or a packet from one frame."""
    from drive_sim.camera.render import visible_truth
    from drive_sim.world.scenario import load
    from pathlib import Path

    sc = load(Path(__file__).resolve().parents[1] / "scenarios" / "default.toml")
    cam = sc.rig_model()["cam1"]
    lamps = LampMap.rows(count_per_row=40)  # the default street, 2 x 40 lamps (ids 1-80: codes repeat)
    speed = 100 / 3.6
    camera, traj = still.still_camera("cam1", cam.intrinsics, geometry.transform(np.eye(3), (0.0, 10.0, 0.0))
                                      @ cam.vehicle_from_camera, speed)
    t0 = cam.intrinsics.exposure_s / 2  # line 0 seen at the middle of its exposure
    # the lamps a detector finds: within 120 m (DESIGN.md: none missing to 175 m)
    truth = [t for t in visible_truth(None, camera, traj, 0.0, lamps) if lamps.position_of(t.lamp_id)[0, 1] < 130.0]
    codes = lamps.broadcast_codes(6)
    found = [locate.Sighting(tuple(np.array(t.centre_px) + rng.normal(0, 0.3, 2)),
                             tuple(int(i) for i in lamps.ids[codes == codes[lamps.index_of(t.lamp_id)[0]]]))
             for t in truth]
    assert len(found) >= 6 and any(len(s.lamp_ids) > 1 for s in found)
    true_c = (traj.world_from_vehicle(np.array([t0]))[0] @ camera.vehicle_from_camera)[:3, 3]
    res = locate.solve_pose(found, cam.intrinsics, lamps, "rows", locate.LocateOptions(0.3, velocity_mps=(0.0, speed, 0.0)))
    assert res.status == "ok", res.reason
    err = np.linalg.norm(res.pose.position_m - true_c)
    # 10 lamps at 0.3 px, 16-130 m ahead: measured 2.3 mm; the lamps are read 14-30 ms
    # after line 0, so the still-camera model (no velocity) is off by 6.2 cm
    assert err < 0.02
    still_res = locate.solve_pose(found, cam.intrinsics, lamps, "rows", locate.LocateOptions(0.3, inlier_px=50.0))
    assert still_res.pose is None or np.linalg.norm(still_res.pose.position_m - true_c) > 5 * err
