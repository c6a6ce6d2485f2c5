"""Decoding the lamps of one photo (PNG or JPEG, any size): blobs, row profiles, IDs.

Pipeline (``decode_photo``):

1. Scan axis: the rolling shutter advances along the rows (``scan="rows"``) or, for a
   portrait frame whose pixels were turned upright, along the columns
   (``scan="cols"``): the image is transposed so that axis 0 is always the scan axis,
   and pixels are mapped back at the end.
2. Detection on a reduced copy (area average by an integer factor, long side at most
   ``DETECT_LONG_SIDE_PX``): background = grey opening with a square of 1/6 of the
   short side (``background_of``; a lamp must be smaller than that), threshold =
   median + 6 robust sigmas of the background-subtracted image, at least
   ``MIN_CONTRAST_GREY``; a closing along the scan axis as long as the longest tone
   period merges the stripes of a lamp (which split it into bars) into one component.
3. Per component, at full resolution in its box (``find_lamps``): the lamp's pixels
   are those above ``MASK_LEVEL`` of its bright level (the 99th percentile above
   background), closed along the scan axis the same way. When the ends of the lit
   rows' chords lie on a circle (``fit_circle``) and span ``DISC_MIN_SPAN`` of it, the
   mask is that disc (``DISC_INSET_PX`` inside it): a round lamp whose top or bottom
   falls in a dark stripe shows fewer lit rows than it has, and the disc hands those
   dark rows back to the profile (at 1 kHz and duty 0.25 a 117-px lamp lights only two
   bars, 63 rows; the disc's 115 rows decode it). Other shapes keep the closed mask.
   The box's background is the opening's median over the box.
4. Row profile (``glow_profile``) and decode by the scheme (``SCHEMES``:
   ``positioning.vlc.tones`` for tones, ``positioning.vlc.stripes`` for Manchester
   packets, which reads the mask's chords). For a tone the profile spans the lamp's
   glow: a real lamp's lit core is no disc but a few saturated bars (the Luxapose
   photo's four lamps: 35-55 px masks, 1.5-4.4 stripe periods long, the circle fit
   refused on all four), and the stripes go on beyond it in the glow, 10-45 % of white
   next to the core down to 2 % 1.3-3 radii out, with fully dark gaps and bar heights
   falling 2-10x from bar to bar (``tone_photos.realistic_photo`` renders this); on
   the core alone the tone model locks onto ~2 cycles per mask. The profile is the mean above
   background across the mask's columns of every line out to ``GLOW_RADII`` of the
   lamp's radii (half its mask's longer side) along the scan, stopping at another
   lamp's box; ``tones.glow_bars`` keeps the bars that chain out from the core and
   scales each to a height of 1. A bar counts at ``GLOW_SNR`` sigmas of the line's own
   noise (the robust sigma of its neighbour differences, so that a residual background
   gradient or JPEG blocks count, not only the pixels' noise) and at least
   ``GLOW_MIN_FRACTION`` of the lamp's bright level (on the real photo: docs/vlc.md).
   A lamp whose glow shows no bar beyond
   its core (a synthetic disc with unstriped bloom) is decoded on its mask's chords
   (``tones.row_profile``).
5. IDs the photo cannot back (``resolve_duplicates``): a blob more than
   ``LAMP_MAX_ELONGATION`` times longer along the scan than across (``streak``: a
   reflection off a surface, 79 x 17 px on the real rig; the real lamps' masks are
   0.7-1.0 times as long along the scan as across) gets no ID. Blobs that decode to one
   ID (a reflection or a fragment of a lamp's glow: the same waveform, stripes in
   phase) are all marked ``conflict``; the ID stays on the brightest when it is clearly
   the lamp (``DUPLICATE_DIMMER`` times brighter than each other one, or round where
   the other is elongated), else on none: two lamps alike, or a lamp and a saturated
   round reflection of it, are not told apart.

Lamps cut by the frame edge are kept: a tone needs no whole lamp (their ``pixel`` is
the visible part's centre). ``pixel`` is the mean pixel coordinate of the lamp's
mask (the disc's centre for a round lamp), not intensity-weighted: stripes would move
a weighted centroid. For a lamp that is not round and whose top or bottom falls in a
dark stripe, the mask ends at the last lit stripe: its ``pixel`` and ``size_px`` are
then short by up to half a dark stripe along the scan.

Measured (``docs/tones_eval.py``, ``docs/tones_eval.json``): decode rates, frequency
errors and the confidence of right and wrong tones on the synthetic sets, the real
photo's four lamps, and the cost of reading and decoding a 7712 x 4352 JPEG.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from positioning.vlc import stripes
from positioning.vlc import tones as tones_mod
from positioning.vlc.packet import ManchesterPacket

# Detection runs on a copy reduced to at most this long side [px].
DETECT_LONG_SIDE_PX = 2048

# Smallest contrast above background a lamp pixel needs [grey levels].
MIN_CONTRAST_GREY = 12.0

# Robust sigmas above the background's median for a detection pixel.
NOISE_SIGMAS = 6.0

# A lamp's pixels: above this fraction of its bright level (above background).
MASK_LEVEL = 0.35

# Short side of the block-mean grid the background is opened on [cells].
BACKGROUND_CELLS = 128

# Rows lit at least this fraction of the bright level give the circle's chord ends.
DISC_ROW_LEVEL = 0.7

# A circle is fitted only to lit rows spanning this fraction of its diameter (a 1 kHz
# lamp of duty 0.25 lights 0.55 of its rows, a reflection streak across the scan 0.1).
DISC_MIN_SPAN = 0.4

# A round lamp's mask stays this far inside its fitted circle [px] (blurred edge).
DISC_INSET_PX = 1.0

# Smallest lamp kept [px across, at full resolution].
MIN_LAMP_PX = 8

# Along the scan a tone's profile spans the lamp's glow out to this many radii either
# side (real glows reach 2 % of white 1.3-3 radii beyond the core; of 240 realistic
# lamps 12 came out > 3 % off at 3.5 radii, 9 at 4, 8 at 5).
GLOW_RADII = 5.0

# A bar of the glow stands at least this many noise sigmas of its line (of 239
# realistic lamps 12 came out > 3 % off at 10 sigmas, 6 at 5; at 4, noise chained into
# bars cost 8 of the old set's 200 IDs) ...
GLOW_SNR = 5.0

# ... and this fraction of the lamp's bright level.
GLOW_MIN_FRACTION = 0.005

# Lowest noise sigma of a pixel assumed [grey levels] (a black JPEG background reads 0).
NOISE_FLOOR_GREY = 1.0

# A lamp's mask is at most this long for its width (the real photo's: 1.1-1.5; a
# reflection streak on the real rig 4.6) [-].
LAMP_MAX_ELONGATION = 2.0

# Of blobs decoded to one ID, a lamp is at least this much brighter than the others [-].
DUPLICATE_DIMMER = 1.5

# Lowest tone the detector must hold together [Hz] when no tone list is given
# (Luxapose's tones are 1-10 kHz; a longer period would split a lamp into bars).
DEFAULT_MIN_HZ = 1000.0


class PhotoError(ValueError):
    """A photo that cannot be decoded (unreadable, empty): one line naming the file."""


@dataclass(frozen=True)
class PhotoBlob:
    """One decoded lamp.

    pixel : (u, v) mean pixel of the lamp's mask in the stored image [px]
    size_px : (w, h) the mask's box [px] (a round lamp's disc is ``DISC_INSET_PX``
        inside its edge: 2 px short of its diameter)
    frequency_hz : the decoded tone [Hz], None when undecodable
    id : index of the tone in the given list, None when not classified
    confidence : in [0, 1] (``positioning.vlc.tones``)
    touches_edge : the lamp is cut by the frame's edge
    conflict : another blob of the photo decoded to the same ID (``resolve_duplicates``:
        at most one of them, the one that is clearly the lamp, keeps it)
    streak : the blob is more than ``LAMP_MAX_ELONGATION`` times longer along the scan
        than across it and not cut by the frame: a reflection, never a lamp, so no ID
    bright_grey : the blob's bright level above background [grey levels]
    """

    pixel: tuple[float, float]
    size_px: tuple[int, int]
    frequency_hz: float | None
    id: int | None
    confidence: float
    touches_edge: bool = False
    conflict: bool = False
    streak: bool = False
    bright_grey: float = 0.0

    def to_json(self) -> dict:
        """The blob as ``drive-sim decode`` prints it; ``"conflict": true`` only on blobs
        that decoded to an ID another blob of the photo has too."""
        out = {"pixel": [round(self.pixel[0], 2), round(self.pixel[1], 2)], "size_px": list(self.size_px),
               "frequency_hz": None if self.frequency_hz is None else round(self.frequency_hz, 2),
               "id": self.id, "confidence": round(self.confidence, 3)}
        if self.conflict:
            out["conflict"] = True
        return out


@dataclass(frozen=True)
class DecodeOptions:
    """What a scheme needs to know about the photo.

    row_time_s : time between successive lines along the scan axis [s]
    tones_hz : listed tones; a decoded tone's ID is its index here
    min_hz : lowest tone expected [Hz] (the search starts at 0.8 of it)
    packet : the Manchester packet format (scheme "manchester"); the ID is its code
    """

    row_time_s: float
    tones_hz: tuple[float, ...] = ()
    min_hz: float = 0.0
    packet: ManchesterPacket = ManchesterPacket()


@dataclass(frozen=True)
class Scheme:
    """A decoding scheme: name, one-line summary, and its decoder (profile, options ->
    (frequency [Hz] or None, id or None, confidence))."""

    name: str
    summary: str
    decode: Callable[[tones_mod.RowProfile, DecodeOptions], tuple[float | None, int | None, float]]
    glow: bool = False  # the profile spans the lamp's glow (``glow_profile``); else its core's chords


def _decode_tone(profile: tones_mod.RowProfile, options: DecodeOptions):
    tone = tones_mod.estimate_tone(profile, min_hz=0.8 * options.min_hz)
    return tone.frequency_hz, tones_mod.classify(tone, options.tones_hz), tone.confidence


def _decode_manchester(profile: tones_mod.RowProfile, options: DecodeOptions):
    """The drive's stripe decoder (``positioning.vlc.stripes.decode``) on one photo's
    row profile: a lamp must show a whole packet (``n_chips`` chips) in its rows, and a
    chip must outlast the lens's blur (4 rows decode, 1.3 rows do not)."""
    ok = profile.weight > 0
    decoded = stripes.decode(options.packet, np.flatnonzero(ok) * profile.row_time_s, profile.grey[ok],
                             profile.weight[ok])
    return None, decoded.code, decoded.confidence


SCHEMES: dict[str, Scheme] = {
    "tones": Scheme("tones", "square-wave tones, ID = index of the frequency (Luxapose)", _decode_tone, glow=True),
    "manchester": Scheme("manchester", "Manchester packets (positioning.vlc.packet), ID = the code; "
                                       "frequency_hz is null", _decode_manchester),
}


def read_grey(path) -> np.ndarray:
    """An image file as 8-bit grey, shape (H, W), pixels as stored: a JPEG's EXIF
    orientation is ignored (a phone stores the sensor's rows as rows and only tags how
    to show them; ``scan="cols"`` is for a photo whose pixels were turned upright).
    PhotoError when it cannot be read."""
    try:
        data = np.frombuffer(Path(path).read_bytes(), dtype=np.uint8)
    except OSError as exc:
        raise PhotoError(f"{path}: cannot read: {exc.strerror or exc}") from None
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION) if data.size else None
    if img is None or img.size == 0:
        raise PhotoError(f"{path}: not a readable image (need a PNG or JPEG file)")
    return img


def _odd(n: float) -> int:
    n = max(int(math.ceil(n)), 1)
    return n if n % 2 else n + 1


def _close_rows(binary: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Morphological closing with zeros beyond the border (OpenCV's default border
    keeps a dilation that leaves the image from being eroded back)."""
    py, px = kernel.shape[0] // 2 + 1, kernel.shape[1] // 2 + 1
    padded = cv2.copyMakeBorder(binary, py, py, px, px, cv2.BORDER_CONSTANT, value=0)
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel)
    return closed[py:-py, px:-px]


def background_of(small: np.ndarray) -> np.ndarray:
    """The ambient background of a (reduced) grey image, shape as ``small``: a grey
    opening with a square of 1/6 of the short side, computed on block means (a short
    side of ~``BACKGROUND_CELLS`` cells: the minimum of block means is not dragged
    down by pixel noise) and interpolated back."""
    h, w = small.shape
    c = max(1, min(h, w) // BACKGROUND_CELLS)
    cells = cv2.resize(small, (max(1, w // c), max(1, h // c)), interpolation=cv2.INTER_AREA) if c > 1 else small
    k = _odd(max(3, min(cells.shape) / 6))
    opened = cv2.morphologyEx(cells, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)),
                              borderType=cv2.BORDER_REPLICATE)
    return cv2.resize(opened, (w, h), interpolation=cv2.INTER_LINEAR) if c > 1 else opened


def fit_circle(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """Least-squares circle through points (Kasa: x^2 + y^2 + D x + E y + F = 0):
    centre (x, y), radius and RMS radial residual [px]."""
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    (d, e, f), *_ = np.linalg.lstsq(a, -(x * x + y * y), rcond=None)
    cx, cy = -d / 2, -e / 2
    r2 = cx * cx + cy * cy - f
    if not r2 > 0:
        return cx, cy, 0.0, float("inf")
    r = float(np.sqrt(r2))
    return float(cx), float(cy), r, float(np.sqrt(np.mean((np.hypot(x - cx, y - cy) - r) ** 2)))


def _disc(lit: np.ndarray, level: np.ndarray, r0: int, c0: int, shape: tuple[int, int]):
    """The round lamp whose lit pixels ``lit`` (a mask at offset (r0, c0); ``level``
    each row's lit fraction of the lamp's bright level) show: its box and disc mask, or
    None when the chord ends do not lie on a circle. Only rows lit at least
    ``DISC_ROW_LEVEL`` give chord ends (a dimmer row's threshold crossing moves in on a
    diffuser's fall-off). A lamp whose top or bottom falls in a dark stripe shows fewer
    rows than it has; the disc gives those dark rows back to the profile (they hold the
    tone's 'off' state)."""
    h, w = shape
    bright = lit & (level >= DISC_ROW_LEVEL)[:, None]
    rows = np.flatnonzero(bright.any(axis=1))
    if rows.size < 6:
        return None
    sub = bright[rows]
    left = np.argmax(sub, axis=1) + c0
    right = sub.shape[1] - 1 - np.argmax(sub[:, ::-1], axis=1) + c0
    rr = (rows + r0).astype(float)
    keep_l, keep_r = left > 0, right < w - 1  # a chord end on the frame's edge is not on the circle
    x = np.concatenate([left[keep_l] - 0.5, right[keep_r] + 0.5]).astype(float)
    y = np.concatenate([rr[keep_l], rr[keep_r]])
    if x.size < 8:
        return None
    cx, cy, r, rms = fit_circle(x, y)
    # the points must hold the circle: half as wide or as tall as it (an edge-cut lamp
    # is tall, a lamp lit in a few middle rows wide), and span DISC_MIN_SPAN of its
    # height (a streak across the scan, a few rows tall, is no disc)
    span = float(rows[-1] - rows[0] + 1)
    support = 0.5 * max(float((right - left + 1).max()), span)
    if not (r > 0 and rms < 1.0 + 0.03 * r and r < 1.5 * support + 2 and span >= DISC_MIN_SPAN * 2 * r):
        return None
    rs = slice(max(0, int(np.floor(cy - r))), min(h, int(np.ceil(cy + r)) + 1))
    cs = slice(max(0, int(np.floor(cx - r))), min(w, int(np.ceil(cx + r)) + 1))
    yy, xx = np.mgrid[rs, cs]
    mask = np.hypot(xx - cx, yy - cy) <= r - DISC_INSET_PX
    return rs, cs, mask


@dataclass(frozen=True)
class LampRegion:
    """A lamp found in a grey image whose axis 0 is the scan axis: its box (row and
    column slices), its mask in the box, the box's background and the lamp's bright
    level above it (the 99th percentile) [grey levels]."""

    rows: slice
    cols: slice
    mask: np.ndarray
    background_grey: float
    bright_grey: float


def find_lamps(grey: np.ndarray, close_rows: int) -> list[LampRegion]:
    """Lamps of a grey image whose axis 0 is the scan axis (steps 2-3 of the module
    docstring). ``close_rows``: the longest stripe period [rows]."""
    h, w = grey.shape
    factor = max(1, math.ceil(max(h, w) / DETECT_LONG_SIDE_PX))
    small = cv2.resize(grey, (w // factor, h // factor), interpolation=cv2.INTER_AREA) if factor > 1 else grey
    small = small.astype(np.float32)
    background = background_of(small)
    fg = small - background
    sample = fg[::4, ::4]
    med = float(np.median(sample))
    sigma = 1.4826 * float(np.median(np.abs(sample - med)))
    thr = max(med + NOISE_SIGMAS * sigma, MIN_CONTRAST_GREY)
    binary = (fg > thr).astype(np.uint8)
    close_small = _odd(close_rows / factor + 1)
    binary = _close_rows(binary, cv2.getStructuringElement(cv2.MORPH_RECT, (3, close_small)))
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    close_full = cv2.getStructuringElement(cv2.MORPH_RECT, (3, _odd(close_rows + 2)))
    lamps = []
    for x, y, bw, bh, _area in stats[1:n]:
        if max(bw, bh) * factor < MIN_LAMP_PX:
            continue
        pad = 2 * factor + 2
        rs = slice(max(0, y * factor - pad), min(h, (y + bh) * factor + pad))
        cs = slice(max(0, x * factor - pad), min(w, (x + bw) * factor + pad))
        bg = float(np.median(background[y:y + bh, x:x + bw]))
        roi = grey[rs, cs].astype(np.float32) - bg
        bright = float(np.percentile(roi, 99))
        if bright < MIN_CONTRAST_GREY:
            continue
        lit = (roi > MASK_LEVEL * bright).astype(np.uint8)
        m, labels, mstats, _ = cv2.connectedComponentsWithStats(_close_rows(lit, close_full), connectivity=8)
        if m < 2:
            continue
        best = 1 + int(np.argmax(mstats[1:, cv2.CC_STAT_AREA]))
        mx, my, mw, mh = (int(v) for v in mstats[best, :4])
        if max(mw, mh) < MIN_LAMP_PX or min(mw, mh) < MIN_LAMP_PX // 2:
            continue
        closed = labels[my:my + mh, mx:mx + mw] == best
        lit_here = closed & (lit[my:my + mh, mx:mx + mw] > 0)
        count = lit_here.sum(axis=1)
        level = np.where(lit_here, roi[my:my + mh, mx:mx + mw], 0).sum(axis=1) / np.maximum(count, 1) / bright
        disc = _disc(lit_here, level, rs.start + my, cs.start + mx, (h, w))
        if disc is None:
            disc = (slice(rs.start + my, rs.start + my + mh), slice(cs.start + mx, cs.start + mx + mw), closed)
        lamps.append(LampRegion(*disc, bg, bright))
    return _unique(lamps)


def glow_profile(grey: np.ndarray, lamp: LampRegion, lamps: list[LampRegion], close_rows: int,
                 row_time_s: float) -> tones_mod.RowProfile:
    """The lamp's row profile for a tone (step 4 of the module docstring): over its
    striped glow when the glow shows bars beyond the core (``tones.glow_bars``: the mean
    above background across the core's columns of every line within ``GLOW_RADII`` of
    the lamp's radii along the scan, stopping at another lamp's box), else over the
    core's chords (``tones.row_profile``)."""
    h, _ = grey.shape
    rr, cc = np.nonzero(lamp.mask)
    c_lo, c_hi = lamp.cols.start + int(cc.min()), lamp.cols.start + int(cc.max()) + 1
    centre = lamp.rows.start + float(rr.mean())
    reach = GLOW_RADII * 0.5 * max(c_hi - c_lo, int(np.ptp(rr)) + 1)
    lo = min(max(0, math.floor(centre - reach)), lamp.rows.start)
    hi = max(min(h, math.ceil(centre + reach) + 1), lamp.rows.stop)
    for other in lamps:
        if other is lamp or other.cols.stop <= c_lo or other.cols.start >= c_hi:
            continue
        if other.rows.stop <= lamp.rows.start:
            lo = max(lo, other.rows.stop)
        elif other.rows.start >= lamp.rows.stop:
            hi = min(hi, other.rows.start)
    width = c_hi - c_lo
    line = (grey[lo:hi, c_lo:c_hi].astype(np.float64) - lamp.background_grey).mean(axis=1)
    step = np.diff(line)
    noise = max(1.4826 * float(np.median(np.abs(step - np.median(step)))) / math.sqrt(2),
                NOISE_FLOOR_GREY / math.sqrt(width))  # a line's noise sigma [grey]
    floor = max(GLOW_SNR * noise, GLOW_MIN_FRACTION * lamp.bright_grey)
    glow = tones_mod.glow_bars(tones_mod.RowProfile(line, np.full(hi - lo, float(width)), row_time_s),
                               slice(lamp.rows.start - lo, lamp.rows.stop - lo), floor, close_rows)
    if glow is not None:
        return glow
    return tones_mod.row_profile(grey[lamp.rows, lamp.cols].astype(np.float32) - lamp.background_grey, lamp.mask,
                                 row_time_s)


def _unique(lamps):
    """Drop boxes inside an earlier one (a component's box can hold a neighbour's)."""
    lamps = sorted(lamps, key=lambda x: -(x.rows.stop - x.rows.start) * (x.cols.stop - x.cols.start))
    kept = []
    for lamp in lamps:
        rs, cs = lamp.rows, lamp.cols
        if not any(k.rows.start <= rs.start and rs.stop <= k.rows.stop and k.cols.start <= cs.start
                   and cs.stop <= k.cols.stop for k in kept):
            kept.append(lamp)
    return kept


def check_tones(tones_hz) -> tuple[float, ...]:
    """The tone list as floats; ValueError unless every tone is finite, > 0 and listed
    once (a tone listed twice could never be told apart)."""
    out = tuple(float(f) for f in tones_hz)
    if any(not (math.isfinite(f) and f > 0) for f in out):
        raise ValueError(f"tones must be finite frequencies > 0 [Hz], got {list(out)}")
    if len(set(out)) != len(out):
        raise ValueError(f"a tone is listed twice in {list(out)}")
    return out


def decode_photo(grey: np.ndarray, row_time_s: float, scheme: str = "tones", scan: str = "rows",
                 tones_hz=(), min_hz: float | None = None, packet: ManchesterPacket | None = None,
                 unique_ids: bool = True) -> list[PhotoBlob]:
    """Every lamp of a grey photo, decoded (module docstring).

    grey : array, shape (H, W), uint8
    row_time_s : time between lines along the scan axis [s], > 0
    scan : "rows" (the shutter advances down the rows) or "cols" (along the columns)
    tones_hz : listed tones [Hz] (IDs index them)
    min_hz : lowest tone to hold together and search [Hz]; default the lowest listed
        tone, else ``DEFAULT_MIN_HZ``
    packet : the Manchester packet format of scheme "manchester" (default
        ``ManchesterPacket()``, the drive's)
    unique_ids : every lamp in view broadcasts its own ID (Luxapose's tags), so a second
        blob of an ID is a reflection or a fragment (``resolve_duplicates``); False: IDs
        repeat over the map (a ceiling of lamps sharing its tones), every blob keeps what
        it decoded and the caller tells them apart (``positioning.locate``, by the pose)
    """
    if not (math.isfinite(row_time_s) and row_time_s > 0):
        raise ValueError(f"row_time_s must be a finite time > 0 [s], got {row_time_s!r}")
    if scan not in ("rows", "cols"):
        raise ValueError(f"scan must be 'rows' or 'cols', got {scan!r}")
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r} (have {', '.join(SCHEMES)})")
    spec = SCHEMES[scheme]
    if grey.ndim != 2 or grey.size == 0:
        raise ValueError(f"need a grey image of shape (H, W), got {grey.shape}")
    tones_hz = check_tones(tones_hz)
    if min_hz is None:
        min_hz = min(tones_hz) if tones_hz else DEFAULT_MIN_HZ
    img = np.ascontiguousarray(grey.T) if scan == "cols" else grey
    options = DecodeOptions(float(row_time_s), tones_hz, float(min_hz), packet or ManchesterPacket())
    h, w = img.shape
    close_rows = min(math.ceil(1.25 / (min_hz * row_time_s)), h)  # longest stripe period, and some [rows]
    blobs = []
    lamps = find_lamps(img, close_rows)
    for lamp in lamps:
        rs, cs, mask = lamp.rows, lamp.cols, lamp.mask
        if spec.glow:
            profile = glow_profile(img, lamp, lamps, close_rows, row_time_s)
        else:
            profile = tones_mod.row_profile(img[rs, cs].astype(np.float32) - lamp.background_grey, mask, row_time_s)
        frequency, ident, confidence = spec.decode(profile, options)
        rr, cc = np.nonzero(mask)
        row_px, col_px = rs.start + float(rr.mean()), cs.start + float(cc.mean())
        size = (int(np.ptp(cc)) + 1, int(np.ptp(rr)) + 1)  # the mask's box (across the scan, along it)
        edge = bool(rs.start == 0 or cs.start == 0 or rs.stop == h or cs.stop == w)
        streak = not edge and size[1] > LAMP_MAX_ELONGATION * size[0]
        if scan == "cols":  # axis 0 of img is the stored image's columns
            pixel, size = (row_px, col_px), (size[1], size[0])
        else:
            pixel = (col_px, row_px)
        blobs.append(PhotoBlob(pixel, size, frequency, None if streak else ident, float(confidence), edge,
                               streak=streak, bright_grey=lamp.bright_grey))
    if unique_ids:
        blobs = resolve_duplicates(blobs)
    blobs.sort(key=lambda b: (b.pixel[1], b.pixel[0]))
    return blobs


def _elongation(blob: PhotoBlob) -> float:
    return max(blob.size_px) / max(min(blob.size_px), 1)


def resolve_duplicates(blobs: list[PhotoBlob]) -> list[PhotoBlob]:
    """Blobs that decoded to one ID (a lamp's reflection, a fragment of its glow: the
    same waveform, stripes in phase) are all marked ``conflict``. The ID stays on the
    brightest when it is clearly the lamp, else on none: every other blob of the ID is
    ``DUPLICATE_DIMMER`` times dimmer than it (a reflection sends back part of the
    light), or more than ``LAMP_MAX_ELONGATION`` long for its width while it is not (a
    reflection off a surface is a streak, 79 x 17 px on the real photos' rig)."""
    out = list(blobs)
    groups: dict[int, list[int]] = {}
    for k, b in enumerate(blobs):
        if b.id is not None:
            groups.setdefault(b.id, []).append(k)
    for members in groups.values():
        if len(members) < 2:
            continue
        best = max(members, key=lambda k: (blobs[k].bright_grey, -_elongation(blobs[k])))
        lamp = blobs[best]
        round_lamp = _elongation(lamp) <= LAMP_MAX_ELONGATION
        keeps = all(lamp.bright_grey >= DUPLICATE_DIMMER * blobs[k].bright_grey
                    or (round_lamp and _elongation(blobs[k]) > LAMP_MAX_ELONGATION) for k in members if k != best)
        for k in members:
            out[k] = dataclasses.replace(blobs[k], conflict=True, id=blobs[k].id if keeps and k == best else None)
    return out
