"""The rolling-shutter stripe decoder of the Manchester packet (``positioning.vlc.packet``).

A lamp that repeats its packet draws horizontal stripes across its blob: row r of a
frame integrates the lamp's intensity over its exposure [t_r - E/2, t_r + E/2], t_r =
t_s + r row_time (t_s: the middle of row 0's exposure). One frame shows part of the
34-chip packet (a 20-row face: 15 chips); the decoder collects samples over frames and cameras and folds them
onto the packet by their absolute time.

1. ``row_samples`` -- per blob, one sample per interior row: the background-subtracted
   *linear* exposure of the row (grey^gamma, the tone curve undone) summed over the
   blob's columns and divided by the face's width at that row (its coverage per row).
   The width comes from the bright rows themselves, modulation-free: a row's sum divided
   by its peak is its width whatever the chip's level; a line fitted to the bright rows
   within 3 rows of a row, by weighted least squares, gives its width (a face seen turned
   is a quadrilateral with a corner at the top or bottom: its widths rise, then fall, and
   follow no one line). The first and last rows (partly covered vertically) are left out.
2. ``StripeTrack`` -- the samples of one lamp (one tracked blob, both cameras), the last
   ``span_s`` seconds of them (the decoder searches the lamp clock's drift: 10 ppm over 0.6 s is
   6 us, a fifth of a chip).
3. ``decode`` -- fold: phase = (t mod packet period) in eighths of a chip, for every
   clock drift tried; for every candidate start of the packet (272 of them), each chip's
   value is the mean of the samples within 3/8 chip of its centre (the exposure of 3/4
   chip smears the rest). The alignment that correlates best with its own hard decisions (preamble
   1 1 1 0 0 0, then one sign per Manchester bit) wins, and then:
   - a Manchester bit needs one of its two chips (alone it is compared with the mid level,
     the mean of all chips: the code is balanced); at most ``MAX_ERASURES`` bits with
     neither (erasures), filled in by the CRC, which must accept exactly one filling; at least
     ``MIN_PREAMBLE_SEEN`` chips of each preamble run ("incomplete" otherwise: not
     enough of the packet seen yet);
   - the preamble's on - off amplitude A must be positive, and the median bit's chip
     difference at most ``MAX_BIT_STRENGTH`` A ("no preamble": a bit's chips are an on
     and an off, as the preamble's runs are; an alignment whose preamble is weaker than
     its bits is not the packet's);
   - a bit whose chip difference is under ``MIN_CONTRAST`` A is erased too, while the
     erasures stay within ``MAX_ERASURES`` ("no stripes" beyond: a long exposure averages
     the modulation away -- at the paper's 1/2000 s the exposure is 18 chips long and the
     contrast stays near 0); the CRC-8's Hamming distance 4 fills 3 erasures uniquely;
   - the CRC must hold ("crc");
   - the samples near the chips' centres must follow the decoded packet's chips (their
     correlation at least ``MIN_FIT``, "fit"): the CRC accepts 1 in 256 garbage words, and
     a track's samples of two lamps, or of clutter, are such garbage.
   Only then is there a code, with a confidence: the weakest read bit's contrast (1 = as
   clean as the preamble) times the margin of the winning alignment over the best
   alignment at least half a chip from it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from positioning.vlc.packet import PREAMBLE, ManchesterPacket

SUBBINS = 8  # phase bins per chip
DRIFT_STEP_CHIPS = 0.1  # drift hypotheses this far apart in phase over the samples' span [chips]
CENTRE_HALF_WIDTH = 0.375  # chips: samples this close to a chip's centre give its value (at 3/4-chip exposure at least 5/6 pure)
MIN_CONTRAST = 0.4  # weakest bit's chip difference, as a fraction of the preamble's on - off
# the median bit's chip difference over the preamble's on - off: about 1 where the packet is
# where the alignment puts it (0.55-1.15 over 76 right decodes of four drives), 1.8-18 on
# the wrong alignments the erasures let through (2026-12-22)
MAX_BIT_STRENGTH = 1.5
# the samples' correlation with the decoded packet's chips (``_fit``): 0.70-0.95 over the 81
# right decodes of five drives (2026-12-22), 0.51 for a wrong one the CRC accepted from
# samples that follow no one lamp (their best lamp's waveform: r = 0.30)
MIN_FIT = 0.6
SPAN_S = 0.6  # samples older than this are dropped [s] (a lamp is tall enough for ~0.5 s at 100 km/h)
MIN_ROWS = 3  # a blob shorter than this has no interior row [rows]
MIN_PREAMBLE_SEEN = 2  # preamble chips that must be seen, of the on run and of the off run
MAX_ERASURES = 3  # bits unseen or too weak to read, filled by the CRC (its Hamming distance 4 fills up to 3 uniquely)


@dataclass(frozen=True)
class Decoded:
    """A decode attempt: ``code`` (None: undecodable, see ``reason``), ``confidence`` in
    [0, 1], ``contrast`` (weakest bit / preamble amplitude), chips with samples."""

    code: int | None
    confidence: float
    reason: str
    contrast: float = 0.0
    chips_seen: int = 0
    fit: float = 0.0  # how the samples follow the decoded packet (``_fit``; 0 without a code)


@functools.cache
def _linear_lut(gamma: float) -> np.ndarray:
    """(g / 255) ** gamma for every grey g of a uint8 frame (256,), cached per gamma (read-only)."""
    lut = (np.arange(256, dtype=np.float64) / 255.0) ** gamma
    lut.setflags(write=False)
    return lut


def _row_levels(image: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], gamma: float, margin_px: int):
    """The blob's window and each of its rows' stripe level (step 1): (a0, b0) the
    window's top-left pixel, lin (h, w) background-subtracted linear exposure of the
    window, r (n,) the interior rows, level (n,) their exposure per covered pixel, width
    (n,) their fitted width [px]; None for a blob under ``MIN_ROWS`` or without light."""
    (r0, r1), (c0, c1) = rows, cols
    if r1 - r0 + 1 < MIN_ROWS:
        return None
    H, W = image.shape
    a0, a1, b0, b1 = max(r0 - margin_px, 0), min(r1 + margin_px + 1, H), max(c0 - margin_px, 0), min(c1 + margin_px + 1, W)
    win = _linear_lut(gamma)[image[a0:a1, b0:b1]]  # (grey / 255) ** gamma, one table look-up per pixel
    ring = np.sort(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]]))
    m = len(ring) // 2
    median = ring[m] if len(ring) % 2 else 0.5 * (ring[m - 1] + ring[m])  # np.median's value, without its overhead
    lin_all = np.maximum(win - median, 0.0)  # np.clip(x, 0, None) is this ufunc
    lin = lin_all[r0 + 1 - a0:r1 - a0]  # interior rows
    s = lin.sum(axis=1)
    # the mean of each row's two largest values (partition: the same two, in the same order
    # as a sort; (a + b) / 2 is what mean gives for two)
    if lin.shape[1] >= 2:
        two = np.partition(lin, lin.shape[1] - 2, axis=1)
        top = (two[:, -2] + two[:, -1]) / 2.0
    else:
        top = lin.max(axis=1)
    r = np.arange(r0 + 1, r1, dtype=float)
    peak = top.max()
    if not peak > 0:
        return None
    bright = top > 0.5 * peak
    w_fit = _local_widths(r, bright, s, top)
    ok = w_fit >= 1.0
    if ok.all():
        return (a0, b0), lin_all, r, s / w_fit, w_fit
    if not ok.any():
        return None
    return (a0, b0), lin_all, r[ok], s[ok] / w_fit[ok], w_fit[ok]


WIDTH_HALF_WINDOW_ROWS = 3  # the row widths' local line spans this many rows either side [rows]


def _local_widths(r: np.ndarray, bright: np.ndarray, s: np.ndarray, top: np.ndarray) -> np.ndarray:
    """Each interior row's width [px] (step 1): a row's sum over its peak on the bright
    rows, smoothed by a line fitted to the bright rows within ``WIDTH_HALF_WINDOW_ROWS``
    of it, weighted by their sums squared (a brighter row's peak is the surer); rows with
    no bright row that close take the nearest fitted one's width.

    A line through *all* the rows holds for a trapezoid (a face whose edges are parallel
    to the image rows: a straight road) but not for a face seen turned, whose image is a
    quadrilateral with a corner at the top or bottom: its widths rise, then fall, and
    one line through them put the roundabout's demodulated centroids 0.55 px (rms, v)
    from the uniformly lit face's, against 0.29 px with the local line."""
    n = len(r)
    y = np.zeros(n)
    y[bright] = s[bright] / top[bright]
    w = np.where(bright, s * s, 0.0)
    i = np.arange(n, dtype=float)  # r = r[0] + i: the interior rows are consecutive
    K = WIDTH_HALF_WINDOW_ROWS
    box = np.ones(2 * K + 1)

    def window(a: np.ndarray) -> np.ndarray:  # the sum over each row's window, rows i - K .. i + K
        return np.convolve(a, box)[K:K + n]

    S0, Si, Sii = window(w), window(w * i), window(w * i * i)
    T0, Ti = window(w * y), window(w * y * i)
    S1, S2 = Si - i * S0, Sii - 2 * i * Si + i * i * S0  # sums of w d and w d^2, d = row - i
    T1 = Ti - i * T0
    det = S0 * S2 - S1 * S1
    with np.errstate(invalid="ignore", divide="ignore"):
        line = (S2 * T0 - S1 * T1) / det  # the local line's value at the row itself
        mean = T0 / S0  # one bright row in the window: its width
    fit = np.where(det > 1e-9 * np.maximum(S0 * S0, 1e-300), line, mean)
    have = S0 > 0
    if not have.all():
        fit = np.interp(i, i[have], fit[have])
    return fit


def row_samples(image: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], t_s: float, row_time_s: float,
                gamma: float = 2.2, margin_px: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sample per interior row of a blob (module docstring, step 1).

    image : (H, W) uint8 frame; rows, cols : the blob's (first, last) row and column [px]
    t_s : the middle of row 0's exposure [s]; row_time_s [s]; gamma : the tone curve's
    Returns (times (n,) [s], values (n,) linear exposure per covered pixel [grey^gamma /
    255^gamma], weights (n,) the fitted width [px]); empty for blobs under ``MIN_ROWS``.
    """
    out = _row_levels(image, rows, cols, gamma, margin_px)
    if out is None:
        return (np.zeros(0), np.zeros(0), np.zeros(0))
    _, _, r, level, width = out
    return (t_s + r * row_time_s, level, width)


def blob_samples(image: np.ndarray, blob, t_s: float, row_time_s: float, gamma: float = 2.2):
    """``row_samples`` of a detected blob, from its ``stripe_levels`` where
    ``demodulate_blobs`` read them already."""
    if blob.stripe_levels is None:
        return row_samples(image, blob.rows, blob.cols, t_s, row_time_s, gamma)
    r, level, width = blob.stripe_levels
    return (t_s + r * row_time_s, level, width)


def demodulated_centroid(image: np.ndarray, rows: tuple[int, int], cols: tuple[int, int], gamma: float = 2.2,
                         margin_px: int = 2) -> tuple[float, float] | None:
    """The blob's centroid (u, v) [px] weighted by *coverage*, not by light: each row's
    linear exposure divided by that row's stripe level (``_row_levels``; the rows above
    and below the interior take the nearest interior row's), so a stripe pattern does not
    pull the centroid towards the bright chips. None for a blob under ``MIN_ROWS`` rows
    (no stripes to undo: use the detector's centroid)."""
    out = _row_levels(image, rows, cols, gamma, margin_px)
    return None if out is None else _coverage_centroid(*out)


def _coverage_centroid(corner, lin, r, level, width) -> tuple[float, float] | None:
    """``demodulated_centroid`` from ``_row_levels``'s answer."""
    a0, b0 = corner
    rr = np.arange(lin.shape[0]) + a0
    lev = np.interp(rr, r, level)  # nearest interior level beyond the ends
    cover = lin / np.maximum(lev, 1e-12)[:, None]
    total = cover.sum()
    if not total > 0:
        return None
    v = float(cover.sum(axis=1) @ rr / total)
    u = float(cover.sum(axis=0) @ (np.arange(lin.shape[1]) + b0) / total)
    return u, v


def demodulate_blobs(image: np.ndarray, blobs, gamma: float = 2.2) -> list:
    """The blobs with their recommended centroid (``Blob.centroid_weighted_px``) replaced
    by ``demodulated_centroid`` where it applies (blobs of ``MIN_ROWS`` rows or more):
    what the solvers use when lamps broadcast by stripes; their ``stripe_levels`` set."""
    import dataclasses

    out = []
    for b in blobs:
        levels = _row_levels(image, b.rows, b.cols, gamma, 2)
        c = None if levels is None else _coverage_centroid(*levels)
        if c is None:
            out.append(b)
        else:  # the row levels kept for the decoder (``blob_samples``)
            out.append(dataclasses.replace(b, centroid_weighted_px=c, stripe_levels=levels[2:]))
    return out


class StripeTrack:
    """The stripe samples of one lamp over frames and cameras (times must grow), each
    with the stamp of the frame it came from (``frame_s``: one rig frame, both cameras)."""

    def __init__(self, span_s: float = SPAN_S):
        self.span_s = float(span_s)
        self.t = np.zeros(0)
        self.v = np.zeros(0)
        self.w = np.zeros(0)
        self.f = np.zeros(0)

    def add(self, times_s: np.ndarray, values: np.ndarray, weights: np.ndarray, frame_s: float = math.nan) -> None:
        if len(times_s) == 0:
            return
        self.t = np.concatenate([self.t, times_s])
        self.v = np.concatenate([self.v, values])
        self.w = np.concatenate([self.w, weights])
        self.f = np.concatenate([self.f, np.full(len(times_s), float(frame_s))])
        keep = self.t >= self.t.max() - self.span_s
        if not keep.all():
            self.t, self.v, self.w, self.f = self.t[keep], self.v[keep], self.w[keep], self.f[keep]

    def __len__(self) -> int:
        return len(self.t)

    def merged(self, other: "StripeTrack") -> "StripeTrack":
        """A new track with both tracks' samples (the same lamp seen by two cameras)."""
        out = StripeTrack(self.span_s)
        order = np.argsort(np.concatenate([self.t, other.t]), kind="stable")
        out.t = np.concatenate([self.t, other.t])[order]
        out.v = np.concatenate([self.v, other.v])[order]
        out.w = np.concatenate([self.w, other.w])[order]
        out.f = np.concatenate([self.f, other.f])[order]
        return out

    def decode(self, packet: ManchesterPacket, per_frame: bool = False) -> Decoded:
        """``decode`` (the fold by absolute time), or with ``per_frame`` ``decode_per_frame``
        (for frame stamps too poor to fold by: each frame's phase searched on its own)."""
        if per_frame:
            return decode_per_frame(packet, self.t, self.v, self.w, self.f)
        return decode(packet, self.t, self.v, self.w)


@functools.cache
def _chip_bins(B: int, N: int) -> np.ndarray:
    """(B, N): the bin of chip j's centre for the packet starting at bin s, (s + 8 j + 4) mod B (cached, read-only)."""
    idx = (np.arange(B)[:, None] + SUBBINS * np.arange(N)[None, :] + SUBBINS // 2) % B
    idx.setflags(write=False)
    return idx


def _box(a: np.ndarray, half: int) -> np.ndarray:
    """Cyclic sums of a (K, B) along B over bins c - half .. c + half - 1, for every c."""
    B = a.shape[1]
    ext = np.concatenate([a[:, -half:], a, a[:, :half]], axis=1)
    c = np.concatenate([np.zeros((len(a), 1)), np.cumsum(ext, axis=1)], axis=1)
    return c[:, 2 * half:2 * half + B] - c[:, :B]


def decode(packet: ManchesterPacket, times_s: np.ndarray, values: np.ndarray, weights: np.ndarray) -> Decoded:
    """Decode the samples (times (n,) [s], values (n,), weights (n,)) of one lamp
    (module docstring, step 3), trying the lamp clock's drift within the packet's
    ``clock_ppm`` in steps that move the last sample by ``DRIFT_STEP_CHIPS`` (all drifts
    folded at once); each drift's best alignment is checked, best score first, and the
    first that decodes wins (else the best one's refusal)."""
    t = np.asarray(times_s, float)
    if len(t) == 0:
        return Decoded(None, 0.0, "incomplete: no samples")
    N = packet.n_chips
    B = N * SUBBINS
    rel = t - t.min()
    span = float(rel.max())
    K = 1 + 2 * math.ceil(packet.clock_ppm * 1e-6 * span / (DRIFT_STEP_CHIPS * packet.chip_s))
    drifts = np.linspace(-packet.clock_ppm, packet.clock_ppm, K) * 1e-6 if K > 1 else np.zeros(1)
    lamp_t = t.min() + rel[None, :] * (1.0 + drifts[:, None])  # (K, n) the samples in each drift's lamp clock
    phase = np.mod(lamp_t, packet.period_s) / packet.chip_s  # [chips]
    b = np.minimum((phase * SUBBINS).astype(np.int64), B - 1) + B * np.arange(K)[:, None]
    w = np.broadcast_to(np.asarray(weights, float), b.shape).ravel()
    wv = np.broadcast_to(np.asarray(weights, float) * np.asarray(values, float), b.shape).ravel()
    sums = np.bincount(b.ravel(), wv, K * B).reshape(K, B)
    cnts = np.bincount(b.ravel(), w, K * B).reshape(K, B)
    if (cnts[0] > 0).sum() < N // 2:  # a bit needs one of its two chips: fewer bins than bits cannot do
        return Decoded(None, 0.0, f"incomplete: {(cnts[0] > 0).sum() / SUBBINS:.1f} of {N} chips seen")
    half = int(round(CENTRE_HALF_WIDTH * SUBBINS))  # (3 bins of 8: 0.375 chip)
    S, C = _box(sums, half), _box(cnts, half)
    # the value of a chip centred at every bin (K, B): the box mean, 0 where no sample
    seen_b = C > 0
    val_b = np.divide(S, C, out=np.zeros_like(S), where=seen_b)
    # chip j of the packet starting at bin s has its centre at bin s + 8 j + 4
    idx = _chip_bins(B, N)  # (B, N)
    n_pre = len(PREAMBLE)
    pre = np.array(PREAMBLE, bool)
    ip_on, ip_off = idx[:, :n_pre][:, pre], idx[:, :n_pre][:, ~pre]
    # (np.take: the same gathers as fancy indexing, several times faster)
    n_on = np.count_nonzero(seen_b.take(ip_on, axis=1), axis=2)  # (K, B) preamble chips seen
    n_off = np.count_nonzero(seen_b.take(ip_off, axis=1), axis=2)
    amp = (val_b.take(ip_on, axis=1).sum(axis=2) / np.maximum(n_on, 1)
           - val_b.take(ip_off, axis=1).sum(axis=2) / np.maximum(n_off, 1))
    # Manchester is balanced: the mid level, the mean of all seen chips. A packet's chip
    # centres are every 8th bin, so the mean depends only on the start's bin mod 8
    res = (np.arange(B) + SUBBINS // 2) % SUBBINS
    by_res_v = val_b.reshape(K, N, SUBBINS).sum(axis=1)
    by_res_n = seen_b.reshape(K, N, SUBBINS).sum(axis=1)
    mid = (by_res_v / np.maximum(by_res_n, 1))[:, res][..., None]  # (K, B, 1)
    i1, i2 = idx[:, n_pre::2], idx[:, n_pre + 1::2]
    c1, c2 = val_b.take(i1, axis=1), val_b.take(i2, axis=1)  # (K, B, bits)
    s1, s2 = seen_b.take(i1, axis=1), seen_b.take(i2, axis=1)
    seen_count = by_res_n[:, res]  # (K, B) chips seen of each alignment
    # each bit's evidence, first chip on minus second chip on (one chip alone: against the mid level)
    d = np.where(s1 & s2, c1 - c2, np.where(s1, 2.0 * (c1 - mid), np.where(s2, 2.0 * (mid - c2), 0.0)))
    known = s1 | s2
    valid = (n_on >= MIN_PREAMBLE_SEEN) & (n_off >= MIN_PREAMBLE_SEEN) & (np.count_nonzero(~known, axis=2) <= MAX_ERASURES)
    if not valid.any():
        n_seen = int(seen_count.max())
        return Decoded(None, 0.0, f"incomplete: {n_seen} of {N} chips seen at best", chips_seen=n_seen)
    score = np.where(valid, np.abs(d).sum(axis=2) + n_pre / 2 * amp, -np.inf)  # (K, B)
    best_s = np.argmax(score, axis=1)
    order = np.argsort(-score[np.arange(K), best_s], kind="stable")
    first: Decoded | None = None
    for k in order:
        s_ = int(best_s[k])
        if not np.isfinite(score[k, s_]):
            break
        out = _check_alignment(packet, score[k], s_, float(amp[k, s_]), d[k, s_], known[k, s_], int(seen_count[k, s_]))
        if out.code is not None:
            fit = _fit(packet, out.code, b[k] - B * k, s_, values, weights)
            if fit >= MIN_FIT:
                return replace(out, fit=fit)
            out = Decoded(None, 0.0, f"fit: the samples follow the decoded packet at r = {fit:.2f} < {MIN_FIT}",
                          out.contrast, out.chips_seen, fit)
        first = first or out
    return first


def _fit(packet: ManchesterPacket, code: int, bins: np.ndarray, s: int, values, weights) -> float:
    """The weighted correlation of the samples near a chip's centre (the bins ``decode``
    averages) with the chips of ``code``'s packet starting at bin ``s``: about 1 for one
    lamp's samples (0.70-0.95 over 81 right decodes of five drives); a decode from
    samples of two lamps or of clutter, whose bits the CRC happened to accept, follows it
    far less."""
    B = packet.n_chips * SUBBINS
    rel = np.mod(bins - s, B)
    half = int(round(CENTRE_HALF_WIDTH * SUBBINS))
    off = rel % SUBBINS
    near = (off >= SUBBINS // 2 - half) & (off < SUBBINS // 2 + half)
    if near.sum() < 3:
        return 0.0
    x = packet.chips(code)[rel[near] // SUBBINS].astype(float)
    y, w = np.asarray(values, float)[near], np.asarray(weights, float)[near]
    xm, ym = np.average(x, weights=w), np.average(y, weights=w)
    sxy = np.average((x - xm) * (y - ym), weights=w)
    sxx, syy = np.average((x - xm) ** 2, weights=w), np.average((y - ym) ** 2, weights=w)
    return float(sxy / math.sqrt(sxx * syy)) if sxx > 0 and syy > 0 else 0.0


def _check_alignment(packet: ManchesterPacket, score: np.ndarray, s: int, a: float, d: np.ndarray, known: np.ndarray,
                     chips_seen: int) -> Decoded:
    """The refusals and the CRC at one drift's best alignment s (``decode``)."""
    B = len(score)
    if not a > 0:
        return Decoded(None, 0.0, "no stripes: no preamble contrast", chips_seen=chips_seen)
    strength = np.abs(d) / a
    weakest = float(strength[known].min())
    typical = float(np.median(strength[known]))
    if typical > MAX_BIT_STRENGTH:  # a bit's two chips are an on and an off, as the preamble's runs are
        return Decoded(None, 0.0, f"no preamble: the bits' contrast is {typical:.1f} x the preamble's",
                       weakest, chips_seen)
    # a seen bit weaker than MIN_CONTRAST is an erasure too, while the erasures stay
    # within what the CRC fills uniquely
    solid = known & (strength >= MIN_CONTRAST)
    if not solid.any() or (weakest < MIN_CONTRAST and np.count_nonzero(~solid) > MAX_ERASURES):
        return Decoded(None, 0.0, f"no stripes: bit contrast {weakest:.2f} < {MIN_CONTRAST}", weakest, chips_seen)
    contrast = float(strength[solid].min())
    bits = (d > 0).astype(int)
    holes = np.flatnonzero(~solid)
    codes = set()
    for fill in range(1 << len(holes)):  # erased bits: every filling; the CRC must pick one
        bits[holes] = [(fill >> k) & 1 for k in range(len(holes))]
        code = packet.check(bits)
        if code is not None:
            codes.add(code)
    if len(codes) != 1:
        return Decoded(None, 0.0, "crc: the bits do not check" if not codes else "crc: erasures fit several codes",
                       contrast, chips_seen)
    dist = np.abs((np.arange(B) - s + B // 2) % B - B // 2)  # cyclic distance from s [bins]
    rival = np.max(np.where(dist >= SUBBINS // 2, score, -np.inf))
    margin = 1.0 if not math.isfinite(rival) else max(0.0, 1.0 - max(rival, 0.0) / score[s])
    return Decoded(codes.pop(), float(min(1.0, contrast) * min(1.0, 4.0 * margin)), "ok", contrast, chips_seen)


# --- frames whose stamps are too poor to fold by: every frame's phase on its own ---------

FRAME_MIN_SAMPLES = 12  # a frame's rows of one lamp below this say too little of the packet (9 chips)
FRAME_MIN_FRAMES = 3  # frames a per-frame decode needs
FRAME_MIN_CORRELATION = 0.8  # the winning code's mean best correlation
FRAME_MIN_MARGIN = 0.08  # ... and its lead over the second code


@functools.cache
def _template_spectra(packet: ManchesterPacket) -> np.ndarray:
    """(codes, B) conjugate FFTs of every code's packet at bin resolution, chips as +-1 (cached per packet, read-only)."""
    chips = np.array([packet.chips(c) for c in range(1 << packet.id_bits)], float) * 2.0 - 1.0
    out = np.conj(np.fft.rfft(np.repeat(chips, SUBBINS, axis=1), axis=1))
    out.setflags(write=False)
    return out


def decode_per_frame(packet: ManchesterPacket, times_s: np.ndarray, values: np.ndarray, weights: np.ndarray,
                     frames_s: np.ndarray) -> Decoded:
    """Decode samples whose frames' stamps are off by more than a chip (a jittery frame
    clock): within one frame the rows are timed by the sensor's row clock, exact, but
    from frame to frame the packet's phase is unknown. So each frame (the samples of one
    ``frames_s``, both cameras) is correlated on its own with every code's packet at
    every cyclic shift (FFTs over the ``SUBBINS`` bins of a chip; weighted Pearson r, the
    lamp's level and distance drop out), each code keeps its best shift per frame, and
    the frames' best correlations are averaged, weighted by their sample counts. The
    code with the best mean wins if it is at least ``FRAME_MIN_CORRELATION`` and leads
    the second code by ``FRAME_MIN_MARGIN``, over at least ``FRAME_MIN_FRAMES`` frames of
    ``FRAME_MIN_SAMPLES`` rows. This reads a code from the codebook rather than bits,
    so the CRC cannot reject it: the margin does (a wrong code must match every frame's
    partial packet at its best shift as well as the right one)."""
    t, v, w, f = (np.asarray(a, float) for a in (times_s, values, weights, frames_s))
    B = packet.n_chips * SUBBINS
    spectra = _template_spectra(packet)
    total = np.zeros(len(spectra))
    n_total, used = 0, 0
    for frame in np.unique(f):
        m = f == frame
        if m.sum() < FRAME_MIN_SAMPLES:
            continue
        ww, vv = w[m], v[m]
        W = ww.sum()
        mean_v = (ww * vv).sum() / W
        var_v = (ww * (vv - mean_v) ** 2).sum() / W
        if not (W > 0 and var_v > 0):
            continue
        b = np.minimum((np.mod(t[m] - t[m].min(), packet.period_s) / packet.chip_s * SUBBINS).astype(np.int64), B - 1)
        y = np.bincount(b, ww * (vv - mean_v), B)  # centred: its correlation is the covariance
        mask = np.bincount(b, ww, B)
        # xc[c, s] = sum_j y_j T_c(b_j + s): cross-correlations at every shift s, all codes at once
        xc_y = np.fft.irfft(np.fft.rfft(y)[None, :] * spectra, B, axis=1)
        xc_m = np.fft.irfft(np.fft.rfft(mask)[None, :] * spectra, B, axis=1) / W  # mean template value seen
        var_t = np.maximum(1.0 - xc_m**2, 1e-9)  # the template is +-1: its mean square is 1
        r = (xc_y / W) / np.sqrt(var_t * var_v)
        n = int(m.sum())
        total += n * r.max(axis=1)
        n_total += n
        used += 1
    if used < FRAME_MIN_FRAMES:
        return Decoded(None, 0.0, f"incomplete: {used} of {FRAME_MIN_FRAMES} frames of {FRAME_MIN_SAMPLES} rows")
    mean_r = total / n_total
    order = np.argsort(-mean_r)
    best, second = float(mean_r[order[0]]), float(mean_r[order[1]]) if len(order) > 1 else -1.0
    if best < FRAME_MIN_CORRELATION:
        return Decoded(None, 0.0, f"no stripes: best correlation {best:.2f} < {FRAME_MIN_CORRELATION}")
    if best - second < FRAME_MIN_MARGIN:
        return Decoded(None, 0.0, f"ambiguous: codes {int(order[0])} and {int(order[1])} correlate {best:.2f} and {second:.2f}")
    return Decoded(int(order[0]), float(min(1.0, (best - second) / (2 * FRAME_MIN_MARGIN))), "ok")
