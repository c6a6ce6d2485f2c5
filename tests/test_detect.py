"""LED detection (paper Algorithm 2) on synthetic frames with known answers.

Quads are drawn with exact area coverage (8 x 8 supersampling per pixel), so their
analytic centroid is the right answer to ~0.01 px. Run with ``-s`` for the figures.

Benchmark (not a test): ``.venv/bin/python tests/test_detect.py`` times both paths on
full-resolution 3600 x 2400 frames (synthetic quads and the fast renderer's frames).
"""

from __future__ import annotations

import numpy as np
import pytest

from positioning.detect import (
    RECOMMENDED_CENTROID,
    DetectOptions,
    default_kernel_px,
    detect_leds,
    detect_leds_fast,
    fit_kernel_px,
)

SS = 8  # supersampling per pixel side for exact-coverage drawing
LINEAR = 1.0  # ``draw`` makes frames linear in grey (no tone curve): centroids weight by grey


def draw(shape, quads, value=200.0, background=10.0, noise=1.0, rng=None, saturate=True):
    """Frame (H, W) uint8: ``background`` (scalar or (H, W) array) + area coverage of
    each quad (4 corners (u, v) [px], pixel-centre convention) times ``value``, plus
    Gaussian noise of std ``noise`` [grey]."""
    H, W = shape
    cover = np.zeros((H, W), np.float64)
    for q in quads:
        q = np.asarray(q, float)
        x0, y0 = int(np.floor(q[:, 0].min())) - 1, int(np.floor(q[:, 1].min())) - 1
        x1, y1 = int(np.ceil(q[:, 0].max())) + 2, int(np.ceil(q[:, 1].max())) + 2
        X0, Y0 = max(x0, 0), max(y0, 0)
        # sub-pixel centres; pixel i covers [i - 0.5, i + 0.5]
        sx = x0 - 0.5 + (np.arange((x1 - x0) * SS) + 0.5) / SS
        sy = y0 - 0.5 + (np.arange((y1 - y0) * SS) + 0.5) / SS
        gx, gy = np.meshgrid(sx, sy)
        inside = np.ones(gx.shape, bool)
        e1, e2 = q[1] - q[0], q[2] - q[1]
        sign = np.sign(e1[0] * e2[1] - e1[1] * e2[0])  # orientation of the convex quad
        for a, b in zip(q, np.roll(q, -1, axis=0)):  # inside = left of every edge (or right)
            inside &= sign * ((b[0] - a[0]) * (gy - a[1]) - (b[1] - a[1]) * (gx - a[0])) >= 0
        cov = inside.reshape(y1 - y0, SS, x1 - x0, SS).mean(axis=(1, 3))
        cov = cov[Y0 - y0 : min(y1, H) - y0, X0 - x0 : min(x1, W) - x0]
        cover[Y0 : Y0 + cov.shape[0], X0 : X0 + cov.shape[1]] += cov
    rng = np.random.default_rng(0) if rng is None else rng
    img = background + value * cover + rng.normal(0.0, noise, (H, W))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def centroid(q):
    """Area centroid (u, v) of a simple polygon (shoelace)."""
    q = np.asarray(q, float)
    x, y = q[:, 0], q[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = c.sum() / 2
    return np.array([((x + x1) * c).sum() / (6 * a), ((y + y1) * c).sum() / (6 * a)])


def lamp_quads(rng, n, shape, half_h=(1.5, 10.0), margin=40):
    """n perspective-like quads (trapezoids, wider than tall, 3-60 px wide) at random
    sub-pixel positions, not touching each other (on a grid of cells)."""
    H, W = shape
    cells = [(r, c) for r in range(margin, H - margin, 2 * margin) for c in range(margin, W - margin, 3 * margin)]
    pick = rng.choice(len(cells), size=n, replace=False)
    quads = []
    for k in pick:
        cy, cx = np.array(cells[k]) + rng.uniform(-3, 3, 2)
        h = rng.uniform(*half_h)
        a = rng.uniform(1.0, 3.0) * h
        top, bottom = a * rng.uniform(0.8, 1.0), a * rng.uniform(1.0, 1.2)
        quads.append([(cx - top, cy - h), (cx + top, cy - h * 1.05), (cx + bottom, cy + h), (cx - bottom, cy + h * 0.95)])
    return quads


def match(blobs, points, attr="centroid_weighted_px"):
    """For each point, the nearest blob's ``attr`` minus the point (N, 2) [px]."""
    c = np.array([getattr(b, attr) for b in blobs])
    return np.array([c[np.argmin(np.linalg.norm(c - p, axis=1))] - p for p in points])


def uneven(shape, level=25.0, amplitude=40.0):
    """A street-scene-like background: a ramp plus slow waves (sky glow, road) [grey]."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W]
    return level + amplitude * (0.5 * xx / W + 0.3 * np.sin(yy / 90.0) * np.cos(xx / 130.0))


SHAPE = (600, 900)
KERNEL = 75  # the full-resolution default; small test frames would get 19 px by default
AT_KERNEL = DetectOptions(kernel_px=KERNEL)  # the detectors' options with that window


def test_default_kernel():
    assert default_kernel_px((2400, 3600)) == 75
    assert default_kernel_px((480, 640)) == 15
    assert default_kernel_px((1080, 1920)) % 2 == 1


def test_centroid_of_drawn_quads():
    rng = np.random.default_rng(1)
    quads = lamp_quads(rng, 12, SHAPE)
    img = draw(SHAPE, quads, rng=rng)
    res = detect_leds(img, AT_KERNEL, LINEAR)
    assert len(res.blobs) == 12 and res.rejected == ()
    truth = [centroid(q) for q in quads]
    weighted = np.linalg.norm(match(res.blobs, truth), axis=1)
    binary = np.linalg.norm(match(res.blobs, truth, "centroid_px"), axis=1)
    print(f"\nweighted centroid error max {weighted.max():.3f} px, mean {weighted.mean():.3f}; "
          f"binary (paper) max {binary.max():.3f}, mean {binary.mean():.3f}")
    assert weighted.max() < 0.05


def test_weighted_centroid_is_the_better_one():
    """Over many small quads (3-20 px, 1 px noise) the weighted centroid beats the
    paper's mean pixel coordinate: the mean of a thresholded shape moves by whole
    pixels as edge pixels cross the threshold."""
    rng = np.random.default_rng(2)
    errs_w, errs_b = [], []
    for _ in range(4):
        quads = lamp_quads(rng, 12, SHAPE, half_h=(1.5, 4.0))
        res = detect_leds(draw(SHAPE, quads, rng=rng), AT_KERNEL, LINEAR)
        truth = [centroid(q) for q in quads]
        errs_w += list(np.linalg.norm(match(res.blobs, truth), axis=1))
        errs_b += list(np.linalg.norm(match(res.blobs, truth, "centroid_px"), axis=1))
    rms_w, rms_b = np.sqrt(np.mean(np.square(errs_w))), np.sqrt(np.mean(np.square(errs_b)))
    print(f"\nsmall quads: weighted RMS {rms_w:.3f} px, binary RMS {rms_b:.3f} px")
    assert rms_w < 0.5 * rms_b
    assert RECOMMENDED_CENTROID == "centroid_weighted_px"
    b = res.blobs[0]
    assert b.pixel == b.centroid_weighted_px


def test_blob_fields():
    rect = [(100.0 - 0.5, 50.0 - 0.5), (130.0 - 0.5, 50.0 - 0.5), (130.0 - 0.5, 60.0 - 0.5), (100.0 - 0.5, 60.0 - 0.5)]
    img = draw(SHAPE, [rect], value=200.0, noise=0.0)  # covers columns 100..129, rows 50..59
    (b,) = detect_leds(img, AT_KERNEL, LINEAR).blobs
    assert b.rows == (50, 59) and b.cols == (100, 129) and b.pixel_count == 300
    assert np.allclose(b.centroid_px, (114.5, 54.5)) and np.allclose(b.centroid_weighted_px, (114.5, 54.5))
    assert b.peak == 210
    assert b.row_profile.shape == (10,) and np.allclose(b.row_profile, 200.0, atol=1.0)


def test_row_profile_shows_stripes():
    """A lamp blinking during readout: alternate bright and dimmer rows (still above
    threshold) appear in the row profile."""
    bg = np.full(SHAPE, 10.0)
    img = draw(SHAPE, [], background=bg, noise=0.5)
    img[200:240, 300:340] = np.where((np.arange(40) // 4) % 2 == 0, 230, 120)[:, None]
    (b,) = detect_leds(img, AT_KERNEL, LINEAR).blobs
    on = b.row_profile[(np.arange(40) // 4) % 2 == 0]
    off = b.row_profile[(np.arange(40) // 4) % 2 == 1]
    assert np.all(on > 200) and np.all((off > 90) & (off < 130))


def test_saturated_lamp():
    """Clipping flattens partly covered edge pixels (40 % of 600 grey is already 240):
    a centroid of a saturated lamp is biased by up to a fraction of an edge pixel
    unless its edges are symmetric. Measured here: weighted 0.09 px, binary 0.05 px."""
    symmetric = [(200.3, 100.2), (240.7, 100.2), (240.7, 112.8), (200.3, 112.8)]
    asymmetric = [(300.3, 300.2), (340.7, 300.2), (340.7, 312.9), (300.3, 312.9)]
    img = draw(SHAPE, [symmetric, asymmetric], value=600.0)  # clipped at 255
    res = detect_leds(img, AT_KERNEL, LINEAR)
    assert [b.peak for b in res.blobs] == [255, 255]
    assert np.linalg.norm(match(res.blobs, [centroid(symmetric)])) < 0.05
    for attr in ("centroid_weighted_px", "centroid_px"):
        assert np.linalg.norm(match(res.blobs, [centroid(asymmetric)], attr)) < 0.15


def test_edge_and_small_blobs_rejected():
    quads = [
        [(-5.0, 100.0), (12.0, 100.0), (12.0, 108.0), (-5.0, 108.0)],  # cut by the left edge
        [(400.0, 594.0), (420.0, 594.0), (420.0, 605.0), (400.0, 605.0)],  # cut by the bottom
        [(299.5, 299.5), (301.5, 299.5), (301.5, 300.5), (299.5, 300.5)],  # 2 x 1 px: fewer than 4 px
        [(500.0, 200.0), (520.0, 200.0), (520.0, 210.0), (500.0, 210.0)],  # a good one
    ]
    img = draw(SHAPE, quads, noise=0.5)
    for detect in (detect_leds, detect_leds_fast):
        res = detect(img, AT_KERNEL)
        assert len(res.blobs) == 1 and abs(res.blobs[0].centroid_weighted_px[0] - 510.0) < 0.05
        reasons = sorted(r for r, _ in res.rejected)
        assert reasons == ["edge", "edge", "small"]
        (small_bbox,) = [bb for r, bb in res.rejected if r == "small"]
        assert small_bbox[0][0] >= 299 and small_bbox[1][1] <= 302
        assert ((100, 108), (0, 12)) in [bb for r, bb in res.rejected if r == "edge"]


@pytest.mark.parametrize("noise, background", [(0.0, 0.0), (2.0, 8.0), (3.0, None)])
def test_frame_without_leds_gives_nothing(noise, background):
    bg = uneven(SHAPE) if background is None else background
    img = draw(SHAPE, [], background=bg, noise=noise, rng=np.random.default_rng(4))
    for detect in (detect_leds, detect_leds_fast):
        res = detect(img, AT_KERNEL)
        assert res.blobs == () and res.rejected == ()


def test_noisy_uneven_background_only_the_leds():
    rng = np.random.default_rng(5)
    quads = lamp_quads(rng, 10, SHAPE)
    img = draw(SHAPE, quads, value=150.0, background=uneven(SHAPE), noise=3.0, rng=rng)
    for detect in (detect_leds, detect_leds_fast):
        res = detect(img, AT_KERNEL)
        assert len(res.blobs) == 10 and res.rejected == ()
        err = np.linalg.norm(match(res.blobs, [centroid(q) for q in quads]), axis=1)
        assert err.max() < 0.1  # 3 grey noise on a 150 grey lamp, and a curved background


@pytest.mark.parametrize("factor", [1, 2, 8])
def test_fast_path_factors_and_odd_sizes(factor):
    shape = (601, 899)  # not a multiple of the factor
    rng = np.random.default_rng(8)
    quads = lamp_quads(rng, 8, shape)
    img = draw(shape, quads, value=150.0, background=uneven(shape), noise=2.0, rng=rng)
    full, fast = detect_leds(img, AT_KERNEL, LINEAR), detect_leds_fast(img, DetectOptions(kernel_px=KERNEL, factor=factor), LINEAR)
    assert len(fast.blobs) == len(full.blobs) == 8
    d = match(fast.blobs, [b.centroid_weighted_px for b in full.blobs])
    assert np.abs(d).max() < 0.05


def test_lamp_wider_than_the_kernel_needs_a_larger_kernel():
    """The opening keeps what contains a whole k x k square: a 60 x 20 px lamp is fine
    with k = 21, a 40 x 40 px one is opened away (and missed) unless k > 40."""
    wide = [(100.0, 100.0), (160.0, 100.0), (160.0, 120.0), (100.0, 120.0)]
    big = [(400.0, 300.0), (440.0, 300.0), (440.0, 340.0), (400.0, 340.0)]
    img = draw(SHAPE, [wide, big], noise=0.5)
    assert len(detect_leds(img, DetectOptions(kernel_px=21)).blobs) == 1
    assert len(detect_leds(img, DetectOptions(kernel_px=45)).blobs) == 2


def test_blooming_disc_wider_than_the_default_kernel_is_one_blob():
    """A saturated blooming disc 240 px across with a Gaussian halo (what the renderer's
    level-8 blooming makes of a 30 px lamp) at a 1/32-side default window of 75 px: fixed,
    the opening cuts it into rim fragments whose centroids are off the lamp; fitted to
    the frame (``fit_kernel_px``), it is one blob centred on the lamp, in both detectors."""
    H, W = 2400, 3600
    yy, xx = np.mgrid[0:H, 0:W]
    cu, cv = 1800.3, 1200.7
    r = np.hypot(xx - cu, yy - cv)
    img = np.clip(5.0 + 400.0 * np.exp(-0.5 * (np.maximum(r - 90.0, 0.0) / 20.0) ** 2), 0, 255).astype(np.uint8)
    k0 = default_kernel_px(img.shape)
    fixed = detect_leds(img, DetectOptions(kernel_px=k0))
    assert len(fixed.blobs) != 1 or np.hypot(*np.subtract(fixed.blobs[0].pixel, (cu, cv))) > 1.0
    k = fit_kernel_px(img, k0)
    assert k > 1.0 * 2 * 90 and k % 2 == 1  # wider than the saturated disc (its smaller side)
    for found in (detect_leds(img), detect_leds_fast(img)):
        assert found.kernel_px == k and len(found.blobs) == 1
        # symmetric disc: its weighted centroid is its centre (area coverage of the drawing: < 0.05 px)
        assert np.hypot(*np.subtract(found.blobs[0].pixel, (cu, cv))) < 0.05


def test_fit_kernel_leaves_lamps_that_fit_alone():
    img = draw(SHAPE, [[(100.0, 100.0), (160.0, 100.0), (160.0, 120.0), (100.0, 120.0)]], noise=0.5)
    assert fit_kernel_px(img, 45) == 45  # a 60 x 20 px lamp fits a 45 px window (smaller side 20)
    assert fit_kernel_px(np.zeros((64, 64), np.uint8), 15) == 15  # nothing bright: unchanged


def test_fast_path_equals_algorithm_2_full_frame():
    shape = (2400, 3600)
    rng = np.random.default_rng(6)
    quads = lamp_quads(rng, 25, shape, half_h=(1.5, 10.0), margin=60)
    img = draw(shape, quads, value=180.0, background=uneven(shape), noise=2.0, rng=rng)
    full, fast = detect_leds(img), detect_leds_fast(img)
    assert len(full.blobs) == len(fast.blobs) == 25
    points = [b.centroid_weighted_px for b in full.blobs]
    d_w = np.linalg.norm(match(fast.blobs, points), axis=1)
    d_b = np.linalg.norm(match(fast.blobs, [b.centroid_px for b in full.blobs], "centroid_px"), axis=1)
    print(f"\nfast - full: weighted max {d_w.max():.4f} px, binary max {d_b.max():.4f} px "
          f"(thresholds {full.threshold:.1f} / {fast.threshold:.1f})")
    assert fast.threshold == pytest.approx(full.threshold)
    assert d_w.max() < 0.05 and d_b.max() < 0.05


def test_fast_path_on_rendered_frames():
    """The fast renderer's frames (Table 1, 100 km/h): both paths agree, and each blob
    sits on a lamp's rolling-shutter projected centre."""
    from drive_sim.world import scenario as scenario_mod
    from drive_sim.camera.render import render_camera, visible_truth
    from drive_sim.world.trajectory import ConstantTurn

    sc = scenario_mod.Scenario.paper()
    traj = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)
    cam = sc.rig_model().cameras[0]
    img = render_camera(sc, cam, traj, 0.5)
    full, fast = detect_leds(img), detect_leds_fast(img)
    assert len(full.blobs) == len(fast.blobs) >= 5
    for attr in ("centroid_weighted_px", "centroid_px"):
        d = match(fast.blobs, [getattr(b, attr) for b in full.blobs], attr)
        assert np.abs(d).max() < 0.05
    centres = np.array([lt.centre_px for lt in visible_truth(sc, cam, traj, 0.5)])
    for b in full.blobs:
        if b.pixel_count >= 20:
            assert np.min(np.linalg.norm(centres - b.pixel, axis=1)) < 1.0


def _same_detection(full, fast):
    """Largest |difference| of the two centroids over matched blobs [px]; asserts the
    two results have the same threshold, blobs (by bbox) and rejections."""
    assert fast.threshold == full.threshold
    assert sorted(full.rejected) == sorted(fast.rejected)
    a = {b.bbox: b for b in full.blobs}
    f = {b.bbox: b for b in fast.blobs}
    assert a.keys() == f.keys() and len(f) == len(fast.blobs)
    diffs = {"centroid_px": 0.0, "centroid_weighted_px": 0.0}
    for bb, b in a.items():
        assert (f[bb].pixel_count, f[bb].peak) == (b.pixel_count, b.peak)
        assert np.array_equal(f[bb].row_profile, b.row_profile)
        for attr in diffs:
            diffs[attr] = max(diffs[attr], float(np.abs(np.subtract(getattr(f[bb], attr), getattr(b, attr))).max()))
    return diffs


def test_fast_path_is_exactly_algorithm_2_on_random_frames():
    """Seeded random frames, both branches of the fast path (flat background: the
    certified histogram; noise or uneven background: the whole-frame no_bg): same
    threshold, blobs and both centroids as Algorithm 2 (to 1e-9 px)."""
    from drive_sim.world import scenario as scenario_mod
    from drive_sim.camera.render import render_camera
    from drive_sim.world.trajectory import ConstantTurn

    rng = np.random.default_rng(11)
    frames = []
    shape = (600, 900)
    flat = np.full(shape, 10.0)
    for i in range(24):
        quads = lamp_quads(rng, int(rng.integers(1, 16)), shape, half_h=(1.5, 10.0))
        value = float(rng.uniform(30.0, 230.0))
        kind = i % 4
        if kind == 0:  # flat background, 10 % exposure noise on the lamps only
            img = draw(shape, quads, value=value, background=flat, noise=0.0)
            gain = 1.0 + rng.uniform(0.0, 0.1, shape)
            img = np.clip(np.round(10.0 + (img.astype(float) - 10.0) * gain), 0, 255).astype(np.uint8)
        elif kind == 1:  # uneven background, no noise
            img = draw(shape, quads, value=value, background=uneven(shape), noise=0.0, rng=rng)
        elif kind == 2:  # uneven background, noise
            img = draw(shape, quads, value=value, background=uneven(shape), noise=float(rng.uniform(0.5, 5.0)), rng=rng)
        else:  # flat background, noise, two lamps almost touching
            q = quads[0]
            quads.append([(u + 9.0, v + 1.0) for u, v in q])
            img = draw(shape, quads, value=value, background=20.0, noise=float(rng.uniform(0.0, 3.0)), rng=rng)
        # both threshold rules (the noise floor, the paper's Otsu)
        frames.append((img, {"kernel_px": KERNEL, "threshold_rule": ("noise", "otsu")[i % 2]}))
    odd = draw((601, 899), lamp_quads(rng, 6, (601, 899)), background=10.0, noise=0.0)
    frames.append((odd, {"kernel_px": KERNEL}))
    sc = scenario_mod.Scenario.paper()
    traj = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)
    cams = sc.rig_model().cameras
    for t, cam in ((0.1, cams[0]), (0.9, cams[1])):
        frames.append((render_camera(sc, cam, traj, t), {}))
    worst = {"centroid_px": 0.0, "centroid_weighted_px": 0.0}
    blobs = 0
    for img, kw in frames:
        full = detect_leds(img, DetectOptions(**kw))
        for factor in (4, 2):
            fast = detect_leds_fast(img, DetectOptions(factor=factor, **kw))
            d = _same_detection(full, fast)
            worst = {a: max(worst[a], d[a]) for a in worst}
        blobs += len(full.blobs)
    print(f"\n{len(frames)} frames, {blobs} blobs: fast - Algorithm 2 max |d| "
          f"centroid_px {worst['centroid_px']:.2e} px, weighted {worst['centroid_weighted_px']:.2e} px")
    assert blobs > 100
    assert worst["centroid_px"] <= 1e-9 and worst["centroid_weighted_px"] <= 1e-9


def test_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        detect_leds(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError, match="factor"):
        DetectOptions(factor=3)


def _benchmark(repeats: int = 10) -> None:
    """Wall (median, best) and CPU time per 3600 x 2400 frame, both paths. On a loaded
    machine the wall time includes waiting for a core; the CPU time does not."""
    import time

    from drive_sim.world import scenario as scenario_mod
    from drive_sim.camera.render import render_camera
    from drive_sim.world.trajectory import ConstantTurn

    rng = np.random.default_rng(7)
    shape = (2400, 3600)
    quads = lamp_quads(rng, 20, shape, margin=60)
    frames = {"synthetic 20 quads, uneven bg": draw(shape, quads, value=180.0, background=uneven(shape), noise=2.0, rng=rng)}
    sc = scenario_mod.Scenario.paper()
    traj = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)
    for cam in sc.rig_model():
        frames[f"rendered {cam.name} t=0.5 s"] = render_camera(sc, cam, traj, 0.5)
    for name, img in frames.items():
        for detect in (detect_leds, detect_leds_fast):
            detect(img)
            ts, cpu = [], []
            for _ in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                res = detect(img)
                ts.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            print(f"{name:32s} {detect.__name__:17s} wall median {np.median(ts) * 1e3:6.1f} ms, "
                  f"best {np.min(ts) * 1e3:6.1f} ms; CPU median {np.median(cpu) * 1e3:6.1f} ms; {len(res.blobs)} blobs")


if __name__ == "__main__":
    _benchmark()


def test_thin_dim_lamp_is_a_blob_beside_a_bright_one():
    """A far lamp as area coverage shows it: a face 0.4 rows tall and 8 px wide, one or
    two rows of grey ~40 above a noisy night background, beside a near saturated lamp.
    The noise floor (the default threshold) keeps it as a blob of at least
    MIN_BLOB_PIXELS pixels in at most 2 rows; Otsu's threshold, pulled up by the bright
    lamp, loses it (why the default is the floor)."""
    from positioning.detect import MIN_BLOB_PIXELS

    near = [(100.3, 100.2), (160.7, 100.2), (160.7, 130.8), (100.3, 130.8)]
    thin = [(300.2, 250.3), (308.4, 250.3), (308.4, 250.7), (300.2, 250.7)]  # 0.4 px tall, within row 250
    img = draw(SHAPE, [near], value=400.0, background=3.0, noise=1.0)
    img = np.maximum(img, draw(SHAPE, [thin], value=100.0, background=3.0, noise=0.0))
    blobs = detect_leds(img, AT_KERNEL, LINEAR).blobs
    (b,) = [x for x in blobs if x.cols[0] > 250]
    assert b.pixel_count >= MIN_BLOB_PIXELS and b.rows[1] - b.rows[0] <= 1
    assert abs(b.pixel[0] - 304.3) < 0.2 and abs(b.pixel[1] - 250.5) < 0.3  # grey-weighted, as drawn
    otsu = detect_leds(img, DetectOptions(kernel_px=KERNEL, threshold_rule="otsu"), LINEAR).blobs
    assert len(otsu) == 1 and otsu[0].cols[0] < 250


def _random_frames(rng):
    """The seeded random frames of the exactness test: flat and uneven backgrounds,
    with and without noise, near-touching lamps (noise rule only)."""
    frames = []
    shape = (600, 900)
    for i in range(16):
        quads = lamp_quads(rng, int(rng.integers(1, 16)), shape, half_h=(1.5, 10.0))
        value = float(rng.uniform(30.0, 230.0))
        kind = i % 4
        if kind == 0:
            img = draw(shape, quads, value=value, background=10.0, noise=0.0)
        elif kind == 1:
            img = draw(shape, quads, value=value, background=uneven(shape), noise=0.0, rng=rng)
        elif kind == 2:
            img = draw(shape, quads, value=value, background=uneven(shape), noise=float(rng.uniform(0.5, 5.0)), rng=rng)
        else:
            quads.append([(u + 9.0, v + 1.0) for u, v in quads[0]])
            img = draw(shape, quads, value=value, background=20.0, noise=float(rng.uniform(0.0, 3.0)), rng=rng)
        frames.append(img)
    return frames


def test_sampled_detector_is_algorithm_2_where_its_noise_floor_is():
    """``detect_sampled`` (the receiver's real-time path) on the random frames: wherever
    its sampled noise floor equals the whole frame's (every frame here), the same
    threshold, blobs, rejections and centroids as Algorithm 2 (to 1e-9 px)."""
    from positioning.detect import detect_sampled

    worst, blobs = 0.0, 0
    for img in _random_frames(np.random.default_rng(12)):
        full = detect_leds(img, AT_KERNEL)
        fast = detect_sampled(img, AT_KERNEL)
        d = _same_detection(full, fast)
        worst = max(worst, *d.values())
        blobs += len(full.blobs)
    assert blobs > 60
    assert worst <= 1e-9


def test_sampled_detector_on_the_physical_camera():
    """The default camera (shot and read noise at ISO 2400, a one-row exposure, area
    coverage, blur) at full resolution, both cameras: the sampled noise floor is the
    whole frame's, and so is every blob to the bit; no erosion was computed for a lamp
    whose surroundings hold the frame's minimum densely (``_flat_opening``)."""
    from pathlib import Path

    from drive_sim.camera import render
    from drive_sim.world import vlc
    from drive_sim.world import scenario as scenario_mod
    from drive_sim.world.road import build_world
    from positioning.detect import detect_sampled

    sc = scenario_mod.load(Path(__file__).resolve().parents[1] / "scenarios" / "default.toml").replace(
        drive__source="straight", drive__lane_changes=(), drive__duration_s=None, drive__frames=2)
    lamps = sc.lamp_map()
    images = render.RigRenderer(sc, lamps).render(build_world(sc).trajectory, 0.1, frame_index=1,
                                                  waveforms=vlc.waveforms(sc.vlc, lamps, sc.seed, 10.0))
    blobs = 0
    for img in images.values():
        full = detect_leds(img)
        d = _same_detection(full, detect_sampled(img, DetectOptions()))
        assert max(d.values()) <= 1e-9
        blobs += len(full.blobs)
    assert blobs >= 20  # the case is real: the lamps of both cameras (12 and 16 measured)


def test_flat_map_certifies_a_flat_opening_only_where_it_is():
    """``FlatMap`` says a window's opening is the frame's minimum only where it is: on a
    noisy sky holding its minimum densely it does, and cv2's opening agrees; around a
    glow without a pixel at the minimum wider than the window it does not."""
    import cv2

    from positioning.detect import FlatMap

    rng = np.random.default_rng(3)
    k = 75
    sky = rng.integers(0, 9, (600, 640)).astype(np.uint8)  # the minimum 0 in ~1/9 of the pixels
    sky[300:310, 300:320] = 200  # a lamp
    sky[60:240, 60:260] = np.maximum(sky[60:240, 60:260], 3)  # a glow: no minimum over 180 x 200 px
    flat = FlatMap(sky, k)
    opened = cv2.morphologyEx(sky, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    assert flat.minimum == 0
    assert flat.holds(300 - k, 310 + k, 300 - k, 320 + k) and np.all(opened[299:311, 299:321] == 0)
    assert not flat.holds(40, 300, 40, 300)  # the glow's window
    assert opened[100:200, 100:220].min() == 3  # the case is real: the opening there is not the minimum
    # built on a window (the tracked mode's regions), in frame coordinates: the same answers
    local = FlatMap(sky[200:420, 210:410], k, origin=(200, 210))
    assert local.minimum == 0 and local.holds(300 - k, 310 + k, 300 - k, 320 + k)
    assert not local.holds(40, 300, 40, 300) and not FlatMap(sky[20:320, 20:320], k, origin=(20, 20)).holds(40, 300, 40, 300)


def test_tracked_mode_measures_the_predicted_lamps_as_the_whole_frame_does():
    """``detect_tracked`` around where the lamps are (here: each full-frame blob's box
    grown by 20 px) finds exactly those blobs, to the bit; a region that cuts a lamp
    makes it ask for the whole frame (None), never a truncated blob."""
    from positioning.detect import detect_sampled, detect_tracked

    rng = np.random.default_rng(5)
    quads = lamp_quads(rng, 9, SHAPE, half_h=(2.0, 8.0))
    img = draw(SHAPE, quads, value=150.0, background=3.0, noise=2.0, rng=rng)
    o = AT_KERNEL
    full = detect_sampled(img, o)
    assert len(full.blobs) == 9
    regions = [(b.rows[0] - 20, b.rows[1] + 21, b.cols[0] - 20, b.cols[1] + 21) for b in full.blobs[:5]]
    tracked = detect_tracked(img, regions, full, o)
    a = {b.bbox: b for b in full.blobs}
    assert len(tracked.blobs) == 5 and all(b.bbox in a for b in tracked.blobs)
    for b in tracked.blobs:
        assert b.centroid_weighted_px == a[b.bbox].centroid_weighted_px and b.pixel_count == a[b.bbox].pixel_count
    b = full.blobs[0]
    cut = [(b.rows[0] - 20, b.rows[1] + 21, b.cols[0] - 20, (b.cols[0] + b.cols[1]) // 2)]
    assert detect_tracked(img, cut, full, o) is None
    # a tight region (a few px around the lamp, inside one 16 px cell of its edge) is
    # answered: only a candidate pixel on its outer rows or columns asks for the whole frame
    tight = detect_tracked(img, [(b.rows[0] - 4, b.rows[1] + 5, b.cols[0] - 4, b.cols[1] + 5)], full, o)
    assert tight is not None and [x.pixel_count for x in tight.blobs] == [b.pixel_count]
    assert np.allclose(tight.blobs[0].centroid_weighted_px, b.centroid_weighted_px, rtol=0, atol=1e-9)


def test_tracked_mode_in_the_receiver_keeps_the_fixes():
    """The receiver's tracked mode (``[positioning.detect] full_every = 5``: the whole
    frame every 5th frame, between them only around the lamps the tracker predicts) on
    40 frames of the default drive: the same rig fixes (to 1e-6 m) as whole frames."""
    from pathlib import Path

    from drive_sim.run import loop
    from drive_sim.world import scenario as scenario_mod

    base = scenario_mod.load(Path(__file__).resolve().parents[1] / "scenarios" / "default.toml").replace(
        drive__source="straight", drive__lane_changes=(), drive__duration_s=None, drive__frames=40)
    fixes = {}
    for every in (1, 5):
        d = loop.Drive(base.replace(positioning__detect__full_every=every))
        fixes[every] = [d.step(k).fixes.get("rig") for k in range(40)]
    n = 0
    for a, b in zip(fixes[1], fixes[5]):
        assert a.ok == b.ok
        if a.ok:
            assert np.allclose(a.position_m, b.position_m, atol=1e-6)
            n += 1
    assert n >= 35


def test_fitted_kernel_is_fit_kernel_px():
    """``detect_sampled``'s kernel from the cell maxima equals ``fit_kernel_px``'s, on the
    random frames and on frames whose bright blob widens the window (a lamp overhead)."""
    from positioning.detect import CLUSTER_CELL_PX, _cell_max, _fitted_kernel

    frames = _random_frames(np.random.default_rng(13))
    for side in (30, 70, 140):
        img = np.full(SHAPE, 5, np.uint8)
        img[200:200 + side, 300:300 + int(1.5 * side)] = 250
        frames.append(img)
    widened = 0
    for img in frames:
        want = fit_kernel_px(img, default_kernel_px(img.shape))
        assert _fitted_kernel(img, _cell_max(img, CLUSTER_CELL_PX), 12.0) == want
        widened += want != default_kernel_px(img.shape)
    assert widened >= 1  # the case is real: a blob wide enough to widen the window


def test_frame_pass_is_the_cells_it_replaces():
    """``_frame_pass`` (the sampled detector's one compiled pass over the frame) gives
    each 16 px cell's maximum as ``_cell_max``, each whole 8 px cell's minimum as
    ``FlatMap`` computes it, the frame's minimum and ``fit_kernel_px``'s sample range, on
    frames of sizes that are and are not multiples of the cells."""
    import cv2

    from positioning.detect import CLUSTER_CELL_PX, FlatMap, _cell_max, _frame_pass

    rng = np.random.default_rng(21)
    for shape in ((600, 640), (601, 645), (37, 59), (8, 16), (2400, 3600)):
        img = rng.integers(3, 60, shape).astype(np.uint8)
        img[rng.integers(0, shape[0]), rng.integers(0, shape[1])] = 2  # the minimum in one pixel
        img[rng.integers(0, shape[0]), rng.integers(0, shape[1])] = 250
        H, W = shape
        strips = [(r, r + 3, W // 4, W - W // 4) for r in (0, H // 2, H - 3)] if H >= 9 else None
        cmax, cmin, minimum, (lo, hi), shist = _frame_pass(img, strips)
        if strips:  # each strip's histogram
            for h, (r0, r1, c0, c1) in zip(shist, strips):
                assert np.array_equal(h, np.bincount(img[r0:r1, c0:c1].ravel(), minlength=256))
        rows = img[: H // 8 * 8, : W // 8 * 8].reshape(H // 8, 8, W // 8 * 8).min(axis=1)
        cells = cv2.erode(rows, np.ones((1, 8), np.uint8), anchor=(0, 0))[:, ::8] if W >= 8 and H >= 8 else rows
        assert np.array_equal(cmax, _cell_max(img, CLUSTER_CELL_PX))
        assert np.array_equal(cmin, cells.reshape(cmin.shape))
        assert minimum == int(img.min()) == 2
        assert (lo, hi) == (int(img[::4, ::4].min()), int(img[::4, ::4].max()))
        if min(shape) >= 75:
            a, b = FlatMap(img, 75), FlatMap(None, 75, cmin, minimum, shape)
            assert a.minimum == b.minimum and np.array_equal(a.count, b.count)


def test_compiled_measure_is_the_numpy_one(monkeypatch):
    """Step 5's compiled arithmetic (``COMPILED_MEASURE``) gives every blob's centroids,
    counts, boxes, row profile and peak to the bit as the numpy code does, on the random
    frames (touching components, fringes, saturation) and with a non-unit gamma."""
    import positioning.detect as det

    frames = _random_frames(np.random.default_rng(14))
    for gamma in (1.0, 2.2):
        for img in frames:
            for detector in (detect_leds, det.detect_sampled):
                a = detector(img, AT_KERNEL, gamma)
                monkeypatch.setattr(det, "COMPILED_MEASURE", False)
                b = detector(img, AT_KERNEL, gamma)
                monkeypatch.setattr(det, "COMPILED_MEASURE", True)
                assert a.rejected == b.rejected and len(a.blobs) == len(b.blobs)
                for x, y in zip(a.blobs, b.blobs):
                    assert (x.centroid_px, x.centroid_weighted_px, x.pixel_count, x.rows, x.cols, x.peak) == \
                        (y.centroid_px, y.centroid_weighted_px, y.pixel_count, y.rows, y.cols, y.peak)
                    assert x.row_profile.tobytes() == y.row_profile.tobytes()


def test_region_pass_is_the_cells_it_replaces():
    """``_region_pass_nb`` (the tracked mode's one pass per region) gives the window's
    minimum and 8 px cells' minima as ``FlatMap`` on that window computes them, and the
    region's 16 px cells' maxima as ``_cell_max`` of the region, windows clipped or not."""
    from positioning.detect import FlatMap, _cell_max, _region_pass_nb

    rng = np.random.default_rng(22)
    img = rng.integers(4, 60, (400, 500)).astype(np.uint8)
    img[rng.integers(0, 400, 30), rng.integers(0, 500, 30)] = 2
    for r0, r1, c0, c1 in ((100, 163, 200, 277), (0, 50, 0, 41), (350, 400, 460, 500), (150, 151, 150, 170)):
        k = 75
        Y0, Y1, X0, X1 = max(0, r0 - k), min(400, r1 + k), max(0, c0 - k), min(500, c1 + k)
        cmin = np.empty(((Y1 - Y0) // 8, (X1 - X0) // 8), np.uint8)
        cmax = np.empty((-(-(r1 - r0) // 16), -(-(c1 - c0) // 16)), np.uint8)
        lo = _region_pass_nb(img, Y0, Y1, X0, X1, r0, r1, c0, c1, cmin, cmax)
        a = FlatMap(img[Y0:Y1, X0:X1], k, origin=(Y0, X0))
        b = FlatMap(None, k, cmin, lo, (Y1 - Y0, X1 - X0), origin=(Y0, X0))
        assert lo == a.minimum == int(img[Y0:Y1, X0:X1].min())
        assert (a.count is None and b.count is None) or np.array_equal(a.count, b.count)
        assert np.array_equal(cmax, _cell_max(np.ascontiguousarray(img[r0:r1, c0:c1]), 16))


def test_compiled_labelling_is_opencvs_with_stats():
    """``_label8_nb`` (the detector's one 8-connected labelling: the cores' windows, the
    cell groups, the kernel's fit) gives cv2.connectedComponentsWithStats's labels, in its
    numbering, and its boxes and areas, on grids from sparse to nearly full, odd sizes."""
    import cv2

    from positioning.detect import _label8_nb

    rng = np.random.default_rng(23)
    for density in (0.001, 0.05, 0.3, 0.6, 0.9):
        for shape in ((150, 225), (7, 3), (1, 40), (33, 1), (61, 59)):
            binary = rng.random(shape) < density
            labels, n, lo_x, lo_y, hi_x, hi_y, area = _label8_nb(binary)
            n2, labels2, stats, _ = cv2.connectedComponentsWithStats(binary.view(np.uint8), connectivity=8)
            assert n + 1 == n2 and np.array_equal(labels, labels2)
            got = np.stack([lo_x, lo_y, hi_x - lo_x + 1, hi_y - lo_y + 1, area], axis=1)[1:]
            assert np.array_equal(got, stats[1:])


def test_fused_windows_are_the_labelling_they_replace(monkeypatch):
    """``_window_nb`` (thresholding, the ring, labelling and step 5 of a core in one
    compiled call) gives every blob and rejection to the bit, in the same order, as
    OpenCV's thresholding and labelling followed by ``_measure``, on the random frames
    (touching components, fringes, saturation, cores sharing a box), with a non-unit
    gamma, for the whole-frame and the tracked detectors."""
    import positioning.detect as det

    frames = _random_frames(np.random.default_rng(15))
    for gamma in (1.0, 2.2):
        for img in frames:
            full = det.detect_sampled(img, AT_KERNEL, gamma)
            H, W = img.shape
            regions = [(b.rows[0] - 12, b.rows[1] + 13, b.cols[0] - 12, b.cols[1] + 13) for b in full.blobs]
            runs = []
            for fused in (True, False):
                monkeypatch.setattr(det, "FUSED_WINDOWS", fused)
                runs.append([detect_leds_fast(img, AT_KERNEL, gamma), det.detect_sampled(img, AT_KERNEL, gamma),
                             det.detect_tracked(img, regions, full, AT_KERNEL, gamma)])
            for a, b in zip(*runs):
                if a is None or b is None:
                    assert a is None and b is None
                    continue
                assert a.rejected == b.rejected and len(a.blobs) == len(b.blobs)
                for x, y in zip(a.blobs, b.blobs):
                    assert (x.centroid_px, x.centroid_weighted_px, x.pixel_count, x.rows, x.cols, x.peak) == \
                        (y.centroid_px, y.centroid_weighted_px, y.pixel_count, y.rows, y.cols, y.peak)
                    assert x.row_profile.tobytes() == y.row_profile.tobytes()
    assert sum(len(r.blobs) for r in runs[0] if r is not None) > 10  # the frames hold blobs


def _clusters_cv2(grid, cell, shape):
    """``_clusters`` as it was before ``_groups_nb``: OpenCV's labelling of the cell grid."""
    import cv2

    H, W = shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats((grid > 0).view(np.uint8), connectivity=8)
    out = []
    for g in range(1, n):
        x, y, w, h = (int(v) for v in stats[g, :4])
        r0, r1, c0, c1 = y * cell, min(H, (y + h) * cell), x * cell, min(W, (x + w) * cell)
        others = labels[y : y + h, x : x + w]
        own = None
        if np.any((others != g) & (others != 0)):
            own = np.repeat(np.repeat(others == g, cell, axis=0), cell, axis=1)[: r1 - r0, : c1 - c0]
        out.append((r0, r1, c0, c1, own))
    return out


def test_cell_groups_are_opencvs():
    """``_clusters``' compiled labelling of the cell grid (``_groups_nb``) gives OpenCV's
    groups in OpenCV's order, with the same boxes and own-cell masks, on random grids from
    sparse to nearly full (groups inside others' boxes included) and partial last cells."""
    from positioning.detect import _clusters

    rng = np.random.default_rng(31)
    shared = 0
    for trial in range(300):
        gh, gw = (int(v) for v in rng.integers(1, 40, 2))
        grid = rng.random((gh, gw)) < rng.uniform(0.02, 0.9)
        shape = (gh * 16 - int(rng.integers(0, 16)), gw * 16 - int(rng.integers(0, 16)))
        got, want = _clusters(None, 16, grid, shape), _clusters_cv2(grid, 16, shape)
        assert [g[:4] for g in got] == [g[:4] for g in want]
        for a, b in zip(got, want):
            assert (a[4] is None) == (b[4] is None) and (a[4] is None or np.array_equal(a[4], b[4]))
            shared += a[4] is not None
    assert shared > 50  # the own-cell masks were exercised
