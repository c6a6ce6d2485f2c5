"""The physics both renderers share: sub-periods, row windows, grey level, noise, blooming.

Everything that decides a pixel's value lives here once, so the fast renderer
(``drive_sim.render``) and the literal Algorithm 1 (``drive_sim.reference``) differ only
in *how* they find which pixel centres a lamp covers at which instant.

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

Luminous exposure
    Each pixel accumulates H_led = sum_k L_lamp * w_lamp(t_k) * T [cd s / m^2] over the
    sub-periods during which its row is on exposure and its centre is inside the lamp's
    projected face (lamps covering one pixel add). A constant waveform w = 1 gives
    L * t_led with t_led the paper's LED_exptime. The background gives L_bg * t_bg with
    t_bg = exposure (BG_exptime = ones * exp_time).

Noise (paper 4.2.1)
    t_bg -> t_bg * (1 + U(0, nf)) and H_led -> H_led * (1 + U'(0, nf)) per pixel, U, U'
    independent, nf = ``effects.noise_fraction``. The uniforms come from one texture of
    i.i.d. U(0, 1) per (seed, sensor size), drawn once by ``numpy.random.default_rng``,
    read at a per-frame random torus offset (one offset for the background draw, one
    for the LED draw) from ``default_rng([seed, crc32(camera name), frame index])``.
    So a pixel's value is a pure function of (scenario seed, camera, frame, pixel):
    either renderer can look it up for any subset of pixels and every frame is
    reproducible bit for bit. Within a frame the draws are independent; from frame to
    frame the pattern is the same texture shifted (not independent) -- documented
    shortcut that keeps the fast renderer from drawing 8.6 M numbers per frame.

Grey level (paper's shortcut method, DESIGN.md)
    ED = log2(H_total * S / (K * N^2)), K = 12.5; grey = 118 * 2^(ED / gamma), rounded
    half up and clipped to 0..255. 4096 cd/m^2 for 1/2000 s at ISO 100, f/4 gives ED = 0.

Blooming level k (Fig. 8(d), Fig. 19)
    Per lamp: H_j <- H_j + G_sigma * H_j, a unit-mass Gaussian blur of that lamp's own
    exposure patch added to it, sigma = (k - 1) * s_j / 6 with s_j = sqrt(rows x columns
    of the lamp's lit pixel extent) [px]: the blur reaches 3 sigma beyond each edge, so
    the halo spans s_j + 6 sigma = k * s_j. Levels k <= 1 add nothing (level 0 = none).
    Applied before the noise; kernel truncated at 4 sigma; zero outside the frame.
"""

from __future__ import annotations

import functools
import math
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage

from positioning.camera import CameraIntrinsics

K_METER = 12.5  # reflected-light meter calibration constant K [cd s / m^2 per ISO]
MIDDLE_GREY = 118.0  # grey level of ED = 0 (sRGB middle grey)
WINDOW_EPS = 1e-9  # tolerance of the row-window test, as a fraction of T

Waveform = Callable[[np.ndarray], np.ndarray]  # times (K,) [s] -> relative intensity (K,) in [0, 1]


# --- grey level -----------------------------------------------------------------------

@dataclass(frozen=True)
class ExposureModel:
    """What turns luminous exposure into grey levels, from one scenario.

    iso : ISO speed S; f_number : aperture N; gamma : gamma encoding
    noise_fraction : nf, exposure perturbation U(0, nf) per pixel
    background_luminance_cd_m2 : L_bg [cd/m^2]
    blooming_level : k (halo spans k x the LED size; <= 1 = none)
    seed : the scenario seed (all noise comes from it)
    """

    iso: float = 100.0
    f_number: float = 4.0
    gamma: float = 2.2
    noise_fraction: float = 0.0
    background_luminance_cd_m2: float = 1.0
    blooming_level: float = 0.0
    seed: int = 1

    @classmethod
    def from_scenario(cls, scenario) -> "ExposureModel":
        c, e = scenario.camera.intrinsics(), scenario.effects  # the optics of the camera type
        return cls(c.iso, c.f_number, c.gamma, e.noise_fraction, e.background_luminance_cd_m2,
                   e.blooming_level, int(scenario.seed))

    def exposure_difference(self, luminous_exposure: np.ndarray) -> np.ndarray:
        """ED [stops] of luminous exposure H [cd s/m^2]: log2(H S / (K N^2)); H = 0 gives
        about -1000 (grey 0)."""
        h = np.maximum(np.asarray(luminous_exposure, float), 1e-300)
        return np.log2(h * (self.iso / (K_METER * self.f_number ** 2)))

    @property
    def _grey_steps(self) -> np.ndarray:
        return _grey_steps(self.iso, self.f_number, self.gamma)

    def grey(self, luminous_exposure: np.ndarray) -> np.ndarray:
        """Grey level uint8: 118 * 2^(ED / gamma), rounded half up, clipped to 0..255.

        Evaluated as the number of grey steps at or below H (one binary search per pixel,
        the same function as the formula up to the last bit at a step).

        >>> int(ExposureModel().grey(np.array([2.0]))[0])  # 2 cd s/m^2 at ISO 100, f/4: ED = 0
        118
        """
        return np.searchsorted(self._grey_steps, luminous_exposure, side="right").astype(np.uint8)

    def pixel_grey(self, h_led: np.ndarray, exposure_s: float, u_led: np.ndarray, u_bg: np.ndarray) -> np.ndarray:
        """Grey of pixels with LED exposure ``h_led`` [cd s/m^2] and uniforms u in [0, 1):
        H_led (1 + nf u_led) + L_bg t_exp (1 + nf u_bg) (u unused when nf = 0)."""
        nf = self.noise_fraction
        h_bg = self.background_luminance_cd_m2 * exposure_s
        if nf == 0:
            return self.grey(h_led + h_bg)
        return self.grey(h_led * (1.0 + nf * u_led) + h_bg * (1.0 + nf * u_bg))

    def background_is_flat(self, exposure_s: float) -> bool:
        """True when the background noise cannot change the background grey level."""
        h0 = self.background_luminance_cd_m2 * exposure_s
        lo, hi = self.grey(np.array([h0, h0 * (1.0 + self.noise_fraction)]))
        return bool(lo == hi)

    def blooming_sigma(self, extent_rows: int, extent_cols: int) -> float:
        """Gaussian sigma [px] of a lamp whose lit pixels span rows x cols (0 = no blooming)."""
        if self.blooming_level <= 1.0 or extent_rows <= 0 or extent_cols <= 0:
            return 0.0
        return (self.blooming_level - 1.0) * math.sqrt(extent_rows * extent_cols) / 6.0


def bloom(patch: np.ndarray, sigma_px: float) -> np.ndarray:
    """``patch + G_sigma * patch`` (zero outside the patch, kernel truncated at 4 sigma)."""
    if sigma_px <= 0:
        return patch
    return patch + ndimage.gaussian_filter(patch, sigma_px, mode="constant", cval=0.0, truncate=4.0)


def bloom_radius(sigma_px: float) -> int:
    """Reach [px] of ``bloom``'s kernel (scipy: int(4 sigma + 0.5))."""
    return int(4.0 * sigma_px + 0.5) if sigma_px > 0 else 0


@functools.lru_cache(maxsize=32)
def _grey_steps(iso: float, f_number: float, gamma: float) -> np.ndarray:
    """Luminous exposures [cd s/m^2] at which the grey level steps up: grey >= n + 1
    iff 118 (H S / (K N^2))^(1/gamma) >= n + 1/2, n = 0..254."""
    steps = ((np.arange(255) + 0.5) / MIDDLE_GREY) ** gamma * (K_METER * f_number ** 2 / iso)
    steps.setflags(write=False)
    return steps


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
    return e / math.ceil(e / rt - 1e-9)


@functools.lru_cache(maxsize=16)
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


def waveform_values(waveform: Waveform | None, times_s: np.ndarray) -> np.ndarray:
    """Relative intensity (K,) of a lamp at ``times_s``; None = constant 1.
    Raise ValueError if the waveform returns a wrong shape or values outside [0, 1]."""
    if waveform is None:
        return np.ones(len(times_s))
    w = np.asarray(waveform(np.asarray(times_s, float)), dtype=float)
    w = np.broadcast_to(w, np.shape(times_s)) if w.ndim == 0 else w
    if w.shape != np.shape(times_s):
        raise ValueError(f"waveform must return shape {np.shape(times_s)}, got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or np.any(w > 1):
        raise ValueError("waveform values must be finite and in [0, 1]")
    return w


# --- projection of lamp faces ------------------------------------------------------------

def camera_from_world(camera, world_from_vehicle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R (K,3,3), c (K,3)): world_from_camera rotations and camera centres [m] for
    vehicle poses (K,4,4); camera coordinates of X are R^T (X - c)."""
    T = world_from_vehicle @ camera.vehicle_from_camera
    return T[:, :3, :3], T[:, :3, 3]


def project_faces(camera, R: np.ndarray, c: np.ndarray, corners_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of lamp face corners (Algorithm 1's LEDS_PROJECTION).

    R, c : (P,3,3), (P,3) pose of each pair (from ``camera_from_world``)
    corners_m : (P,4,3) face corners in the world [m]
    Returns (uv (P,4,2) [px], valid (P,)): valid = all four corners in front (z > 0);
    a face with a corner behind the camera is not drawn.
    """
    p = (corners_m - c[:, None, :]) @ R  # rows (X - c)^T R = (R^T (X - c))^T
    front = p[..., 2] > 1e-6
    valid = front[:, 0] & front[:, 1] & front[:, 2] & front[:, 3]
    (fx, fy), (cx, cy) = camera.intrinsics.focal_length_px, camera.intrinsics.principal_point_px
    z = np.where(front, p[..., 2], np.nan)  # corners behind the camera give NaN
    uv = np.empty(p.shape[:-1] + (2,))
    uv[..., 0] = fx * p[..., 0] / z + cx
    uv[..., 1] = fy * p[..., 1] / z + cy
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
    ``default_rng([seed, crc32(camera name), frame index]).integers(0, [H, W, H, W])``,
    computed by ``_fast_offsets`` (same numbers, a few microseconds) where it applies."""
    offsets = _fast_offsets(seed, camera_name, frame_index, height, width)
    if offsets is None:
        rng = np.random.default_rng([int(seed), zlib.crc32(camera_name.encode()), int(frame_index)])
        offsets = tuple(int(x) for x in rng.integers(0, [height, width, height, width]))
    dy_bg, dx_bg, dy_led, dx_led = offsets
    bg, led = (dy_bg, dx_bg), (dy_led, dx_led)
    if led == bg:  # the two draws must be different texture cells
        led = ((led[0] + height // 2) % height, (led[1] + width // 2 + 1) % width)
    return bg, led


# numpy's SeedSequence (pool of 4 uint32 words, hashmix / mix), PCG64 (128-bit LCG,
# XSL-RR output, 32-bit draws from halves of a 64-bit output) and Generator.integers
# (Lemire's bounded draw, one per element), in Python integers: numpy builds a
# SeedSequence, a PCG64 and a Generator per call (about 15 us); this is a few us.
_M32, _M64, _M128 = (1 << 32) - 1, (1 << 64) - 1, (1 << 128) - 1
_SS_MULT_A, _SS_MULT_B, _SS_MIX_L, _SS_MIX_R = 0x931E8875, 0x58F38DED, 0xCA01F9DD, 0x4973F715
_PCG_MULT = (2549297995355413924 << 64) + 4865540595714422341


def _ss_constants(h: int, mult: int, n: int) -> tuple[int, ...]:
    out = [h]
    for _ in range(n):
        h = (h * mult) & _M32
        out.append(h)
    return tuple(out)


_SS_A = _ss_constants(0x43B0D7E5, _SS_MULT_A, 16)  # hash constant before/after each hashmix
_SS_B = _ss_constants(0x8B51F9DD, _SS_MULT_B, 8)
_SEED_PREFIX: dict = {}


def _ss_hashmix(value: int, i: int) -> int:
    value = ((value ^ _SS_A[i]) * _SS_A[i + 1]) & _M32
    return value ^ (value >> 16)


def _ss_mix(x: int, y: int) -> int:
    r = (_SS_MIX_L * x - _SS_MIX_R * y) & _M32
    return r ^ (r >> 16)


def _seed_prefix(seed_word: int, name_word: int) -> tuple[int, ...]:
    """SeedSequence([seed, name, frame]) mixing up to where the frame word enters
    (pool words 0, 1, 3 and the hashmixes mixed into word 2)."""
    m0, m1, m3 = _ss_hashmix(seed_word, 0), _ss_hashmix(name_word, 1), _ss_hashmix(0, 3)
    m1 = _ss_mix(m1, _ss_hashmix(m0, 4))
    h5 = _ss_hashmix(m0, 5)
    m3 = _ss_mix(m3, _ss_hashmix(m0, 6))
    m0 = _ss_mix(m0, _ss_hashmix(m1, 7))
    h8 = _ss_hashmix(m1, 8)
    m3 = _ss_mix(m3, _ss_hashmix(m1, 9))
    return m0, m1, m3, h5, h8


def _fast_offsets(seed, camera_name: str, frame_index, height: int, width: int):
    """``default_rng([seed, crc32(camera_name), frame_index]).integers(0, [height, width,
    height, width])`` as a tuple of ints, or None outside its domain (every entropy value
    one uint32 word, 1 <= sizes <= 2**32; numpy then does it)."""
    seed, frame_index = int(seed), int(frame_index)
    if not (0 <= seed <= _M32 and 0 <= frame_index <= _M32 and 1 <= height <= 1 << 32 and 1 <= width <= 1 << 32):
        return None
    key = (seed, camera_name)
    pre = _SEED_PREFIX.get(key)
    if pre is None:
        if len(_SEED_PREFIX) > 256:
            _SEED_PREFIX.clear()
        pre = _SEED_PREFIX[key] = _seed_prefix(seed, zlib.crc32(camera_name.encode()))
    m0, m1, m3, h5, h8 = pre
    # SeedSequence pool mixing (remaining steps) and generate_state(4, uint64)
    m2 = _ss_mix(_ss_mix(_ss_hashmix(frame_index, 2), h5), h8)
    m0 = _ss_mix(m0, _ss_hashmix(m2, 10))
    m1 = _ss_mix(m1, _ss_hashmix(m2, 11))
    m3 = _ss_mix(m3, _ss_hashmix(m2, 12))
    m0 = _ss_mix(m0, _ss_hashmix(m3, 13))
    m1 = _ss_mix(m1, _ss_hashmix(m3, 14))
    m2 = _ss_mix(m2, _ss_hashmix(m3, 15))
    b = _SS_B
    w = []
    for i, m in enumerate((m0, m1, m2, m3, m0, m1, m2, m3)):
        v = ((m ^ b[i]) * b[i + 1]) & _M32
        w.append(v ^ (v >> 16))
    # PCG64 seeding: state words little-endian pairs; inc = 2 * initseq + 1
    init_state = (w[1] << 96) | (w[0] << 64) | (w[3] << 32) | w[2]
    inc = (((w[5] << 96) | (w[4] << 64) | (w[7] << 32) | w[6]) << 1 | 1) & _M128
    s = (((inc + init_state) & _M128) * _PCG_MULT + inc) & _M128
    out = []
    spare = None
    for high in (height, width, height, width):
        rng = high - 1
        if rng == 0:
            out.append(0)
            continue
        while True:
            if spare is not None:
                x, spare = spare, None
            else:
                s = (s * _PCG_MULT + inc) & _M128
                r = s >> 122
                n = ((s >> 64) ^ s) & _M64
                if r:
                    n = ((n >> r) | (n << (64 - r))) & _M64
                x, spare = n & _M32, n >> 32
            if rng == _M32:
                out.append(x)
                break
            m = x * high
            if (m & _M32) >= (_M32 - rng) % high:  # Lemire: reject below 2**32 mod high
                out.append(m >> 32)
                break
    return tuple(out)


def noise_at(tex: np.ndarray, offset: tuple[int, int], rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Uniforms at pixels (rows, cols): tex[(r + dy) mod H, (c + dx) mod W]."""
    h, w = tex.shape
    return tex.ravel()[(rows + offset[0]) % h * w + (cols + offset[1]) % w]


def noise_full(tex: np.ndarray, offset: tuple[int, int]) -> np.ndarray:
    """The whole frame's uniforms (H, W), same values as ``noise_at``."""
    return np.roll(tex, (-offset[0], -offset[1]), axis=(0, 1))


@functools.lru_cache(maxsize=4)
def _background_of_texture(model: ExposureModel, exposure_s: float, height: int, width: int) -> np.ndarray:
    tex = noise_texture(model.seed, height, width)
    img = model.pixel_grey(np.zeros(1), exposure_s, np.zeros(1), tex)
    img.setflags(write=False)
    return img


def background_image(model: ExposureModel, exposure_s: float, height: int, width: int, bg_offset: tuple[int, int]) -> np.ndarray:
    """Grey levels (H, W) uint8 of a frame without lamps (a fresh, writable array).

    Flat when the noise cannot change the level (the usual night case); otherwise the
    background grey of the whole texture, computed once, rolled to the frame's offset.
    """
    flat = _flat_background(model, float(exposure_s))
    if flat is not None:
        return np.full((height, width), flat, dtype=np.uint8)
    return noise_full(_background_of_texture(model, float(exposure_s), height, width), bg_offset)


@functools.lru_cache(maxsize=32)
def _flat_background(model: ExposureModel, exposure_s: float) -> int | None:
    """The background grey when the noise cannot change it, else None."""
    if model.noise_fraction == 0 or model.background_is_flat(exposure_s):
        return int(model.pixel_grey(np.zeros(1), exposure_s, None, None)[0] if model.noise_fraction == 0
                   else model.pixel_grey(np.zeros(1), exposure_s, np.zeros(1), np.zeros(1))[0])
    return None
