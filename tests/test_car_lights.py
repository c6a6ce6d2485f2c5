"""Other cars' lights ([traffic] lights, drive_sim/world/car_lights.py): drawn into the
cameras where the rolling-shutter projection puts them, striped at their PWM rate, one
way only; the receiver gives them no lamp ID; bad keys are refused in one line; a
drive with the lights off is the drive without the key."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_sim.camera import exposure as ex
from drive_sim.camera.render import CameraRenderer
from drive_sim.run import loop
from drive_sim.world import scenario as scenario_mod
from drive_sim.world.car_lights import (HALF_TRACK_M, REAR_Y_M, TAIL_HEIGHT_M, TAIL_SIZE_M, CarLights,
                                         PwmWaveform)
from drive_sim.world.scenario import ScenarioError
from drive_sim.world.trajectory import ConstantTurn
from positioning.camera import frame_time_s
from positioning.lamps import LampMap

ROWS, COLS = 600, 900
ROW_S = 0.05 / ROWS  # the Table 1 readout over 600 rows: 83.3 us a row


def _camera():
    """cam1 of the default rig on a 900 x 600 sensor of the Table 1 field of view (9 x 6 mm
    behind 8.75 mm), exposing one row."""
    s = scenario_mod.from_dict({
        "drive": {"source": "straight", "speed_kmh": 0.0, "frames": 1},
        "camera": {"resolution_px": [COLS, ROWS], "sensor_mm": [9.0, 6.0], "focal_length_mm": 8.75,
                   "exposure_s": ROW_S, "iso": 2400.0},
        "positioning": {"ids": "truth"},
    })
    return s.rig_model().cameras[0]


def _renderer(lights, psf_sigma_px=0.0):
    cam = _camera()
    model = ex.ExposureModel(iso=2400.0, exposure_s=cam.intrinsics.exposure_s, coverage="area",
                             psf_sigma_px=psf_sigma_px, noise="sensor")
    empty = LampMap(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    return CameraRenderer(cam, model, empty, car_lights=lights)


def _lights(vehicles, heads=False, pwm_hz=1500.0, t_end=2.0):
    """CarLights of vehicles [(x, y, heading, speed)] driving straight from t = 0 [m, rad, m/s]."""
    t = np.linspace(0.0, t_end, 101)
    pos = np.zeros((len(t), len(vehicles), 3))
    head = np.zeros((len(t), len(vehicles)))
    for m, (x, y, h, v) in enumerate(vehicles):
        pos[:, m, 0] = x - math.sin(h) * v * t
        pos[:, m, 1] = y + math.cos(h) * v * t
        head[:, m] = h
    n = len(vehicles)
    return CarLights(t, pos, head, heads, np.full(n, pwm_hz), np.zeros(n))


def _image(renderer, traj, t_frame):
    flat, val = renderer.led_exposure(traj, t_frame)
    img = np.zeros(ROWS * COLS)
    img[flat] = val
    return img.reshape(ROWS, COLS)


def _centroids(img, uv, half_px=30):
    """Light-weighted centroid (u, v) of ``img`` in a window round each of ``uv``."""
    out = []
    for u, v in uv:
        r0, c0 = max(int(v) - half_px, 0), max(int(u) - half_px, 0)
        w = img[r0:int(v) + half_px, c0:int(u) + half_px]
        rr, cc = np.mgrid[r0:r0 + w.shape[0], c0:c0 + w.shape[1]]
        out.append((float((w * cc).sum() / w.sum()), float((w * rr).sum() / w.sum())))
    return np.array(out)


def test_pwm_mean_over_is_the_exact_mean():
    w = PwmWaveform(437.0, 1.3e-3)
    t = np.linspace(0.0, 0.02, 57)
    fine = np.linspace(-0.5, 0.5, 20001)[None, :] * 9e-4
    np.testing.assert_allclose(w.mean_over(t, 9e-4), w(t[:, None] + fine).mean(axis=1), atol=2e-4)
    assert set(np.unique(w(t))) <= {0.0, 1.0}


def test_a_car_ahead_shows_its_two_tail_lights_where_projected_and_striped_at_its_pwm_rate():
    """A car 8 m ahead in the ego's lane, both standing: its two tail lights are where the
    projection puts them (a constant drive: the light's centroid on the projected centre),
    0.12 m faces, and with 1500 Hz PWM every lit row is where the square wave is on at
    that row's exposure: stripes of 1 / (f row_time) = 8 rows a period, both lights in step."""
    lights = _lights([(0.5, 8.0, 0.0, 0.0)])  # in front of cam1 (x = 0.5 m)
    traj = ConstantTurn()
    r = _renderer(lights)
    cam = r.camera
    t0 = frame_time_s(0.0, cam.intrinsics.exposure_s)
    ids, uv, _ = lights.visible(cam, traj, t0)
    assert ids.tolist() == [0, 1]
    # by hand: the faces' centres (0.5 -+ 0.7, 7.0, 0.8) seen from cam1 at (0.5, 1.0, 1.3), pitched 5 deg up
    f = cam.intrinsics.focal_length_px[0]
    depth, up = 8.0 + REAR_Y_M - 1.0, TAIL_HEIGHT_M - 1.3
    p5 = math.radians(5.0)
    zc = depth * math.cos(p5) + up * math.sin(p5)
    yc = -(up * math.cos(p5) - depth * math.sin(p5))  # image y down
    cu, cv = cam.intrinsics.principal_point_px
    np.testing.assert_allclose(uv, [[cu - f * HALF_TRACK_M / zc, cv + f * yc / zc], [cu + f * HALF_TRACK_M / zc, cv + f * yc / zc]],
                               atol=1e-6)
    constant = _renderer(lights)
    constant.car_waveforms = None  # the lights constantly on: their centroids are the projected centres
    img = _image(constant, traj, 0.0)
    np.testing.assert_allclose(_centroids(img, uv), uv, atol=0.02)
    side_px = f * TAIL_SIZE_M / zc
    rows_lit = (img[:, int(uv[0, 0]) - 10:int(uv[0, 0]) + 10].sum(axis=1) > 0).sum()
    assert abs(rows_lit - side_px) <= 2  # 0.12 m faces: 17.5 rows
    # the PWM: each lit row is where the square wave is on
    img = _image(r, traj, 0.0)
    v_top, v_bottom = int(math.ceil(uv[0, 1] - side_px / 2)) + 1, int(uv[0, 1] + side_px / 2) - 1
    rows = np.arange(v_top, v_bottom + 1)
    on_level = np.array([img[rows, int(u) - 4:int(u) + 5].sum(axis=1) for u in uv[:, 0]])
    on_level /= on_level.max()
    wave = PwmWaveform(1500.0, 0.0).mean_over(rows * ROW_S + ROW_S / 2, ROW_S)  # row r exposes [r, r + 1) row times
    np.testing.assert_allclose(on_level, np.broadcast_to(wave, on_level.shape), atol=0.02)
    np.testing.assert_array_equal(on_level[0] > 0.5, on_level[1] > 0.5)  # both lights in step
    rising = np.flatnonzero(np.diff((on_level[0] > 0.5).astype(int)) == 1)
    assert len(rising) >= 1 and (on_level[0] > 0.5).any() and (on_level[0] < 0.5).any()
    period_rows = 1.0 / (1500.0 * ROW_S)
    assert period_rows == pytest.approx(8.0)
    # the on runs and off runs are half a period each (4 rows)
    runs = np.diff(np.flatnonzero(np.diff((on_level[0] > 0.5).astype(int)) != 0))
    assert len(runs) >= 2 and np.all(np.abs(runs - period_rows / 2) <= 1)


def test_lights_face_one_way_and_move_with_their_vehicle_during_the_readout():
    """A two-way road: a car ahead shows its tail lights, not its headlights; an oncoming
    car 20 m ahead in the next lane shows its headlights, not its tail lights. Both cars
    and the ego drive (20 m/s, oncoming 25 m/s): each headlight's light is where the
    rolling-shutter projection (iterated row -> time -> poses) puts it, where projecting
    everything at row 0's instant would miss it by pixels."""
    lights = _lights([(0.5, 10.0, 0.0, 22.0), (-3.5, 20.0, math.pi, 25.0)], heads=True)
    traj = ConstantTurn(speed_mps=20.0)
    r = _renderer(lights)
    r.car_waveforms = None  # constant: centroids on the centres
    cam = r.camera
    t0 = frame_time_s(0.0, cam.intrinsics.exposure_s)
    ids, uv, t_seen = lights.visible(cam, traj, t0)
    # ids: car 0 tails 0, 1 and heads 4, 5; car 1 tails 2, 3 and heads 6, 7
    assert ids.tolist() == [0, 1, 6, 7]
    img = _image(r, traj, 0.0)
    np.testing.assert_allclose(_centroids(img, uv, half_px=12), uv, atol=0.1)
    total = img.sum()
    windows = sum(img[int(v) - 12:int(v) + 12, int(u) - 12:int(u) + 12].sum() for u, v in uv)
    assert windows == pytest.approx(total, rel=1e-9)  # no light anywhere else: no back of a light drawn
    # the naive projection at row 0's instant (no rolling shutter for the lights' motion)
    naive = _lights([(0.5, 10.0, 0.0, 22.0), (-3.5, 20.0, math.pi, 25.0)], heads=True)
    X = naive.centres_at([t0])[0][[6, 7]]
    T = traj.world_from_vehicle(np.array([t0])) @ cam.vehicle_from_camera
    p = (X - T[0, :3, 3]) @ T[0, :3, :3]
    uv0 = cam.intrinsics.project(p)
    assert np.min(np.linalg.norm(uv0 - uv[2:], axis=1)) > 3.0  # the oncoming car moved 1.5 m while rows were read
    assert np.all(t_seen[2:] - t0 > 0.02)


@pytest.mark.parametrize("pwm_hz, blobs", [((100.0, 500.0), 390), ((5000.0, 7000.0), 463)])
def test_the_receiver_gives_car_lights_no_lamp_id(pwm_hz, blobs):
    """A two-way street with traffic and its lights on, a 1200 x 800 pair that decodes the
    lamps (tests/test_vlc_drive.py's street on highway-env, two lanes each way, eight
    vehicles, the lenses pitched up 10 deg instead of 15 so that the road is in view):
    the receiver sees blobs on the cars' lights every frame and names none of them a
    lamp; no wrong ID used, and it positions from the lamps. Also with tail lights
    pulsed at 5-7 kHz, stripes of 6-8 rows, near the lamps' 4/3-row chips: a square wave
    is no Manchester packet (its preamble, chip pairs and CRC)."""
    from tests.test_vlc_drive import other_street

    frames = 20
    s = other_street(frames)
    s = s.replace(drive=scenario_mod.DriveConfig(source="highway-env", speed_kmh=60.0, frames=frames, frame_rate_hz=15.0,
                                                 lanes=2, lane=1, vehicles=8),
                  road__two_way=True, traffic__lights=True, traffic__tail_pwm_hz=pwm_hz, camera__pose_deg=(10.0, 0.0, 0.0))
    m = loop.run_scenario(s, record=False, progress=False)
    ids = m["ids"]
    assert ids["car_light_blobs"]["total"] >= blobs // 2  # measured 390 and 463 (both cameras, 20 frames)
    assert ids["car_light_blobs"]["given_id"] == 0
    assert ids["clutter_blobs"]["car_lights"] == ids["car_light_blobs"]["total"]
    assert ids["clutter_blobs"]["total"] >= ids["clutter_blobs"]["car_lights"]
    assert ids["used_wrong_fraction"] <= 0.001 and ids["decode_wrong"] == 0
    # measured: first fix 0.4 s, 14 rig fixes, p95 1.9 cm
    assert ids["time_to_first_fix_s"] <= 0.6 and m["solvers"]["rig"]["fixes"] >= 10


@pytest.mark.parametrize("traffic, drive, message", [
    ({"tail_pwm_hz": [500.0, 100.0]}, {}, r"traffic\.tail_pwm_hz: must be \[low, high\] with 0 < low <= high"),
    ({"tail_pwm_hz": [0.0, 100.0]}, {}, r"traffic\.tail_pwm_hz: must be \[low, high\] with 0 < low"),
    ({"tail_pwm_hz": [100.0]}, {}, r"traffic\.tail_pwm_hz: must have 2 elements, got 1"),
    ({"lights": "yes"}, {}, r"traffic\.lights: must be"),
    ({"light": True}, {}, r"traffic\.light: unknown key \(did you mean 'lights'?"),
    ({"tail_luminance_cd_m2": -5.0}, {}, r"traffic\.tail_luminance_cd_m2: must be in \(0, 1e8\]"),
    ({"head_luminance_cd_m2": float("nan")}, {}, r"traffic\.head_luminance_cd_m2: must be finite"),
    ({"lights": True}, {"source": "straight"}, r"traffic\.lights: the other vehicles are highway-env's"),
])
def test_bad_traffic_keys_are_refused_in_one_line(traffic, drive, message):
    table = {"source": "highway-env", "speed_kmh": 72.0, "frames": 11, "lanes": 2, "lane": 0, "vehicles": 2}
    table.update(drive)
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_mod.from_dict({"drive": table, "traffic": traffic, "positioning": {"ids": "truth"}}, "bad.toml")
    assert "\n" not in str(info.value) and str(info.value).startswith("bad.toml: ")


def test_lights_off_is_the_drive_without_the_key():
    """``[traffic] lights = false`` (the default) builds no lights and no sub-step traffic,
    and renders the frames of the scenario without the table, to the bit."""
    table = {"drive": {"source": "highway-env", "speed_kmh": 72.0, "frames": 2, "lanes": 2, "lane": 0, "vehicles": 3},
             "camera": {"resolution_px": [COLS, ROWS], "sensor_mm": [9.0, 6.0], "focal_length_mm": 8.75},
             "positioning": {"ids": "truth"}}
    plain = scenario_mod.from_dict(table)
    off = scenario_mod.from_dict({**table, "traffic": {"lights": False, "tail_pwm_hz": [200.0, 300.0]}})
    a, b = loop.Drive(plain), loop.Drive(off)
    assert a.car_lights is None and b.car_lights is None and b.world.traffic.fine_t_s is None
    for k in range(2):
        ia, ib = a.render_frame(k)[0], b.render_frame(k)[0]
        for cam in ia:
            np.testing.assert_array_equal(ia[cam], ib[cam])
    on = loop.Drive(off.replace(traffic__lights=True))
    # the lights add light and take none: every lamp pixel of the lights-off frame is as bright or brighter
    fa, va = a.renderer.cameras[0].led_exposure(a.world.trajectory, 0.0)
    fo, vo = on.renderer.cameras[0].led_exposure(on.world.trajectory, 0.0)
    at = np.searchsorted(fo, fa)
    assert np.all(fo[at] == fa) and np.all(vo[at] >= va - 1e-12 * va.max())
