"""LED detection: paper Algorithm 2 (Sec. 4.2.2), and a faster equivalent.

Algorithm 2, as implemented by ``detect_leds`` (full resolution, literal):

1. background  = grey morphological opening of the frame (square ``kernel_px`` window)
2. no_bg       = frame - background (saturating at 0)
3. stretched   = linear contrast stretch of no_bg, [0, max] -> [0, 255]
4. binary      = no_bg above the noise floor (the paper: Otsu's threshold of
                 ``stretched``, ``threshold_rule = "otsu"``; below)
5. blobs       = 8-connected components of ``binary``, measured on ``no_bg``

Choices the paper leaves open (said here once):

- Kernel: an opening with a k x k square keeps only bright structures that contain a
  whole k x k square, so k must exceed an LED's *smaller* side (a 60 x 20 px lamp or
  a long thin blur streak both need k > 20, not > 60). Default
  ``default_kernel_px``: 1/32 of the smaller image side, odd, at least 15 (75 px at
  3600 x 2400) -- an LED that fills 75 x 75 px at 35 mm is a 30 cm face less than
  ~14 m away, i.e. the car is under it. A larger bright blob (a lamp overhead, a
  blooming disc) would be opened into rim fragments, so ``fit_kernel_px`` widens the
  window for the frame whose largest bright blob would not fit it.
- Contrast stretch: linear from 0 to the maximum (not Matlab's imadjust 1 %/99 %
  quantiles: with LEDs covering < 1 % of the frame the 99 % quantile is background
  noise, and stretching to it turns noise into "LEDs").
- Threshold: the noise floor ``max(median + noise_sigmas * 1.4826 * MAD,
  min_contrast)`` in grey levels of ``no_bg`` (``threshold_rule = "noise"``, the
  default): median and MAD of the whole no_bg are a robust noise estimate (LEDs are a
  tiny fraction of the pixels; opening leaves no_bg >= 0 with a positive noise bias of
  ~3 sigma, and 8 sigma above the median is above the largest noise excursion of a
  9-Mpx frame); the absolute ``min_contrast`` covers a clean, noise-free dark frame
  (MAD = 0). The paper's step 4 is Otsu's threshold (``threshold_rule = "otsu"``,
  raised to the same floor, since Otsu always splits a histogram in two, even one of
  pure noise). Otsu splits the background from the *brightest* lamps and so cuts the
  dim far ones that a sensor's area coverage shows: on a Table 1 frame of the physical
  camera it lands at grey 55 while the lamps beyond 100 m peak at grey 24-58 (their
  faces are under a row tall), and 17 of the 224 lamps at least 6 px wide within
  175 m went missing over 8 frames (none with the noise floor, at grey ~15). With the
  paper's binary coverage both rules give the same blobs. A frame whose ``no_bg``
  never exceeds ``min_contrast`` has no LED. Steps 3-4 are computed on the 256-bin
  histogram of no_bg (stretching and Otsu only need the histogram), which is what lets
  the fast path reproduce them.
- Minimum blob: ``MIN_BLOB_PIXELS`` = 4 pixels, and no minimum number of rows. A face
  that faces down is under one row tall beyond ~100 m (Table 1) and images as a
  streak one or two rows tall; a lamp at least 6 px wide (Table 1: within 175 m)
  lights at least 6 pixels above the floor even then, while the 2-3-pixel fragments
  of lamps beyond ~250 m have centroids 0.3-0.5 px off and are better left out.
- Centroids: ``centroid_px`` is the paper's mean pixel coordinate of the component
  ("average coordinates of all pixels", Sec. 4.3.4); ``centroid_weighted_px`` weights
  each pixel by its background-subtracted grey minus the background's noise bias (the
  median of no_bg), over the component and its one-pixel fringe (partly covered edge
  pixels below the threshold count by their coverage). The weighted one is the better
  estimate: on exact-coverage quads with 1 grey of noise its RMS error is ~0.02 px
  against ~0.18 px for the mean pixel coordinate (tests/test_detect.py).
  ``RECOMMENDED_CENTROID`` names it and ``Blob.pixel`` returns it. A saturated lamp
  flattens its partly covered edge pixels; both centroids are then biased by up to
  ~0.1 px unless the edges are symmetric.
- Rejected: components touching the frame edge (a cut LED has a biased centroid) and
  components with fewer than ``min_pixels`` pixels; each is returned with its reason.

Pixel convention (positioning.camera): (u, v) = (column, row), (0, 0) is the centre of
the top-left pixel.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numba
import numpy as np

from positioning.camera import CameraIntrinsics

# Which centroid the drive loop should hand to the solvers (attribute of ``Blob``).
RECOMMENDED_CENTROID = "centroid_weighted_px"

# Smallest component kept as a blob [px] (any number of rows, one included): module docstring.
MIN_BLOB_PIXELS = 4

THRESHOLD_RULES = ("noise", "otsu")
FACTORS = (1, 2, 4, 8)

# The tone-curve gamma a detector assumes when not given the camera's [-]: the weighted
# centroid weights pixels by grey^gamma, i.e. linear exposure; 1 = by grey (a linear
# sensor). The camera's default (``CameraIntrinsics.gamma``; Table 1: 2.2).
GAMMA = CameraIntrinsics.gamma


@dataclass(frozen=True)
class DetectOptions:
    """Every knob of the detector (``detect``; the receiver's ``[positioning.detect]``).

    min_pixels : components with fewer pixels are rejected ("small") [px]
    kernel_px : side of the opening's square window [px], odd; None = ``default_kernel_px``
        widened by ``fit_kernel_px`` where the frame's largest bright blob would not fit
    min_contrast : least LED grey above the background [grey levels]
    noise_sigmas : threshold floor above the median, in robust noise sigmas
    threshold_rule : "noise" (the noise floor) or "otsu" (the paper's step 4, raised to
        the floor); the module docstring says why "noise" is the default
    factor : ``detect_leds_fast``'s max-pooling factor of the candidate search (1, 2, 4, 8)
    sampled : the noise floor from ``SAMPLE_STRIPS`` strips of the background instead
        of the whole frame's histogram (``detect_sampled``: the real-time path; exactly
        Algorithm 2's threshold whenever the strips' median and MAD are the frame's);
        False: ``detect_leds_fast``, Algorithm 2 to the bit
    full_every : the receiver's tracked mode: a whole-frame detection every this many
        frames of a camera, and between them only around the lamps its tracker predicts
        (``detect_tracked``; 1: every frame whole). Lit things the map does not hold are
        then found at the next whole frame

    Every detector (``detect_leds``, ``detect_leds_fast``, ``detect_sampled``,
    ``detect_tracked``, ``detect``) takes one of these and, apart from it, the camera's
    tone-curve gamma (``GAMMA``): a calibration of the camera
    (``CameraIntrinsics.gamma``), not a knob of the detector.
    """

    min_pixels: int = MIN_BLOB_PIXELS
    kernel_px: int | None = None
    min_contrast: float = 12.0
    noise_sigmas: float = 8.0
    threshold_rule: str = "noise"
    factor: int = 4
    sampled: bool = True
    full_every: int = 1

    def __post_init__(self) -> None:
        if self.min_pixels < 1:
            raise ValueError(f"min_pixels: must be >= 1, got {self.min_pixels}")
        if self.kernel_px is not None and not (self.kernel_px >= 3 and self.kernel_px % 2 == 1):
            raise ValueError(f"kernel_px: must be odd and >= 3 (or absent: automatic), got {self.kernel_px}")
        if not (self.min_contrast > 0 and np.isfinite(self.min_contrast)):
            raise ValueError(f"min_contrast: must be > 0 [grey], got {self.min_contrast}")
        if not (self.noise_sigmas > 0 and np.isfinite(self.noise_sigmas)):
            raise ValueError(f"noise_sigmas: must be > 0, got {self.noise_sigmas}")
        if self.threshold_rule not in THRESHOLD_RULES:
            raise ValueError(f"threshold_rule: must be one of {', '.join(THRESHOLD_RULES)}, got {self.threshold_rule!r}")
        if self.full_every < 1:
            raise ValueError(f"full_every: must be >= 1, got {self.full_every}")
        if self.factor not in FACTORS:
            raise ValueError(f"factor: must be one of {', '.join(map(str, FACTORS))}, got {self.factor}")


_SQUARE3 = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))

# Bounding box of a blob: ((r0, r1), (c0, c1)), rows and columns inclusive [px].
BBox = tuple[tuple[int, int], tuple[int, int]]


@dataclass(frozen=True, eq=False)
class Blob:
    """One LED image.

    centroid_px : (u, v) mean pixel coordinate of the component (paper) [px]
    centroid_weighted_px : (u, v) centroid weighted by background-subtracted grey [px]
    pixel_count : pixels in the component
    rows : (r0, r1) first and last row, inclusive [px]
    cols : (c0, c1) first and last column, inclusive [px]
    row_profile : array, shape (r1 - r0 + 1,)
        Mean background-subtracted grey of the component's pixels in each row (0 for a
        row the component does not touch); the VLC decoder's input.
    peak : largest grey of the component in the input frame (255 = saturated)
    stripe_levels : (rows (n,), level (n,), width (n,)) of its interior rows' stripe
        levels, set by ``positioning.vlc.stripes.demodulate_blobs`` (None: not computed)
        and used again by the stripe decoder, so a frame's stripes are read once
    """

    centroid_px: tuple[float, float]
    centroid_weighted_px: tuple[float, float]
    pixel_count: int
    rows: tuple[int, int]
    cols: tuple[int, int]
    row_profile: np.ndarray = field(repr=False)
    peak: int
    stripe_levels: tuple | None = field(default=None, repr=False)

    @property
    def pixel(self) -> tuple[float, float]:
        """The recommended centroid (``RECOMMENDED_CENTROID``) [px]."""
        return getattr(self, RECOMMENDED_CENTROID)

    @property
    def bbox(self) -> BBox:
        return (self.rows, self.cols)


@dataclass(frozen=True, eq=False)
class DetectionResult:
    """Blobs found in one frame, and the components rejected with the reason.

    rejected : tuple of (reason, bbox), reason "edge" (touches the frame edge) or
        "small" (fewer than ``min_pixels`` pixels); bbox ((r0, r1), (c0, c1)).
    threshold : grey level of the background-subtracted frame above which a pixel is
        LED (None: the frame has no LED contrast at all)
    kernel_px : side of the opening's square window [px]
    bias : the background's noise level of no_bg (its median) the centroid weights
        are above [grey] (``detect_sampled``, ``detect_tracked``; 0 elsewhere)
    """

    blobs: tuple[Blob, ...]
    rejected: tuple[tuple[str, BBox], ...] = ()
    threshold: float | None = None
    kernel_px: int = 0
    bias: float = 0.0


def default_kernel_px(shape: tuple[int, int]) -> int:
    """Opening window for a frame of ``shape`` (H, W): 1/32 of the smaller side, odd,
    at least 15 [px]. See the module docstring.

    >>> default_kernel_px((2400, 3600))
    75
    """
    k = max(15, min(shape[:2]) // 32)
    return k if k % 2 == 1 else k + 1


FIT_STRIDE = 4  # ``fit_kernel_px`` looks at every 4th row and column [px]
FIT_MARGIN = 1.5  # the fitted window is this many times the largest bright blob's smaller side


def fit_kernel_px(image: np.ndarray, kernel_px: int, min_contrast: float = DetectOptions.min_contrast) -> int:
    """The opening window for this frame: ``kernel_px``, or wider where a bright blob
    would not fit in it (a blooming disc, a lamp right overhead) [px], odd.

    An opening with a k x k window cuts any bright structure whose smaller side is k or
    more into rim fragments (no_bg = 0 inside), so such a lamp is lost, or found as
    fragments. Bright = above half the frame's peak over its minimum (the saturated disc
    of a blooming lamp, a lamp's face), on every ``FIT_STRIDE``-th row and column; if the
    largest blob's smaller side s is within two strides of k, the window becomes
    ``FIT_MARGIN`` x s (at most the smaller image side). Night frames of lamps smaller than
    the window (every shipped scenario below blooming level ~2) keep ``kernel_px``.

    >>> img = np.zeros((600, 600), np.uint8); img[200:400, 150:450] = 255
    >>> fit_kernel_px(img, 19)
    301
    """
    sample = np.ascontiguousarray(image[::FIT_STRIDE, ::FIT_STRIDE])
    lo, hi = (int(x) for x in cv2.minMaxLoc(sample)[:2])
    if hi - lo < min_contrast:
        return kernel_px
    bright = cv2.threshold(sample, lo + (hi - lo) // 2, 1, cv2.THRESH_BINARY)[1]
    boxes = _clusters(bright, 4)
    if not boxes:
        return kernel_px
    # each bright blob lies in one cluster, its smaller side at most the cluster box's:
    # the labelling is needed only when a box could hold a blob the window would cut
    if max(min(r1 - r0, c1 - c0) for r0, r1, c0, c1, _ in boxes) * FIT_STRIDE < kernel_px - 2 * FIT_STRIDE:
        return kernel_px
    n, _, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=8)
    side = int(np.minimum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]).max()) * FIT_STRIDE
    if side < kernel_px - 2 * FIT_STRIDE:
        return kernel_px
    k = min(int(FIT_MARGIN * side), min(image.shape[:2]))
    return k if k % 2 == 1 else k + 1


def _check_image(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"image must be uint8 of shape (H, W), got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img)


def _subtract_background(image: np.ndarray, kernel_px: int) -> np.ndarray:
    """Steps 1-2: image - opening(image), uint8 (saturating)."""
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (kernel_px, kernel_px))
    background = cv2.morphologyEx(image, cv2.MORPH_OPEN, kernel)
    return cv2.subtract(image, background)


def _histogram(no_bg: np.ndarray) -> np.ndarray:
    """256-bin histogram of a uint8 image, float64."""
    return cv2.calcHist([no_bg], [0], None, [256], [0, 256]).ravel().astype(np.float64)


def _median(hist: np.ndarray) -> float:
    """Lower median of the grey levels counted in ``hist``."""
    return float(np.searchsorted(np.cumsum(hist), hist.sum() / 2.0))


def _otsu(hist: np.ndarray) -> int:
    """Otsu's threshold of a 256-bin histogram: the level t maximising the
    between-class variance of {<= t} and {> t} (as OpenCV's THRESH_OTSU)."""
    p = hist / hist.sum()
    levels = np.arange(256)
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * levels)
    w1 = 1.0 - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (m0[-1] * w0 - m0) ** 2 / (w0 * w1)  # w0 w1 (mu0 - mu1)^2
    between[(w0 < 1e-12) | (w1 < 1e-12)] = 0.0
    return int(np.argmax(between))


def _noise_floor(hist: np.ndarray, noise_sigmas: float) -> tuple[float, float]:
    """(median, median + noise_sigmas * 1.4826 * MAD) of the levels in ``hist``."""
    med = _median(hist)
    dev = np.zeros(256)
    np.add.at(dev, np.abs(np.arange(256) - int(med)), hist)
    return med, med + noise_sigmas * 1.4826 * _median(dev)


def _threshold(hist: np.ndarray, min_contrast: float, noise_sigmas: float, rule: str = "noise") -> tuple[float | None, float]:
    """Steps 3-4 from the histogram of no_bg: (grey level above which a pixel is LED,
    or None for a frame without LED contrast; the noise bias = median of no_bg).
    ``rule``: "noise" (the noise floor, module docstring) or "otsu" (the paper's)."""
    med, floor = _noise_floor(hist, noise_sigmas)
    levels = np.arange(256)
    top = float(levels[hist > 0].max())
    if top <= min_contrast:
        return None, med
    if rule == "noise":
        return max(floor, float(min_contrast)), med
    # step 3, contrast stretch [0, top] -> [0, 255], applied to the histogram's bins
    stretched = np.zeros(256)
    np.add.at(stretched, np.minimum(np.rint(levels * (255.0 / top)), 255).astype(int), hist)
    otsu = _otsu(stretched) * top / 255.0  # step 4, back in grey levels of no_bg
    return max(otsu, floor, float(min_contrast)), med


@functools.cache
def _powers(gamma: float) -> np.ndarray:
    """g ** gamma for the integer levels 0..510 (float64, read-only), once per gamma: a
    table look-up gives the same doubles as numpy's power of each level (the levels of
    ``_measure``'s weights are integers when the noise bias is)."""
    table = np.arange(511, dtype=np.float64) ** gamma
    table.flags.writeable = False
    return table


# Step 5's per-component arithmetic compiled where the noise bias is an integer (always:
# it is a histogram's median): ``_measure_compiled``, the same doubles as the numpy code
# below it (False: that code, the reference tests/test_detect.py compares it with)
COMPILED_MEASURE = True


@numba.njit(nogil=True, cache=True)
def _measure_nb(labels, lab, y, x, h, w, no_bg, image, power, bias, others):  # pragma: no cover - compiled
    """``_measure``'s arithmetic of one component ``lab`` (box y, x, h, w in ``labels``)
    in the order numpy takes it (row-major): (sum of its columns, of its rows, its
    pixels per row, the sums of their no_bg per row (in order, as np.bincount), its
    largest grey, and its fringe's columns, rows and weights power[g] - power[level],
    level = max(g - no_bg + bias, 0), as ``_measure``'s numpy code builds them)."""
    Hl, Wl = labels.shape
    sx = 0
    sy = 0
    peak = 0
    counts = np.zeros(h, np.int64)
    sums = np.zeros(h, np.float64)
    for i in range(h):
        for j in range(w):
            if labels[y + i, x + j] == lab:
                sx += j
                sy += i
                counts[i] += 1
                sums[i] += np.float64(no_bg[y + i, x + j])
                g = image[y + i, x + j]
                if g > peak:
                    peak = g
    y0, x0 = max(0, y - 1), max(0, x - 1)
    y1, x1 = min(Hl, y + h + 1), min(Wl, x + w + 1)
    n = (y1 - y0) * (x1 - x0)
    gx = np.empty(n, np.float64)  # integers: the doubles numpy's int @ float casts them to
    gy = np.empty(n, np.float64)
    gw = np.empty(n, np.float64)
    # the fringe: the component dilated by a 3 x 3 square within the ring (separably: its
    # rows' 3-wide OR, then the 3-tall OR of those)
    RH, RW = y1 - y0, x1 - x0
    hor = np.zeros((RH, RW), np.bool_)
    for i in range(RH):
        row = labels[y0 + i, x0:x1]
        for j in range(RW):
            if row[j] == lab:
                hor[i, j] = True
                if j > 0:
                    hor[i, j - 1] = True
                if j + 1 < RW:
                    hor[i, j + 1] = True
    m = 0
    for i in range(y0, y1):
        a = i - y0
        for j in range(x0, x1):
            b = j - x0
            if not (hor[a, b] or (a > 0 and hor[a - 1, b]) or (a + 1 < RH and hor[a + 1, b])):
                continue
            v = labels[i, j]
            if others and v != 0 and v != lab:
                continue
            g = image[i, j]
            level = np.int64(g - no_bg[i, j]) + bias
            if level < 0:
                level = 0
            d = power[g] - power[level]
            gy[m] = i - y0
            gx[m] = j - x0
            gw[m] = d if d > 0.0 else 0.0
            m += 1
    for i in range(h):  # the row profile: as np.divide(sums, counts, where=counts > 0), 0 elsewhere
        if counts[i] > 0:
            sums[i] = sums[i] / counts[i]
    return sx, sy, sums, peak, gx[:m], gy[:m], gw[:m]


def _to_measure(stats, offset, frame_shape, min_pixels: int, rejected: list):
    """The components of a labelled region (``stats`` of its labelling, its top-left pixel
    ``offset`` (row, col) of the frame) that step 5 measures: (k, x, y, w, h, area, r0, c0,
    bbox) each; one touching the frame's edge or smaller than ``min_pixels`` is appended to
    ``rejected`` instead ("edge", "small")."""
    H, W = frame_shape
    oy, ox = offset
    for k in range(1, len(stats)):
        x, y, w, h, area = (int(s) for s in stats[k])
        r0, c0 = y + oy, x + ox
        bbox = ((r0, r0 + h - 1), (c0, c0 + w - 1))
        if r0 == 0 or c0 == 0 or r0 + h == H or c0 + w == W:
            rejected.append(("edge", bbox))
        elif area < min_pixels:
            rejected.append(("small", bbox))
        else:
            yield k, x, y, w, h, area, r0, c0, bbox


def _measure(
    labels: np.ndarray,
    stats: np.ndarray,
    no_bg: np.ndarray,
    image: np.ndarray,
    offset: tuple[int, int],
    frame_shape: tuple[int, int],
    min_pixels: int,
    bias: float,
    gamma: float,
    blobs: list,
    rejected: list,
) -> None:
    """Step 5 on one labelled region whose top-left pixel is ``offset`` (row, col) of
    the frame; appends to ``blobs`` / ``rejected``. ``bias``: the noise level of
    ``no_bg`` on the background (its median), removed from the centroid weights."""
    oy, ox = offset
    power = _powers(gamma) if float(bias).is_integer() else None
    if COMPILED_MEASURE and power is not None and len(stats) > 1 and image.dtype == no_bg.dtype == np.uint8:
        _measure_compiled(labels, stats, no_bg, image, offset, frame_shape, min_pixels, int(bias), power,
                          blobs, rejected)
        return
    for k, x, y, w, h, area, r0, c0, bbox in _to_measure(stats, offset, frame_shape, min_pixels, rejected):
        sl = (slice(y, y + h), slice(x, x + w))
        mask = labels[sl] == k
        ys, xs = np.nonzero(mask)
        wts = no_bg[sl][mask].astype(np.float64)
        u_mean, v_mean = xs.sum() / area + c0, ys.sum() / area + r0  # exact: integer sums
        # weighted centroid over the component and its one-pixel fringe (the
        # anti-aliased edge below the threshold), weights above the noise bias
        y0, x0 = max(0, y - 1), max(0, x - 1)
        ring = (slice(y0, y + h + 1), slice(x0, x + w + 1))
        lab = labels[ring]
        grown = cv2.dilate((lab == k).view(np.uint8), _SQUARE3).view(bool)
        if len(stats) > 2:  # another component: the fringe is not its pixels
            grown &= (lab == 0) | (lab == k)
        gy, gx = np.nonzero(grown)
        # weights: linear exposure above the background's noise level, grey^gamma (the
        # tone curve undone; gamma = 1 weights by grey)
        g_ring = image[ring][grown]
        level = np.maximum(g_ring - no_bg[ring][grown] + bias, 0.0)  # opening + noise bias [grey]
        if power is not None:  # integer levels: the same powers from a table
            gw = np.clip(power[g_ring] - power[level.astype(np.intp)], 0.0, None)
        else:
            gw = np.clip(g_ring.astype(np.float64) ** gamma - level ** gamma, 0.0, None)
        total = gw.sum()
        u_w = float(gx @ gw / total) + x0 + ox if total > 0 else u_mean
        v_w = float(gy @ gw / total) + y0 + oy if total > 0 else v_mean
        counts = np.bincount(ys, minlength=h)
        sums = np.bincount(ys, weights=wts, minlength=h)
        profile = np.divide(sums, counts, out=np.zeros(h), where=counts > 0)
        profile.setflags(write=False)
        blobs.append(Blob(
            centroid_px=(float(u_mean), float(v_mean)),
            centroid_weighted_px=(float(u_w), float(v_w)),
            pixel_count=int(area),
            rows=bbox[0],
            cols=bbox[1],
            row_profile=profile,
            peak=int(image[sl][mask].max()),
        ))


def _measure_compiled(labels, stats, no_bg, image, offset, frame_shape, min_pixels, bias: int, power, blobs, rejected):
    """``_measure`` with an integer noise bias: each component's integer sums, row
    profile, peak and fringe weights in one compiled loop (``_measure_nb``), the weighted
    centroid's sums by the same numpy calls on the same arrays (the same doubles)."""
    oy, ox = offset
    labels = np.ascontiguousarray(labels)
    others = len(stats) > 2
    for k, x, y, w, h, area, r0, c0, bbox in _to_measure(stats, offset, frame_shape, min_pixels, rejected):
        sx, sy, profile, peak, gx, gy, gw = _measure_nb(labels, k, y, x, h, w, no_bg, image, power, bias, others)
        blobs.append(_compiled_blob(sx, sy, area, bbox, (oy, ox), profile, peak, gx, gy, gw))


def _compiled_blob(sx, sy, area, bbox, offset, profile, peak, gx, gy, gw) -> Blob:
    """A blob from ``_measure_nb``'s sums: its component's column and row sums, area and
    box (frame pixels), ``offset`` (row, col) the frame pixel of its labelled window's
    top-left, its row profile, peak and fringe (columns, rows of the window, weights);
    the weighted centroid's sums by numpy (BLAS ddot, as gx @ gw: the same doubles as
    ``_measure``'s numpy code)."""
    (r0, _), (c0, _) = bbox
    oy, ox = offset
    u_mean, v_mean = sx / area + c0, sy / area + r0  # exact: integer sums, one rounding
    y0, x0 = max(0, r0 - oy - 1), max(0, c0 - ox - 1)  # the fringe's first row and column in the window
    total = gw.sum()
    u_w = float(np.dot(gx, gw) / total) + x0 + ox if total > 0 else u_mean
    v_w = float(np.dot(gy, gw) / total) + y0 + oy if total > 0 else v_mean
    profile.setflags(write=False)
    return Blob(centroid_px=(float(u_mean), float(v_mean)), centroid_weighted_px=(float(u_w), float(v_w)),
                pixel_count=int(area), rows=bbox[0], cols=bbox[1], row_profile=profile, peak=int(peak))


def _kernel(img: np.ndarray, options: DetectOptions) -> int:
    """The opening window of ``options`` for this frame [px]: ``kernel_px``, or the
    default one fitted to the frame (``fit_kernel_px``) when it is None."""
    if options.kernel_px is not None:
        return int(options.kernel_px)
    return fit_kernel_px(img, default_kernel_px(img.shape), options.min_contrast)


def detect_leds(image: np.ndarray, options: DetectOptions = DetectOptions(), gamma: float = GAMMA) -> DetectionResult:
    """Paper Algorithm 2 on the whole frame at full resolution.

    image : array, shape (H, W), uint8
        One camera frame (grey).
    options : the detector's knobs (``DetectOptions``: ``min_pixels``, ``kernel_px``,
        ``min_contrast``, ``noise_sigmas``, ``threshold_rule``; the others are the other
        detectors'). The kernel must exceed the smaller side of the largest LED
    gamma : the camera's tone-curve gamma (its calibration, ``GAMMA``): the weighted
        centroid weights pixels by grey^gamma, i.e. linear exposure; 1 = by grey (a
        linear sensor)

    Returns a ``DetectionResult``; a frame without LEDs gives no blobs.
    """
    img = _check_image(image)
    k = _kernel(img, options)
    no_bg = _subtract_background(img, k)
    threshold, bias = _threshold(_histogram(no_bg), options.min_contrast, options.noise_sigmas, options.threshold_rule)
    if threshold is None:
        return DetectionResult((), (), None, k)
    binary = (no_bg > threshold).view(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    blobs: list[Blob] = []
    rejected: list = []
    _measure(labels, stats, no_bg, img, (0, 0), img.shape, options.min_pixels, bias, gamma, blobs, rejected)
    return DetectionResult(tuple(blobs), tuple(rejected), threshold, k)


def _max_pool(image: np.ndarray, factor: int) -> np.ndarray:
    """Max over factor x factor cells; a tiny LED keeps its peak grey in the small
    frame (an area average would dim it by up to factor^2). The last H % factor rows
    and W % factor columns are dropped."""
    H, W = image.shape
    Hs, Ws = H // factor, W // factor
    a = image[: Hs * factor, : Ws * factor].reshape(Hs, factor * Ws * factor)
    n = Ws * factor
    rows = a[:, :n]
    for i in range(1, factor):  # max over the factor rows of each cell
        rows = cv2.max(rows, a[:, i * n : (i + 1) * n])
    # max over the factor columns: a (1 x factor) dilation anchored at the cell's left
    cols = cv2.dilate(np.ascontiguousarray(rows), np.ones((1, factor), np.uint8), anchor=(0, 0))
    return np.ascontiguousarray(cols[:, ::factor])


def _merge_boxes(boxes: list) -> list:
    """Merge half-open boxes (r0, r1, c0, c1) that overlap or touch (also diagonally)
    until every two are at least one pixel apart: an 8-connected component inside
    their union then lies inside one of them."""
    boxes = list(boxes)
    changed = True
    while changed:
        changed = False
        out: list = []
        for b in boxes:
            for i, o in enumerate(out):
                if b[0] <= o[1] and o[0] <= b[1] and b[2] <= o[3] and o[2] <= b[3]:
                    out[i] = (min(b[0], o[0]), max(b[1], o[1]), min(b[2], o[2]), max(b[3], o[3]))
                    changed = True
                    break
            else:
                out.append(b)
        boxes = out
    return boxes


def _label_box(no_bg_box, binary, img_box, offset, frame_shape, min_pixels, bias, gamma, blobs, rejected):
    """Step 5 in one box: ``binary`` (uint8, the box's LED pixels, zero on its
    one-pixel ring), ``no_bg_box`` / ``img_box`` the same window of the frame."""
    _, labels, st, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    _measure(labels, st, no_bg_box, img_box, offset, frame_shape, min_pixels, bias, gamma, blobs, rejected)


def _blobs_from_full(img, no_bg, threshold, bias, gamma, factor, min_pixels):
    """Step 5 given the whole frame's no_bg, without labelling the whole frame: the
    factor x factor cells holding LED pixels (max-pooled no_bg above the threshold),
    grouped 8-connected (an 8-connected component's cells are 8-connected), labelled
    one group at a time at full size."""
    H, W = img.shape
    Hs, Ws = -(-H // factor), -(-W // factor)
    if Hs * factor != H or Ws * factor != W:
        padded = np.zeros((Hs * factor, Ws * factor), np.uint8)  # 0: never LED
        padded[:H, :W] = no_bg
    else:
        padded = no_bg
    small = _max_pool(padded, factor) if factor > 1 else padded
    cells = cv2.threshold(small, threshold, 1, cv2.THRESH_BINARY)[1]  # > threshold
    n, cell_labels, cell_stats, _ = cv2.connectedComponentsWithStats(cells, connectivity=8)
    blobs: list[Blob] = []
    rejected: list = []
    for g in range(1, n):
        x, y, w, h = (int(s) for s in cell_stats[g, :4])
        r0, r1, c0, c1 = y * factor, min(H, (y + h) * factor), x * factor, min(W, (x + w) * factor)
        a0, a1, b0, b1 = max(0, r0 - 1), min(H, r1 + 1), max(0, c0 - 1), min(W, c1 + 1)
        own = cell_labels[y : y + h, x : x + w] == g
        own = np.repeat(np.repeat(own, factor, axis=0), factor, axis=1)[: r1 - r0, : c1 - c0]
        box = np.zeros((a1 - a0, b1 - b0), np.uint8)
        box[r0 - a0 : r1 - a0, c0 - b0 : c1 - b0] = (no_bg[r0:r1, c0:c1] > threshold) & own
        _label_box(no_bg[a0:a1, b0:b1], box, img[a0:a1, b0:b1], (a0, b0), (H, W), min_pixels, bias, gamma, blobs, rejected)
    return blobs, rejected


def detect_leds_fast(image: np.ndarray, options: DetectOptions = DetectOptions(), gamma: float = GAMMA) -> DetectionResult:
    """Algorithm 2, exactly (same threshold, blobs and centroids as ``detect_leds``),
    with the search on a small frame and the measurement at full size.

    1. Max-pool the frame by ``options.factor`` and open it (kernel / factor); every
       component above that small frame's noise floor is a candidate; its box ("core",
       one small pixel of margin) is merged with any core it overlaps or touches.
    2. Around each core, a full-resolution window padded by the kernel: the opening
       inside the core is then exactly the whole frame's (steps 1-2), and so is the
       core's no_bg histogram.
    3. The rest of the frame: if every pixel outside the cores has the frame's minimum
       grey g (checked on the max-pooled frame), the opening there is g too
       (g <= erosion <= opening <= image = g), so its no_bg is exactly 0 and the whole
       frame's histogram -- hence Algorithm 2's threshold and noise bias -- is exact.
       Step 5 then runs in each core (all LED pixels are in the cores).
    4. Otherwise (a noisy or uneven background outside the cores, a frame whose size
       is not a multiple of the factor): no_bg of the whole frame as Algorithm 2
       computes it, its histogram, and step 5 one group of LED cells at a time (no
       full-frame labelling, Algorithm 2's costliest step).

    Same arguments as ``detect_leds``; ``options.factor`` (1, 2, 4 or 8) too. Cost per
    3600 x 2400 frame on this 2-core machine: ~7 ms in case 3 (the renderer's frames,
    flat night background), ~25 ms in case 4 (Algorithm 2: ~60 ms, most of it the
    full-frame labelling). The full-frame opening alone is ~12-14 ms, and on a noisy
    background no_bg is not 0 anywhere in particular, so case 4 cannot be exact for
    less (``python tests/test_detect.py`` for wall times).
    """
    img = _check_image(image)
    H, W = img.shape
    o, factor = options, options.factor
    k = _kernel(img, o)
    if H % factor or W % factor or H < 3 * factor or W < 3 * factor:
        return _detect_exact_histogram(img, k, o, gamma)
    # routing only (both branches are exact): a noisy or uneven background, where
    # step 3's certificate would fail, shows on a sparse sample of the frame
    sample = img[::8, ::8]
    if 4 * np.count_nonzero(sample > sample.min()) > sample.size:
        return _detect_exact_histogram(img, k, o, gamma)
    small = _max_pool(img, factor)
    gmin = int(img.min())
    no_bg_small = _subtract_background(small, max(3, (k // factor) | 1))
    hist_small = _histogram(no_bg_small)
    # candidates: anything above the small frame's noise floor; outer-contour boxes
    candidate_level = max(_noise_floor(hist_small, o.noise_sigmas)[1], float(o.min_contrast))
    binary = (no_bg_small > candidate_level).view(np.uint8)
    contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cores = []
    for contour in contours:
        x, y, w, h = cv2.boundingRect(contour)
        cores.append((max(0, (y - 1) * factor), min(H, (y + h + 1) * factor),
                      max(0, (x - 1) * factor), min(W, (x + w + 1) * factor)))
    cores = _merge_boxes(cores)
    # the certificate of step 3: outside the cores every pixel is the frame's minimum
    rest = small.copy()
    for r0, r1, c0, c1 in cores:
        rest[r0 // factor : r1 // factor, c0 // factor : c1 // factor] = gmin
    if int(rest.max()) > gmin:
        return _detect_exact_histogram(img, k, o, gamma)
    windows = [_core_no_bg(img, core, k) for core in cores]
    hist = np.zeros(256)
    for no_bg, (D0, E0), (r0, r1, c0, c1), _ in windows:
        hist += _histogram(np.ascontiguousarray(no_bg[r0 - D0 : r1 - D0, c0 - E0 : c1 - E0]))
    hist[0] += H * W - hist.sum()  # the rest of the frame: no_bg = 0 exactly
    threshold, bias = _threshold(hist, o.min_contrast, o.noise_sigmas, o.threshold_rule)
    if threshold is None:
        return DetectionResult((), (), None, k)
    blobs, rejected = _label_cores(img, windows, threshold, bias, gamma, o.min_pixels)
    return DetectionResult(tuple(blobs), tuple(rejected), threshold, k)


def _core_no_bg(img: np.ndarray, core, k: int, own: np.ndarray | None = None, flat: "FlatMap | None" = None):
    """no_bg exactly as the whole frame's opening gives it, around one core (r0, r1,
    c0, c1; half-open) [px]: (no_bg of the core +- (k/2 + 1), its top-left (row, col),
    the core, ``own``: the core's pixels that are its own (None: all)). The erosion is
    exact within k/2 + 1 of the core when computed on the core +- k, the dilation then
    exact on the core +- 1; where ``flat`` certifies the window's opening as the frame's
    minimum, no erosion is computed, and the no_bg returned is the core +- 1's (all that
    its users read: the core and its one-pixel ring)."""
    H, W = img.shape
    r0, r1, c0, c1 = core
    half = k // 2
    R0, R1, C0, C1 = max(0, r0 - k), min(H, r1 + k), max(0, c0 - k), min(W, c1 + k)
    if flat is not None and (R0, C0, R1, C1) == (r0 - k, c0 - k, r1 + k, c1 + k) and flat.holds(R0, R1, C0, C1):
        A0, B0 = max(0, r0 - 1), max(0, c0 - 1)
        # no pixel there is below the minimum: numpy's (wrapping) subtraction is exact, and cheaper
        return np.subtract(img[A0 : min(H, r1 + 1), B0 : min(W, c1 + 1)], np.uint8(flat.minimum)), (A0, B0), core, own
    D0, D1, E0, E1 = max(0, r0 - half - 1), min(H, r1 + half + 1), max(0, c0 - half - 1), min(W, c1 + half + 1)
    square = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    eroded = cv2.erode(img[R0:R1, C0:C1], square)
    background = cv2.dilate(eroded[D0 - R0 : D1 - R0, E0 - C0 : E1 - C0], square)
    return cv2.subtract(img[D0:D1, E0:E1], background), (D0, E0), core, own


FLAT_CELL_PX = 8  # ``FlatMap``'s cells [px]


class FlatMap:
    """Where a frame's opening (k x k squares) is, provably, the frame's minimum m.

    Every k x k square holds a whole block of a x a cells of ``FLAT_CELL_PX``, a =
    (k + 2) // cell - 2, however it is placed (a cell lost at each end). If no such block
    inside a window lacks a pixel of m, every square inside the window has minimum m, so
    the erosion there is m and so is the opening of every pixel whose squares all lie in
    the window: exactly, with no erosion computed. A noisy night sky is such a background
    (the default camera: half its background pixels at the minimum). One pass over the
    frame (each cell's minimum), then each window is an O(1) look-up in the integral
    image of the lacking blocks (``holds``). Built on a window of the frame (``origin``),
    the same of the window's minimum: the tracked mode's regions (``detect_tracked``)."""

    def __init__(self, img: np.ndarray | None, k: int, cells: np.ndarray | None = None, minimum: int | None = None,
                 shape: tuple[int, int] | None = None, origin: tuple[int, int] = (0, 0)):
        """``img`` the frame, or None with ``cells`` (each whole cell's minimum, (H // cell,
        W // cell) uint8), the frame's ``minimum`` and ``shape`` already at hand
        (``_frame_pass``). ``origin``: where ``img``'s top-left pixel is in the frame
        (row, col) when it is a window of it (``detect_tracked``): ``minimum`` is then the
        window's, and ``holds`` takes frame coordinates."""
        self.origin = origin
        cell = FLAT_CELL_PX
        self.a = (k + 2) // cell - 2
        H, W = img.shape if img is not None else shape
        self.minimum = int(cv2.minMaxLoc(img)[0]) if img is not None else int(minimum)
        self.hc, self.wc = H // cell, W // cell
        if self.a < 1 or self.hc < self.a or self.wc < self.a:
            self.count = None
            return
        if cells is None:
            whole = np.ascontiguousarray(img[: self.hc * cell, : self.wc * cell])  # the whole cells
            rows = whole.reshape(self.hc, cell, self.wc * cell).min(axis=1)  # each cell's minimum, one pass
            cells = cv2.erode(rows, np.ones((1, cell), np.uint8), anchor=(0, 0))[:, ::cell]
        lacking = (cells > self.minimum).view(np.uint8)  # the cell holds no pixel of m
        # block (i, j): the a x a cells from (i, j) all lack m (blocks off the grid do not count)
        blocks = cv2.erode(lacking, np.ones((self.a, self.a), np.uint8), anchor=(0, 0),
                           borderType=cv2.BORDER_CONSTANT, borderValue=0)
        self.count = cv2.integral(blocks)  # (hc + 1, wc + 1): lacking blocks above and left of each corner

    def holds(self, r0: int, r1: int, c0: int, c1: int) -> bool:
        """True if every k x k square inside rows [r0, r1) and columns [c0, c1) holds a
        pixel of the frame's minimum; False when that is not certain."""
        if self.count is None:
            return False
        r0, r1, c0, c1 = r0 - self.origin[0], r1 - self.origin[0], c0 - self.origin[1], c1 - self.origin[1]
        if r0 < 0 or c0 < 0:
            return False  # beyond its window
        cell, a = FLAT_CELL_PX, self.a
        i0, i1, j0, j1 = -(-r0 // cell), r1 // cell, -(-c0 // cell), c1 // cell  # the whole cells inside
        if i1 > self.hc or j1 > self.wc or i1 - i0 < a or j1 - j0 < a:
            return False  # reaching the frame's partial last cells, or too small to know
        ib, jb = i1 - a + 1, j1 - a + 1  # block corners inside: rows [i0, ib), columns [j0, jb)
        S = self.count
        return int(S[ib, jb] - S[i0, jb] - S[ib, j0] + S[i0, j0]) == 0


@numba.njit(nogil=True, cache=True)
def _label8_nb(binary):  # pragma: no cover - compiled
    """8-connected components of a bool image, numbered 1..n in the raster order of their
    first 2 x 2 block (OpenCV's numbering: tests/test_detect.py): (labels (H, W) int32,
    n, each label's first and last column and row, its area; index 0 unused)."""
    Hb, Wb = binary.shape
    # two-pass union-find; a root is its set's smallest provisional label, the label of
    # its first pixel in raster order
    labels = np.zeros((Hb, Wb), np.int32)
    parent = np.zeros(Hb * Wb // 2 + 2, np.int32)
    nxt = 1
    for i in range(Hb):
        for j in range(Wb):
            if not binary[i, j]:
                continue
            m = 0
            for di, dj in ((-1, -1), (-1, 0), (-1, 1), (0, -1)):
                y, x = i + di, j + dj
                if y < 0 or x < 0 or x >= Wb:
                    continue
                q = labels[y, x]
                if q == 0:
                    continue
                while parent[q] != q:
                    q = parent[q]
                if m == 0:
                    m = q
                elif q != m:
                    lo, hi = (q, m) if q < m else (m, q)
                    parent[hi] = lo
                    m = lo
            if m == 0:
                if nxt >= parent.shape[0]:
                    grown = np.zeros(2 * parent.shape[0], np.int32)
                    grown[: parent.shape[0]] = parent
                    parent = grown
                parent[nxt] = nxt
                m = nxt
                nxt += 1
            labels[i, j] = m
    root = np.zeros(nxt, np.int32)
    for q in range(1, nxt):
        r = q
        while parent[r] != r:
            r = parent[r]
        root[q] = r
    # numbered in the raster order of their first 2 x 2 block, as OpenCV's block-based
    # labelling numbers them (a block's pixels are all 8-adjacent: one component each)
    number = np.zeros(nxt, np.int32)
    n = 0
    for bi in range(0, Hb, 2):
        for bj in range(0, Wb, 2):
            for i in range(bi, min(bi + 2, Hb)):
                for j in range(bj, min(bj + 2, Wb)):
                    q = labels[i, j]
                    if q > 0 and number[root[q]] == 0:
                        n += 1
                        number[root[q]] = n
    final = np.zeros(nxt, np.int32)
    for q in range(1, nxt):
        final[q] = number[root[q]]
    lo_x = np.full(n + 1, Wb, np.int64)
    lo_y = np.full(n + 1, Hb, np.int64)
    hi_x = np.full(n + 1, -1, np.int64)
    hi_y = np.full(n + 1, -1, np.int64)
    area = np.zeros(n + 1, np.int64)
    for i in range(Hb):
        for j in range(Wb):
            q = labels[i, j]
            if q > 0:
                v = final[q]
                labels[i, j] = v
                lo_x[v] = min(lo_x[v], j)
                hi_x[v] = max(hi_x[v], j)
                lo_y[v] = min(lo_y[v], i)
                hi_y[v] = max(hi_y[v], i)
                area[v] += 1
    return labels, n, lo_x, lo_y, hi_x, hi_y, area


@numba.njit(nogil=True, cache=True)
def _window_nb(sub, img_sub, level, ring, own, own_at, a0, b0, H, W, min_pixels, bias, power):  # pragma: no cover - compiled
    """``_label_cores``'s work in one core's window, compiled: its LED pixels (``sub`` >
    ``level``, an integer: the threshold's floor, as cv2.threshold compares), less the
    ring rows / columns flagged in ``ring`` (top, bottom, left, right) and, inside the
    core at ``own_at`` (row, col), the pixels ``own`` does not hold (``own`` (0, 0): all);
    8-connected components in OpenCV's numbering (``_label8_nb``); each one's box, area and ``_to_measure``'s verdict; the measured ones'
    ``_measure_nb``. Returns (comp (n, 10) int64: verdict (0 measured, 1 edge, 2 small),
    r0, r1, c0, c1 (frame, inclusive), area, sum of columns, of rows, peak, fringe length;
    profiles, concatenated by box height; fringe x, y, weights, concatenated)."""
    Hb, Wb = sub.shape
    binary = np.zeros((Hb, Wb), np.bool_)
    for i in range(Hb):
        for j in range(Wb):
            binary[i, j] = sub[i, j] > level
    if ring[0]:
        binary[0, :] = False
    if ring[1]:
        binary[Hb - 1, :] = False
    if ring[2]:
        binary[:, 0] = False
    if ring[3]:
        binary[:, Wb - 1] = False
    if own.shape[0] > 0:
        for i in range(own.shape[0]):
            for j in range(own.shape[1]):
                if not own[i, j]:
                    binary[own_at[0] + i, own_at[1] + j] = False
    labels, n, lo_x, lo_y, hi_x, hi_y, area = _label8_nb(binary)
    comp = np.zeros((n, 10), np.int64)
    profiles = np.empty(0, np.float64)
    fx = np.empty(0, np.float64)
    fy = np.empty(0, np.float64)
    fw = np.empty(0, np.float64)
    others = n > 1
    for v in range(1, n + 1):
        x, y = lo_x[v], lo_y[v]
        w, h = hi_x[v] - x + 1, hi_y[v] - y + 1
        r0, c0 = y + a0, x + b0
        c = comp[v - 1]
        c[1], c[2], c[3], c[4], c[5] = r0, r0 + h - 1, c0, c0 + w - 1, area[v]
        if r0 == 0 or c0 == 0 or r0 + h == H or c0 + w == W:
            c[0] = 1
            continue
        if area[v] < min_pixels:
            c[0] = 2
            continue
        sx, sy, profile, peak, gx, gy, gw = _measure_nb(labels, v, y, x, h, w, sub, img_sub, power, bias, others)
        c[6], c[7], c[8], c[9] = sx, sy, peak, gw.shape[0]
        profiles = np.concatenate((profiles, profile))
        fx = np.concatenate((fx, gx))
        fy = np.concatenate((fy, gy))
        fw = np.concatenate((fw, gw))
    return comp, profiles, fx, fy, fw


_NO_OWN = np.zeros((0, 0), np.bool_)
_REJECTED = {1: "edge", 2: "small"}
# ``_label_cores`` runs ``_window_nb`` (one compiled call a core: the same blobs, centroids
# and rejections to the bit, tests/test_detect.py) where ``_measure_compiled`` would run;
# False: cv2's thresholding and labelling, then ``_measure`` (its reference)
FUSED_WINDOWS = True


def _label_window(sub, img_sub, threshold, ring, own, own_at, a0, b0, H, W, min_pixels, bias, power, blobs, rejected):
    """``_window_nb``'s components as blobs (``_compiled_blob``) and rejections."""
    comp, profiles, fx, fy, fw = _window_nb(sub, img_sub, int(math.floor(threshold)), ring, own, own_at, a0, b0, H, W,
                                            min_pixels, int(bias), power)
    p = f = 0
    for verdict, r0, r1, c0, c1, area, sx, sy, peak, m in comp.tolist():
        bbox = ((r0, r1), (c0, c1))
        if verdict:
            rejected.append((_REJECTED[verdict], bbox))
            continue
        h = r1 - r0 + 1
        blobs.append(_compiled_blob(sx, sy, area, bbox, (a0, b0), profiles[p : p + h], peak,
                                    fx[f : f + m], fy[f : f + m], fw[f : f + m]))
        p, f = p + h, f + m


def _label_cores(img, windows, threshold: float, bias: float, gamma: float, min_pixels: int):
    """Step 5 in each core of ``windows`` (``_core_no_bg``'s), the core labelled with a
    one-pixel ring for the fringe: (blobs, rejected)."""
    H, W = img.shape
    blobs: list[Blob] = []
    rejected: list = []
    power = _powers(gamma) if float(bias).is_integer() else None
    fused = FUSED_WINDOWS and COMPILED_MEASURE and power is not None and img.dtype == np.uint8
    for no_bg, (D0, E0), (r0, r1, c0, c1), own in windows:
        a0, a1, b0, b1 = max(0, r0 - 1), min(H, r1 + 1), max(0, c0 - 1), min(W, c1 + 1)
        sub = no_bg[a0 - D0 : a1 - D0, b0 - E0 : b1 - E0]
        if fused and sub.dtype == np.uint8:
            ring = np.array((a0 < r0, a1 > r1, b0 < c0, b1 > c1))
            own_at = np.array((r0 - a0, c0 - b0), np.int64)
            _label_window(sub, img[a0:a1, b0:b1], threshold, ring, _NO_OWN if own is None else own, own_at, a0, b0,
                          H, W, min_pixels, bias, power, blobs, rejected)
            continue
        box = cv2.threshold(sub, threshold, 1, cv2.THRESH_BINARY)[1]  # > threshold, as a comparison
        if a0 < r0:  # the ring (where the frame has it) is not the core's
            box[0] = 0
        if a1 > r1:
            box[-1] = 0
        if b0 < c0:
            box[:, 0] = 0
        if b1 > c1:
            box[:, -1] = 0
        if own is not None:
            box[r0 - a0 : r1 - a0, c0 - b0 : c1 - b0] &= own
        _label_box(sub, box, img[a0:a1, b0:b1], (a0, b0), (H, W), min_pixels, bias, gamma, blobs, rejected)
    return blobs, rejected


# The real-time path's noise floor (``detect_sampled``): the background-subtracted grey of
# SAMPLE_STRIPS strips of SAMPLE_STRIP_ROWS rows, the middle half of the frame's width,
# evenly down the frame: 330 kpx of a 3600 x 2400 frame. On a night sky a strip's opening
# is its minimum, certified without an erosion (``FlatMap``). Measured against the
# whole frame's floor (the default drive's 242 frames and frame_street's 200): 4 strips
# of 48 rows (as 3 of 96, 2 of 64 and 6 of 32 over a third) always the same; 2 strips of
# 32 x 1024 px one grey off in the median or MAD on 6 frames (a threshold of 25.7 for 38.6)
SAMPLE_STRIPS = 4
SAMPLE_STRIP_ROWS = 48
CLUSTER_CELL_PX = 16  # candidate pixels are grouped by 8-connected cells of this size [px]


def _cell_max(image: np.ndarray, cell: int) -> np.ndarray:
    """The largest grey of each ``cell`` x ``cell`` cell of a uint8 image (the last row
    and column of cells may be partial), one pass over the image."""
    H, W = image.shape
    Hc, Wc = -(-H // cell), -(-W // cell)
    if (Hc * cell, Wc * cell) != (H, W):
        padded = np.zeros((Hc * cell, Wc * cell), np.uint8)
        padded[:H, :W] = image
        image = padded
    rows = image.reshape(Hc, cell, Wc * cell).max(axis=1)  # over each cell's rows
    # over each cell's columns: a 1 x cell dilation anchored at the cell's left (numpy's
    # reduction over a short last axis is ten times slower)
    return cv2.dilate(rows, np.ones((1, cell), np.uint8), anchor=(0, 0))[:, ::cell]


@numba.njit(nogil=True, cache=True)
def _frame_pass_nb(img, cmax, cmin, colmin, sample, strip_of_row, sc0, sc1, shist):  # pragma: no cover - compiled
    H, W = img.shape
    wc16 = cmax.shape[1]
    wc8 = cmin.shape[1]
    rmax = np.zeros(W, np.uint8)  # over the rows of the current 16-row cell
    rmin = np.empty(W, np.uint8)  # over the rows of the current 8-row cell
    smin = np.full(W, 255, np.uint8)  # over every 4th row
    smax = np.zeros(W, np.uint8)
    for j in range(W):
        colmin[j] = 255
    for g in range(-(-H // 8)):
        r0 = 8 * g
        r1 = min(H, r0 + 8)
        row = img[r0]
        for j in range(W):
            rmin[j] = row[j]
        if g % 2 == 0:
            for j in range(W):
                rmax[j] = row[j]
        else:
            for j in range(W):
                rmax[j] = max(rmax[j], row[j])
        for r in range(r0 + 1, r1):
            row = img[r]
            for j in range(W):
                v = row[j]
                rmin[j] = min(rmin[j], v)
                rmax[j] = max(rmax[j], v)
        for r in range(r0, r1, 4):
            row = img[r]
            for j in range(W):
                smin[j] = min(smin[j], row[j])
                smax[j] = max(smax[j], row[j])
        for j in range(W):
            colmin[j] = min(colmin[j], rmin[j])
        for r in range(r0, r1):  # the noise strips' histograms (the rows still in cache)
            s = strip_of_row[r]
            if s >= 0:
                row = img[r]
                for j in range(sc0, sc1):
                    shist[s, row[j]] += 1
        if r1 - r0 == 8:  # a whole row of 8 x 8 cells (the last W % 8 columns: no cell)
            for c in range(wc8):
                m = rmin[8 * c]
                for q in range(1, 8):
                    m = min(m, rmin[8 * c + q])
                cmin[g, c] = m
        if g % 2 == 1 or r1 == H:  # a row of 16 x 16 cells done (the last may be partial)
            for c in range(wc16):
                m = np.uint8(0)
                for q in range(16 * c, min(W, 16 * c + 16)):
                    m = max(m, rmax[q])
                cmax[g // 2, c] = m
    lo, hi = 255, 0
    for j in range(0, W, 4):
        lo = min(lo, smin[j])
        hi = max(hi, smax[j])
    sample[0] = lo
    sample[1] = hi


@numba.njit(nogil=True, cache=True)
def _region_pass_nb(img, Y0, Y1, X0, X1, r0, r1, c0, c1, cmin, cmax):  # pragma: no cover - compiled
    """The tracked mode's one pass over a region's surroundings: the window [Y0, Y1) x
    [X0, X1)'s minimum (returned) and its whole 8 px cells' minima (``cmin``, the window's
    grid, as ``FlatMap`` computes them); the region [r0, r1) x [c0, c1)'s 16 px cells'
    maxima (``cmax``, the region's grid, its last cells partial, as ``_cell_max``)."""
    W = X1 - X0
    rmin = np.empty(W, np.uint8)
    lo = np.uint8(255)
    for g in range(-(-(Y1 - Y0) // 8)):
        a = Y0 + 8 * g
        b = min(Y1, a + 8)
        row = img[a, X0:X1]
        for j in range(W):
            rmin[j] = row[j]
        for i in range(a + 1, b):
            row = img[i, X0:X1]
            for j in range(W):
                rmin[j] = min(rmin[j], row[j])
        for j in range(W):
            lo = min(lo, rmin[j])
        if g < cmin.shape[0]:
            for c in range(cmin.shape[1]):
                m = rmin[8 * c]
                for q in range(1, 8):
                    m = min(m, rmin[8 * c + q])
                cmin[g, c] = m
    w = c1 - c0
    rmax = np.empty(w, np.uint8)
    for g in range(cmax.shape[0]):
        a = r0 + 16 * g
        b = min(r1, a + 16)
        row = img[a, c0:c1]
        for j in range(w):
            rmax[j] = row[j]
        for i in range(a + 1, b):
            row = img[i, c0:c1]
            for j in range(w):
                rmax[j] = max(rmax[j], row[j])
        for c in range(cmax.shape[1]):
            m = np.uint8(0)
            for q in range(16 * c, min(w, 16 * c + 16)):
                m = max(m, rmax[q])
            cmax[g, c] = m
    return lo


def _frame_pass(img: np.ndarray, strips: list | None = None):
    """The whole frame's one pass (compiled): (each ``CLUSTER_CELL_PX`` cell's largest
    grey, as ``_cell_max``; each whole ``FLAT_CELL_PX`` cell's smallest, as ``FlatMap``
    computes it; the frame's minimum; the minimum and maximum of ``img[::FIT_STRIDE,
    ::FIT_STRIDE]``, as ``fit_kernel_px`` samples it; the grey-level histogram (256,
    int64) of each of ``strips`` (``_noise_strips``: disjoint, the same columns), None
    without strips)."""
    assert CLUSTER_CELL_PX == 16 and FLAT_CELL_PX == 8 and FIT_STRIDE == 4  # the compiled pass's cells
    H, W = img.shape
    cmax = np.empty((-(-H // 16), -(-W // 16)), np.uint8)
    cmin = np.empty((H // 8, W // 8), np.uint8)
    colmin = np.empty(W, np.uint8)
    sample = np.empty(2, np.uint8)
    strip_of_row = np.full(H, -1, np.int64)
    shist = np.zeros((len(strips) if strips else 1, 256), np.int64)
    sc0 = sc1 = 0
    if strips:
        sc0, sc1 = strips[0][2], strips[0][3]
        for j, (r0, r1, c0, c1) in enumerate(strips):
            assert (c0, c1) == (sc0, sc1) and np.all(strip_of_row[r0:r1] < 0)
            strip_of_row[r0:r1] = j
    _frame_pass_nb(img, cmax, cmin, colmin, sample, strip_of_row, sc0, sc1, shist)
    return cmax, cmin, int(colmin.min()), (int(sample[0]), int(sample[1])), (shist if strips else None)


def _clusters(binary: np.ndarray | None, cell: int = CLUSTER_CELL_PX, grid: np.ndarray | None = None,
              shape: tuple[int, int] | None = None) -> list:
    """The groups of nonzero pixels of a uint8 image: cells of ``cell`` px that hold
    one, 8-connected (``grid``: those cells given, one per cell, when the image is not;
    ``binary`` may then be None with the image's ``shape``).
    Returns (r0, r1, c0, c1, own) per group: its box (half-open [px]) and which of the
    box's pixels lie in its own cells (bool array; None when no other group's cell is in
    the box). An 8-connected component of the nonzero pixels lies in one group's cells."""
    if grid is None:
        grid = _cell_max(binary, cell)
    H, W = binary.shape if binary is not None else shape
    labels, boxes, mixed = _groups_nb(np.ascontiguousarray(grid > 0))
    out = []
    for g, ((x, y, w, h), shared) in enumerate(zip(boxes.tolist(), mixed.tolist()), start=1):
        r0, r1, c0, c1 = y * cell, min(H, (y + h) * cell), x * cell, min(W, (x + w) * cell)
        # another group's cells inside this box: this group's own pixels only (None: all)
        own = None
        if shared:
            own = np.repeat(np.repeat(labels[y : y + h, x : x + w] == g, cell, axis=0), cell, axis=1)[: r1 - r0, : c1 - c0]
        out.append((r0, r1, c0, c1, own))
    return out


@numba.njit(nogil=True, cache=True)
def _groups_nb(grid):  # pragma: no cover - compiled
    """``_clusters``' groups of a bool cell grid (``_label8_nb``): (labels, each group's
    box x, y, w, h [cells] (n, 4), whether another group's cell lies in its box (n,))."""
    labels, n, lo_x, lo_y, hi_x, hi_y, _ = _label8_nb(grid)
    boxes = np.empty((n, 4), np.int64)
    mixed = np.zeros(n, np.bool_)
    for g in range(1, n + 1):
        boxes[g - 1, 0], boxes[g - 1, 1] = lo_x[g], lo_y[g]
        boxes[g - 1, 2], boxes[g - 1, 3] = hi_x[g] - lo_x[g] + 1, hi_y[g] - lo_y[g] + 1
        for i in range(lo_y[g], hi_y[g] + 1):
            for j in range(lo_x[g], hi_x[g] + 1):
                v = labels[i, j]
                if v != 0 and v != g:
                    mixed[g - 1] = True
    return labels, boxes, mixed


def _noise_strips(shape: tuple[int, int], k: int) -> list:
    """The ``SAMPLE_STRIPS`` strips (r0, r1, c0, c1; half-open [px]) of ``sampled_noise_floor``
    on a frame of ``shape`` with the opening window k: ``SAMPLE_STRIP_ROWS`` rows each, evenly
    down the frame, the middle half of its width (all of it when the frame is under 4 k wide)."""
    H, W = shape
    th = min(SAMPLE_STRIP_ROWS, H)
    c0, c1 = (W // 4, W - W // 4) if W > 4 * k else (0, W)
    return [(r0, r0 + th, c0, c1) for r0 in
            (min(max(0, int((j + 0.5) * H / SAMPLE_STRIPS) - th // 2), H - th) for j in range(SAMPLE_STRIPS))]


def sampled_noise_floor(img: np.ndarray, k: int, noise_sigmas: float, flat: FlatMap | None = None,
                        strip_hists: tuple | None = None) -> tuple[float, float]:
    """(median, median + noise_sigmas * 1.4826 * MAD) of no_bg on ``SAMPLE_STRIPS``
    strips (each's opening exact: ``_core_no_bg``) instead of the whole frame: on every
    frame of the default drive (ISO 2400, half the background pixels at the minimum)
    the same integer median and MAD as the whole frame's 8.6 Mpx. ``strip_hists``: (the
    strips, their image histograms) when already counted (``_frame_pass``)."""
    H, W = img.shape
    hist = np.zeros(256)
    strips = _noise_strips(img.shape, k)
    known = strip_hists is not None and strip_hists[0] == strips
    for j, (r0, r1, c0, c1) in enumerate(strips):
        if (flat is not None and flat.origin == (0, 0) and r0 >= k and r1 + k <= H and c0 >= k and c1 + k <= W
                and flat.holds(r0 - k, r1 + k, c0 - k, c1 + k)):
            # no_bg = image - m there (``_core_no_bg``): the strip's histogram moved down by m
            m = flat.minimum
            strip = strip_hists[1][j].astype(np.float64) if known else _histogram(img[r0:r1, c0:c1])
            hist[: 256 - m] += strip[m:]
            continue
        no_bg, (D0, E0), _, _ = _core_no_bg(img, (r0, r1, c0, c1), k, flat=flat)
        hist += _histogram(np.ascontiguousarray(no_bg[r0 - D0 : r1 - D0, c0 - E0 : c1 - E0]))
    return _noise_floor(hist, noise_sigmas)


def _fitted_kernel(img: np.ndarray, cell_max: np.ndarray, min_contrast: float,
                   sample_range: tuple[int, int] | None = None) -> int:
    """``fit_kernel_px(img, default_kernel_px(img.shape), min_contrast)``, exactly, from
    the frame's cell maxima (``CLUSTER_CELL_PX``) where they show no blob could be wide
    enough to widen the window: each bright blob of ``fit_kernel_px``'s sample lies in a
    group of cells whose largest grey is as bright, and is no wider than the group's box.
    ``sample_range``: that sample's (minimum, maximum) when known (``_frame_pass``)."""
    k = default_kernel_px(img.shape)
    if sample_range is None:
        sample = np.ascontiguousarray(img[::FIT_STRIDE, ::FIT_STRIDE])
        sample_range = tuple(int(x) for x in cv2.minMaxLoc(sample)[:2])
    lo, hi = sample_range
    if hi - lo < min_contrast:
        return k
    # the groups of bright cells (``_clusters``' boxes, [px]): their largest smaller side
    H, W = img.shape
    cell = CLUSTER_CELL_PX
    _, boxes, _ = _groups_nb(np.ascontiguousarray(cell_max > lo + (hi - lo) // 2))
    x, y, w, h = (boxes[:, i] for i in range(4))
    sides = np.minimum(np.minimum(H, (y + h) * cell) - y * cell, np.minimum(W, (x + w) * cell) - x * cell)
    if not len(sides) or int(sides.max()) < k - 2 * FIT_STRIDE:
        return k
    return fit_kernel_px(img, k, min_contrast)


def detect_sampled(image: np.ndarray, options: DetectOptions = DetectOptions(), gamma: float = GAMMA) -> DetectionResult:
    """The real-time detector: Algorithm 2's blobs and centroids without a full-frame
    opening (``DetectOptions.sampled``; the noise rule only).

    1. The noise floor T and bias from ``sampled_noise_floor`` (the whole frame's when
       the tiles' median and MAD are: they were on every frame measured; else T moves by
       the difference and a pixel within it of T may join or leave a blob).
    2. Candidates: every pixel brighter than the frame's minimum g plus T: no_bg =
       image - opening <= image - g, so every LED pixel is one. The frame's one pass is
       the largest grey of each cell of ``CLUSTER_CELL_PX`` (``_cell_max``): the cells
       holding a candidate.
    3. The candidates' groups (``_clusters``), each measured exactly as Algorithm 2 does
       (``_core_no_bg``, ``_label_cores``): the same blobs and centroids as the whole
       frame's no_bg, given the same T.

    ``DetectionResult.threshold`` is T (not None when the frame has no LED).
    """
    img = _check_image(image)
    o = options
    if o.threshold_rule != "noise":
        raise ValueError("detect_sampled: the noise rule only (Otsu needs the whole frame's histogram)")
    # the frame's one pass: each cell's largest grey, each flat cell's smallest, the minimum
    # (and the noise strips' histograms, for the default window: rows disjoint on any frame
    # 4 strips tall)
    strips = _noise_strips(img.shape, default_kernel_px(img.shape) if o.kernel_px is None else int(o.kernel_px))
    disjoint = all(a[1] <= b[0] for a, b in zip(strips, strips[1:]))
    cell_max, cell_min, minimum, sample_range, shist = _frame_pass(img, strips if disjoint else None)
    k = _fitted_kernel(img, cell_max, o.min_contrast, sample_range) if o.kernel_px is None else int(o.kernel_px)
    flat = FlatMap(None, k, cell_min, minimum, img.shape)
    bias, floor = sampled_noise_floor(img, k, o.noise_sigmas, flat, (strips, shist) if disjoint else None)
    threshold = max(floor, float(o.min_contrast))
    cells = cell_max > flat.minimum + threshold  # the cells holding a candidate
    windows = [_core_no_bg(img, (r0, r1, c0, c1), k, own, flat)
               for r0, r1, c0, c1, own in _clusters(img, CLUSTER_CELL_PX, cells)]
    blobs, rejected = _label_cores(img, windows, threshold, bias, gamma, o.min_pixels)
    return DetectionResult(tuple(blobs), tuple(rejected), threshold, k, bias)


def detect_tracked(image: np.ndarray, regions, last: DetectionResult, options: DetectOptions = DetectOptions(),
                   gamma: float = GAMMA) -> DetectionResult | None:
    """The tracked mode: the blobs inside ``regions`` (boxes (r0, r1, c0, c1), half-open
    [px]: where the caller predicts its lamps) with the threshold, noise bias and kernel
    of ``last`` (a full ``detect_sampled`` of the same camera), without touching the rest
    of the frame. Each region is searched and measured exactly as ``detect_sampled``
    does. A candidate pixel on a region's outer rows or columns (the lamp is not where it
    was predicted, or larger; a glow) makes the answer None: the caller detects the whole
    frame.
    Whatever is lit outside the regions is not found (the caller's full detections every
    few frames find it)."""
    img = _check_image(image)
    H, W = img.shape
    if last.threshold is None:
        return None
    k, threshold = last.kernel_px, last.threshold
    boxes = [(max(0, int(r0)), min(H, int(r1)), max(0, int(c0)), min(W, int(c1))) for r0, r1, c0, c1 in regions]
    windows = []
    for r0, r1, c0, c1 in _merge_boxes([b for b in boxes if b[0] < b[1] and b[2] < b[3]]):
        # the region's surroundings: their minimum, and where their opening is it (``FlatMap``
        # of the window: no erosion computed there), from one compiled pass (the window's
        # minimum and 8 px cells' minima, the region's 16 px cells' maxima for ``_clusters``)
        Y0, Y1, X0, X1 = max(0, r0 - k), min(H, r1 + k), max(0, c0 - k), min(W, c1 + k)
        cmin = np.empty(((Y1 - Y0) // FLAT_CELL_PX, (X1 - X0) // FLAT_CELL_PX), np.uint8)
        cmax = np.empty((-(-(r1 - r0) // CLUSTER_CELL_PX), -(-(c1 - c0) // CLUSTER_CELL_PX)), np.uint8)
        gmin = _region_pass_nb(img, Y0, Y1, X0, X1, r0, r1, c0, c1, cmin, cmax)
        flat = FlatMap(None, k, cmin, gmin, (Y1 - Y0, X1 - X0), origin=(Y0, X0))
        # candidates: above the minimum of the region's surroundings (every LED pixel of it)
        level = flat.minimum + threshold
        # a candidate on the region's outer rows or columns (not the frame's): an 8-connected
        # group may go on outside (one inside it cannot reach outside but through them)
        if ((r0 > 0 and img[r0, c0:c1].max() > level) or (r1 < H and img[r1 - 1, c0:c1].max() > level)
                or (c0 > 0 and img[r0:r1, c0].max() > level) or (c1 < W and img[r0:r1, c1 - 1].max() > level)):
            return None
        for y0, y1, x0, x1, own in _clusters(None, CLUSTER_CELL_PX, cmax > level, (r1 - r0, c1 - c0)):
            windows.append(_core_no_bg(img, (y0 + r0, y1 + r0, x0 + c0, x1 + c0), k, own, flat))
    blobs, rejected = _label_cores(img, windows, threshold, last.bias, gamma, options.min_pixels)
    return DetectionResult(tuple(blobs), tuple(rejected), threshold, k, last.bias)


def _detect_exact_histogram(img, k: int, o: DetectOptions, gamma: float) -> DetectionResult:
    """Step 4 of ``detect_leds_fast``: Algorithm 2's steps 1-4 on the whole frame,
    step 5 per group of LED cells. The opening as erode then dilate (what
    cv2.morphologyEx does, same borders, same result; ~30 % faster called directly)."""
    square = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
    no_bg = cv2.subtract(img, cv2.dilate(cv2.erode(img, square), square))
    threshold, bias = _threshold(_histogram(no_bg), o.min_contrast, o.noise_sigmas, o.threshold_rule)
    if threshold is None:
        return DetectionResult((), (), None, k)
    blobs, rejected = _blobs_from_full(img, no_bg, threshold, bias, gamma, o.factor, o.min_pixels)
    return DetectionResult(tuple(blobs), tuple(rejected), threshold, k)


def detect(image: np.ndarray, options: DetectOptions = DetectOptions(), gamma: float = GAMMA) -> DetectionResult:
    """The receiver's detector: ``detect_sampled`` (``options.sampled`` and the noise
    rule) or ``detect_leds_fast`` (Algorithm 2 to the bit) with ``options``; ``gamma``
    is the camera's (``CameraIntrinsics.gamma``)."""
    if options.sampled and options.threshold_rule == "noise":
        return detect_sampled(image, options, gamma)
    return detect_leds_fast(image, options, gamma)
