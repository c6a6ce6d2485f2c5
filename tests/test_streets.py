"""Road shapes and lamp layouts ([road], [lights] layout): the ego follows the ring and
the curve as computed by hand, lamps stand where the keys put them, bad keys are
refused in one line, and a short rendered drive on the curve positions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drive_sim.world import scenario as scenario_mod
from drive_sim.world.road import build_world
from drive_sim.world.scenario import ScenarioError
from positioning.lamps import LampMap, write_lamps_csv

HALF_LENGTH_M = 2.5  # highway-env's vehicle: 5 m long, the origin (rear axle) 2.5 m behind its centre
SUB_STEP_S = 0.02  # highway-env sub-step at 10 Hz frames (drive_sim.world.highway.MAX_SUBSTEP_S)
TAU_LATERAL_S = 1.5  # the ego's lateral loop (EgoVehicle.TAU_LATERAL)


def _scenario(road, lights=None, **drive):
    table = {"source": "highway-env", "speed_kmh": 36.0, "frames": 81, "frame_rate_hz": 10.0,
             "lanes": 1, "lane": 0, "vehicles": 0}
    table.update(drive)
    return scenario_mod.from_dict({"drive": table, "road": road, "positioning": {"ids": "truth"},
                                   "lights": lights or {"setback_m": 6.0}})


def _rear_axle_radius(rho, v):
    """The radius the ego's origin keeps on a lane of radius rho at speed v, by hand: the
    box centre on the lane and the rear axle half a length behind it along the body
    (which moves without slip) is at sqrt(rho^2 - (L/2)^2); highway-env's forward-Euler
    step moves the car (v dt)^2 / 2 rho outward each sub-step, which the lateral loop
    (gain 1 / TAU_LATERAL) balances at v^2 dt TAU_LATERAL / (2 rho) outside."""
    return math.sqrt(rho**2 - HALF_LENGTH_M**2) + v**2 * SUB_STEP_S * TAU_LATERAL_S / (2 * rho)


@pytest.mark.parametrize("road, drive, rho, left", [
    ({"shape": "roundabout", "radius_m": 30.0}, {}, 30.0, True),  # 36 km/h on the 30 m ring: 1/3 rad/s
    ({"shape": "curve", "radius_m": 400.0, "length_m": 800.0}, {"speed_kmh": 100.0, "lanes": 3, "lane": 0}, 396.0, True),
    ({"shape": "curve", "radius_m": -300.0, "length_m": 800.0}, {"speed_kmh": 100.0, "lanes": 2, "lane": 1}, 298.0, False),
])
def test_the_ego_follows_the_lane_round_the_centre(road, drive, rho, left):
    sc = _scenario(road, **drive)
    traj = build_world(sc).trajectory
    t = np.linspace(3.0, 8.0, 51)  # after the start's settling (< 2 s)
    p, h = traj.sample(t)
    v, w = traj.velocity(t)
    centre = np.array([-road["radius_m"], 0.0])  # the centre line turns about (-R, 0)
    r = np.linalg.norm(p[:, :2] - centre, axis=1)
    speed = sc.drive.speed_mps * math.cos(math.asin(HALF_LENGTH_M / rho))  # the rear axle's speed
    np.testing.assert_allclose(r, _rear_axle_radius(rho, sc.drive.speed_mps), atol=0.01)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), speed, rtol=1e-4)
    yaw = (1 if left else -1) * sc.drive.speed_mps / rho  # v / rho of the box centre
    np.testing.assert_allclose(w, yaw, rtol=1e-2)  # the lateral loop still rings by < 0.7 %
    np.testing.assert_allclose(h[-1] - h[0], yaw * (t[-1] - t[0]), rtol=2e-3)  # the heading turns at the yaw rate
    # the heading is the direction of travel (0 = +Y, counter-clockwise)
    np.testing.assert_allclose(np.arctan2(-v[:, 0], v[:, 1]), (h + np.pi) % (2 * np.pi) - np.pi, atol=1e-6)


def test_a_ring_lap_closes_and_the_ring_holds_its_traffic():
    alone = build_world(_scenario({"shape": "roundabout", "radius_m": 30.0}, frames=201, lanes=2, lane=1))
    _, h = alone.trajectory.sample(np.array([0.0, 20.0]))
    # a lap and a bit on the 32 m lane (measured 1.3 % short: the first 2 s settle from the start)
    assert h[1] - h[0] == pytest.approx(20.0 * 10.0 / 32.0, rel=1.5e-2)
    sc = _scenario({"shape": "roundabout", "radius_m": 30.0}, frames=201, lanes=2, lane=1, vehicles=4)
    world = build_world(sc)
    traffic = world.traffic.positions_m[-1]
    r = np.linalg.norm(traffic[:, :2] - [-30.0, 0.0], axis=1)
    assert np.all(np.abs(r - 30.0) < 4.0)  # every other vehicle still on the ring's two lanes
    with pytest.raises(ScenarioError, match=r"drive\.vehicles: 20 vehicles do not fit on a ring"):
        _scenario({"shape": "roundabout", "radius_m": 30.0}, vehicles=20)


def test_two_way_oncoming_traffic_drives_the_other_way_on_the_left():
    sc = _scenario({"shape": "straight", "two_way": True}, speed_kmh=72.0, frames=21, lanes=2, lane=1, vehicles=4)
    world = build_world(sc)
    p, _ = world.trajectory.sample(np.array([0.0, 2.0]))
    np.testing.assert_allclose(p[:, 0], 6.0, atol=1e-6)  # lane 1 of 2 right of the line: (1 + 1/2) 4 m
    assert p[0, 1] == pytest.approx(0.0, abs=1e-6) and 39.0 < p[1, 1] <= 40.0 + 1e-6  # 20 m/s, or less behind traffic
    x, heading = world.traffic.positions_m[0, :, 0], world.traffic.headings_rad[0]
    oncoming = x < 0
    assert oncoming.sum() == 2 and set(np.round(x[oncoming])) <= {-2.0, -6.0}
    np.testing.assert_allclose(np.abs(heading[oncoming]), np.pi, atol=1e-6)  # towards -Y
    dy = world.traffic.positions_m[-1, oncoming, 1] - world.traffic.positions_m[0, oncoming, 1]
    assert np.all(dy < -40.0)  # 2 s at >= 72 km/h the other way


def test_lamps_of_each_layout_stand_where_the_keys_put_them():
    straight = {"shape": "straight"}
    keys = {"spacing_m": 30.0, "first_s_m": -30.0, "height_m": 8.0, "count_per_row": 3}
    one = _scenario(straight, {**keys, "layout": "one_side", "setback_m": 6.0}).lamp_map()
    np.testing.assert_allclose(one.positions_m, [[6, -30, 8], [6, 0, 8], [6, 30, 8]])
    stag = _scenario(straight, {**keys, "layout": "staggered", "setback_m": 6.0}).lamp_map()
    np.testing.assert_allclose(stag.positions_m, [[-6, -15, 8], [-6, 15, 8], [-6, 45, 8], [6, -30, 8], [6, 0, 8], [6, 30, 8]])
    np.testing.assert_array_equal(stag.ids, [1, 2, 3, 4, 5, 6])
    median = _scenario(straight, {**keys, "layout": "median"}).lamp_map()
    np.testing.assert_allclose(median.positions_m[:, :2], [[0, -30], [0, 0], [0, 30]])
    both = _scenario(straight, {**keys, "setback_m": 7.5}).lamp_map()
    np.testing.assert_allclose(both.positions_m[:, 0], [-7.5] * 3 + [7.5] * 3)
    # today's rows are today's LampMap, bit for bit
    rows = _scenario(straight, {"rows_x_m": [-5.0, 5.0], "first_y_m": -25.0, "count_per_row": 30}).lamp_map()
    ref = LampMap.rows((-5.0, 5.0), 25.0, 7.0, -25.0, 30)
    assert type(rows) is LampMap
    np.testing.assert_array_equal(rows.positions_m, ref.positions_m)
    np.testing.assert_array_equal(rows.corners_m(), ref.corners_m())
    # on a curve of 400 m: s = 100 m is phi = 0.25 rad about (-400, 0); 6 m right is radius 406
    curve = _scenario({"shape": "curve", "radius_m": 400.0, "length_m": 800.0},
                      {"layout": "one_side", "setback_m": 6.0, "spacing_m": 100.0, "first_s_m": 100.0,
                       "count_per_row": 40}, speed_kmh=100.0).lamp_map()
    phi = 0.25
    np.testing.assert_allclose(curve.positions_m[0], [-400 + 406 * math.cos(phi), 406 * math.sin(phi), 7.0])
    assert len(curve) == 8  # s = 100 .. 800: the road ends there
    # round the 30 m ring every 20 m of the centre line: 188.5 m holds 9 (the last gap 28.5 m)
    ring = _scenario({"shape": "roundabout", "radius_m": 30.0}, {"layout": "one_side", "spacing_m": 20.0}).lamp_map()
    assert len(ring) == 9


def test_a_tilted_face_turns_about_the_road_toward_the_centre_line():
    lights = {"layout": "staggered", "setback_m": 6.0, "spacing_m": 30.0, "tilt_deg": 20.0, "count_per_row": 2}
    lamps = _scenario({"shape": "straight"}, lights).lamp_map()
    n = lamps.normals()
    t = math.radians(20.0)
    np.testing.assert_allclose(n[0], [math.sin(t), 0, -math.cos(t)], atol=1e-12)  # left row: it looks right
    np.testing.assert_allclose(n[-1], [-math.sin(t), 0, -math.cos(t)], atol=1e-12)  # right row: it looks left
    c = lamps.corners_m()[-1] - lamps.positions_m[-1]  # (-a,-b), (+a,-b), (+a,+b), (-a,+b)
    h = 0.15
    np.testing.assert_allclose(c[0], [-h * math.cos(t), -h, h * math.sin(t)], atol=1e-12)  # the road-side edge rises
    # on the ring the face's second axis is the tangent: at s = 15 m (phi = 0.5) it is (-sin, cos)
    ring = _scenario({"shape": "roundabout", "radius_m": 30.0}, lights).lamp_map()
    along = ring.face_axes[0, 1]
    np.testing.assert_allclose(along, [-math.sin(0.5), math.cos(0.5), 0.0], atol=1e-12)


def test_a_tilted_face_renders_its_foreshortened_area():
    """Luminance times the face's solid angle: a 30 deg tilt away from the camera's line
    of sight at a lamp straight ahead leaves cos(angle to the normal) of the light."""
    from drive_sim.camera import render

    lights = {"layout": "one_side", "setback_m": 3.0, "spacing_m": 30.0, "first_s_m": 40.0, "count_per_row": 1}
    camera = {"resolution_px": [240, 160], "sensor_mm": [36.0, 24.0], "focal_length_mm": 35.0,
              "readout_time_s": 0.01, "exposure_s": 0.0005}
    totals, view = [], None
    for tilt in (0.0, 30.0):
        sc = scenario_mod.from_dict({"drive": {"source": "straight", "speed_kmh": 0.0, "frames": 1},
                                     "lights": {**lights, "tilt_deg": tilt}, "camera": camera,
                                     "effects": {"psf_sigma_px": 0.0, "noise": "sensor"},
                                     "positioning": {"ids": "truth"}})
        cam = sc.rig_model().cameras[0]
        world = build_world(sc)
        r = render.CameraRenderer.for_scenario(sc, cam)
        _, exposure = r.led_exposure(world.trajectory, 0.0)
        totals.append(exposure.sum())
        lamps = sc.lamp_map()
        eye = world.trajectory.world_from_vehicle(np.array([0.0]))[0] @ cam.vehicle_from_camera
        view = lamps.positions_m[0] - eye[:3, 3]
        view /= np.linalg.norm(view)
        if tilt:
            cos_tilted = -lamps.normals()[0] @ view
        else:
            cos_flat = -lamps.normals()[0] @ view
    assert totals[1] / totals[0] == pytest.approx(cos_tilted / cos_flat, rel=0.02)


def test_a_map_layout_reads_the_survey_beside_the_scenario(tmp_path):
    lamps = LampMap(np.array([7, 8, 9]), np.array([[-5.0, 20.0, 6.5], [5.0, 30.0, 7.5], [-5.0, 45.0, 8.0]]), 0.3, 4096.0)
    write_lamps_csv(tmp_path / "lamps.csv", lamps)
    (tmp_path / "s.toml").write_text('[drive]\nsource = "straight"\nframes = 1\n[positioning]\nids = "truth"\n'
                                     '[lights]\nlayout = "map"\nmap = "lamps.csv"\n')
    got = scenario_mod.load(tmp_path / "s.toml").lamp_map()
    np.testing.assert_array_equal(got.ids, lamps.ids)
    np.testing.assert_array_equal(got.positions_m, lamps.positions_m)


@pytest.mark.parametrize("road, lights, drive, message", [
    ({"shape": "curve", "radius_m": 0.0, "length_m": 500.0}, {}, {}, r"road\.radius_m: must be non-zero"),
    ({"shape": "roundabout", "radius_m": -30.0}, {}, {}, r"road\.radius_m: must be in \(0, 10000\] m, got -30\.0"),
    ({"shape": "curve", "length_m": 500.0}, {}, {}, r"road\.radius_m: a curve needs its radius"),
    ({"shape": "curve", "radius_m": 50.0, "length_m": 400.0}, {}, {}, r"road\.length_m: a curve of radius 50 m closes"),
    ({"shape": "curve", "radius_m": 500.0, "length_m": 100.0}, {}, {}, r"road\.length_m: the drive runs to s = 2\d\d m"),
    ({"shape": "polyline", "points_m": [[0.0, 0.0]]}, {}, {}, r"road\.points_m: a polyline needs at least 2 points, got 1"),
    ({"shape": "roundabout", "radius_m": 8.0}, {}, {"lanes": 2}, r"road\.radius_m: must be at least the road's half width"),
    ({"shape": "roundabout", "radius_m": 30.0, "two_way": True}, {}, {}, r"road\.two_way: a roundabout is one-way"),
    ({"shape": "bendy"}, {}, {}, r"road\.shape: must be one of straight, curve, roundabout, polyline"),
    ({"shape": "straight", "radius_m": 100.0}, {}, {}, r"road\.radius_m: only for shape = 'curve' or 'roundabout'"),
    ({"shape": "curve", "radius_m": 300.0, "length_m": 800.0}, {}, {"source": "straight"}, r"drive\.source: a curve road is driven by highway-env"),
    ({}, {"layout": "zigzag"}, {}, r"lights\.layout: must be one of both_sides"),
    ({}, {"layout": "map"}, {}, r"lights\.map: layout = 'map' needs map = the lamp file"),
    ({}, {"layout": "median", "setback_m": 3.0}, {}, r"lights\.setback_m: has no meaning for layout = 'median'"),
    ({}, {"layout": "one_side", "first_s_m": -2000.0, "count_per_row": 3}, {}, r"lights: every lamp is behind every camera"),
    ({}, {"tilt_deg": 75.0}, {}, r"lights\.tilt_deg: must be in \[0, 60\] deg, got 75\.0"),
])
def test_bad_roads_and_layouts_are_refused_in_one_line(road, lights, drive, message):
    table = {"source": "highway-env", "speed_kmh": 72.0, "frames": 101, "lanes": 1, "lane": 0, "vehicles": 0}
    table.update(drive)
    with pytest.raises(ScenarioError, match=message) as info:
        scenario_mod.from_dict({"drive": table, "road": road, "lights": lights, "positioning": {"ids": "truth"}}, "bad.toml")
    assert "\n" not in str(info.value) and str(info.value).startswith("bad.toml: ")


def test_a_short_rendered_drive_on_the_curve_positions():
    """scenarios/curve.toml's road, lamps and traffic on 900 x 600 cameras (the same
    field of view and row time), 8 frames, IDs from the oracle (a 4x smaller face is too
    few rows to decode): the rig fixes every frame to a few cm."""
    from drive_sim.run.loop import run_scenario

    sc = scenario_mod.load("scenarios/curve.toml").replace(
        camera__resolution_px=(900, 600), camera__sensor_mm=(9.0, 6.0), camera__focal_length_mm=8.75,
        camera__readout_time_s=0.0125, positioning__ids="truth", drive__lane_changes=())
    m = run_scenario(sc, frames=8, record=False, progress=False)
    rig = m["solvers"]["rig"]
    assert rig["fix_rate"] == 1.0
    assert rig["error_m"]["max"] < 0.15


def test_the_one_lamp_bootstrap_places_the_freeways_far_blobs():
    """On scenarios/freeway.toml's median row one lamp at a time is near enough to decode;
    the others are 100-300 m off, their faces one to three rows tall. Their rays meet the
    lamps' 14 m plane to r^2 / (dz f) = 0.2 m at 140 m per pixel of elevation, well inside
    the match tolerance (0.5 m + 3 % of the range), so the one-lamp bootstrap places them
    and matches each to its own lamp, with the GNSS course telling the row's direction.
    (A blob's rows were the test before: 3 or more, and this drive's first fix waited
    1.4 s for three such blobs; 0.5 s now.)"""
    from positioning.records import CoarsePose
    from positioning.vlc.identify import Identifier, project_rolling

    s = scenario_mod.load(Path(__file__).resolve().parents[1] / "scenarios" / "freeway.toml")
    lamps, rig = s.lamp_map(), s.rig_model()
    idf = Identifier(rig, lamps, s.vlc.packet)
    cam = rig["cam1"]
    position, heading = np.array([6.0, 40.0, 0.0]), 0.0
    uv = project_rolling(cam, position, heading, np.zeros(3), 0.0, lamps.positions_m)
    rng = np.linalg.norm(lamps.positions_m[:, :2] - position[:2], axis=1)
    inside = (np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.intrinsics.width)
              & (uv[:, 1] >= 0) & (uv[:, 1] < cam.intrinsics.height) & (rng < 320))
    seen = np.flatnonzero(inside)
    seen = seen[np.argsort(rng[seen])]
    anchor, others = seen[0], seen[1:]
    assert len(others) >= 3 and rng[others].min() > 90  # the far ones: 1-3 rows each
    P = [idf._on_plane(cam, uv[k], idf.lamp_height_m, 0.0) for k in others]
    assert all(idf._placeable(cam, p) for p in P)
    Q = np.array([p[:2] for p in P])
    p0 = idf._on_plane(cam, uv[anchor], lamps.positions_m[anchor, 2], 0.0)[:2]
    coarse = CoarsePose((position[0] + 2.0, position[1] - 2.0), heading + np.radians(2.0), 2.5, np.radians(2.5))
    Pm, Xm = idf._anchored(p0, lamps.positions_m[anchor, :2], Q, np.hypot(Q[:, 0], Q[:, 1]), coarse)
    assert Pm is not None and len(Xm) == len(others) + 1
    assert np.allclose(Xm[1:], lamps.positions_m[others, :2])  # every far blob matched to its own lamp
