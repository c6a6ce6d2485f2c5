"""Synthetic phone photos of LED tags blinking square-wave tones (Luxapose's setting).

What the tone decoder (``positioning.vlc.photo``) must survive on a real photo,
rendered on purpose, in two seeded classes:

- ``random_photo``: round lamps 100-250 px across, square waves of 1-10 kHz with duty
  cycles 0.25-0.75, an exposure that is a fraction of the tone period (each row
  integrates the waveform over it), a line every ~21 us, stripe tops that saturate and
  bloom, the lens's Gaussian blur, shot and read noise, the phone's tone curve (gamma),
  an ambient background with a gradient, lamps cut by the image edge, JPEG
  compression, and portrait frames stored rotated (the scan then advances along the
  columns).
- ``realistic_photo``: what the real Luxapose photo (``../shared/real/luxapose``) has
  and the first class lacks: small lamps (20-40 px) whose saturated core is a bar-shaped
  superellipse, not a disc, a glow around each striped like the lamp (the glow is
  exposed row by row too) with fully dark gaps, out to ~3 radii along the scan,
  each cycle of a tone its own brightness, reflections whose stripes are in phase with
  their lamp's, a black background under a black level, JPEG.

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

# The realistic class's tones: Luxapose's tags, 2-5 kHz in steps of 500 Hz (neighbours 10-25 % apart).
REALISTIC_TONES_HZ = tuple(float(f) for f in range(2000, 5001, 500))


@dataclass(frozen=True)
class Lamp:
    """One LED tag: centre (u, v) on the sensor [px], radius [px], tone [Hz] (0 =
    steady light), duty cycle, phase [s], relative brightness; or, with ``chips``, a
    repeated Manchester packet of chips ``chip_s`` long.

    The face is a superellipse |x / (aspect r)|^p + |y / r|^p <= 1 (x across the scan,
    y along it; p = ``shape_power``: 2 an ellipse, 3-8 the rounded bar of a real lamp's
    saturated core), its edge a linear ramp ``edge_px`` wide (1: antialiased). ``glow``
    adds a scattered glow around it: ``glow`` of the face's linear level at its edge,
    falling by e every ``glow_px`` outside it along the scan (``glow_across`` times
    faster across it beyond the face's sides), exposed row by row like the face (so
    striped). ``cycle_spread``: each cycle of the tone has its own brightness, uniform
    in [1 - spread, 1] of the face's, drawn from ``cycle_seed`` (a reflection shares
    its lamp's). ``reflection_of``: the index of the lamp this blob mirrors (same tone,
    phase and cycles: its stripes are in phase with the lamp's); None for a lamp."""

    u: float
    v: float
    radius_px: float
    frequency_hz: float
    duty: float = 0.5
    phase_s: float = 0.0
    brightness: float = 1.0
    chips: tuple[float, ...] | None = None  # a Manchester packet's chip levels instead of a tone
    chip_s: float = 0.0                     # one chip [s] (with ``chips``)
    aspect: float = 1.0                     # half-size across the scan / along it [-]
    shape_power: float = 2.0                # superellipse exponent of the face [-]
    glow: float = 0.0                       # glow at the face's edge / face level, linear [-]
    glow_px: float = 0.0                    # e-folding length of the glow outside the face [px]
    glow_across: float = 1.0                # the glow falls off this much faster across the scan [-]
    cycle_spread: float = 0.0               # per-cycle brightness spread [-]
    cycle_seed: int = 0
    reflection_of: int | None = None
    edge_px: float = 1.0                    # width of the face's edge ramp [px] (1: an antialiased edge)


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
    gamma: float = 1 / 2.2              # tone curve: stored = 255 ((linear - black) / (255 - black)) ** gamma
    black_grey: float = 0.0             # black level cut before the tone curve [linear grey]
    jpeg_quality: int | None = 90       # None: a lossless PNG-like frame
    rotate: bool = False                # portrait: stored rotated, scan along the columns
    tint_bgr: tuple[float, float, float] | None = None  # a colour JPEG (4:2:0 chroma) of this white [-]; None: grey
    seed: int = 0


def row_levels(lamp: Lamp, rows: np.ndarray, row_time_s: float, exposure_s: float) -> np.ndarray:
    """Mean 'on' fraction of the lamp's square wave (or chips) over each row's exposure [0, 1]."""
    if lamp.chips is not None:
        from drive_sim.world.vlc import ChipWaveform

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


def cycle_gains(lamp: Lamp, rows: np.ndarray, row_time_s: float, exposure_s: float) -> np.ndarray:
    """Each row's share of its tone cycle's brightness (``Lamp.cycle_spread``): the
    cycle at the row's mid-exposure, gains uniform in [1 - spread, 1] per cycle index
    from ``cycle_seed`` (so a reflection, drawn from its lamp's seed, has its cycles)."""
    if lamp.cycle_spread <= 0 or lamp.frequency_hz <= 0 or lamp.chips is not None:
        return np.ones(rows.shape)
    k = np.floor((rows * row_time_s + 0.5 * exposure_s + lamp.phase_s) * lamp.frequency_hz).astype(np.int64)
    gains = np.random.default_rng([lamp.cycle_seed, 7]).uniform(1 - lamp.cycle_spread, 1.0, int(k.max()) + 1)
    return gains[k]


def lamp_grey(lamp: Lamp, rows: np.ndarray, cols: np.ndarray, spec: PhotoSpec) -> np.ndarray:
    """The lamp's linear grey over its window before blur: face and glow, each row
    exposed to its share of the waveform."""
    r = lamp.radius_px
    dx, dy = (cols[None, :] - lamp.u) / lamp.aspect, rows[:, None] - lamp.v

    def radius(dx):  # the superellipse's radius through each pixel [px]
        if lamp.shape_power == 2:
            return np.hypot(dx, dy)
        p = lamp.shape_power
        return r * ((np.abs(dx) / r) ** p + (np.abs(dy) / r) ** p) ** (1 / p)

    rho = radius(dx)
    cover = np.clip((r - rho) / lamp.edge_px + 0.5, 0, 1)  # the face, its edge a ramp (1 px: antialiased)
    face = cover * (1 - 0.15 * np.clip(rho / r, 0, 1) ** 2)  # diffuser fall-off
    if lamp.glow > 0:
        beyond = np.maximum(np.abs(dx) - r, 0)  # across the scan, beyond the face's side
        across = np.minimum(np.abs(dx), r) + lamp.glow_across * beyond
        face = face + lamp.glow * np.exp(-np.maximum(radius(across) - r, 0) / lamp.glow_px)
    level = row_levels(lamp, rows, spec.row_time_s, spec.exposure_s) * cycle_gains(lamp, rows, spec.row_time_s,
                                                                                   spec.exposure_s)
    return (spec.peak_grey * lamp.brightness * face * level[:, None]).astype(np.float32)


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
        reach = margin  # the glow, out to where it is 0.05 linear grey
        if lamp.glow > 0:
            reach += int(np.ceil(lamp.glow_px * max(np.log(spec.peak_grey * lamp.brightness * lamp.glow / 0.05), 0)))
        across = lamp.radius_px * lamp.aspect
        r0, r1 = max(0, int(lamp.v - lamp.radius_px) - reach), min(h, int(lamp.v + lamp.radius_px) + reach + 1)
        c0, c1 = max(0, int(lamp.u - across) - reach), min(w, int(lamp.u + across) + reach + 1)
        if r0 >= r1 or c0 >= c1:
            continue
        img[r0:r1, c0:c1] += lamp_grey(lamp, np.arange(r0, r1), np.arange(c0, c1), spec)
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
    img = np.clip((img - spec.black_grey) / (spec.full_well_grey - spec.black_grey), 0, 1)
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


def _distinct_tone(rng: np.random.Generator, taken: list[int], n_tones: int) -> int:
    """A random tone index not yet in the photo while one is left (a tone is a lamp's ID:
    two lamps of one tone are one ID twice); redrawn on a repeat, so a photo without one
    draws as it did before this rule."""
    tone = int(rng.integers(n_tones))
    while tone in taken and len(set(taken)) < n_tones:
        tone = int(rng.integers(n_tones))
    return tone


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
    """A photo with ``lamps`` non-overlapping round lamps, each a random listed tone (no
    two alike while tones are left), duty 0.25-0.75, random phase; exposure 15-60 us,
    blur sigma ``blur_px`` (0.5-1.3 px),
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
        tone = _distinct_tone(rng, ids, len(tones_hz))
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


def realistic_photo(seed: int, width_px: int = 1200, height_px: int = 900, lamps: int = 4,
                    tones_hz: tuple[float, ...] = REALISTIC_TONES_HZ, rotate: bool | None = None,
                    reflection: bool | None = None, edge_lamp: bool | None = None) -> RandomPhoto:
    """A photo like Luxapose's real ones (``../shared/real/luxapose``, measured there):
    small lamps whose saturated core is a bar, not a disc, in a glow striped out to ~3
    radii along the scan, on a black background. No two lamps share a tone (while
    tones are left); tones from ``REALISTIC_TONES_HZ`` (2-5 kHz).

    Each lamp: 20-40 px along the scan (``radius_px`` 10-20), 1-1.5x that across, a
    superellipse face of power 3-8 (its bars as wide across the scan at the core's ends
    as in its middle) whose edge ramps over 0.2-0.5 of its radius, duty 0.3-0.6, 2-8x
    full well (the core's bars clip flat). A glow that stores 10-45 % of white just
    outside the face and 2 % of white 1.3-3 radii further out along the scan (the real
    lamps: 12-50 %, and 2 % 1.3-3 radii out), falling 1.5-2.5x faster across it beyond
    the face's sides (real glows reach ~1.5x as far along the scan as across), striped
    like the face with fully dark gaps; each tone cycle's brightness uniform in
    [1 - s, 1], s in 0-0.6, so from bar to bar the heights fall by the glow's fall-off
    over a period (2-10x) and vary by up to 2.5x more. Exposure 20-60 us, blur sigma
    0.5-1.2 px, ambient 0-2 grey and read noise 1-2 grey cut by a black level 2.5
    read-noise sigmas above the ambient and a tone curve of gamma 0.7-1 (the stored
    background is 0-2 grey, as real), JPEG quality 80-95, half of them colour JPEGs of
    a bluish white (4:2:0 chroma), half stored rotated (scan along the columns).

    With probability 1/2 (or ``reflection``) a reflection of one lamp: an elliptical
    blob 50-90 x 12-20 px (its long side along or across the scan), 5-50 % of its lamp's
    brightness, its stripes in phase with the lamp's (the same waveform and cycles); it
    is appended to ``spec.lamps`` after the lamps, with ``reflection_of`` set, and
    ``tone_ids`` covers the lamps only (a reflection has no ID). With probability 1/4 (or
    ``edge_lamp``) one lamp is cut by an edge across the scan (its glow cut on one side;
    0.6-0.9 of its face visible)."""
    rng = np.random.default_rng([seed, 20140227])
    rotate = bool(rng.random() < 0.5) if rotate is None else rotate
    reflection = bool(rng.random() < 0.5) if reflection is None else reflection
    edge_lamp = bool(rng.random() < 0.25) if edge_lamp is None else edge_lamp
    gamma = rng.uniform(0.7, 1.0)
    read_noise = rng.uniform(1.0, 2.0)
    ambient = rng.uniform(0.0, 2.0)
    black = ambient + 2.5 * read_noise
    full_well = 255.0
    peak = full_well * rng.uniform(2.0, 8.0)

    def linear(stored_fraction):  # the linear grey that stores this fraction of white
        return black + (full_well - black) * stored_fraction ** (1 / gamma)

    placed: list[Lamp] = []
    ids: list[int] = []
    extents: list[float] = []  # each blob's reach, face and glow [px]
    n_blobs = lamps + int(reflection)
    for k in range(n_blobs):
        source = placed[int(rng.integers(lamps))] if k == lamps else None
        for _ in range(500):
            if source is None:
                r = rng.uniform(10.0, 20.0)
                aspect = rng.uniform(1.0, 1.5)
                glow_edge = rng.uniform(0.1, 0.45)  # stored fraction of white just outside the face
                fall_px = rng.uniform(1.3, 3.0) * r  # ... down to 2 % of white this far out
                brightness = rng.uniform(0.8, 1.2)
                glow = (linear(glow_edge) - ambient) / (peak * brightness)
                glow_px = fall_px / np.log((linear(glow_edge) - ambient) / (linear(0.02) - ambient))
                glow_across = rng.uniform(1.5, 2.5)
                power = rng.uniform(3.0, 8.0)
                edge = rng.uniform(0.2, 0.5) * r
            else:  # an elongated reflection, dimmer than its lamp
                long_px, short_px = rng.uniform(25.0, 45.0), rng.uniform(6.0, 10.0)
                r, aspect = (long_px, short_px / long_px) if rng.random() < 0.5 else (short_px, long_px / short_px)
                brightness = source.brightness * rng.uniform(0.05, 0.5)
                glow, glow_px, glow_across = source.glow, 0.5 * source.glow_px, source.glow_across
                power, edge = 2.0, 0.3 * short_px
            reach = r * max(aspect, 1.0) + glow_px * max(np.log(peak * brightness * glow / 0.5), 0) if glow else r
            if edge_lamp and k == 0:  # cut by an edge across the scan: a side of its glow is lost
                inside = rng.uniform(0.6, 0.9) * 2 * r
                v = inside - r if rng.random() < 0.5 else height_px - inside + r
                u = rng.uniform(r * aspect + 5, width_px - r * aspect - 5)
            else:
                u = rng.uniform(reach + 5, width_px - reach - 5)
                v = rng.uniform(reach + 5, height_px - reach - 5)
            if all(np.hypot(u - p.u, v - p.v) > reach + e + 10 for p, e in zip(placed, extents)):
                break
        else:
            raise ValueError(f"cannot place {n_blobs} lamps in {width_px} x {height_px}")
        if source is None:
            tone = _distinct_tone(rng, ids, len(tones_hz))
            f = tones_hz[tone]
            lamp = Lamp(u, v, r, f, duty=rng.uniform(0.3, 0.6), phase_s=rng.uniform(0, 1 / f),
                        brightness=brightness, aspect=aspect, shape_power=power, glow=glow, glow_px=glow_px,
                        glow_across=glow_across,
                        cycle_spread=rng.uniform(0.0, 0.6), cycle_seed=int(rng.integers(1 << 31)), edge_px=edge)
            ids.append(tone)
        else:
            lamp = replace(source, u=u, v=v, radius_px=r, aspect=aspect, brightness=brightness, shape_power=power,
                           glow=glow, glow_px=glow_px, glow_across=glow_across, edge_px=edge,
                           reflection_of=placed.index(source))
        placed.append(lamp)
        extents.append(reach)
    spec = PhotoSpec(width_px, height_px, tuple(placed), exposure_s=rng.uniform(20e-6, 60e-6), peak_grey=peak,
                     full_well_grey=full_well, bloom_fraction=0.0, blur_sigma_px=rng.uniform(0.5, 1.2),
                     ambient_grey=ambient, ambient_gradient=0.5, read_noise_grey=read_noise,
                     gamma=gamma, black_grey=black, jpeg_quality=int(rng.integers(80, 96)), rotate=rotate,
                     tint_bgr=((1.0, 0.97, 0.85) if rng.random() < 0.5 else None), seed=seed)
    return RandomPhoto(spec, tuple(ids), tuple(tones_hz))
