"""The fast renderer against hand-computable cases (pinhole size, Lemma 1 skew, motion
blur, grey level), determinism, and the ``render`` command.

Most cases use a camera looking straight up (pitch 90 deg) at a lamp overhead: the
horizontal face is then fronto-parallel, so its image is a square of side
size * f / d exactly and its centre projects to the centre of that square.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from drive_sim import cli
from drive_sim.camera import exposure as ex, render
from drive_sim.world import scenario as scenario_mod
from drive_sim.world.trajectory import ConstantTurn
from positioning.camera import RigCamera
from positioning.lamps import LampMap

V100 = 100 / 3.6  # [m/s]


def small_scenario(exposure_s=1 / 2000, **kw) -> scenario_mod.Scenario:
    """Table 1 optics on a 360x240 sensor (same 36x24 mm, so the field of view is kept):
    f = 350 px, readout 0.05 s, row time 2.083e-4 s; the paper's camera (centre coverage,
    no lens blur, paper noise, here none) so that the answers can be worked out by hand."""
    sc = scenario_mod.Scenario.paper().replace(camera__resolution_px=(360, 240), camera__exposure_s=exposure_s,
                                         effects__noise_fraction=0.0, effects__coverage="centre",
                                         effects__psf_sigma_px=0.0, effects__noise="paper")
    return sc.replace(**kw) if kw else sc


def up_camera(sc, lateral=False) -> RigCamera:
    """Camera at the vehicle origin looking up (+z). Default: image right = vehicle +x,
    image down = vehicle +y (forward). ``lateral``: image right = vehicle +y, so forward
    motion sweeps the image sideways (along rows) -- rolling-shutter skew, clean blur."""
    intr = sc.camera.intrinsics()
    if not lateral:
        return RigCamera.mounted("up", intr, (0.0, 0.0, 0.0), (90.0, 0.0, 0.0))
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns: x, y, z of the camera
    return RigCamera("side", intr, T)


def blobs(mask: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """Connected blobs of a boolean mask: (pixel count, intensity-free centroid (u, v))."""
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return [(int(stats[i, cv2.CC_STAT_AREA]), cents[i]) for i in range(1, n)]


def test_static_lamp_size_and_centre():
    sc = small_scenario()
    cam = up_camera(sc)
    d, size = 5.3, 0.3  # [m]; 0.3 * 350 / 5.3 = 19.81 px, no pixel centre on an edge
    lamps = LampMap([1], [[0.0, 0.0, d]], size, 4096.0)
    img = render.render_camera(sc, cam, ConstantTurn(), 0.0, lamps)
    (area, centre), = blobs(img > 50)
    # the lamp centre projects onto the principal point; the covered square is symmetric
    # about it, so the intensity-free centroid is exact (bound: float rounding)
    np.testing.assert_allclose(centre, cam.intrinsics.principal_point_px, atol=0.05)
    rows, cols = np.nonzero(img > 50)
    expected = size * 350.0 / d
    assert abs((cols.max() - cols.min() + 1) - expected) < 1.0  # pixel centres in a 19.81 px span: 19 or 20
    assert abs((rows.max() - rows.min() + 1) - expected) < 1.0
    assert area == (cols.max() - cols.min() + 1) * (rows.max() - rows.min() + 1)  # a full square


def model_of(sc) -> ex.ExposureModel:
    """The exposure model of the scenario's (first) camera."""
    return ex.ExposureModel.for_camera(sc.camera.intrinsics(), sc.effects, sc.seed)


def grey_by_hand(L_led, t_led, L_bg, t_bg, iso=100.0, N=4.0, gamma=2.2):
    ed = np.log2((L_led * t_led + L_bg * t_bg) * iso / (12.5 * N ** 2))
    return int(np.clip(np.floor(118 * 2 ** (ed / gamma) + 0.5), 0, 255))


@pytest.mark.parametrize("lum, iso, f_number, exposure_s", [(4096.0, 100.0, 4.0, 1 / 2000), (16384.0, 200.0, 5.6, 1 / 1000)])
def test_grey_level_of_lamp_and_background(lum, iso, f_number, exposure_s):
    sc = small_scenario(exposure_s, camera__iso=iso, camera__f_number=f_number, effects__background_luminance_cd_m2=2.0)
    cam = up_camera(sc)
    lamps = LampMap([1], [[0.0, 0.0, 5.3]], 0.3, lum)
    img = render.render_camera(sc, cam, ConstantTurn(), 0.0, lamps)
    # 4096 cd/m2 at 1/2000 s, ISO 100, f/4 plus 2 cd/m2 of background: ED = 0.0007, grey 118
    assert img[119, 179] == grey_by_hand(lum, exposure_s, 2.0, exposure_s, iso, f_number)
    assert img[0, 0] == grey_by_hand(0.0, exposure_s, 2.0, exposure_s, iso, f_number)


def test_noise_stays_within_its_band():
    sc = small_scenario(effects__noise_fraction=0.1)
    img = render.render_camera(sc, up_camera(sc), ConstantTurn(), 0.0, LampMap([1], [[0.0, 0.0, 5.3]], 0.3, 4096.0))
    core = img[115:124, 175:184]
    # exposures scaled by 1 + U(0, 0.1): grey between f(H) and f(1.1 H), 118.6 .. 123.9
    assert grey_by_hand(4096, 5e-4, 1, 5e-4) <= core.min() and core.max() <= grey_by_hand(4096, 5.5e-4, 1, 5.5e-4)
    assert core.max() > core.min()  # the noise is there


def _row_centroids(h: np.ndarray):
    rows = np.flatnonzero(h.sum(axis=1) > 0)
    u = np.arange(h.shape[1])
    return rows, np.array([(h[r] * u).sum() / h[r].sum() for r in rows])


def test_rolling_shutter_skew_is_lemma_1():
    """At 100 km/h the row r of the lamp's image shows the lamp where the pinhole puts it
    at t_frame + r * row_time + exposure / 2 (Lemma 1)."""
    # 64 sub-periods per exposure (default here: 3): a row then samples the sweep finely
    # enough that its centroid is the continuous one; with 3 it is quantised to 1/3 px
    sc = small_scenario(render__time_step_s=(1 / 2000) / 64)
    cam = up_camera(sc, lateral=True)
    d = 5.0
    lamps = LampMap([1], [[0.0, 0.5, d]], 0.3, 4096.0)
    traj = ConstantTurn(speed_mps=V100)
    t0 = 0.0
    model = model_of(sc)
    h = render.led_exposure_image(cam, traj, t0, lamps, model, time_step_s=sc.render.time_step_s)
    rows, u_rows = _row_centroids(h)
    rt, e = cam.intrinsics.row_time_s, cam.intrinsics.exposure_s
    pred = np.array([cam.project_world(traj.world_from_vehicle([t0 + r * rt + e / 2])[0], lamps.positions_m)[0, 0] for r in rows])
    # the image moves 350 * 27.8 / 5 = 1944 px/s: 0.405 px per row, 21 rows sheared by 8.5 px
    slope = np.polyfit(rows, u_rows, 1)[0]
    assert slope == pytest.approx(-350.0 * V100 / d * rt, rel=0.02)
    # each row's exposure-weighted centroid: a 21 px square blurred by 0.97 px sampled at
    # pixel centres; the sampling phase changes from row to row -> within 0.1 px
    assert np.max(np.abs(u_rows - pred)) < 0.1
    # the blob as a whole sits where the rolling-shutter truth projection says
    (truth,) = render.visible_truth(sc, cam, traj, t0, lamps)
    vv, uu = np.mgrid[0:h.shape[0], 0:h.shape[1]]
    centroid = np.array([(h * uu).sum(), (h * vv).sum()]) / h.sum()
    np.testing.assert_allclose(centroid, truth.centre_px, atol=0.1)


def test_motion_blur_streak_length():
    """Fig. 8(c): 1/15 s at 100 km/h, image sweeping along the rows: every row's streak
    is the lamp's width plus v * t_exp * f / d."""
    sc = small_scenario(1 / 15)
    cam = up_camera(sc, lateral=True)
    d, size = 5.0, 0.3
    lamps = LampMap([1], [[0.0, V100 * 0.058, d]], size, 4096.0)  # centred in the image mid-frame
    h = render.led_exposure_image(cam, ConstantTurn(speed_mps=V100), 0.0, lamps, model_of(sc))
    f = cam.intrinsics.focal_length_px[0]
    blur = V100 * (1 / 15) * f / d  # 129.6 px
    lengths = (h > 0).sum(axis=1)
    lengths = lengths[lengths > 0]
    assert len(lengths) in (21, 22)  # rows: 21 px face
    assert np.all(np.abs(lengths - (blur + size * f / d)) < 1.0)


def test_same_seed_same_frame_bit_for_bit_different_seed_different_noise():
    sc = small_scenario(effects__noise_fraction=0.1, effects__background_luminance_cd_m2=300.0)
    cam = up_camera(sc)
    lamps = LampMap([1], [[0.0, 0.0, 5.3]], 0.3, 4096.0)
    traj = ConstantTurn(speed_mps=V100)
    a = render.render_camera(sc, cam, traj, 0.01, lamps, frame_index=3)
    b = render.render_camera(sc, cam, traj, 0.01, lamps, frame_index=3)
    assert np.array_equal(a, b)
    c = render.render_camera(sc.replace(seed=2), cam, traj, 0.01, lamps, frame_index=3)
    d = render.render_camera(sc, cam, traj, 0.01, lamps, frame_index=4)
    # background 300 cd/m2: grey 36.4 .. 38.0 under 10 % noise, so most pixels differ
    assert (a != c).mean() > 0.3 and (a != d).mean() > 0.3


def test_constant_waveform_changes_nothing_and_half_waveform_dims():
    sc = small_scenario()
    cam = up_camera(sc, lateral=True)
    lamps = LampMap([7], [[0.0, 0.5, 5.0]], 0.3, 4096.0)
    traj = ConstantTurn(speed_mps=V100)
    model = model_of(sc)
    h = render.led_exposure_image(cam, traj, 0.0, lamps, model)
    h1 = render.led_exposure_image(cam, traj, 0.0, lamps, model, {7: lambda t: np.ones_like(t)})
    h_half = render.led_exposure_image(cam, traj, 0.0, lamps, model, {7: lambda t: np.full_like(t, 0.5)})
    np.testing.assert_allclose(h1, h, rtol=1e-12, atol=0)
    np.testing.assert_allclose(h_half, 0.5 * h, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        render.led_exposure_image(cam, traj, 0.0, lamps, model, {7: lambda t: 2.0 + 0 * t})


def test_visible_truth_only_lamps_in_front_and_in_image():
    sc = small_scenario()
    cam = up_camera(sc)
    lamps = LampMap([1, 2, 3], [[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [50.0, 0.0, 5.0]], 0.3, 4096.0)
    truth = render.visible_truth(sc, cam, ConstantTurn(), 0.0, lamps)
    assert [t.lamp_id for t in truth] == [1]  # 2 is behind, 3 is far outside the image
    np.testing.assert_allclose(truth[0].centre_px, cam.intrinsics.principal_point_px, atol=1e-9)
    assert truth[0].t_seen_s == pytest.approx(sc.camera.exposure_s / 2 + 119.5 * cam.intrinsics.row_time_s)


SCENARIO_TOML = """
name = "render_test"
seed = 4
[drive]
source = "straight"
speed_kmh = 100.0
frames = 3
[lights]
first_y_m = 25.0
count_per_row = 4
[camera]
resolution_px = [900, 600]
exposure_s = 0.0005
[positioning]
ids = "truth"
"""


def test_render_command_writes_pngs_and_truth(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO_TOML)
    out = tmp_path / "out"
    assert cli.main(["render", str(path), "--at-s", "0.2", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["cam1.png", "cam2.png", "truth.json"]
    truth = json.loads((out / "truth.json").read_text())
    assert truth["scenario"] == "render_test" and truth["t_frame_s"] == 0.2
    assert truth["t_s"] == pytest.approx(0.2 + 0.00025)
    for name in ("cam1", "cam2"):
        img = cv2.imread(str(out / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        assert img.shape == (600, 900) and img.dtype == np.uint8
        cam = truth["cameras"][name]
        assert cam["resolution_px"] == [900, 600]
        big = [(a, c) for a, c in blobs(img > 50) if a >= 20]
        assert len(big) >= 2
        centres = np.array([lamp["centre_px"] for lamp in cam["lamps"]])
        for _, c in big:  # every sizeable blob is a truth lamp
            # intensity-free centroid of a ~10 px blob: pixel-centre quantisation and the
            # perspective of the foreshortened face stay below 0.5 px
            assert np.min(np.linalg.norm(centres - c, axis=1)) < 0.5


def test_render_command_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nexposure_s = -1.0\n")
    out = tmp_path / "out"
    assert cli.main(["render", str(bad), "--out", str(out)]) == 2
    assert "exposure_s" in capsys.readouterr().err
    assert not out.exists()  # nothing half-written
    with pytest.raises(scenario_mod.ScenarioError):
        scenario_mod.load(tmp_path / "missing.toml")


def test_render_rig_honours_the_renderer_choice():
    sc = small_scenario(lights__count_per_row=3, lights__first_y_m=25.0, effects__noise_fraction=0.05)
    traj = ConstantTurn(speed_mps=V100)
    fast = render.render_rig(sc, traj, 0.1, frame_index=2)
    ref = render.render_rig(sc.replace(render__renderer="reference"), traj, 0.1, frame_index=2)
    assert list(fast) == list(ref) == ["cam1", "cam2"]
    for name in fast:
        assert fast[name].shape == (240, 360) and fast[name].dtype == np.uint8
        assert (np.abs(fast[name].astype(int) - ref[name]) <= 1).mean() >= 0.999
        assert (fast[name] > 50).sum() > 0
