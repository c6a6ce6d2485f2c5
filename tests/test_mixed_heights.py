"""Lamps of several heights and sizes (a surveyed street): the paper's DLT, its LED
selection and the CRLB take each lamp's own height; the renderer draws each face at its
own height and size, and the receiver identifies and fixes on such a frame."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.studies.synthetic import observe
from drive_sim.world import scenario as scenario_mod
from drive_sim.world.trajectory import ConstantTurn
from positioning import crlb, dlt, geometry, solvers
from positioning.lamps import LampMap
from positioning.records import Detection, ObservationFrame


def _street(seed=3, count=30):
    """Two rows at X = -5 / +5 m, spacing 20-40 m, heights 6-10 m, sizes 0.25-0.4 m."""
    rng = np.random.default_rng(seed)
    pos = []
    for x in (-5.0, 5.0):
        y = rng.uniform(0, 20)
        for _ in range(count // 2):
            pos.append((x + rng.uniform(-0.25, 0.25), y, rng.uniform(6.0, 10.0)))
            y += rng.uniform(20.0, 40.0)
    n = len(pos)
    return LampMap(np.arange(1, n + 1), np.array(pos), rng.uniform(0.25, 0.4, n), 4096.0)


def _rig(heights=(1.3, 1.6)):
    entries = (scenario_mod.RigEntry("cam1", (0.5, 1.0, heights[0])), scenario_mod.RigEntry("cam2", (-0.5, 2.0, heights[1])))
    return scenario_mod.Scenario.paper().replace(rig=entries).rig_model()


def test_mixed_heights_make_the_paper_dlt_solvable_with_cameras_at_one_height():
    # cameras at one height: the street's lamps put at one height are coplanar effective
    # points (degenerate, tests/test_dlt.py); at their own 6-10 m the fused DLT solves
    lamps, rig = _street(), _rig((1.3, 1.3))
    flat = LampMap(lamps.ids, np.c_[lamps.positions_m[:, :2], np.full(len(lamps), 8.0)], lamps.size_m, 4096.0)
    traj = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)
    for t_s in (0.5, 0.537):  # (at 0.574 s a lamp passes beside cam2 within the readout: not a DLT frame)
        frame, truth = observe(rig, lamps, traj, t_s, np.random.default_rng(0), noise_px=0.0)
        fix = solvers.solve("paper_dlt", frame, rig, lamps)
        assert fix.ok, fix
        assert np.linalg.norm(fix.position_m - truth.position_m) < 1e-6
        assert fix.reprojection_rms_px < 1e-3
        frame, _ = observe(rig, flat, traj, t_s, np.random.default_rng(0), noise_px=0.0)
        fix = solvers.solve("paper_dlt", frame, rig, flat)
        assert fix.kind == "degenerate" and "coplanar" in fix.reason, fix


def test_select_paper_ranks_lamps_of_several_heights_by_their_own_range():
    lamps, rig = _street(), _rig()
    traj = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)
    frame, truth = observe(rig, lamps, traj, 0.5, np.random.default_rng(1), noise_px=0.0)
    obs = dlt._observations(frame, rig, lamps, [0, 1], dlt._velocity(frame), frame.heading_rad)
    used = dlt.select_paper(obs, max_lamps=6)
    seen = sorted(set(obs.lamp_id.tolist()), key=lambda i: np.linalg.norm(lamps.position_of([i])[0][:2] - truth.position_m[:2]))
    assert set(used.lamp_id.tolist()) == set(seen[:6])
    # the ray elevation alone ranks them otherwise on this street (a high far lamp looks near)
    elevation = {i: max(e for e, j in zip(obs.elevation_rad, obs.lamp_id) if j == i) for i in seen}
    assert set(sorted(seen, key=lambda i: -elevation[i])[:6]) != set(seen[:6])


def test_crlb_on_mixed_heights_is_the_fisher_bound_of_the_pinhole_projection():
    # standing still (no rolling-shutter motion): the bound is sqrt(trace) of the position
    # block of (J'J)^-1, J the pixels' derivative by the pose, here by finite differences
    lamps, rig = _street(), _rig()
    T = geometry.world_from_vehicle((0.3, 5.0, 0.0), 0.02)

    def pixels(T):
        out = []
        for cam in rig:
            P = (np.linalg.inv(T @ cam.vehicle_from_camera) @ np.c_[lamps.positions_m, np.ones(len(lamps))].T).T[:, :3]
            uv = cam.intrinsics.project(P)
            ok = (P[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.intrinsics.width) & (uv[:, 1] >= 0) \
                & (uv[:, 1] < cam.intrinsics.height) & (np.linalg.norm(lamps.positions_m - T[:3, 3], axis=1) < 250)
            out.append((cam.name, ok, uv))
        return out

    seen = pixels(T)
    frame = ObservationFrame(0.0, tuple(Detection(name, int(lamps.ids[i]), tuple(uv[i])) for name, ok, uv in seen
                                        for i in np.flatnonzero(ok)), 0.0, 0.02, 0.0)
    assert len(np.unique(lamps.position_of([d.lamp_id for d in frame.detections])[:, 2])) > 3  # mixed heights seen
    bound = crlb.position_crlb(frame, rig, lamps, T, speed_mps=0.0)

    def stacked(T2):
        return np.concatenate([uv[ok].ravel() for (_, ok, _), (_, _, uv) in zip(seen, pixels(T2))])

    J, h = [], 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        Tp, Tm = T.copy(), T.copy()
        for Tx, s in ((Tp, 1), (Tm, -1)):
            Tx[:3, 3] += s * d[:3]
            Tx[:3, :3] = geometry.rotation_from_vector(s * d[3:]) @ T[:3, :3]  # the bound's left perturbation
        J.append((stacked(Tp) - stacked(Tm)) / (2 * h))
    J = np.array(J).T
    expected = float(np.sqrt(np.trace(np.linalg.inv(J.T @ J)[:3, :3])))
    assert np.isfinite(bound) and bound == pytest.approx(expected, rel=1e-3)



# --- the identifier on a street of several heights --------------------------------------

def _seen(rig, lamps, position=(0.0, 0.0, 0.0), heading=0.0):
    """Standing still: every lamp's pixel (L, 2) in each camera (NaN: not in the image)."""
    from positioning.vlc.identify import project_rolling

    out = {}
    for cam in rig:
        uv = project_rolling(cam, np.array(position), heading, np.zeros(3), 0.0, lamps.positions_m)
        inside = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.intrinsics.width) \
            & (uv[:, 1] >= 0) & (uv[:, 1] < cam.intrinsics.height)
        out[cam.name] = np.where(inside[:, None], uv, np.nan)
    return out


def _identifier(lamps):
    from positioning.vlc.identify import Identifier

    s = scenario_mod.load("scenarios/default.toml")
    return Identifier(s.rig_model(), lamps, s.vlc.packet), s.rig_model()


def test_stereo_pairs_of_lamps_of_several_heights_are_found_on_the_ray_between_the_heights():
    from types import SimpleNamespace

    lamps = _street(count=40)
    idf, rig = _identifier(lamps)
    found, found_at_median, total = 0, 0, 0
    for y in (0.0, 10.0, 20.0):
        px = _seen(rig, lamps, (0.0, y, 0.0))
        both = np.flatnonzero(np.isfinite(px["cam1"]).all(axis=1) & np.isfinite(px["cam2"]).all(axis=1))
        both = both[np.linalg.norm(lamps.positions_m[both, :2] - (0.0, y), axis=1) < 250]
        a, b = (SimpleNamespace(camera=rig[n], pixels=px[n][both], sizes=np.full(len(both), 6.0)) for n in ("cam1", "cam2"))
        idf.height_span_m = (float(lamps.positions_m[:, 2].min()), float(lamps.positions_m[:, 2].max()))
        pairs = idf._pairs(a, b)
        assert sorted(pairs) == [(i, i) for i in range(len(both))]  # every lamp, each with itself
        idf.height_span_m = (idf.lamp_height_m,) * 2  # the map's median height alone (the one-height path)
        median_only = idf._pairs(a, b)
        assert all(i == j for i, j in median_only)
        found, found_at_median, total = found + len(pairs), found_at_median + len(median_only), total + len(both)
    # measured: 43 of 43 against 38 (the near lamps, whose pixels move most with the height, missed)
    assert found == total >= 30 and found_at_median <= total - 4


def test_the_one_lamp_bootstrap_matches_undecoded_blobs_at_their_own_lamps_heights():
    lamps = _street(count=40)
    idf, rig = _identifier(lamps)
    cam = rig["cam1"]
    pose = ((1.0, 12.0, 0.0), 0.01)
    px = _seen(rig, lamps, *pose)["cam1"]
    seen = [k for k in np.flatnonzero(np.isfinite(px).all(axis=1))
            if np.linalg.norm(lamps.positions_m[k, :2] - pose[0][:2]) < 120]
    anchor, others = seen[0], seen[1:]
    p0 = idf._on_plane(cam, px[anchor], lamps.positions_m[anchor, 2], 0.0)[:2]
    x0 = lamps.positions_m[anchor, :2]
    P, X = idf._anchored_heights(p0, x0, [(cam, px[k]) for k in others], 0.0)
    assert P is not None and len(X) >= 4
    truth = {tuple(np.round(lamps.positions_m[k, :2], 9)) for k in others}
    assert all(tuple(np.round(x, 9)) in truth for x in X[1:])  # every match is the blob's own lamp
    # at the median height alone the same blobs land metres off their lamps: fewer or no matches
    Qm = np.array([idf._on_plane(cam, px[k], idf.lamp_height_m, 0.0)[:2] for k in others])
    rng_m = np.hypot(Qm[:, 0], Qm[:, 1])
    Pm, Xm = idf._anchored(p0, x0, Qm, rng_m)
    assert Pm is None or len(Xm) < len(X)  # measured: 6 of 6 matched, none at the median (no bootstrap)


# --- the renderer: each face at its own height and of its own size ----------------------

def test_each_face_is_drawn_at_its_own_height_and_size():
    # a camera lying face up: a horizontal face of side s at height z is a square of
    # f s / z px, so its light is L T (f s / z)^2 and its centroid the projected centre
    from drive_sim.camera import exposure as ex
    from drive_sim.camera import render
    from drive_sim.camera.still import look_up, still_camera
    from positioning.camera import CameraIntrinsics

    intr = CameraIntrinsics((400.0, 400.0), (199.5, 199.5), (400, 400), 1e-5, 1 / 2000)
    cam, traj = still_camera("up", intr, look_up((0.0, 0.0, 0.0)))
    pos = np.array([[-1.5, 0.0, 6.0], [1.5, 0.0, 10.0], [0.0, 1.5, 8.0]])
    size, lum = np.array([0.25, 0.4, 0.3]), np.array([4096.0, 2000.0, 8000.0])
    lamps = LampMap([1, 2, 3], pos, size, lum)
    model = ex.ExposureModel(exposure_s=intr.exposure_s, coverage="area", psf_sigma_px=0.0, noise="paper", seed=0)
    h = render.led_exposure_image(cam, traj, 0.0, lamps, model)
    rows, cols = np.mgrid[0:400, 0:400]
    for k in range(3):
        u, v = 199.5 + 400 * pos[k, 0] / pos[k, 2], 199.5 + 400 * pos[k, 1] / pos[k, 2]
        win = (np.abs(cols - u) < 20) & (np.abs(rows - v) < 20)
        light = h[win].sum()
        assert light == pytest.approx(lum[k] * intr.exposure_s * (400 * size[k] / pos[k, 2]) ** 2, rel=1e-6)
        assert (h[win] * cols[win]).sum() / light == pytest.approx(u, abs=1e-6)
        assert (h[win] * rows[win]).sum() / light == pytest.approx(v, abs=1e-6)


# --- a drive on a surveyed map ------------------------------------------------------------

def test_the_shipped_surveyed_map_is_a_street_of_mixed_heights_and_sizes():
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    s = scenario_mod.load(root / "scenarios" / "surveyed_map.toml")
    lamps = s.lamp_map()
    lights = tomllib.loads((root / "scenarios" / "surveyed_map.toml").read_text())["lights"]
    assert lights["layout"] == "map" and len(lamps) == 53
    z = lamps.positions_m[:, 2]
    assert 6.0 <= z.min() and z.max() <= 10.0 and np.ptp(z) > 3.5
    assert 0.25 <= lamps.size_m.min() and lamps.size_m.max() <= 0.4
    for side in (-1, 1):
        y = np.sort(lamps.positions_m[np.sign(lamps.positions_m[:, 0]) == side, 1])
        gaps = np.diff(y)
        assert 20.0 <= gaps.min() and gaps.max() <= 40.0 and gaps.std() > 4.0  # irregular
    text = (root / "scenarios" / "maps" / "surveyed_street.csv").read_text().splitlines()
    assert sum(1 for line in text[2:] if line.split(",")[1]) == 43  # 43 lamps by lat/lon, 10 by x, y, z


def test_a_bad_map_origin_is_one_line():
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    table = tomllib.loads((root / "scenarios" / "surveyed_map.toml").read_text())
    table["lights"]["map"] = str(root / "scenarios" / "maps" / "surveyed_street.csv")
    for change, message in [
        ({"origin_alt_m": None}, "lights.origin_lat_deg: give origin_lat_deg, origin_lon_deg and origin_alt_m together"),
        ({"origin_lat_deg": 95.0}, "lights.origin_lat_deg: must be in [-90, 90] deg, got 95.0"),
        ({"origin_lat_deg": None, "origin_lon_deg": None, "origin_alt_m": None},
         "lights.map: " + str(root / "scenarios" / "maps" / "surveyed_street.csv") + ": line 3: lat_deg: a file that "
         "mixes x_m,y_m,z_m lamps (line 7) and lat_deg,lon_deg,alt_m lamps needs the ENU origin"),
    ]:
        lights = {k: v for k, v in {**table["lights"], **change}.items() if v is not None}
        with pytest.raises(scenario_mod.ScenarioError) as info:
            scenario_mod.from_dict({**table, "lights": lights}, "s.toml")
        assert str(info.value).startswith(f"s.toml: {message}") and "\n" not in str(info.value), str(info.value)


def test_a_small_sensor_identifies_and_fixes_on_lamps_of_mixed_heights(tmp_path):
    """Rendered frames of a 1200 x 800 pair (16 mm, 15 Hz, one-row exposure) at 60 km/h
    past lamps 6-10 m high of 0.25-0.4 m faces: the IDs decode, the map names the
    others, and the rig solver fixes with none used wrong."""
    from drive_sim.run import loop
    from positioning.lamps import write_lamps_csv

    lamps = _street(seed=5, count=24)
    write_lamps_csv(tmp_path / "lamps.csv", LampMap(lamps.ids, lamps.positions_m - (0.0, 30.0, 0.0), lamps.size_m, 6000.0))
    rate, rows, row_s = 15.0, 800, 25e-6
    period = 1.0 / rate
    table = {
        "name": "mixed_street", "seed": 7,
        "drive": {"source": "straight", "speed_kmh": 60.0, "frames": 18, "frame_rate_hz": rate, "start_x_m": 2.0},
        "lights": {"layout": "map", "map": str(tmp_path / "lamps.csv")},
        "camera": {"sensor_mm": [12.0, 8.0], "resolution_px": [1200, 800], "focal_length_mm": 16.0,
                   "readout_time_s": rows * row_s, "exposure_s": row_s, "iso": 3200.0, "f_number": 2.8,
                   "pose_deg": [15.0, 0.0, 0.0]},
        "rig": [{"name": "left", "offset_m": [-0.6, 1.5, 1.4]}, {"name": "right", "offset_m": [0.6, 0.5, 1.7]}],
        "positioning": {"ids": "decode", "solvers": ["rig"], "velocity": "tracker"},
        "tracking": {"enabled": True},
        "vlc": {"scheme": "manchester", "chip_s": period / (round(period / (row_s * 4 / 3)) + 0.5)},
    }
    m = loop.run_scenario(scenario_mod.from_dict(table), record=False, progress=False)
    ids, rig = m["ids"], m["solvers"]["rig"]
    assert ids["decoded_lamps"] >= 1 and ids["decode_wrong"] == 0 and ids["used_wrong_fraction"] == 0.0
    # measured: first fix after 0.67 s (one lamp decoded, the map names the rest), every frame
    # fixed from then on, p95 1.2 cm. With the median height alone (the one-height paths) no first
    # fix in the 18 frames: one lamp decodes, and at the median height its neighbours match no heading
    assert ids["time_to_first_fix_s"] <= 0.8 and ids["fix_rate_after_first_fix"] >= 0.9
    assert 0.001 < rig["error_m"]["p95"] <= 0.04
