"""The physical camera (issue 8): area coverage, lens blur, sensor noise, per-camera
exposure models, and the held-out checks against the independent truth projection.

Hand-computable cases use the up-looking camera of ``tests/test_render.py`` (a lamp
overhead is a fronto-parallel square of side size * f / d); the acceptance checks use
full-resolution Table 1 frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from drive_sim.camera import exposure as ex
from drive_sim.camera import render
from drive_sim.world import scenario as scenario_mod
from drive_sim.studies.centroids import check_centroids, perspective_offset_px
from drive_sim.camera.reference import led_exposure_reference
from drive_sim.world.trajectory import ConstantTurn
from drive_sim.world.road import build_world
from positioning.camera import RigCamera
from positioning.detect import detect_leds_fast
from positioning.lamps import LampMap

V100 = 100 / 3.6  # [m/s]
AREA = dict(effects__coverage="area", effects__noise="paper", effects__noise_fraction=0.0)  # no noise
ROOT_TABLE1 = Path(__file__).resolve().parents[1] / "scenarios" / "paper_table1.toml"


def small(**kw) -> scenario_mod.Scenario:
    """Table 1 optics on a 360x240 sensor (f = 350 px)."""
    return scenario_mod.Scenario.paper().replace(camera__resolution_px=(360, 240), **kw)


def up_camera(sc) -> RigCamera:
    return RigCamera.mounted("up", sc.camera.intrinsics(), (0.0, 0.0, 0.0), (90.0, 0.0, 0.0))


def model_of(sc, camera=None) -> ex.ExposureModel:
    intr = sc.camera.intrinsics() if camera is None else camera.intrinsics
    return ex.ExposureModel.for_camera(intr, sc.effects, sc.seed)


def overlap(a0, a1, b0, b1):
    """Length of [a0, a1] & [b0, b1] (arrays broadcast)."""
    return np.clip(np.minimum(a1, b1) - np.maximum(a0, b0), 0.0, None)


# --- area coverage ---------------------------------------------------------------

def test_area_coverage_of_a_square_is_exact():
    """A static fronto-parallel square: each pixel's exposure is L t_exp times the area
    of the pixel inside the square (a product of two interval overlaps), to rounding."""
    sc = small(effects__psf_sigma_px=0.0, **AREA)
    cam = up_camera(sc)
    d = 5.3  # [m]: side 0.3 * 350 / 5.3 = 19.81 px, centre off the pixel grid below
    lamps = LampMap([1], [[0.0123, -0.0071, d]], 0.3, 4096.0)
    h = render.led_exposure_image(cam, ConstantTurn(), 0.0, lamps, model_of(sc))
    uv = cam.project_world(np.eye(4), lamps.corners_m()[0])
    u0, u1, v0, v1 = uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()
    rows, cols = np.mgrid[0:240, 0:360]
    area = overlap(cols - 0.5, cols + 0.5, u0, u1) * overlap(rows - 0.5, rows + 0.5, v0, v1)
    full = 4096.0 * sc.camera.exposure_s  # H of a fully covered pixel [cd s/m^2]
    # rounding of the running sums: ~1e-15 of a pixel's exposure
    np.testing.assert_allclose(h, area * full, rtol=0, atol=1e-9 * full)
    assert ((area > 0) & (area < 1.0 - 1e-6)).sum() >= 4 * 19  # the case is real: a ring of partly covered pixels
    assert h.sum() == pytest.approx((u1 - u0) * (v1 - v0) * full, rel=1e-12)  # 19.81^2 px^2


def test_fast_area_coverage_agrees_with_the_supersampled_reference():
    """Moving Table 1 frames (100 km/h, two cameras, lens blur on, no noise): the exact
    fast coverage against brute-force 16 x 16 samples per pixel. 16 x 16 samples miss
    up to ~1/32 of a pixel along an edge; averaged over 3 sub-periods that is under 1
    grey on nearly every pixel; blob centroids agree far below the 0.1 px scale of
    interest."""
    sc = scenario_mod.Scenario.paper().replace(camera__resolution_px=(360, 240), drive__source="straight", **AREA)
    lamps = LampMap.rows((-5.0, 5.0), 25.0, 7.0, 25.0, 2)  # 4 lamps 11-50 m ahead
    traj = build_world(sc).trajectory
    for cam in sc.rig_model():
        r = render.CameraRenderer(cam, model_of(sc, cam), lamps)
        fast = r.render(traj, 0.2, 1)
        ref = render.CameraRenderer(cam, model_of(sc, cam), lamps, reference=True).render(traj, 0.2, 1)
        diff = np.abs(fast.astype(int) - ref.astype(int))
        assert (diff <= 1).mean() >= 0.999, f"{cam.name}: {(diff > 1).sum()} pixels differ by more than 1"
        assert diff.max() <= 3  # a sliver one sampling misses and the other catches, at most
        hf = render.led_exposure_image(cam, traj, 0.2, lamps, r.model)
        hr = led_exposure_reference(cam, traj, 0.2, lamps, r.model)
        # total light: the samples' error only; 16 samples per pixel side quantise a
        # nearly horizontal edge (a face seen from below) by up to 1/32 px, ~1.5 % of a
        # face 2 rows tall (measured 0.8 %)
        assert hf.sum() == pytest.approx(hr.sum(), rel=0.02)
        assert hf.sum() > 0


def test_lens_blur_keeps_the_light_and_the_centre_of_a_sub_pixel_face():
    """A face smaller than a pixel, off the pixel centre: the blur keeps its total
    light and moves its light centroid to the face's position (the blur acts before
    the pixels integrate: a blur of the pixel grid would leave it on the pixel centre);
    with sigma 0.3 px the spread within 1 px of the pixel holds over 99.9 %."""
    sc = small(effects__psf_sigma_px=0.3, **AREA)
    cam = up_camera(sc)
    d = 200.0  # [m]: side 0.3 * 350 / 200 = 0.53 px
    u_off, v_off = 0.27, -0.18  # [px] off the centre of pixel (180, 120)
    centre = np.array([180.0 + u_off, 120.0 + v_off])  # [px]; the principal point is (179.5, 119.5)
    x, y = (centre - (179.5, 119.5)) * d / 350.0  # image right = +x, down = +y [m]
    lamps = LampMap([1], [[x, y, d]], 0.3, 4096.0)
    h = render.led_exposure_image(cam, ConstantTurn(), 0.0, lamps, model_of(sc))
    full = 4096.0 * sc.camera.exposure_s
    assert h.sum() == pytest.approx(0.525 ** 2 * full, rel=1e-9)  # (0.3 * 350 / 200)^2 px^2
    rows, cols = np.mgrid[0:240, 0:360]
    centroid = np.array([(h * cols).sum(), (h * rows).sum()]) / h.sum() - (180.0, 120.0)
    # light at U + N(0, sigma^2), U uniform over the face, integrated over pixels: its
    # centroid is E[round(U + N)] (the sensor's own sampling bias), 0.24 and -0.15 px here
    def expected(x):
        u = x + 0.525 * (np.arange(400) + 0.5) / 400 - 0.2625  # the face's extent [px]
        k = np.arange(-2, 3)[:, None]
        return float((k * (stats.norm.cdf((k + 0.5 - u) / 0.3) - stats.norm.cdf((k - 0.5 - u) / 0.3))).sum(axis=0).mean())

    # 4 x 4 cells spread a partly covered cell's light over it: measured 0.007 px
    np.testing.assert_allclose(centroid, [expected(u_off), expected(v_off)], atol=0.012)
    assert abs(centroid[0]) > 0.15  # the blur of the pixel grid would give 0
    assert h[119:122, 179:182].sum() > 0.999 * h.sum()


def test_lens_blur_against_a_fine_grid():
    """The 4 x 4-cell lens blur against 64 x 64 cells (the same exact coverage, finer):
    the light of a partly covered cell is taken as uniform over it, which blurs the
    face's edges by a further (1/4 px)^2 / 12 of variance: pixels within 3 % of the
    face's peak exposure (measured 2 %, falling 4x per halving of the cell), centroid
    within 0.001 px (measured 0.0002)."""
    sc = small(effects__psf_sigma_px=0.3, **AREA)
    cam = up_camera(sc)
    lamps = LampMap([1], [[0.011, 0.004, 60.0]], 0.3, 4096.0)  # 1.75 px square off the grid
    r = render.CameraRenderer(cam, model_of(sc), lamps)
    assert r.psf_cells == ex.PSF_SUPERSAMPLING == 4
    flat4, h4 = r.led_exposure(ConstantTurn(), 0.0)
    r.psf_cells, r.psf_k = 64, ex.psf_kernel(0.3, 64)
    flat64, h64 = r.led_exposure(ConstantTurn(), 0.0)
    a, b = np.zeros(240 * 360), np.zeros(240 * 360)
    a[flat4], b[flat64] = h4, h64
    assert 0.005 * b.max() < np.abs(a - b).max() < 0.03 * b.max()
    cols, rows = np.arange(240 * 360) % 360, np.arange(240 * 360) // 360
    ca = np.array([a @ cols, a @ rows]) / a.sum()
    cb = np.array([b @ cols, b @ rows]) / b.sum()
    assert np.abs(ca - cb).max() < 1e-3


# --- sensor noise ----------------------------------------------------------------

def _static_frames(sc, frames, lamps):
    cam = up_camera(sc)
    r = render.CameraRenderer(cam, model_of(sc), lamps)
    return [r.render(ConstantTurn(), 0.0, k).astype(float) for k in frames]


def test_sensor_noise_is_fresh_every_frame_and_reproducible():
    """A static scene: frames 3 and 4 have independent noise (correlation of the two
    noise fields ~0, |r| < 4 / sqrt(N): four standard errors of an independent pair),
    the same (seed, camera, frame) gives the same frame bit for bit, another seed other
    noise. Background 300 cd/m^2 (grey ~37) and a lamp whose interior is uniform, so
    the pixels of each region have one mean."""
    sc = small(effects__background_luminance_cd_m2=300.0, effects__full_well_e=2000.0)
    lamps = LampMap([1], [[0.0, 0.0, 3.0]], 0.3, 4096.0)  # a 35 px square
    a, b, a2 = _static_frames(sc, (3, 4, 3), lamps)
    assert np.array_equal(a, a2)
    (c,) = _static_frames(sc.replace(seed=2), (3,), lamps)
    assert (a != c).mean() > 0.5
    for region in (np.s_[:, :100], np.s_[110:130, 170:190]):  # background; lamp interior
        x, y = a[region].ravel(), b[region].ravel()
        assert x.std() > 0.5  # there is noise to correlate (grey steps of ~1)
        r = np.corrcoef(x, y)[0, 1]
        assert abs(r) < 4.0 / np.sqrt(x.size), r
    # the paper's noise, for contrast: frame 4 is frame 3's texture shifted
    paper = sc.replace(effects__noise="paper", effects__noise_fraction=0.1)
    pa, pb = _static_frames(paper, (3, 4), lamps)
    (bg3, _), (bg4, _) = (ex.noise_offsets(paper.seed, "up", k, 240, 360) for k in (3, 4))
    shifted = np.roll(pb, (bg4[0] - bg3[0], bg4[1] - bg3[1]), axis=(0, 1))
    bg = (pa < 50) & (shifted < 50)  # background in both (grey ~37; the lamp ~120)
    assert np.corrcoef(pa[bg], shifted[bg])[0, 1] > 0.99


def test_the_background_drawn_beside_the_lamps_is_the_sequential_frame():
    """``CameraRenderer.render`` draws the background noise on another thread while it
    computes the lamps; the frame is ``ExposureModel.frame``'s of the same exposure, bit
    for bit (the generator's draws in the same order: the background's key, then the LED
    pixels), every frame."""
    sc = small(effects__background_luminance_cd_m2=300.0)
    lamps = LampMap([1, 2], [[0.0, 0.0, 3.0], [0.4, 0.2, 3.5]], 0.3, 4096.0)
    r = render.CameraRenderer(up_camera(sc), model_of(sc), lamps)
    traj = ConstantTurn(speed_mps=5.0)
    for k in (0, 1, 7):
        flat, h = r.led_exposure(traj, 0.01 * k)
        assert len(flat) > 100
        assert np.array_equal(r.render(traj, 0.01 * k, k), r.model.frame("up", k, (r.H, r.W), flat, h))


def test_sensor_noise_has_the_shot_and_read_noise_of_its_charge():
    """Lamp interior at ISO 100 with a 2000 e- full well: 4096 cd/m^2 for 1/2000 s is
    2.048 / 10.9 of grey 255's exposure, 376 e- (+ 0.5 e- of background), shot noise
    19.4 e-, read noise 3 e-: the charge's relative std 5.2 %, grey std 118 * 0.052 / 2.2
    = 2.8 (plus 1/12 of rounding). Bounds: +-15 % (the std of a std from 1225 pixels
    is 2 %; the tone curve is linearised over +-3 sigma)."""
    sc = small(effects__full_well_e=2000.0)
    lamps = LampMap([1], [[0.0, 0.0, 3.0]], 0.3, 4096.0)
    (img,) = _static_frames(sc, (5,), lamps)
    m = model_of(sc)
    lam = (4096.0 + 1.0) * sc.camera.exposure_s * m.electrons_per_exposure
    assert lam == pytest.approx(376.0, rel=0.01)
    g = 118.0 * (4097.0 * sc.camera.exposure_s / 2.0) ** (1 / 2.2)
    expect = np.sqrt((g / 2.2 * np.sqrt(lam + 9.0) / lam) ** 2 + 1 / 12)
    interior = img[104:135, 164:195]  # fully covered pixels (the face spans 162-197)
    assert interior.mean() == pytest.approx(g, abs=0.5)
    assert 0.85 * expect < interior.std() < 1.15 * expect


def test_background_lut_is_the_exact_grey_distribution_within_its_quantisation():
    """The background's one-byte look-up against 2e6 exact draws (Poisson charge + read
    noise, clipped, tone curve): total-variation distance below (levels + 1) / 512 (the
    1/256 quantisation of each level's probability) plus 0.003 of Monte Carlo error."""
    m = ex.ExposureModel(noise="sensor")
    rng = np.random.default_rng(0)
    lam = m.background_exposure * m.electrons_per_exposure  # 4.6 e-
    exact = m.sensor_grey(rng.poisson(lam, 2_000_000) + rng.normal(0.0, m.read_noise_e, 2_000_000))
    p_exact = np.bincount(exact, minlength=256) / len(exact)
    p_lut = np.bincount(m.background_lut, minlength=256) / 256
    levels = int((p_exact > 1e-4).sum())
    assert 3 <= levels <= 12  # a few grey levels of night background
    assert 0.5 * np.abs(p_exact - p_lut).sum() < (levels + 1) / 512 + 0.003


def _splitmix64(key: int, i: int) -> int:
    """SplitMix64's word i after ``key`` in Python integers (Steele, Lea & Flood 2014)."""
    z = (key + (i + 1) * 0x9E3779B97F4A7C15) & (2**64 - 1)
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & (2**64 - 1)
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & (2**64 - 1)
    return z ^ (z >> 31)


def test_background_bytes_are_splitmix64_words():
    """Through an identity table the background's bytes are SplitMix64's words after the
    key, lowest byte first (the generator in Python integers, whose first word after key
    0 is the published 0xE220A8397B1DCDAF); 805 pixels end with 5 bytes of word 100."""
    from drive_sim.camera import background_noise

    assert _splitmix64(0, 0) == 0xE220A8397B1DCDAF
    identity = np.arange(65536, dtype=np.uint16)  # entry v: byte v & 255 low, v >> 8 high
    identity.setflags(write=False)
    key = 0x0123456789ABCDEF
    out = np.empty(805, np.uint8)
    background_noise.fill(out, identity, np.uint64(key))
    words = np.array([_splitmix64(key, i) for i in range(101)], dtype="<u8")
    assert np.array_equal(out, words.view(np.uint8)[:805])


def _background_frames(model, frames, camera="cam", shape=(480, 720)):
    empty = (np.zeros(0, np.int64), np.zeros(0))
    return [model.frame(camera, k, shape, *empty).astype(float) for k in frames]


@pytest.mark.parametrize("background_cd_m2, lam_e, grey, grey_std", [
    (1000.0, 91.77, 62.84, 3.14),  # shot noise 9.6 e- over read noise 3 e-
    (4000.0, 367.1, 118.0, 2.85),  # 19.2 e- over 3 e-: the relative noise halves for 4x the charge
])
def test_background_noise_is_shot_and_read_noise_of_its_charge(background_cd_m2, lam_e, grey, grey_std):
    """A frame without lamps, ISO 100, f/4, 1/2000 s, 2000 e- full well (183 e- per cd
    s/m^2): the charge is lam = L t c e-, its grey g = 118 (L t / 2)^(1 / 2.2) and,
    linearised, the grey std g / 2.2 * sqrt(lam + 3^2) / lam with 1/12 of rounding added.
    345,600 pixels: the mean within 0.5 grey (the tone curve's curvature over +-3 sigma
    lowers it by ~0.1), the std within 10 % (linearisation); the grey histogram is the
    background table's (one uniform byte per pixel: chi-square p > 1e-4)."""
    sc = small(effects__background_luminance_cd_m2=background_cd_m2, effects__full_well_e=2000.0)
    m = model_of(sc)
    assert m.background_exposure * m.electrons_per_exposure == pytest.approx(lam_e, rel=1e-3)
    (img,) = _background_frames(m, (5,))
    assert img.mean() == pytest.approx(grey, abs=0.5)
    assert 0.9 * grey_std < img.std() < 1.1 * grey_std
    levels = np.flatnonzero(np.bincount(m.background_lut, minlength=256))
    expected = np.bincount(m.background_lut, minlength=256)[levels] / 256 * img.size
    observed = np.bincount(img.astype(int).ravel(), minlength=256)[levels]
    assert observed.sum() == img.size
    assert stats.chisquare(observed, expected).pvalue > 1e-4


def test_background_noise_of_a_dark_frame_is_read_noise():
    """No light (L_bg = 0): the charge is N(0, 3 e-) read noise, clipped at 0, and grey 1
    starts at 0.002 e- (ISO 100, 2000 e- full well): half the pixels are black, and the
    lit half's greys are those of |N(0, 3)| (against 1e6 numpy draws of it: means within
    0.05 grey)."""
    sc = small(effects__background_luminance_cd_m2=0.0, effects__full_well_e=2000.0)
    m = model_of(sc)
    (img,) = _background_frames(m, (2,))
    assert (img == 0).mean() == pytest.approx(0.5, abs=1 / 256 + 4 * 0.5 / np.sqrt(img.size))
    draws = m.sensor_grey(np.abs(np.random.default_rng(0).normal(0.0, m.read_noise_e, 1_000_000)))
    assert img[img > 0].mean() == pytest.approx(draws.mean(), abs=0.05)


def test_background_noise_is_independent_between_pixels_frames_and_cameras():
    """Background at grey ~63 (std ~3): the correlation of frames 7 and 8, of cameras "a"
    and "b" at frame 7, and within frame 7 of pixels 1 to 8 columns apart (bytes of one
    64-bit word and of the next) and one row apart: |r| < 4 / sqrt(N) each (four standard
    errors of independent pixels). Frame 7 again: the same bit for bit."""
    m = model_of(small(effects__background_luminance_cd_m2=1000.0, effects__full_well_e=2000.0))
    a7, a8, a7_again = _background_frames(m, (7, 8, 7), "a")
    (b7,) = _background_frames(m, (7,), "b")
    assert np.array_equal(a7, a7_again)
    pairs = [(a7, a8), (a7, b7), (a7[1:], a7[:-1])] + [(a7[:, d:], a7[:, :-d]) for d in range(1, 9)]
    for x, y in pairs:
        r = np.corrcoef(x.ravel(), y.ravel())[0, 1]
        assert abs(r) < 4.0 / np.sqrt(x.size), r


# --- one exposure model per camera ---------------------------------------------------

def test_a_rig_of_two_different_cameras_renders_each_with_its_own_settings():
    """cam2 has a 50 mm lens at ISO 400 (its [[rig]] camera keys), cam1 the shared 35 mm
    at ISO 100; both look straight up at one lamp 5.3 m above (the paper's camera, no
    noise, so grey levels are the formula's): the lamp is 0.3 f / d wide in each and
    four times (two stops) brighter in cam2: 118 * (4 * 1.0245)^(1 / 2.2) = 224 grey."""
    sc = scenario_mod.from_dict({
        "camera": {"resolution_px": [360, 240], "exposure_s": 0.0005, "iso": 100.0},  # the paper's shutter
        "effects": {"coverage": "centre", "psf_sigma_px": 0.0, "noise": "paper", "noise_fraction": 0.0},
        "rig": [{"name": "cam1", "offset_m": [0.0, 0.0, 0.0], "pose_deg": [90.0, 0.0, 0.0]},
                {"name": "cam2", "offset_m": [0.0, 0.0, 0.0], "pose_deg": [90.0, 0.0, 0.0],
                 "camera": {"focal_length_mm": 50.0, "iso": 400.0}}],
        "positioning": {"ids": "truth"},
    })
    lamps = LampMap([1], [[0.0, 0.0, 5.3]], 0.3, 4096.0)
    images = render.RigRenderer(sc, lamps).render(ConstantTurn(), 0.0)
    for name, f_px, grey in (("cam1", 350.0, 119), ("cam2", 500.0, 224)):
        img = images[name]
        cols = np.flatnonzero((img > 50).any(axis=0))
        assert abs(len(cols) - 0.3 * f_px / 5.3) < 1.0  # 19.8 and 28.3 px
        assert img[119, 179] == grey


# --- acceptance: held-out checks against the independent projection ------------------

def test_static_lamp_detected_and_centred_from_15_to_150_m():
    """One lamp, 7 m high and 5 m to the side, straight ahead at 15-150 m of a static
    Table 1 camera (default physical camera): detected, and its centroid within 0.1 px
    of the projected face centre moved by the perspective offset (the area centroid of
    the projected quad; 0.27 px at 15 m, < 0.01 px beyond 40 m). Measured: <= 0.04 px."""
    sc = scenario_mod.Scenario.paper()
    cam = sc.rig_model().cameras[0]
    traj = ConstantTurn(speed_mps=0.0)
    T = traj.world_from_vehicle(np.array([0.0]))[0]
    for d in (15.0, 25.0, 50.0, 100.0, 150.0):
        lamps = LampMap([1], [[-5.03, d, 7.0]], 0.3, 4096.0)
        img = render.CameraRenderer.for_scenario(sc, cam, lamps).render(traj, 0.0, frame_index=int(d))
        blobs = detect_leds_fast(img).blobs
        assert len(blobs) == 1, d
        offset = perspective_offset_px(cam, T, lamps.corners_m()[0], lamps.positions_m[0])
        centre = cam.project_world(T, lamps.positions_m)[0] + offset
        err = np.hypot(*(np.array(blobs[0].pixel) - centre))
        assert err < 0.1, (d, err)
        if d == 15.0:
            assert 0.15 < np.hypot(*offset) < 0.4  # the offset is real where the face is near


def test_held_out_centroids_on_a_straight_table1_scene():
    """4 frames of the Table 1 drive (100 km/h, both cameras, 3600 x 2400): every lamp
    at least 6 px wide (within ~175 m) is detected, and the centroids of those lamps are
    within median 0.15 px, max 0.6 px of the independent rolling-shutter projection of
    their centres (measured: median 0.06, max 0.2). The paper's camera (pixel-centre
    coverage) on the same frames misses far lamps and its median is above 0.15 px
    (0.2): the check tells the two apart."""
    physical = scenario_mod.load(ROOT_TABLE1).replace(
        effects__coverage="area", effects__psf_sigma_px=0.3, effects__noise="sensor")
    res = check_centroids(physical, 4)
    wide = res.width_px >= 6.0
    assert wide.sum() >= 100 and res.distance_m[wide].max() > 170.0  # the scene reaches 175 m
    assert res.detected[wide].all()
    err = res.error_norm_px[wide]
    assert 0.01 < np.median(err) <= 0.15  # above 0.01: not the truth compared with itself
    assert err.max() <= 0.6
    paper = check_centroids(scenario_mod.load(ROOT_TABLE1), 4)
    wide = paper.width_px >= 6.0
    assert not paper.detected[wide].all()  # faces under a row tall vanish
    assert np.nanmedian(paper.error_norm_px[wide]) > 0.15
