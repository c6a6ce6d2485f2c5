"""Synthetic phone photos of LED tags blinking square-wave tones (Luxapose's setting).

What the tone decoder (``positioning.vlc.photo``) must survive on a real photo,
rendered on purpose: round lamps 100-250 px across, square waves of 1-10 kHz with
duty cycles 0.25-0.75, an exposure that is a fraction of the tone period (each row
integrates the waveform over it), a line every ~21 us, stripe tops that saturate and
bloom, the lens's Gaussian blur, shot and read noise, the phone's tone curve (gamma),
an ambient background with a gradient, lamps cut by the image edge, JPEG compression,
and portrait frames stored rotated (the scan then advances along the columns).

Pixel convention (positioning.camera): (u, v) = (column, row) of the *stored* image,
(0, 0) the centre of the top-left pixel. On the sensor, row r is exposed over
[r T + t0, r T + t0 + e] (T the row time, e the exposure [s]).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

# Luxapose's camera (Nokia Lumia 1020): 7712 x 4352 px, a row every ~21 us.
FULL_SIZE_PX = (7712, 4352)
ROW_TIME_S = 21e-6

# Tones 1-10 kHz, geometric (ratio 10^(1/13) = 1.19: neighbours 19 % apart).
DEFAULT_TONES_HZ = tuple(float(round(1000 * 10 ** (k / 13))) for k in range(14))


@dataclass(frozen=True)
class Lamp:
    """One LED tag: centre (u, v) on the sensor [px], radius [px], tone [Hz] (0 =
    steady light), duty cycle, phase [s], relative brightness; or, with ``chips``, a
    repeated Manchester packet of chips ``chip_s`` long."""

    u: float
    v: float
    radius_px: float
    frequency_hz: float
    duty: float = 0.5
    phase_s: float = 0.0
    brightness: float = 1.0
    chips: tuple[float, ...] | None = None  # a Manchester packet's chip levels instead of a tone
    chip_s: float = 0.0                     # one chip [s] (with ``chips``)


@dataclass(frozen=True)
class PhotoSpec:
    """A photo's sensor and processing; sizes are the sensor's (scan along its rows)."""

    width_px: int
    height_px: int
    lamps: tuple[Lamp, ...]
    row_time_s: float = ROW_TIME_S
    exposure_s: float = 40e-6           # [s]
    peak_grey: float = 400.0            # an 'on' lamp's linear grey before clipping [grey]
    full_well_grey: float = 255.0       # where the sensor saturates [grey]
    bloom_fraction: float = 0.3         # share of the charge above full well spread around [-]
    bloom_sigma_px: float = 4.0         # [px]
    blur_sigma_px: float = 1.0          # lens PSF [px]
    ambient_grey: float = 12.0          # background level at the centre [grey]
    ambient_gradient: float = 0.5       # relative change of the background across the frame [-]
    gain_grey_per_e: float = 0.25       # shot noise: variance = gain * linear grey [grey^2]
    read_noise_grey: float = 1.5        # [grey]
    gamma: float = 1 / 2.2              # tone curve: stored = 255 (linear / 255) ** gamma
    jpeg_quality: int | None = 90       # None: a lossless PNG-like frame
    rotate: bool = False                # portrait: stored rotated, scan along the columns
    tint_bgr: tuple[float, float, float] | None = None  # a colour JPEG (4:2:0 chroma) of this white [-]; None: grey
    seed: int = 0


def row_levels(lamp: Lamp, rows: np.ndarray, row_time_s: float, exposure_s: float) -> np.ndarray:
    """Mean 'on' fraction of the lamp's square wave (or chips) over each row's exposure [0, 1]."""
    if lamp.chips is not None:
        from drive_sim.vlc import ChipWaveform

        wave = ChipWaveform(np.asarray(lamp.chips), lamp.chip_s, t0_s=-lamp.phase_s)
        return wave.mean_over(rows * row_time_s + 0.5 * exposure_s, exposure_s)
    if lamp.frequency_hz <= 0:
        return np.ones(rows.shape)
    f, d = lamp.frequency_hz, lamp.duty

    def on_time(t):  # on-time of the wave in [0, t] [s]; the wave is on in [0, d / f) of each period
        x = t * f
        return (np.floor(x) * d + np.minimum(x - np.floor(x), d)) / f

    t0 = rows * row_time_s + lamp.phase_s
    return (on_time(t0 + exposure_s) - on_time(t0)) / exposure_s


def render(spec: PhotoSpec) -> np.ndarray:
    """The stored 8-bit grey image (JPEG round trip when ``jpeg_quality``), shape
    (H, W), or (W, H) rotated."""
    rng = np.random.default_rng(spec.seed)
    h, w = spec.height_px, spec.width_px
    # ambient background: a smooth gradient, rendered small and upscaled
    yy, xx = np.mgrid[0:9, 0:9] / 8.0
    small = spec.ambient_grey * (1 + spec.ambient_gradient * (0.6 * (xx - 0.5) + 0.4 * (yy - 0.5)))
    img = cv2.resize(small.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    excess = np.zeros_like(img) if spec.bloom_fraction > 0 else None
    margin = int(np.ceil(3 * max(spec.blur_sigma_px, spec.bloom_sigma_px))) + 2
    for lamp in spec.lamps:
        r0, r1 = max(0, int(lamp.v - lamp.radius_px) - margin), min(h, int(lamp.v + lamp.radius_px) + margin + 1)
        c0, c1 = max(0, int(lamp.u - lamp.radius_px) - margin), min(w, int(lamp.u + lamp.radius_px) + margin + 1)
        if r0 >= r1 or c0 >= c1:
            continue
        rows = np.arange(r0, r1)
        cols = np.arange(c0, c1)
        rho = np.hypot(cols[None, :] - lamp.u, rows[:, None] - lamp.v)
        cover = np.clip(lamp.radius_px + 0.5 - rho, 0, 1)  # antialiased disc
        face = cover * (1 - 0.15 * np.clip(rho / lamp.radius_px, 0, 1) ** 2)  # diffuser fall-off
        level = row_levels(lamp, rows, spec.row_time_s, spec.exposure_s)
        img[r0:r1, c0:c1] += (spec.peak_grey * lamp.brightness * face * level[:, None]).astype(np.float32)
    if spec.bloom_fraction > 0:  # charge above full well spills into the neighbours
        over = np.maximum(img - spec.full_well_grey, 0)
        if over.any():
            spread = cv2.GaussianBlur(over, (0, 0), spec.bloom_sigma_px)
            img = img - spec.bloom_fraction * over + spec.bloom_fraction * spread
    if spec.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), spec.blur_sigma_px)
    img = np.minimum(img, spec.full_well_grey)
    # shot + read noise on the linear signal
    sigma = np.sqrt(spec.gain_grey_per_e * img + spec.read_noise_grey ** 2)
    img += sigma * rng.standard_normal(img.shape, dtype=np.float32)
    img = np.clip(img, 0, spec.full_well_grey) / spec.full_well_grey
    out = np.clip(255 * img ** spec.gamma + 0.5, 0, 255).astype(np.uint8)
    if spec.rotate:
        out = np.ascontiguousarray(np.rot90(out))  # portrait: sensor column c -> stored row W-1-c
    if spec.tint_bgr is not None:  # the phone's colour image of a tinted white
        out = np.clip(out[..., None] * np.asarray(spec.tint_bgr, np.float32) + 0.5, 0, 255).astype(np.uint8)
    if spec.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(spec.jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    elif out.ndim == 3:
        out = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)
    return out


def stored_pixel(spec: PhotoSpec, lamp: Lamp) -> tuple[float, float]:
    """A lamp's centre (u, v) in the stored image (np.rot90: stored (u, v) = (v, W-1-u))."""
    if spec.rotate:
        return lamp.v, spec.width_px - 1 - lamp.u
    return lamp.u, lamp.v


@dataclass(frozen=True)
class RandomPhoto:
    """A seeded random photo and its truth: the spec, and for each lamp the index of
    its tone in ``tones_hz``."""

    spec: PhotoSpec
    tone_ids: tuple[int, ...]
    tones_hz: tuple[float, ...] = field(default=DEFAULT_TONES_HZ)


def random_photo(seed: int, width_px: int = 1600, height_px: int = 1200, lamps: int = 4,
                 tones_hz: tuple[float, ...] = DEFAULT_TONES_HZ, rotate: bool | None = None,
                 radius_px: tuple[float, float] = (50.0, 125.0), edge_lamp: bool | None = None,
                 peak: tuple[float, float] = (0.8, 2.0), blur_px: tuple[float, float] = (0.5, 1.3)) -> RandomPhoto:
    """A photo with ``lamps`` non-overlapping round lamps, each a random listed tone,
    duty 0.25-0.75, random phase; exposure 15-60 us, blur sigma ``blur_px`` (0.5-1.3 px),
    an 'on' lamp ``peak`` times full well (0.8-2: stripe tops clip and bloom),
    ambient 5-40 grey, JPEG quality 75-95, half of them colour JPEGs of a tinted white;
    with probability 1/2 (or ``edge_lamp``) one lamp is cut by one of the frame's four
    edges (a third to two thirds of it visible), and with probability 1/2 (or
    ``rotate``) it is stored rotated (scan along the columns)."""
    rng = np.random.default_rng(seed)
    rotate = bool(rng.random() < 0.5) if rotate is None else rotate
    edge_lamp = bool(rng.random() < 0.5) if edge_lamp is None else edge_lamp
    placed: list[Lamp] = []
    ids: list[int] = []
    for k in range(lamps):
        for _ in range(200):
            r = rng.uniform(*radius_px)
            if edge_lamp and k == 0:  # cut by one of the four edges
                inside = rng.uniform(0.35, 0.65) * 2 * r
                side = int(rng.integers(4))
                if side < 2:  # left or right: every row keeps a shorter chord
                    u = inside - r if side == 0 else width_px - inside + r
                    v = rng.uniform(r, height_px - r)
                else:  # top or bottom: the scan sees fewer rows
                    u = rng.uniform(r, width_px - r)
                    v = inside - r if side == 2 else height_px - inside + r
            else:
                u, v = rng.uniform(r + 5, width_px - r - 5), rng.uniform(r + 5, height_px - r - 5)
            # apart by more than a 1 kHz period along the scan (the detector closes stripe gaps)
            if all(np.hypot(u - p.u, v - p.v) > r + p.radius_px + 60 for p in placed):
                break
        else:
            raise ValueError(f"cannot place {lamps} lamps of radius {radius_px} in {width_px} x {height_px}")
        tone = int(rng.integers(len(tones_hz)))
        placed.append(Lamp(u, v, r, tones_hz[tone], duty=rng.uniform(0.25, 0.75),
                           phase_s=rng.uniform(0, 1 / tones_hz[tone]), brightness=rng.uniform(0.8, 1.2)))
        ids.append(tone)
    spec = PhotoSpec(width_px, height_px, tuple(placed), exposure_s=rng.uniform(15e-6, 60e-6),
                     peak_grey=255 * rng.uniform(*peak), blur_sigma_px=rng.uniform(*blur_px),
                     ambient_grey=rng.uniform(5, 40), jpeg_quality=int(rng.integers(75, 96)), rotate=rotate,
                     tint_bgr=(tuple(rng.uniform(0.85, 1.0, 3)) if rng.random() < 0.5 else None), seed=seed)
    return RandomPhoto(spec, tuple(ids), tuple(tones_hz))


def with_packets(photo: RandomPhoto, packet) -> tuple[PhotoSpec, tuple[int, ...]]:
    """The same photo with each lamp repeating a Manchester packet
    (``positioning.vlc.packet.ManchesterPacket``) of a seeded random code instead of
    its tone, exposed for half a chip: the spec and the codes."""
    rng = np.random.default_rng([photo.spec.seed, 9])
    codes = tuple(int(c) for c in rng.integers(0, 1 << packet.id_bits, len(photo.spec.lamps)))
    lamps = tuple(replace(lamp, chips=tuple(np.where(packet.chips(code) == 1, 1.0, packet.off_level)),
                          chip_s=packet.chip_s, phase_s=float(rng.uniform(0, packet.period_s)))
                  for lamp, code in zip(photo.spec.lamps, codes))
    return replace(photo.spec, lamps=lamps, exposure_s=0.5 * packet.chip_s), codes
