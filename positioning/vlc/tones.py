"""Tone decoding (Luxapose's scheme): a lamp's ID is the frequency of its square wave.

A rolling-shutter camera exposes row r over [r T, r T + e] (T the row time [s], e the
exposure [s]): each row integrates the lamp's waveform over its own window, so a lamp
blinking at f shows stripes with a period of 1 / (f T) rows along the scan axis. The
decoder turns one blob into a *row profile* and estimates f from it.

Row profile, of a lamp's own stripes (``row_profile``): for each row of the blob the
mean of the background-subtracted grey over the blob's pixels in that row (its chord),
so a round lamp's short top and bottom chords weigh the same grey as its wide middle;
the weight of a row is its chord's width [px] (the mean of w pixels has 1/w of a
pixel's noise variance).

Row profile over a lamp's glow (``glow_bars``, from ``positioning.vlc.photo``): a real
lamp's core is a few saturated bars (1.5-2.5 periods), and its stripes go on in its
glow, bar after bar falling 2-10x, with fully dark gaps between. The bars that chain out
from the core (each a local maximum standing ``BAR_DEPTH`` of its height above its dips)
are kept, and every row is divided by an envelope through the bars' tops, log-linear
between them (a glow falling off exponentially), flat beyond the outermost and clipped at
1, so each bar reads 1 and each gap 0 whatever its height (the envelopes tried before
this one: docs/vlc.md, "How the tone decoder was chosen").

Frequency (``estimate_tone``), in two steps:

1. Coarse: a least-squares periodogram (``_periodogram``): for trial frequencies
   ``GRID_STEP`` natural bins apart across the band, the fraction of the profile's
   weighted variance that a sinusoid explains, fitted jointly with a quadratic trend
   (the lamp's dome, vignetting, a background gradient); its highest peak. A maximum
   at the band's lowest frequency is no tone but a shape the trend leaves (a steady
   lamp cut by the frame's edge). The natural resolution of N rows is 1 / (N T): 476 Hz
   for 100 rows of 21 us, a quarter of a 2 kHz tone's frequency, so this step only
   brackets the tone. (Not an FFT: a window loses the fundamental of a lamp showing
   2.5 cycles.)
2. Fine: weighted least squares of the profile on [1, t, t^2, cos 2 pi k f t,
   sin 2 pi k f t for k = 1..HARMONICS] (linear for a fixed f), minimised over f within
   a grid step of the coarse peak (bounded Brent). For a sinusoid in white noise
   this is the maximum-likelihood frequency; the harmonics let a square wave of any
   duty cycle, clipped stripe tops included, fit without bias (a harmonic above the
   row rate's Nyquist limit aliases, and the sampled cosine aliases with it, so the
   model stays right). Fitting the trend jointly with the tone matters when a blob
   shows only two cycles (1 kHz on a 100-row lamp): subtracting a trend first would
   bend the tone. On a pure sinusoid in white noise the error is within 1.6x the
   Cramer-Rao bound (tests/test_vlc_tones.py).

What limits the error: the number of cycles the blob shows (frequency error of a fit
~ noise / (amplitude x cycles x sqrt(rows))), and the shape the model leaves out when
few cycles show: clipped stripe tops, blooming, blur and the tone curve sharpen or
skew the wave beyond three harmonics (JPEG and noise matter little). A glow profile
joins bars of different heights and widths (the core's saturated bars are wider than
its glow's): the bars at its ends are off by up to ~0.15 period, so its error is up to
~0.15 / cycles. The row time T is taken as given: a relative error in T is the same
relative error in f. Measured error budgets: docs/vlc.md.

Confidence: how far the tone can be trusted, the product of three factors in [0, 1]:

- ``r2``, the fraction of the detrended profile's weighted variance the tone model
  explains: 0.05-0.25 for pure noise of ~100 rows (the best of many trial frequencies;
  steady lamps in photos reach 0.24), above 0.8 for visible stripes. Below
  ``MIN_CONFIDENCE_TONE`` no frequency is reported.
- the cycles shown, a ramp from 0 to 1 over ``CORE_CYCLES`` for a lamp's own stripes
  and over ``GLOW_CYCLES`` for a glow profile (above).
- the ``spread``, the largest relative change of the frequency when half a period is
  trimmed off either end of the profile (the tone refitted): 1 - spread /
  ``MAX_SPREAD``, 0 beyond (a fit held by its end bars moves; a lock on the wrong
  number of cycles jumps).

The ramps and ``MAX_SPREAD`` were chosen on the synthetic sets (a grid over both ramps'
ends and 1-5 % of spread) for no wrong tone at ``MIN_CONFIDENCE_ID`` and the most right
ones (``docs/tones_eval.json``; the figures: docs/vlc.md).
Frequency uncertainty ``sigma_hz``: from the curvature of the residual at its minimum
(the Cramer-Rao form for the fit), floored by ``REL_FLOOR`` of f for what the model
leaves out.

Classification (``classify``): the ID is k only when the confidence reaches
``MIN_CONFIDENCE_ID``, 3 sigma is within ``REL_TOL`` of f, |f - f_k| <= ``REL_TOL`` f_k,
and no other listed tone lies within ``REL_TOL`` + 3 sigma of f. An unlisted tone or
two listed ones in reach (ambiguous) give no ID: never a guess. ``REL_TOL`` = 3 % is
above the worst error of a tone at ``MIN_CONFIDENCE_ID`` measured on synthetic phone
photos (0.5 % on the clean set, 0.8 % with harder saturation and blur, 1.6 % on the
realistic set; of all the tones reported on the first two, 1.7 % and 2.3 %:
``docs/tones_eval.json``); a tone that lands further off gets no ID, not a wrong one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import find_peaks

# Harmonics of the tone in the least-squares model (1 = pure sinusoid). Three fit a
# square wave of duty 0.2-0.8 to within the noise of a blurred, JPEG-compressed photo.
HARMONICS = 3

# Fewest cycles a blob must show to decode a tone [cycles]; below, frequency is None.
MIN_CYCLES = 1.5

# Step of the coarse periodogram's grid [natural bins 1 / (N T)].
GRID_STEP = 0.25

# Confidence (R^2) below which no frequency is reported (noise fits reach ~0.3).
MIN_CONFIDENCE_TONE = 0.35

# Confidence below which no ID is given even for a single candidate tone.
MIN_CONFIDENCE_ID = 0.5

# Relative tolerance of a tone match and relative floor of sigma_hz [fraction of f].
REL_TOL = 0.03
REL_FLOOR = 0.005

# Degree of the polynomial trend fitted with the tone (the lamp's dome, a gradient).
TREND_DEGREE = 2

# Rows whose chord is under this fraction of the blob's widest are left out.
MIN_CHORD_FRACTION = 0.3

# Fewest rows of a profile that can carry a tone [rows].
MIN_ROWS = 8

# A bar of a lamp's glow stands this fraction of its height above the dips beside it.
BAR_DEPTH = 0.5

# The confidence ramps from 0 to full over these cycles shown [cycles]: one lamp's own
# stripes (the old set: 2.1 cycles and up within 1.7 %), and a lamp's core joined to its
# glow's bars (the realistic set: 16 of 34 tones under 3 cycles > 3 % off, 10 of 74 at
# 3-4 cycles, 1 of 103 at 4-5, 1 of 587 above).
CORE_CYCLES = (1.5, 2.5)
GLOW_CYCLES = (3.0, 5.0)

# The confidence reaches 0 when trimming half a period off an end moves the frequency
# by this fraction of it (the old set's right tones move 0.01 % at the median, 0.6 %
# at the 99th percentile; 26 of the realistic set's 28 wrong ones more than 0.5 %).
MAX_SPREAD = 0.02


@dataclass(frozen=True)
class RowProfile:
    """A blob's background-subtracted row profile along the scan axis.

    grey : array, shape (N,)
        Mean grey above background of the blob's pixels in each row [grey levels].
    weight : array, shape (N,)
        Pixels of the blob in each row [px]; 0 for a row without any.
    row_time_s : float
        Time between successive rows [s]; row n is read at n * row_time_s.
    glow : bool
        The profile joins a lamp's core to the bars of its glow (``glow_bars``): bars of
        different heights and widths, so it needs more cycles (``GLOW_CYCLES``) than one
        lamp's own stripes (``CORE_CYCLES``) for a confident tone.
    """

    grey: np.ndarray
    weight: np.ndarray
    row_time_s: float
    glow: bool = False

    def __post_init__(self):
        if self.grey.shape != self.weight.shape or self.grey.ndim != 1:
            raise ValueError(f"grey and weight need the same shape (N,), got {self.grey.shape} and {self.weight.shape}")
        if not self.row_time_s > 0:
            raise ValueError(f"row_time_s must be > 0, got {self.row_time_s!r}")

    @property
    def rows(self) -> int:
        return int(np.count_nonzero(self.weight > 0))


def row_profile(foreground: np.ndarray, mask: np.ndarray, row_time_s: float) -> RowProfile:
    """The row profile of one blob; rows whose chord is under ``MIN_CHORD_FRACTION``
    of the widest get weight 0 (all their pixels are near the lamp's edge, dimmed by
    the blur: a round lamp's first and last ~5 % of rows).

    foreground : array, shape (R, C)
        Grey minus background over the blob's box; axis 0 is the scan axis.
    mask : array of bool, shape (R, C)
        The blob's pixels.
    """
    weight = mask.sum(axis=1).astype(np.float64)
    weight[weight < MIN_CHORD_FRACTION * weight.max(initial=0)] = 0
    total = np.where(mask, foreground, 0).sum(axis=1, dtype=np.float64)
    grey = np.divide(total, weight, out=np.zeros_like(total), where=weight > 0)  # chord mean
    return RowProfile(grey, weight, float(row_time_s))


def glow_bars(profile: RowProfile, core: slice, floor: float, max_gap_rows: float) -> RowProfile | None:
    """The profile of a lamp and its striped glow, each bar scaled to a height of 1;
    None when no bar of the glow shows beyond the core.

    profile : the lamp's rows and those of its glow either side along the scan
    core : the rows of ``profile`` that are the lamp's core
    floor : lowest bar height that counts [grey]
    max_gap_rows : farthest apart two bars of one lamp are [rows] (the longest period)

    A bar is a local maximum of at least ``floor`` standing ``BAR_DEPTH`` of its height
    above the higher of the dips either side (a dark gap; a noise bump on a flank does
    not). From the core's bars the profile runs out bar by bar while the next bar is
    within ``max_gap_rows``, and past each outermost bar as far as its inner half
    reaches, stopping at the dip before a bar not kept.
    Each row is divided by the envelope, log-linear between the bars' tops (exact for a
    glow falling off exponentially) and flat beyond the outermost ones, and clipped at 1
    (a bar's top is its own height where the line between two tops dips into it)."""
    y = profile.grey
    ok = profile.weight > 0
    yz = np.where(ok, y, 0.0)
    peaks, props = find_peaks(np.concatenate([[0.0], yz, [0.0]]), height=floor, prominence=0)
    bars = peaks[props["prominences"] >= np.maximum(BAR_DEPTH * props["peak_heights"], floor)] - 1
    inner = np.flatnonzero((bars >= core.start) & (bars < core.stop))
    if inner.size == 0:
        return None
    i0, i1 = int(inner[0]), int(inner[-1])
    while i0 > 0 and bars[i0] - bars[i0 - 1] <= max_gap_rows:
        i0 -= 1
    while i1 < bars.size - 1 and bars[i1 + 1] - bars[i1] <= max_gap_rows:
        i1 += 1
    kept = bars[i0:i1 + 1]
    if kept[0] >= core.start and kept[-1] < core.stop:
        return None
    n = y.size

    def dip(a, b):  # the middle of the lowest rows between rows a and b
        low = np.flatnonzero(yz[a:b + 1] <= yz[a:b + 1].min())
        return a + int(round(0.5 * (low[0] + low[-1])))

    first, last = int(kept[0]), int(kept[-1])
    lo_stop = dip(int(bars[i0 - 1]), first) if i0 > 0 else 0
    hi_stop = dip(last, int(bars[i1 + 1])) if i1 < bars.size - 1 else n - 1
    # the outer flanks as long as the inner ones (to the dip between the two outermost bars)
    lo = max(lo_stop, 2 * first - dip(first, int(kept[1])))
    hi = min(hi_stop, 2 * last - dip(int(kept[-2]), last)) + 1
    lo, hi = min(lo, core.start), max(hi, core.stop)
    env = np.exp(np.interp(np.arange(lo, hi), kept, np.log(y[kept])))
    grey = np.zeros(n)
    weight = np.zeros(n)
    grey[lo:hi] = np.minimum(y[lo:hi] / env, 1.0)
    weight[lo:hi] = profile.weight[lo:hi]
    return RowProfile(grey, np.where(ok, weight, 0.0), profile.row_time_s, glow=True)


@dataclass(frozen=True)
class ToneEstimate:
    """A decoded tone: frequency [Hz] (None when undecodable), its 1-sigma uncertainty
    [Hz], confidence in [0, 1], cycles the blob shows, and why when undecodable; ``r2``
    the share of the profile's variance the tone explains, ``spread`` the relative
    change of the frequency with half a period trimmed off either end (module
    docstring: the confidence is made of cycles, r2 and spread)."""

    frequency_hz: float | None
    sigma_hz: float | None
    confidence: float
    cycles: float
    reason: str = ""
    r2: float = 0.0
    spread: float = 0.0

    def __repr__(self):
        if self.frequency_hz is None:
            return f"ToneEstimate(undecodable: {self.reason}, confidence={self.confidence:.2f})"
        return (f"ToneEstimate({self.frequency_hz:.1f} +- {self.sigma_hz:.1f} Hz, "
                f"confidence={self.confidence:.2f}, cycles={self.cycles:.1f})")


def _design(t: np.ndarray, f: float, harmonics: int) -> np.ndarray:
    tn = (t - t.mean()) / max(np.ptp(t), 1e-30)  # trend columns on [-0.5, 0.5]: well conditioned
    cols = [tn ** k for k in range(TREND_DEGREE + 1)]
    for k in range(1, harmonics + 1):
        phase = 2 * np.pi * k * f * t
        cols += [np.cos(phase), np.sin(phase)]
    return np.stack(cols, axis=1)


def _rss(t, y, sw, f, harmonics) -> float:
    a = _design(t, f, harmonics) * sw[:, None]
    b = y * sw
    coef, *_ = np.linalg.lstsq(a, b, rcond=1e-10)
    r = b - a @ coef
    return float(r @ r)


def _periodogram(t, y, sw, freqs) -> np.ndarray:
    """Fraction of the detrended profile's weighted variance a sinusoid explains, per
    trial frequency (the trend fitted jointly): shape (F,)."""
    a = _design(t, 0.0, 0) * sw[:, None]  # weighted trend columns, (N, TREND_DEGREE + 1)
    q, _ = np.linalg.qr(a)
    yw = y * sw
    yr = yw - q @ (q.T @ yw)  # y with the trend projected out
    total = float(yr @ yr)
    explained = np.zeros(freqs.shape)
    if total <= 0:
        return explained
    for i in range(0, freqs.size, 256):  # chunks of frequencies bound the memory: (256, N)
        phase = 2 * np.pi * freqs[i:i + 256, None] * t[None, :]
        c = np.cos(phase) * sw
        s = np.sin(phase) * sw
        c -= (c @ q) @ q.T
        s -= (s @ q) @ q.T
        # per frequency: 2x2 normal equations [cc cs; cs ss] x = [cy; sy]
        cc, ss, cs = (c * c).sum(1), (s * s).sum(1), (c * s).sum(1)
        cy, sy = c @ yr, s @ yr
        det = cc * ss - cs * cs
        ok = det > 1e-12 * np.maximum(cc * ss, 1e-300)
        explained[i:i + 256] = np.where(ok, (ss * cy * cy - 2 * cs * cy * sy + cc * sy * sy) / np.where(ok, det, 1.0), 0)
    return explained / total


def estimate_tone(profile: RowProfile, min_hz: float = 0.0, max_hz: float | None = None,
                  harmonics: int = HARMONICS) -> ToneEstimate:
    """The tone of one row profile (module docstring: method, confidence, limits).

    min_hz, max_hz : float
        Band searched [Hz]; max_hz defaults to the row rate's Nyquist limit 1 / (2 T).
    """
    tone = _fit(profile, min_hz, max_hz, harmonics)
    if tone.frequency_hz is None:
        return tone
    f = tone.frequency_hz
    rows = np.flatnonzero(profile.weight > 0)
    half = max(int(round(0.5 / (f * profile.row_time_s))), 1)
    spread = 0.0
    for cut in (rows[:half], rows[-half:]):  # half a period off either end
        weight = profile.weight.copy()
        weight[cut] = 0
        trimmed = _fit(dataclasses.replace(profile, weight=weight), min_hz, max_hz, harmonics)
        spread = max(spread, float("inf") if trimmed.frequency_hz is None else abs(trimmed.frequency_hz - f) / f)
    lo, hi = GLOW_CYCLES if profile.glow else CORE_CYCLES
    confidence = (tone.r2 * float(np.clip((tone.cycles - lo) / (hi - lo), 0.0, 1.0))
                  * float(np.clip(1.0 - spread / MAX_SPREAD, 0.0, 1.0)))
    return dataclasses.replace(tone, confidence=confidence, spread=spread)


def _fit(profile: RowProfile, min_hz: float, max_hz: float | None, harmonics: int) -> ToneEstimate:
    """Steps 1-2 of the module docstring: the tone, its sigma and r2 (as the confidence)."""
    T = profile.row_time_s
    valid = profile.weight > 0
    if profile.rows < MIN_ROWS:
        return ToneEstimate(None, None, 0.0, 0.0, f"{profile.rows} rows (need {MIN_ROWS})")
    rows = np.flatnonzero(valid)
    n_rows = int(rows[-1] - rows[0]) + 1  # the span of the profile's rows
    nyquist = 0.5 / T
    max_hz = nyquist if max_hz is None else min(max_hz, nyquist)
    span_s = n_rows * T
    min_hz = max(min_hz, MIN_CYCLES / span_s)
    if min_hz >= max_hz:
        return ToneEstimate(None, None, 0.0, 0.0, f"a blob of {n_rows} rows shows under {MIN_CYCLES} cycles of any tone "
                                                  f"up to {max_hz:.0f} Hz")
    t = rows * T
    y = profile.grey[valid]
    sw = np.sqrt(profile.weight[valid])

    # coarse: least-squares periodogram (sinusoid + trend) on a grid of GRID_STEP bins
    step = GRID_STEP / span_s
    grid = np.arange(min_hz, max_hz + 0.5 * step, step)
    r2 = _periodogram(t, y, sw, grid)
    peak = int(np.argmax(r2))
    if peak == 0 and grid.size > 1:  # still rising towards the lowest frequency: a trend, not a tone
        return ToneEstimate(None, None, float(r2[0]), float(grid[0] * span_s),
                            f"no tone (the periodogram peaks at the band's low edge, {grid[0]:.0f} Hz)",
                            r2=float(r2[0]))
    f0 = float(grid[peak])

    # fine: least squares with harmonics over f within a grid step of the peak
    lo, hi = max(min_hz, f0 - step), min(max_hz, f0 + step)
    res = minimize_scalar(lambda f: _rss(t, y, sw, f, harmonics), bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-4 * f0})
    f = float(res.x)
    rss = float(res.fun)
    trend = _design(t, 0.0, 0)
    coef, *_ = np.linalg.lstsq(trend * sw[:, None], y * sw, rcond=1e-10)
    rss_trend = float(np.sum((sw * (y - trend @ coef)) ** 2))
    confidence = float(np.clip(1.0 - rss / rss_trend, 0.0, 1.0)) if rss_trend > 0 else 0.0
    cycles = f * span_s

    # sigma: the residual's curvature at the minimum, sigma_f^2 = 2 s^2 / RSS''(f)
    h = 1e-3 * step
    curv = (_rss(t, y, sw, f + h, harmonics) - 2 * rss + _rss(t, y, sw, f - h, harmonics)) / (h * h)
    dof = max(y.size - (TREND_DEGREE + 1 + 2 * harmonics) - 1, 1)
    s2 = rss / dof
    sigma = float(np.sqrt(2 * s2 / curv)) if curv > 0 else float("inf")
    sigma = max(sigma, REL_FLOOR * f)
    if confidence < MIN_CONFIDENCE_TONE:
        return ToneEstimate(None, None, confidence, cycles, f"no tone (confidence {confidence:.2f} < {MIN_CONFIDENCE_TONE})",
                            r2=confidence)
    return ToneEstimate(f, sigma, confidence, cycles, r2=confidence)


def classify(tone: ToneEstimate, tones_hz) -> int | None:
    """Index of the listed tone this estimate is, or None: no tone, confidence below
    ``MIN_CONFIDENCE_ID``, an estimate too uncertain (3 sigma > ``REL_TOL`` f), no
    listed tone within ``REL_TOL``, or another listed tone within ``REL_TOL`` + 3 sigma
    (ambiguous). Never a guess."""
    if tone.frequency_hz is None or tone.confidence < MIN_CONFIDENCE_ID or not len(tones_hz):
        return None
    f, three_sigma = tone.frequency_hz, 3 * tone.sigma_hz
    if three_sigma > REL_TOL * f:
        return None
    listed = np.asarray(tones_hz, dtype=float)
    gap = np.abs(f - listed)
    near = np.flatnonzero(gap <= REL_TOL * listed + three_sigma)
    if near.size != 1 or gap[near[0]] > REL_TOL * listed[near[0]]:
        return None
    return int(near[0])
