"""The physics both renderers share: sub-periods, row windows, coverage, grey level,
noise, lens blur, blooming.

Everything that decides a pixel's value lives here once, so the fast renderer
(``drive_sim.camera.render``) and the literal Algorithm 1 (``drive_sim.camera.reference``) differ only
in *how* they find how much of each pixel a lamp covers at which instant.

Sub-periods (Algorithm 1's T_i)
    The frame's exposure window [t_frame, t_frame + readout + exposure] is cut into
    global sub-periods k = 0, 1, ... of length T; sub-period k starts at offset k*T
    after t_frame. The pose and the lamp waveforms are evaluated at its middle,
    t_frame + (k + 1/2) T (the vehicle is "assumed unchanged" during T_i). Row r is
    on exposure during sub-period k iff its start offset k*T lies in the row's window
    [r*row_time, r*row_time + exposure) -- compared with a tolerance of 1e-9 T so that
    a window exactly n sub-periods long holds exactly n of them despite rounding.
    ``time_step_s = 0`` picks T = exposure / ceil(exposure / row_time): the largest
    step not above one row time that divides the exposure (equal to one row time for
    Table 1, where exposure = 24 row times). A T that does not divide the exposure gives
    rows floor(E/T) or ceil(E/T) sub-periods, i.e. a faint horizontal striping.

Luminous exposure and coverage
    Each pixel accumulates H_led = sum_k L_lamp * w_lamp(t_k) * T * a_k [cd s / m^2]
    over the sub-periods during which its row is on exposure (lamps covering one pixel
    add). a_k is the pixel's coverage by the lamp's projected face during sub-period k:
    ``coverage = "centre"`` (Algorithm 1): 1 if the pixel centre is inside the face,
    else 0; ``coverage = "area"``: the fraction of the pixel's square inside the face
    (a real sensor integrates over the pixel). A constant waveform w = 1 gives L * t_led
    with t_led the paper's LED_exptime. The background gives L_bg * t_bg with t_bg =
    exposure (BG_exptime = ones * exp_time).

Lens blur (``psf_sigma_px``, area coverage only)
    A unit-mass Gaussian on the image before the pixels integrate it, in the linear
    exposure before the noise and the tone curve (the lens spreads light, the sensor
    then counts it): the fast renderer blurs the exact coverage of 4 x 4 cells per
    pixel (``PSF_SUPERSAMPLING``, ``psf_kernel``), the reference spreads each of its
    16 x 16 samples by the Gaussian's exact integral over every pixel. The background
    is uniform and the blur leaves it so. Light blurred off the frame is lost.

Sensor noise (``noise = "sensor"``)
    The charge of a pixel is Poisson(c (H_led + H_bg)) photo-electrons plus N(0,
    read_noise_e) read noise, clipped to [0, full well]; c [e- per cd s/m^2] puts
    ``full_well_e`` at the exposure the tone curve maps to grey 255 at ISO 100; the
    charge goes back to exposure (e / c) and through the paper's tone curve. A pixel
    without LED light takes its grey from one uniform byte (``background_lut``, bytes
    of SplitMix64, ``drive_sim.camera.background_noise``), a lit pixel is drawn exactly.
    Drawn afresh for every frame, keyed by ``default_rng([seed, crc32(camera name),
    frame index, SENSOR_STREAM])``: independent from frame to frame, reproducible bit
    for bit (``ExposureModel.frame``).

Paper noise (``noise = "paper"``, paper 4.2.1)
    t_bg -> t_bg * (1 + U(0, nf)) and H_led -> H_led * (1 + U'(0, nf)) per pixel, U, U'
    independent, nf = ``effects.noise_fraction``. The uniforms come from one texture of
    i.i.d. U(0, 1) per (seed, sensor size), drawn once by ``numpy.random.default_rng``,
    read at a per-frame random torus offset (one offset for the background draw, one
    for the LED draw) from ``default_rng([seed, crc32(camera name), frame index])``.
    So a pixel's value is a pure function of (scenario seed, camera, frame, pixel) and
    every frame is reproducible bit for bit. Within a frame the draws are independent;
    from frame to frame the pattern is the same texture shifted (not independent): the
    paper's model, kept for its scenarios; the sensor noise is the physical one.

Grey level (paper's shortcut method, DESIGN.md)
    ED = log2(H_total * S / (K * N^2)), K = 12.5; grey = 118 * 2^(ED / gamma), rounded
    half up and clipped to 0..255. 4096 cd/m^2 for 1/2000 s at ISO 100, f/4 gives ED = 0.

Blooming level k (Fig. 8(d), Fig. 19)
    Per lamp: H_j <- H_j + G_sigma * H_j, a unit-mass Gaussian blur of that lamp's own
    exposure patch added to it, sigma = (k - 1) * s_j / 6 with s_j = sqrt(rows x columns
    of the lamp's lit pixel extent) [px]: the blur reaches 3 sigma beyond each edge, so
    the halo spans s_j + 6 sigma = k * s_j. Levels k <= 1 add nothing (level 0 = none).
    Applied before the lens blur and the noise; kernel truncated at 4 sigma; zero
    outside the frame.
"""

from __future__ import annotations

import functools
import math
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage, stats

from positioning.camera import CameraIntrinsics, pinhole

K_METER = 12.5  # reflected-light meter calibration constant K [cd s / m^2 per ISO]
MIDDLE_GREY = 118.0  # grey level of ED = 0 (sRGB middle grey)
WINDOW_EPS = 1e-9  # tolerance of the row-window test, as a fraction of T
BASE_ISO = 100.0  # the ISO at which ``full_well_e`` is the charge at grey 255 (the sensor's base ISO)
SENSOR_STREAM = 0x5E5302  # fourth seed word of the sensor noise (apart from every other draw of the run)

Waveform = Callable[[np.ndarray], np.ndarray]  # times (K,) [s] -> relative intensity (K,) in [0, 1]


# --- grey level ---------------------------------------------------------------------

@dataclass(frozen=True)
class ExposureModel:
    """What turns one camera's luminous exposure into grey levels: its optics and
    sensor, and the scenario's [effects]. One per camera (``for_camera``), built once
    per drive; the bare defaults are Algorithm 1 without effects.

    iso : ISO speed S; f_number : aperture N; gamma : gamma encoding (the camera's)
    exposure_s : exposure of each row [s]
    coverage : "centre" (a pixel is lit while its centre is inside the face, Algorithm 1)
        or "area" (it receives the fraction of its area inside the face)
    psf_sigma_px : lens blur, Gaussian sigma [px] in the linear exposure (0 = none)
    noise : "paper" (exposure factors 1 + U(0, nf)) or "sensor" (shot + read noise)
    noise_fraction : nf of the paper's noise
    read_noise_e, full_well_e : the sensor's read noise std [e-] and its charge at
        grey 255 at ISO ``BASE_ISO`` [e-]
    background_luminance_cd_m2 : L_bg [cd/m^2]
    blooming_level : k (halo spans k x the LED size; <= 1 = none)
    seed : the scenario seed (all noise comes from it)
    """

    iso: float = 100.0
    f_number: float = 4.0
    gamma: float = 2.2
    exposure_s: float = 1.0 / 2000.0
    coverage: str = "centre"
    psf_sigma_px: float = 0.0
    noise: str = "paper"
    noise_fraction: float = 0.0
    read_noise_e: float = 3.0
    full_well_e: float = 100000.0
    background_luminance_cd_m2: float = 1.0
    blooming_level: float = 0.0
    seed: int = 1

    def __post_init__(self) -> None:
        if self.psf_sigma_px > 0 and self.coverage != "area":
            raise ValueError("psf_sigma_px > 0 needs coverage = 'area' (pixel-centre coverage has no image to blur)")

    @classmethod
    def for_camera(cls, intrinsics: CameraIntrinsics, effects, seed: int) -> "ExposureModel":
        """The model of one camera: its ISO, f-number, gamma and exposure, the scenario's
        ``[effects]`` (an ``EffectsConfig``) and seed."""
        e = effects
        return cls(intrinsics.iso, intrinsics.f_number, intrinsics.gamma, intrinsics.exposure_s, e.coverage,
                   e.psf_sigma_px, e.noise, e.noise_fraction, e.read_noise_e, e.full_well_e,
                   e.background_luminance_cd_m2, e.blooming_level, int(seed))

    @property
    def background_exposure(self) -> float:
        """H_bg = L_bg * t_exp [cd s/m^2]."""
        return self.background_luminance_cd_m2 * self.exposure_s

    def exposure_difference(self, luminous_exposure: np.ndarray) -> np.ndarray:
        """ED [stops] of luminous exposure H [cd s/m^2]: log2(H S / (K N^2)); H = 0 gives
        about -1000 (grey 0)."""
        h = np.maximum(np.asarray(luminous_exposure, float), 1e-300)
        return np.log2(h * (self.iso / (K_METER * self.f_number ** 2)))

    @functools.cached_property
    def _grey_steps(self) -> np.ndarray:
        """Luminous exposures [cd s/m^2] at which the grey level steps up: grey >= n + 1
        iff 118 (H S / (K N^2))^(1/gamma) >= n + 1/2, n = 0..254."""
        steps = ((np.arange(255) + 0.5) / MIDDLE_GREY) ** self.gamma * (K_METER * self.f_number ** 2 / self.iso)
        steps.setflags(write=False)
        return steps

    def grey(self, luminous_exposure: np.ndarray) -> np.ndarray:
        """Grey level uint8: 118 * 2^(ED / gamma), rounded half up, clipped to 0..255.

        Evaluated as the number of grey steps at or below H (one binary search per pixel,
        the same function as the formula up to the last bit at a step).

        >>> int(ExposureModel().grey(np.array([2.0]))[0])  # 2 cd s/m^2 at ISO 100, f/4: ED = 0
        118
        """
        return np.searchsorted(self._grey_steps, luminous_exposure, side="right").astype(np.uint8)

    def pixel_grey(self, h_led: np.ndarray, u_led: np.ndarray, u_bg: np.ndarray) -> np.ndarray:
        """The paper's noise: grey of pixels with LED exposure ``h_led`` [cd s/m^2] and
        uniforms u in [0, 1): H_led (1 + nf u_led) + L_bg t_exp (1 + nf u_bg)."""
        nf = self.noise_fraction
        return self.grey(h_led * (1.0 + nf * u_led) + self.background_exposure * (1.0 + nf * u_bg))

    def blooming_sigma(self, extent_rows: int, extent_cols: int) -> float:
        """Gaussian sigma [px] of a lamp whose lit pixels span rows x cols (0 = no blooming)."""
        if self.blooming_level <= 1.0 or extent_rows <= 0 or extent_cols <= 0:
            return 0.0
        return (self.blooming_level - 1.0) * math.sqrt(extent_rows * extent_cols) / 6.0

    # --- the sensor (noise = "sensor") ---------------------------------------------
    @property
    def electrons_per_exposure(self) -> float:
        """Charge per luminous exposure [e- per cd s/m^2]: ``full_well_e`` at the exposure
        the tone curve maps to grey 255 at ISO ``BASE_ISO``. The charge does not depend
        on the ISO (the ISO is the gain after it): at ISO 400 grey 255 is a quarter of
        the full well, at ISO 50 the well fills at grey 186 (255 * 2^(-1/2.2))."""
        h_255 = (255.0 / MIDDLE_GREY) ** self.gamma * K_METER * self.f_number ** 2 / BASE_ISO
        return self.full_well_e / h_255

    def sensor_grey(self, electrons: np.ndarray) -> np.ndarray:
        """Grey of read-out charges [e-]: clipped to [0, full well], back to luminous
        exposure, the paper's tone curve."""
        return self.grey(np.clip(electrons, 0.0, self.full_well_e) / self.electrons_per_exposure)

    @functools.cached_property
    def background_lut(self) -> np.ndarray:
        """(256,) uint8: grey of a background pixel from one uniform byte i, the quantile
        at (i + 1/2) / 256 of the exact grey distribution of Poisson(H_bg c) + N(0,
        read noise) electrons. Sampling it with one byte per pixel quantises each
        level's probability to 1/256 (its total-variation distance from the exact
        distribution is below (levels + 1) / 512, tests/test_render_camera.py); every
        LED pixel is drawn exactly."""
        c = self.electrons_per_exposure
        lam = self.background_exposure * c
        n = np.arange(int(math.ceil(lam + 12.0 * math.sqrt(lam) + 12.0)))
        pmf = stats.poisson.pmf(n, lam)
        t = self._grey_steps * c  # charge at which grey steps to g + 1 [e-]
        if self.read_noise_e > 0:
            below = stats.norm.cdf((t[:, None] - n[None, :]) / self.read_noise_e) @ pmf  # P(x < t_g)
        else:
            below = (n[None, :] < t[:, None]) @ pmf
        below = np.where(t > self.full_well_e, 1.0, below)  # the well clips the charge below t_g
        lut = np.searchsorted(below, (np.arange(256) + 0.5) / 256.0, side="right").astype(np.uint8)
        lut.setflags(write=False)
        return lut

    @functools.cached_property
    def _background_pairs(self) -> np.ndarray:
        """(65536,) uint16: ``background_lut`` of two bytes at once (``background_noise.fill``):
        entry v holds the grey of byte v & 255 in its low byte, of byte v >> 8 in its high."""
        v = np.arange(65536)
        lut = self.background_lut.astype(np.uint16)
        pairs = lut[v & 255] | (lut[v >> 8] << 8)
        pairs.setflags(write=False)
        return pairs

    # --- the frame -----------------------------------------------------------------
    def sensor_background(self, camera_name: str, frame_index: int, shape: tuple[int, int]):
        """``frame``'s first part with sensor noise: (the frame (H, W) uint8 with every
        pixel's background grey, its generator after the background's key). It needs no
        LED exposure and its pass releases the GIL: the fast renderer runs it on another
        core while it computes the lamps (``CameraRenderer.render``)."""
        from drive_sim.camera import background_noise  # numba (~0.5 s to load): for sensor noise only

        rng = np.random.default_rng([int(self.seed), zlib.crc32(camera_name.encode()), int(frame_index), SENSOR_STREAM])
        img = np.empty(shape, np.uint8)
        background_noise.fill(img.reshape(-1), self._background_pairs, np.uint64(rng.bit_generator.random_raw()))
        return img, rng

    def sensor_leds(self, img: np.ndarray, rng, flat: np.ndarray, h_led: np.ndarray) -> np.ndarray:
        """``frame``'s second part with sensor noise: the LED pixels drawn into ``img``
        from ``rng`` (``sensor_background``'s), in flat-index order; returns ``img``."""
        keep = h_led > 0
        flat, h = flat[keep], h_led[keep]
        if len(flat):
            c = self.electrons_per_exposure
            electrons = rng.poisson((h + self.background_exposure) * c) + rng.normal(0.0, self.read_noise_e, len(flat))
            img.ravel()[flat] = self.sensor_grey(electrons)
        return img

    def frame(self, camera_name: str, frame_index: int, shape: tuple[int, int], flat: np.ndarray, h_led: np.ndarray) -> np.ndarray:
        """The camera's grey frame (H, W) uint8 from the LED exposure ``h_led`` (M,)
        [cd s/m^2] at flat pixel indices ``flat`` (M,) (sorted, unique; every other pixel
        has none), with this model's noise. A pure function of (seed, camera name, frame
        index) and the exposure: both renderers call it.

        sensor: one generator ``default_rng([seed, crc32(name), frame, SENSOR_STREAM])``
        draws, in this order, the 64-bit key of the background's bytes (one per pixel,
        ``background_noise.fill`` through ``background_lut``), then Poisson(mean charge)
        and N(0, read noise) for the pixels with LED light (in flat-index order). Fresh
        draws every frame: frames are independent.
        paper: the seeded texture read at the frame's offsets (module docstring).
        """
        H, W = shape
        if self.noise == "sensor":
            return self.sensor_leds(*self.sensor_background(camera_name, frame_index, shape), flat, h_led)
        bg_off, led_off = noise_offsets(self.seed, camera_name, frame_index, H, W)
        img = background_image(self, H, W, bg_off)
        if len(flat):
            if self.noise_fraction > 0:
                tex = noise_texture(self.seed, H, W)
                rows, cols = np.divmod(flat, W)
                img.ravel()[flat] = self.pixel_grey(h_led, noise_at(tex, led_off, rows, cols), noise_at(tex, bg_off, rows, cols))
            else:
                img.ravel()[flat] = self.grey(h_led + self.background_exposure)
        return img


# ``bloom``'s kernels longer than this [px] are applied by FFT (scipy.signal.oaconvolve):
# the same sums to ~1e-15 of the peak, and at sigma 93 px on an 825 x 825 patch (the
# indoor sweep's 20 MP room at level 8) 44 against 490 ms; at sigma 8 the two cost the same
BLOOM_FFT_KERNEL_PX = 49


def bloom(patch: np.ndarray, sigma_px: float) -> np.ndarray:
    """``patch + G_sigma * patch`` (zero outside the patch, kernel truncated at 4 sigma:
    scipy's ``gaussian_filter``, whose kernel is exp(-x^2 / 2 sigma^2) on |x| <= int(4
    sigma + 1/2), normalised; by FFT beyond ``BLOOM_FFT_KERNEL_PX``, clipped at 0 against
    its rounding)."""
    if sigma_px <= 0:
        return patch
    radius = int(4.0 * sigma_px + 0.5)
    if 2 * radius + 1 <= BLOOM_FFT_KERNEL_PX:
        return patch + ndimage.gaussian_filter(patch, sigma_px, mode="constant", cval=0.0, truncate=4.0)
    from scipy import signal

    x = np.arange(-radius, radius + 1, dtype=float)
    k = np.exp(-0.5 / sigma_px**2 * x**2)
    k /= k.sum()
    out = signal.oaconvolve(patch, k[:, None], mode="same", axes=0)
    out = signal.oaconvolve(out, k[None, :], mode="same", axes=1)
    return patch + np.maximum(out, 0.0)


def bloom_radius(sigma_px: float) -> int:
    """Reach [px] of ``bloom``'s kernel (scipy: int(4 sigma + 0.5))."""
    return int(4.0 * sigma_px + 0.5) if sigma_px > 0 else 0


# The fast renderer applies the lens blur on a grid of PSF_SUPERSAMPLING x PSF_SUPERSAMPLING
# cells per pixel (exact area coverage of each cell, light taken as uniform within a
# cell), then sums the cells of each pixel: the blur acts on the image before the
# pixels integrate it, so a face smaller than a pixel still moves its blob's centroid
# (blurring the pixel grid instead would put all of a sub-row face's light on its row's
# centre). Against a 64 x 64 grid: centroids within 0.001 px, pixels within 3 % of
# the face's peak exposure (the light of a partly covered cell is spread over it;
# tests/test_render_camera.py); 8 x 8 would cost 4x the cells for 0.5 %.
PSF_SUPERSAMPLING = 4


def psf_kernel(sigma_px: float, cells_per_px: int) -> np.ndarray:
    """(2R + 1,) weights of the lens blur on a grid of ``cells_per_px`` cells per pixel:
    the light of a cell, uniform over it, blurred by a Gaussian of ``sigma_px`` [px] and
    integrated over the cell j cells away: F(j + 1) - 2 F(j) + F(j - 1), F(t) =
    s (z Phi(z) + phi(z)), z = t / s, s = sigma in cells. R = ceil(4 s) + 1; sums to 1."""
    sc = sigma_px * cells_per_px
    j = np.arange(-(math.ceil(4.0 * sc) + 1), math.ceil(4.0 * sc) + 2, dtype=float)

    def F(t):
        z = t / sc
        return sc * (z * stats.norm.cdf(z) + stats.norm.pdf(z))

    k = F(j + 1.0) - 2.0 * F(j) + F(j - 1.0)
    return k / k.sum()


def psf_reach_px(sigma_px: float, cells_per_px: int = PSF_SUPERSAMPLING) -> int:
    """Pixels beyond a lit pixel that the lens blur reaches: ``psf_kernel``'s radius,
    ceil(4 sigma cells) + 1 cells, in whole pixels (0 without blur)."""
    if sigma_px <= 0:
        return 0
    return math.ceil((math.ceil(4.0 * sigma_px * cells_per_px) + 1) / cells_per_px)


def lens_blur(cells: np.ndarray, sigma_px: float, cells_per_px: int) -> np.ndarray:
    """``psf_kernel`` along both axes of an exposure image on a grid of ``cells_per_px``
    cells per pixel (zero outside it)."""
    k = psf_kernel(sigma_px, cells_per_px)
    out = ndimage.correlate1d(cells, k, axis=0, mode="constant", cval=0.0)
    return ndimage.correlate1d(out, k, axis=1, mode="constant", cval=0.0)


# --- sub-periods and row windows --------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SubPeriods:
    """Algorithm 1's sub-periods of one frame and the rows on exposure during each.

    step_s : T [s]
    offsets_s : (n,) start of each sub-period after t_frame [s]
    times_s : (n,) middle of each sub-period, absolute [s] (pose and waveform instant)
    win_start_s, win_end_s : (H,) row windows after t_frame, shifted by -1e-9 T [s]:
        row r is on exposure in sub-period k iff win_start[r] <= offsets[k] < win_end[r]
    first_k, stop_k : (H,) sub-periods of row r are first_k[r] .. stop_k[r] - 1
    first_row, stop_row : (n,) rows on exposure in sub-period k are first_row[k] .. stop_row[k] - 1
    """

    step_s: float
    offsets_s: np.ndarray
    times_s: np.ndarray
    win_start_s: np.ndarray
    win_end_s: np.ndarray
    first_k: np.ndarray
    stop_k: np.ndarray
    first_row: np.ndarray
    stop_row: np.ndarray

    def rows_on_exposure(self, k: int) -> np.ndarray:
        """Boolean (H,): rows exposing during sub-period k (Algorithm 1's on_exp_pxs rows)."""
        off = self.offsets_s[k]
        return (self.win_start_s <= off) & (off < self.win_end_s)


def time_step(intrinsics: CameraIntrinsics, time_step_s: float = 0.0) -> float:
    """T [s]: ``time_step_s``, or (0) exposure / ceil(exposure / row_time)."""
    if time_step_s > 0:
        return float(time_step_s)
    e, rt = intrinsics.exposure_s, intrinsics.row_time_s
    if rt <= 0:
        return e  # global shutter: one sub-period per exposure would lose motion; still exact for static
    return e / max(1, math.ceil(e / rt - 1e-9))  # (an exposure under a row: one sub-period)


def _sub_period_grid(height: int, row_time_s: float, exposure_s: float, step_s: float):
    eps = WINDOW_EPS * step_s
    t_end = height * row_time_s + exposure_s  # readout + exposure
    n = int(math.ceil(t_end / step_s - 1e-9)) + 1
    offsets = np.arange(n) * step_s
    offsets = offsets[offsets < t_end - eps]
    starts = np.arange(height) * row_time_s
    win_start, win_end = starts - eps, starts + exposure_s - eps
    first_k = np.searchsorted(offsets, win_start, side="left")
    stop_k = np.searchsorted(offsets, win_end, side="left")
    stop_row = np.searchsorted(win_start, offsets, side="right")
    first_row = np.searchsorted(win_end, offsets, side="right")
    for a in (offsets, win_start, win_end, first_k, stop_k, first_row, stop_row):
        a.setflags(write=False)
    return offsets, win_start, win_end, first_k, stop_k, first_row, stop_row


def sub_periods(intrinsics: CameraIntrinsics, t_frame_s: float, time_step_s: float = 0.0) -> SubPeriods:
    """The sub-periods of the frame starting at ``t_frame_s`` [s] (see module docstring)."""
    step = time_step(intrinsics, time_step_s)
    offsets, ws, we, fk, sk, fr, sr = _sub_period_grid(
        intrinsics.height, float(intrinsics.row_time_s), float(intrinsics.exposure_s), step)
    times = float(t_frame_s) + (np.arange(len(offsets)) + 0.5) * step
    return SubPeriods(step, offsets, times, ws, we, fk, sk, fr, sr)


def waveform_values(waveform: Waveform | None, times_s: np.ndarray, step_s: float = 0.0) -> np.ndarray:
    """Relative intensity (K,) of a lamp at ``times_s``; None = constant 1.

    step_s : the sub-period T [s] each instant stands for: a waveform with a
        ``mean_over(times_s, width_s)`` method (``drive_sim.world.vlc``'s transmitters) gives its
        exact mean over [t - T/2, t + T/2], so that chips shorter than or not aligned with
        the sub-periods integrate right; others are sampled at the instants.
    Raise ValueError if the waveform returns a wrong shape or values outside [0, 1]."""
    return lamp_waveform_values([waveform], np.zeros(len(times_s), np.int64), times_s, step_s)


def lamp_waveform_values(waveforms: list[Waveform | None], which: np.ndarray, times_s: np.ndarray,
                         step_s: float = 0.0) -> np.ndarray:
    """``waveform_values(waveforms[which[i]], times_s[i], step_s)`` for every i (K,), with
    ``which`` (K,) grouped (each lamp's instants together). Waveforms all of one class
    with a ``mean_over_many(waveforms, which, times_s, width_s)`` (``vlc.ChipWaveform``)
    are evaluated in one call; others one lamp at a time.
    Raise ValueError if a waveform returns a wrong shape or values outside [0, 1]."""
    times = np.asarray(times_s, float)
    kinds = {type(w) for w in waveforms}
    many = getattr(kinds.pop(), "mean_over_many", None) if len(kinds) == 1 else None
    if step_s > 0 and many is not None:
        w = _shaped(many(waveforms, which, times, float(step_s)), times)
    else:
        w = np.ones(len(times))
        starts = np.flatnonzero(np.diff(which, prepend=-1))
        for a, b in zip(starts, list(starts[1:]) + [len(times)]):
            fn = waveforms[which[a]]
            if fn is None:
                continue
            mean_over = getattr(fn, "mean_over", None)
            t = times[a:b]
            w[a:b] = _shaped(mean_over(t, float(step_s)) if step_s > 0 and mean_over is not None else fn(t), t)
    if not np.all(np.isfinite(w)) or np.any(w < 0) or np.any(w > 1):
        raise ValueError("waveform values must be finite and in [0, 1]")
    return w


def _shaped(w, times: np.ndarray) -> np.ndarray:
    """A waveform's answer as float (K,) like ``times`` (a scalar broadcast); ValueError otherwise."""
    w = np.asarray(w, dtype=float)
    w = np.broadcast_to(w, times.shape) if w.ndim == 0 else w
    if w.shape != times.shape:
        raise ValueError(f"waveform must return shape {times.shape}, got {w.shape}")
    return w


# --- projection of lamp faces ------------------------------------------------------------

def camera_from_world(camera, world_from_vehicle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (K,3,3), c (K,3)): world_from_camera rotations and camera centres [m] for
    vehicle poses (K,4,4); camera coordinates of X are R^T (X - c)."""
    T = world_from_vehicle @ camera.vehicle_from_camera
    return T[:, :3, :3], T[:, :3, 3]


def distort_px(intrinsics: CameraIntrinsics, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the lens puts ideal pinhole pixels: (u, v) arrays of one shape [px] ->
    distorted (u, v) of that shape (``CameraIntrinsics.distort``; beyond the lens
    model's fold NaN). The inputs themselves without distortion.

    Lens distortion in both renderers: each face's four corners are projected by the
    pinhole and then distorted; the face is drawn as the quad of the distorted corners
    (straight edges between them; a distorted edge bows by about l^2 / 8 |d''|, l the
    edge's length and d the lens's displacement). Measured on 35 px faces through a
    phone lens that moves them by up to 41 px (k1 = -0.12): light centroids within
    0.041 px of the distorted centres, against 0.005 px through a pinhole lens
    (tests/test_render_distortion.py).
    """
    if not intrinsics.has_distortion:
        return u, v
    d = intrinsics.distort(np.stack([np.ravel(u), np.ravel(v)], axis=1))
    return d[:, 0].reshape(np.shape(u)), d[:, 1].reshape(np.shape(v))


def project_faces(camera, R: np.ndarray, c: np.ndarray, corners_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Projection of lamp face corners (Algorithm 1's LEDS_PROJECTION): pinhole, then
    the lens distortion of the camera (``distort_px``).

    R, c : (P,3,3), (P,3) pose of each pair (from ``camera_from_world``)
    corners_m : (P,4,3) face corners in the world [m]
    Returns (uv (P,4,2) [px], valid (P,)): valid = all four corners in front (z > 0)
    and inside the lens model's fold; any other face is not drawn.
    """
    p = (corners_m - c[:, None, :]) @ R  # rows (X - c)^T R = (R^T (X - c))^T
    intr = camera.intrinsics
    z = np.where(p[..., 2:] > 1e-6, p[..., 2:], np.nan)  # corners behind the camera give NaN
    uv = pinhole(p[..., :2], z, intr.focal_length_px, intr.principal_point_px)
    uv[..., 0], uv[..., 1] = distort_px(intr, uv[..., 0], uv[..., 1])
    ok = np.isfinite(uv).all(axis=-1)
    valid = ok[:, 0] & ok[:, 1] & ok[:, 2] & ok[:, 3]
    return uv, valid


# --- noise -------------------------------------------------------------------------------

@functools.lru_cache(maxsize=4)
def noise_texture(seed: int, height: int, width: int) -> np.ndarray:
    """I.i.d. U(0, 1) texture (H, W), float64, read-only; one per (seed, sensor size)."""
    tex = np.random.default_rng([int(seed), 0x4E015E]).random((height, width))
    tex.setflags(write=False)
    return tex


def noise_offsets(seed: int, camera_name: str, frame_index: int, height: int, width: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """Per-frame torus offsets ((dy, dx) of the background draw, (dy, dx) of the LED draw):
    ``default_rng([seed, crc32(camera name), frame index]).integers(0, [H, W, H, W])``."""
    rng = np.random.default_rng([int(seed), zlib.crc32(camera_name.encode()), int(frame_index)])
    dy_bg, dx_bg, dy_led, dx_led = rng.integers(0, [height, width, height, width]).tolist()
    bg, led = (dy_bg, dx_bg), (dy_led, dx_led)
    if led == bg:  # the two draws must be different texture cells
        led = ((led[0] + height // 2) % height, (led[1] + width // 2 + 1) % width)
    return bg, led


def noise_at(tex: np.ndarray, offset: tuple[int, int], rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Uniforms at pixels (rows, cols): tex[(r + dy) mod H, (c + dx) mod W]."""
    h, w = tex.shape
    return tex.ravel()[(rows + offset[0]) % h * w + (cols + offset[1]) % w]


def noise_full(tex: np.ndarray, offset: tuple[int, int]) -> np.ndarray:
    """The whole frame's uniforms (H, W), same values as ``noise_at``."""
    return np.roll(tex, (-offset[0], -offset[1]), axis=(0, 1))


def background_image(model: ExposureModel, height: int, width: int, bg_offset: tuple[int, int]) -> np.ndarray:
    """The paper's noise: grey levels (H, W) uint8 of a frame without lamps (a fresh,
    writable array). Flat when the noise cannot change the level (the usual night
    case: 1 cd/m^2 for 1/2000 s is grey 2.7 .. 2.8 under 10 % noise, always 3);
    otherwise the background grey of the whole texture, rolled to the frame's offset."""
    lo, hi = model.pixel_grey(np.zeros(2), np.zeros(2), np.array([0.0, 1.0]))
    if lo == hi:
        return np.full((height, width), lo, dtype=np.uint8)
    return noise_full(_textured_background(model, height, width), bg_offset)


@functools.lru_cache(maxsize=4)
def _textured_background(model: ExposureModel, height: int, width: int) -> np.ndarray:
    """Background grey of the whole noise texture (computed once per camera: a grey
    look-up of 8.6 M pixels is ~0.1 s, a roll ~5 ms)."""
    img = model.pixel_grey(np.zeros(1), np.zeros(1), noise_texture(model.seed, height, width))
    img.setflags(write=False)
    return img
