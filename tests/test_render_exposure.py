"""The shared exposure physics: grey level, sub-periods and row windows, noise, blooming."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.camera import exposure as ex
from drive_sim.camera import render
from drive_sim.world.trajectory import ConstantTurn
from positioning.camera import CameraIntrinsics, RigCamera
from positioning.lamps import LampMap


def test_grey_level_middle_grey_and_stops():
    m = ex.ExposureModel()  # ISO 100, f/4, gamma 2.2
    # 4096 cd/m2 for 1/2000 s: H S / (K N^2) = 2.048 * 100 / 200 = 1.024 -> ED = 0.034
    assert m.exposure_difference(np.array([4096 / 2000]))[0] == pytest.approx(np.log2(1.024))
    assert m.grey(np.array([4096 / 2000]))[0] == 119  # 118 * 1.024^(1/2.2) = 119.3 ("ED ~ 0")
    assert m.grey(np.array([2.0]))[0] == 118  # ED = 0 exactly: 2 cd s/m^2 * 100 / 200 = 1
    assert m.grey(np.array([8.0]))[0] == round(118 * 2 ** (2 / 2.2))  # two stops over: 221
    assert m.grey(np.array([0.0]))[0] == 0  # no light at all
    assert m.grey(np.array([1e6]))[0] == 255  # clipped


def test_grey_steps_equal_the_formula():
    m = ex.ExposureModel(iso=200.0, f_number=2.8, gamma=2.2)
    h = np.exp(np.random.default_rng(0).uniform(np.log(1e-6), np.log(1e2), 20000))  # [cd s/m^2]
    ed = np.log2(h * 200.0 / (12.5 * 2.8 ** 2))
    by_formula = np.clip(np.floor(118 * 2 ** (ed / 2.2) + 0.5), 0, 255)
    np.testing.assert_array_equal(m.grey(h), by_formula)


def test_sub_periods_table1_one_row_time_and_24_per_row():
    intr = CameraIntrinsics.from_sensor((36, 24), (3600, 2400), 35, 0.05, 1 / 2000)
    sp = ex.sub_periods(intr, 1.0)
    assert sp.step_s == pytest.approx(0.05 / 2400)  # exposure = 24 row times: T = one row time
    assert np.all(sp.stop_k - sp.first_k == 24)  # every row: 24 sub-periods
    assert len(sp.offsets_s) == 2400 + 24  # readout + exposure
    assert sp.times_s[0] == pytest.approx(1.0 + sp.step_s / 2)  # pose at the middle of T_0
    k = 100  # rows on exposure during sub-period 100: 77 .. 100
    assert np.flatnonzero(sp.rows_on_exposure(k)).tolist() == list(range(sp.first_row[k], sp.stop_row[k]))
    assert (sp.first_row[k], sp.stop_row[k]) == (77, 101)


def test_sub_periods_divide_the_exposure_when_row_time_does_not():
    intr = CameraIntrinsics.from_sensor((36, 24), (360, 240), 35, 0.05, 1 / 2000)
    sp = ex.sub_periods(intr, 0.0)
    # exposure / row time = 2.4: T = exposure / 3, every row gets exactly 3
    assert sp.step_s == pytest.approx(1 / 6000)
    assert np.all(sp.stop_k - sp.first_k == 3)
    sp = ex.sub_periods(intr, 0.0, time_step_s=2e-4)  # an explicit T that does not divide it
    assert set(np.unique(sp.stop_k - sp.first_k)) == {2, 3}  # striping, as documented


def test_noise_is_a_pure_function_of_seed_camera_frame_pixel():
    a = ex.noise_offsets(1, "cam1", 5, 240, 360)
    assert a == ex.noise_offsets(1, "cam1", 5, 240, 360)
    assert a != ex.noise_offsets(1, "cam2", 5, 240, 360)
    assert a != ex.noise_offsets(1, "cam1", 6, 240, 360)
    assert a[0] != a[1]  # background and LED draws read different texture cells
    tex = ex.noise_texture(1, 240, 360)
    full = ex.noise_full(tex, a[0])
    rows, cols = np.array([0, 17, 239]), np.array([0, 359, 200])
    np.testing.assert_array_equal(ex.noise_at(tex, a[0], rows, cols), full[rows, cols])
    assert 0.0 <= tex.min() and tex.max() < 1.0 and abs(tex.mean() - 0.5) < 0.01


def test_background_flat_unless_noise_can_move_it():
    m = ex.ExposureModel(noise_fraction=0.1, background_luminance_cd_m2=1.0)  # 1/2000 s
    img = ex.background_image(m, 24, 36, (0, 0))  # grey 2.7 .. 2.8: always 3
    assert np.all(img == 3)
    m = ex.ExposureModel(noise_fraction=0.1, background_luminance_cd_m2=300.0)
    img = ex.background_image(m, 24, 36, (3, 4))  # 118 * (0.15 * 0.5)^(1/2.2) = 36.4 .. 38.0
    assert 36 <= img.min() and img.max() <= 38 and img.max() > img.min()


def test_blooming_halo_spans_k_times_the_led():
    intr = CameraIntrinsics.from_sensor((36, 24), (360, 240), 35, 0.05, 1 / 2000)
    cam = RigCamera.mounted("up", intr, (0.0, 0.0, 0.0), (90.0, 0.0, 0.0))
    lamps = LampMap([1], [[0.0, 0.0, 5.3]], 0.3, 4096.0)  # 20 x 20 lit pixels
    plain = render.led_exposure_image(cam, ConstantTurn(), 0.0, lamps, ex.ExposureModel())
    k = 3.0
    model = ex.ExposureModel(blooming_level=k)
    sigma = model.blooming_sigma(20, 20)
    assert sigma == pytest.approx((k - 1) * 20 / 6)  # halo reaches 3 sigma past each edge: 20 + 6 sigma = 60 px
    bloomed = render.led_exposure_image(cam, ConstantTurn(), 0.0, lamps, model)
    assert bloomed.sum() == pytest.approx(2 * plain.sum(), rel=1e-9)  # the original plus a unit-mass copy
    # where the copy adds at least what a blurred edge gives 3 sigma out (0.135 % of a
    # step, times the perpendicular share at the centre row, erf(10 / (sqrt 2 sigma)) = 0.87):
    row = (bloomed - plain)[119] / plain.max()
    wide = np.flatnonzero(row > 0.00135 * 0.87)
    assert abs(len(wide) - k * 20) <= 2  # 60 px within the pixel quantisation of both edges
    assert ex.ExposureModel(blooming_level=1.0).blooming_sigma(20, 20) == 0.0  # k <= 1: no halo


@pytest.mark.parametrize("shape,sigma", [((120, 97), 7.0), ((301, 260), 30.0), ((20, 33), 25.0), ((825, 826), 92.7)])
def test_bloom_by_fft_is_scipys_gaussian_filter(shape, sigma):
    """A long blooming kernel goes by FFT (``BLOOM_FFT_KERNEL_PX``); it gives scipy's
    truncated, zero-padded Gaussian to within 1e-12 of the patch's peak (rounding), never
    negative, on patches smaller than the kernel too."""
    from scipy import ndimage

    from drive_sim.camera.exposure import BLOOM_FFT_KERNEL_PX, bloom

    assert 2 * int(4 * sigma + 0.5) + 1 > BLOOM_FFT_KERNEL_PX or sigma == 7.0  # 7 px: the direct branch
    rng = np.random.default_rng(5)
    patch = np.zeros(shape)
    r, c = shape[0] // 2, shape[1] // 3
    patch[r - 5:r + 6, c - 4:c + 4] = rng.uniform(0.0, 3.0, (11, 8))
    want = patch + ndimage.gaussian_filter(patch, sigma, mode="constant", cval=0.0, truncate=4.0)
    got = bloom(patch, sigma)
    assert got.shape == shape and got.min() >= 0.0
    assert np.abs(got - want).max() <= 1e-12 * want.max()
