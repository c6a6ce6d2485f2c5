"""One photo, any pose: the 6-DoF pose of one camera from the lamps it sees and decodes.

A phone on the floor looking up at ceiling LEDs (Luxapose's setting, the paper's §5
room) or a car camera looking ahead: nothing here assumes an orientation. Pipeline
(``locate``):

1. Decode (``sightings``): ``positioning.vlc.photo.decode_photo`` finds the lamps and
   their IDs. Scheme ``"tones"``: the decoder gets the map's distinct tones
   (``LampMap.frequencies_hz``, sorted) and a blob's ID indexes them; the blob may be
   every lamp of that tone. Scheme ``"manchester"``: its ID is a code, and the blob may
   be every lamp that broadcasts it (``LampMap.broadcast_codes``; with 6-bit codes a
   street repeats them every 64 lamps). Blobs cut by the frame's edge (their pixel is
   the visible part's centre, not the lamp's), undecoded ones and ones whose ID no
   lamp has are set aside, each with its reason (``rejected``).
2. Undistort: each blob's image pixel goes to the ideal pinhole pixel
   (``CameraIntrinsics.undistort``); the solver works in ideal pixels.
3. P3P in RANSAC (``solve_pose``): every triple of (blob, candidate lamp) pairs with
   three distinct blobs and three distinct lamps (all of them up to ``MAX_TRIPLES``,
   else that many drawn from a seeded generator), each through ``cv2.solveP3P``, which
   returns every solution (up to four). Each pose is scored on every blob: a blob
   explains a lamp when the lamp's projection is within ``HYPOTHESIS_SCALE`` inlier
   thresholds of it, and a lamp counts once only if exactly one blob explains it. OpenCV is the
   project's core dependency and PoseLib only the optional ``compare`` extra the
   receiver must run without; ``cv2.solvePnPRansac`` returns one pose from one
   correspondence per point, while this loop must keep every solution (the
   three-lamp case lists them) and give a blob several candidate lamps.
4. Least squares on the best pose's lamps (``scipy.optimize.least_squares``,
   Levenberg-Marquardt) over the camera centre and a rotation vector, the inliers
   re-selected until they stop changing. With a velocity given, the rolling shutter:
   a lamp seen at line l (row v for ``scan="rows"``, column u for ``"cols"``, of the
   image pixel: the sensor's line) was seen ``dt = l * row_time_s`` after line 0, when
   the camera was ``v dt`` further on, so it is solved as if at ``X - v dt`` (Lemma 1;
   the rotation is taken as constant over the readout). Without one the camera is
   taken as still.
5. Covariance ``pixel_noise_px^2 (J^T J)^-1`` of the centre from the residuals'
   Jacobian J in ideal pixels (the noise is stated in image pixels; a lens of a few
   per cent distortion scales it by as much, which is left out).

Failures are a status with a reason, never a silent pick:

- ``"too_few_lamps"``: fewer than three blobs named a lamp, or no three agreed;
- ``"ambiguous"``: three lamps (P3P fits every solution exactly and no fourth lamp
  checks them: every candidate is listed), or several poses explain the same lamps
  about as well (``AMBIGUITY_RMS_RATIO``);
- ``"inconsistent"``: four or more lamps roughly agree (a minimal pose's threshold)
  but no least-squares pose keeps four of them within the inlier threshold;
- ``"degenerate"``: the lamps used lie on one line, or the normal matrix is singular
  (the rotation about the line is free);
- two blobs naming one lamp is a conflict: neither is used unless the pose from the
  other lamps puts that lamp at one of them and not the other; every conflict is
  reported with what became of it.

Result conventions: ``position_m`` is the camera centre in the lamp map's world frame
[m] at the instant line 0 is seen; ``rotation`` is ``world_from_camera`` (3 x 3,
columns the camera's x right, y down, z forward axes in the world frame), so
X_world = rotation @ X_camera + position_m.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from positioning import geometry
from positioning.calibration import CalibrationError, CameraCalibration, read_camera
from positioning.camera import CameraIntrinsics
from positioning.lamps import LampFileError, LampMap, read_lamps_csv
from positioning.vlc import photo
from positioning.vlc.packet import ManchesterPacket

SCHEMES = ("tones", "manchester")
STATUSES = ("ok", "ambiguous", "too_few_lamps", "inconsistent", "degenerate")

# --- thresholds, each with its reason ---------------------------------------------------
# Inlier threshold on a blob's residual [px]: max(INLIER_SIGMAS x pixel noise,
# INLIER_DIAGONAL_FRACTION x the image diagonal). A real lamp's centroid is not its
# centre to a pixel (Luxapose's photo: 5.5 px RMS for the peer's pixels on a 7712 px
# frame), and the fraction scales with the frame (12.5 px at 4000 x 3000, 22 px at
# 7712 x 4352); a wrong lamp lands a lamp spacing away (hundreds of pixels).
INLIER_SIGMAS = 8.0
INLIER_DIAGONAL_FRACTION = 0.0025
# A minimal (P3P) pose puts all of its three lamps' pixel errors on the others: it is
# scored with HYPOTHESIS_SCALE x the inlier threshold, the refined pose with the
# threshold itself (Luxapose's photo: every P3P pose of three of its four lamps puts
# the fourth 25-60 px off, the least-squares pose of all four leaves 5.5 px RMS).
HYPOTHESIS_SCALE = 3.0
# Triples tried by the RANSAC: all of them up to this many (~20 blobs), else this many drawn.
MAX_TRIPLES = 3000
# Triples whose lamps span a triangle smaller than this fraction of its longest side
# squared are skipped: three (nearly) collinear lamps make P3P degenerate.
MIN_TRIANGLE_FRACTION = 1e-3
# Poses closer than this are one pose [m, rad] (P3P from different triples of one scene).
SAME_POSITION_M, SAME_ROTATION_RAD = 0.01, 0.01
# Another pose explaining as many lamps with an RMS within AMBIGUITY_RMS_RATIO of the
# best's (or within AMBIGUITY_SIGMAS pixel noises) is as good: the photo does not tell
# them apart (planar lamps seen nearly head-on from afar allow a mirrored pose).
AMBIGUITY_RMS_RATIO, AMBIGUITY_SIGMAS = 2.0, 3.0
# At most this many distinct hypotheses are refined in the search for a second pose.
MAX_REFINED = 8
# Lamps whose centred positions have s2 / s1 below this lie on one line (1 mm per m).
COLLINEAR_TOL = 1e-3
# Normal matrices with a condition number above this are singular (pose not determined).
MAX_CONDITION = 1e12
# Inlier re-selection rounds after the first refinement.
REFINE_ROUNDS = 4


class LocateInputError(ValueError):
    """A camera file, lamp file or image that cannot be used: one line, ``<file>:
    <field>: <what>``."""


@dataclass(frozen=True)
class Sighting:
    """One decoded lamp image.

    pixel_px : (u, v) the blob's pixel in the image as stored (distorted) [px]
    lamp_ids : the map's lamps it may be (one, or several sharing the decoded tone/code)
    label : what was decoded: the tone [Hz] or the code
    """

    pixel_px: tuple[float, float]
    lamp_ids: tuple[int, ...]
    label: float | int | None = None


@dataclass(frozen=True)
class Rejected:
    """A blob set aside before the solve: its pixel [px], why ("edge", "undecoded",
    "not_in_map", "outlier", "conflict", "unclear": two candidate lamps fit it), and
    what it decoded to."""

    pixel_px: tuple[float, float]
    reason: str
    label: float | int | None = None


@dataclass(frozen=True)
class LampUse:
    """A lamp the pose uses: its id, the blob's image pixel (u, v) [px] and the
    residual [px] (ideal pixels)."""

    lamp_id: int
    pixel_px: tuple[float, float]
    residual_px: float


@dataclass(frozen=True)
class Conflict:
    """Several blobs naming one lamp: their image pixels, and the one the geometry of
    the other lamps chose (None: neither used)."""

    lamp_id: int
    pixels_px: tuple[tuple[float, float], ...]
    used_px: tuple[float, float] | None


@dataclass(frozen=True, eq=False)
class CameraPose:
    """A pose of the camera: ``world_from_camera`` (4, 4) [m] at the instant line 0 is
    seen, the lamps it explains and their reprojection RMS [px]."""

    world_from_camera: np.ndarray = field(repr=False)
    lamp_ids: tuple[int, ...]
    reprojection_rms_px: float

    @property
    def position_m(self) -> np.ndarray:
        return self.world_from_camera[:3, 3]

    @property
    def rotation(self) -> np.ndarray:
        return self.world_from_camera[:3, :3]

    def to_json(self) -> dict:
        return {"position_m": _round(self.position_m, 6), "rotation": _round(self.rotation, 9),
                "reprojection_rms_px": round(float(self.reprojection_rms_px), 4), "lamps": list(self.lamp_ids)}


@dataclass(frozen=True)
class LocateOptions:
    """What the solve assumes.

    pixel_noise_px : std of a blob's pixel [px], for the covariance (and the inlier floor)
    inlier_px : inlier threshold [px]; None: max(INLIER_SIGMAS x noise, INLIER_DIAGONAL_FRACTION x diagonal)
    velocity_mps : (3,) the camera's velocity in the world frame [m/s] during the
        readout, or None: a still camera
    seed : seed of the RANSAC's draws (only above MAX_TRIPLES triples)
    """

    pixel_noise_px: float = 1.0
    inlier_px: float | None = None
    velocity_mps: tuple[float, float, float] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.pixel_noise_px) and self.pixel_noise_px > 0):
            raise ValueError(f"pixel_noise_px must be a finite number > 0, got {self.pixel_noise_px!r}")
        if self.inlier_px is not None and not (math.isfinite(self.inlier_px) and self.inlier_px > 0):
            raise ValueError(f"inlier_px must be a finite number > 0, got {self.inlier_px!r}")
        if self.velocity_mps is not None:
            v = tuple(float(x) for x in self.velocity_mps)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"velocity_mps must be 3 finite numbers [m/s], got {self.velocity_mps!r}")
            object.__setattr__(self, "velocity_mps", v)


@dataclass(frozen=True, eq=False)
class LocateResult:
    """The outcome (module docstring for the statuses).

    pose : the pose (status "ok"), else None
    covariance_m2 : array, shape (3, 3), of the position [m^2] (status "ok"), else None
    candidates : every pose the lamps allow (status "ok": the one; "ambiguous": all)
    """

    status: str
    reason: str
    pose: CameraPose | None = None
    covariance_m2: np.ndarray | None = field(default=None, repr=False)
    lamps_used: tuple[LampUse, ...] = ()
    candidates: tuple[CameraPose, ...] = ()
    conflicts: tuple[Conflict, ...] = ()
    rejected: tuple[Rejected, ...] = ()
    pixel_noise_px: float = 1.0

    def to_json(self) -> dict:
        """POSE.json (``drive-sim locate``)."""
        pose = self.pose
        return {
            "status": self.status,
            "reason": self.reason,
            "position_m": None if pose is None else _round(pose.position_m, 6),
            "rotation": None if pose is None else _round(pose.rotation, 9),
            "conventions": "position_m: camera centre in the lamp map's world frame [m] at the instant line 0 is "
                           "seen; rotation: world_from_camera (X_world = rotation @ X_camera + position_m), camera "
                           "frame OpenCV (x right, y down, z forward); pixels (u, v) = (column, row) of the image as "
                           "stored, (0, 0) the top-left pixel's centre",
            "covariance_m2": None if self.covariance_m2 is None else _round(self.covariance_m2, 12),
            "pixel_noise_px": self.pixel_noise_px,
            "reprojection_rms_px": None if pose is None else round(float(pose.reprojection_rms_px), 4),
            "lamps_used": [{"id": u.lamp_id, "pixel": _round(u.pixel_px, 3), "residual_px": round(u.residual_px, 4)}
                           for u in self.lamps_used],
            "candidates": [c.to_json() for c in self.candidates],
            "conflicts": [{"lamp_id": c.lamp_id, "pixels": [_round(p, 3) for p in c.pixels_px],
                           "used_pixel": None if c.used_px is None else _round(c.used_px, 3)} for c in self.conflicts],
            "rejected": [{"pixel": _round(r.pixel_px, 3), "reason": r.reason, "decoded": r.label} for r in self.rejected],
        }


def _round(a, digits: int):
    return np.round(np.asarray(a, dtype=float), digits).tolist()


# --- decoding ---------------------------------------------------------------------------

def tones_of(lamps: LampMap) -> tuple[float, ...]:
    """The map's distinct tones, sorted [Hz] (what the photo decoder indexes)."""
    if lamps.frequencies_hz is None:
        raise ValueError("the lamp map gives no frequency_hz (scheme 'tones' needs each lamp's tone)")
    return tuple(sorted(set(float(f) for f in lamps.frequencies_hz)))


def sightings(blobs, lamps: LampMap, scheme: str, packet: ManchesterPacket | None = None
              ) -> tuple[list[Sighting], list[Rejected]]:
    """The decoder's blobs (``photo.PhotoBlob``) named by the map: (sightings, rejected)
    (module docstring, step 1)."""
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r} (have {', '.join(SCHEMES)})")
    out, rejected = [], []
    if scheme == "tones":
        tones = tones_of(lamps)
        key = lamps.frequencies_hz
    else:
        key = lamps.broadcast_codes((packet or ManchesterPacket()).id_bits)
    for b in blobs:
        pixel = (float(b.pixel[0]), float(b.pixel[1]))
        label = None if b.id is None else (tones[b.id] if scheme == "tones" else int(b.id))
        if b.touches_edge:
            rejected.append(Rejected(pixel, "edge", label))
        elif label is None:
            rejected.append(Rejected(pixel, "undecoded", None))
        else:
            ids = tuple(int(i) for i in lamps.ids[key == label])
            if ids:
                out.append(Sighting(pixel, ids, label))
            else:
                rejected.append(Rejected(pixel, "not_in_map", label))
    return out, rejected


def decode(grey: np.ndarray, camera: CameraCalibration, lamps: LampMap, scheme: str = "tones",
           packet: ManchesterPacket | None = None) -> tuple[list[Sighting], list[Rejected]]:
    """Decode one photo (grey (H, W) uint8, as stored) and name its blobs by the map."""
    tones = tones_of(lamps) if scheme == "tones" else ()
    # a map's lamps may share a tone or a code: every blob keeps its decode, the pose tells them apart
    blobs = photo.decode_photo(grey, camera.intrinsics.row_time_s, scheme, camera.scan, tones, packet=packet,
                               unique_ids=False)
    return sightings(blobs, lamps, scheme, packet)


# --- the solve ---------------------------------------------------------------------------

@dataclass
class _Pairs:
    """Every (blob, candidate lamp) pair: blob index (P,), lamp id (P,), lamp position
    as the solve sees it (P, 3) [m] (Lemma 1 applied), ideal pixel (P, 2) [px]."""

    blob: np.ndarray
    lamp: np.ndarray
    X: np.ndarray
    x: np.ndarray


def _camera_from_world(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = T_wc[:3, :3]
    return R.T, -R.T @ T_wc[:3, 3]


def _project(K: np.ndarray, T_wc: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ideal pixels (N, 2) and depths (N,) of world points X (N, 3) for the pose."""
    R, t = _camera_from_world(T_wc)
    p = X @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], axis=1)
    return uv, p[:, 2]


def _assign(K, T_wc, pairs: _Pairs, n_blobs: int, tau: float):
    """Which blob explains which lamp under a pose: (pair indices used (one per lamp,
    one per blob), residual of every pair (P,) [px], conflicts {lamp: [blobs]},
    unclear blobs (two candidate lamps within tau))."""
    uv, z = _project(K, T_wc, pairs.X)
    e = np.linalg.norm(uv - pairs.x, axis=1)
    e[~(z > 0)] = np.inf
    close = np.flatnonzero(e <= tau)
    by_blob: dict[int, list[int]] = {}
    for k in close:
        by_blob.setdefault(int(pairs.blob[k]), []).append(int(k))
    unclear = {b for b, ks in by_blob.items() if len(ks) > 1}
    by_lamp: dict[int, list[int]] = {}
    for b, ks in by_blob.items():
        if b not in unclear:
            by_lamp.setdefault(int(pairs.lamp[ks[0]]), []).append(ks[0])
    used = sorted(ks[0] for ks in by_lamp.values() if len(ks) == 1)
    conflicts = {lamp: [int(pairs.blob[k]) for k in ks] for lamp, ks in by_lamp.items() if len(ks) > 1}
    return np.array(used, dtype=np.int64), e, conflicts, unclear


def _p3p(K, X3: np.ndarray, x3: np.ndarray) -> list[np.ndarray]:
    """Every P3P solution (world_from_camera (4, 4)) of three lamps and ideal pixels."""
    try:
        n, rvecs, tvecs = cv2.solveP3P(np.ascontiguousarray(X3, float), np.ascontiguousarray(x3, float), K, None,
                                       flags=cv2.SOLVEPNP_P3P)
    except cv2.error:
        return []
    out = []
    for rv, tv in zip(rvecs[:n], tvecs[:n]):
        R = cv2.Rodrigues(rv)[0]
        if np.all(np.isfinite(R)) and np.all(np.isfinite(tv)):
            out.append(geometry.invert(geometry.transform(R, tv.ravel())))
    return out


def _residuals(K, T0, X, x):
    """Residuals (2N,) [px] and their Jacobian (2N, 6) w.r.t. (dc [m], dphi [rad]) at
    T = (exp(dphi) R0, c0 + dc), dphi a world-frame rotation vector."""
    R0, c0 = T0[:3, :3], T0[:3, 3]

    def fun(q):
        R = geometry.rotation_from_vector(q[3:]) @ R0
        p = (X - (c0 + q[:3])) @ R  # rows R^T (X - c)
        return (np.stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], axis=1)
                - x).ravel()

    def jac0():
        """Analytic Jacobian at q = 0: dp/dc = -R0^T, dp/dphi = R0^T [X - c0]x."""
        a = X - c0
        p = a @ R0
        J = np.zeros((2 * len(X), 6))
        for i in range(len(X)):
            px, py, pz = p[i]
            dproj = np.array([[K[0, 0] / pz, 0.0, -K[0, 0] * px / pz ** 2], [0.0, K[1, 1] / pz, -K[1, 1] * py / pz ** 2]])
            J[2 * i:2 * i + 2, :3] = dproj @ -R0.T
            J[2 * i:2 * i + 2, 3:] = dproj @ R0.T @ geometry.skew(a[i])
        return J

    return fun, jac0


def _refine(K, T0, X, x) -> np.ndarray:
    """Least squares (LM) from T0 on lamps X (N, 3) and ideal pixels x (N, 2)."""
    fun, _ = _residuals(K, T0, X, x)
    if len(X) < 3:
        return T0
    sol = least_squares(fun, np.zeros(6), method="lm" if 2 * len(X) >= 6 else "trf", x_scale=1.0, max_nfev=200)
    q = sol.x
    return geometry.transform(geometry.rotation_from_vector(q[3:]) @ T0[:3, :3], T0[:3, 3] + q[:3])


def _rms(K, T, X, x) -> float:
    uv, _ = _project(K, T, X)
    return float(np.sqrt(np.mean(np.sum((uv - x) ** 2, axis=1)))) if len(X) else 0.0


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    dR = a[:3, :3].T @ b[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(dR) - 1.0) / 2.0)))
    return bool(np.linalg.norm(a[:3, 3] - b[:3, 3]) < SAME_POSITION_M and angle < SAME_ROTATION_RAD)


def _triples(pairs: _Pairs, rng) -> list[tuple[int, int, int]]:
    """Pair triples of three distinct blobs and lamps, lamps not collinear."""
    P = len(pairs.blob)
    ok = []
    for a, b, c in itertools.combinations(range(P), 3):
        if len({pairs.blob[a], pairs.blob[b], pairs.blob[c]}) < 3 or len({pairs.lamp[a], pairs.lamp[b], pairs.lamp[c]}) < 3:
            continue
        ok.append((a, b, c))
        if len(ok) > 20 * MAX_TRIPLES:
            break
    if len(ok) > MAX_TRIPLES:
        ok = [ok[k] for k in sorted(rng.choice(len(ok), MAX_TRIPLES, replace=False))]
    out = []
    for t in ok:
        X = pairs.X[list(t)]
        sides = np.linalg.norm(X - np.roll(X, 1, axis=0), axis=1)
        area = 0.5 * np.linalg.norm(np.cross(X[1] - X[0], X[2] - X[0]))
        if area > MIN_TRIANGLE_FRACTION * sides.max() ** 2:
            out.append(t)
    return out


def _collinear(X: np.ndarray) -> bool:
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    return bool(s[1] < COLLINEAR_TOL * max(s[0], 1e-12))


def solve_pose(found: list[Sighting], intrinsics: CameraIntrinsics, lamps: LampMap, scan: str = "rows",
               options: LocateOptions = LocateOptions(), rejected: tuple[Rejected, ...] = ()) -> LocateResult:
    """The camera's pose from named blobs (module docstring, steps 2-5).

    found : the blobs, each with its image pixel [px] and candidate lamps
    intrinsics : the camera (K, distortion, row_time_s: time between successive lines)
    lamps : the lamp map (world frame [m])
    scan : "rows" or "cols", the image axis along which the shutter advances
    rejected : blobs set aside before (carried into the result)
    """
    if scan not in ("rows", "cols"):
        raise ValueError(f"scan must be 'rows' or 'cols', got {scan!r}")
    sigma = options.pixel_noise_px
    diag = math.hypot(intrinsics.width, intrinsics.height)
    tau = options.inlier_px or max(INLIER_SIGMAS * sigma, INLIER_DIAGONAL_FRACTION * diag)
    rejected = list(rejected)

    def result(status, reason, **kw):
        return LocateResult(status, reason, rejected=tuple(rejected), pixel_noise_px=sigma, **kw)

    known = [s for s in found if any(lamps.has(i) for i in s.lamp_ids)]
    rejected += [Rejected(s.pixel_px, "not_in_map", s.label) for s in found if s not in known]
    if len(known) < 3 or len({i for s in known for i in s.lamp_ids}) < 3:
        return result("too_few_lamps", f"{len(known)} blob(s) named a lamp of the map; a pose needs three or more")
    image_px = np.array([s.pixel_px for s in known], dtype=float)
    ideal = intrinsics.undistort(image_px)
    line = image_px[:, 1] if scan == "rows" else image_px[:, 0]
    dt = line * intrinsics.row_time_s  # seen this long after line 0 [s]
    blob, lamp = [], []
    for i, s in enumerate(known):
        for j in s.lamp_ids:
            if lamps.has(j):
                blob.append(i)
                lamp.append(int(j))
    blob, lamp = np.array(blob), np.array(lamp)
    X = lamps.position_of(lamp)
    if options.velocity_mps is not None:  # Lemma 1: seen dt later from a camera v dt further on
        X = X - np.asarray(options.velocity_mps)[None, :] * dt[blob][:, None]
    pairs = _Pairs(blob, lamp, X, ideal[blob])
    K = intrinsics.K
    n = len(known)
    rng = np.random.default_rng(options.seed)

    # --- P3P in RANSAC: the hypotheses explaining the most lamps -----------------------
    best_score, hyps = 0, []
    tau_h = HYPOTHESIS_SCALE * tau
    for t in _triples(pairs, rng):
        for T in _p3p(K, pairs.X[list(t)], pairs.x[list(t)]):
            used, e, _, _ = _assign(K, T, pairs, n, tau_h)
            score = len(used)
            if score < best_score or score < 3:
                continue
            cost = float(np.sum(np.minimum(e, tau_h) ** 2))
            if score > best_score:
                best_score, hyps = score, []
            hyps.append((cost, T))
    if best_score < 3:
        return result("too_few_lamps", f"no three of the {n} named blobs agree on one pose "
                                       f"(within {tau:.1f} px)")
    hyps.sort(key=lambda h: h[0])
    distinct: list[np.ndarray] = []
    for _, T in hyps:
        if not any(_same(T, D) for D in distinct):
            distinct.append(T)

    if best_score == 3:
        cands = []
        for T in distinct:
            used, e, _, _ = _assign(K, T, pairs, n, tau_h)
            cands.append(CameraPose(T, tuple(int(pairs.lamp[k]) for k in used), _rms(K, T, pairs.X[used], pairs.x[used])))
        return result("ambiguous", f"only three lamps agree: P3P fits each of its {len(cands)} solution(s) exactly and "
                                   "no fourth lamp tells them apart", candidates=tuple(cands))

    # --- least squares, inliers re-selected ------------------------------------------------
    refined = []
    for T in distinct[:MAX_REFINED]:
        used = _assign(K, T, pairs, n, tau_h)[0]
        for _ in range(REFINE_ROUNDS):
            T = _refine(K, T, pairs.X[used], pairs.x[used])
            again = _assign(K, T, pairs, n, tau)[0]
            if np.array_equal(again, used) or len(again) < 4:
                break
            used = again
        if len(used) >= 4:
            refined.append((T, used, _rms(K, T, pairs.X[used], pairs.x[used])))
    if not refined:
        return result("inconsistent", f"{best_score} lamps roughly agree, but no least-squares pose puts four or "
                                      f"more of them within {tau:.1f} px")
    most = max(len(u) for _, u, _ in refined)
    refined = sorted([r for r in refined if len(r[1]) == most], key=lambda r: r[2])
    T, used, rms = refined[0]

    # --- conflicts: the other lamps' pose decides --------------------------------------------
    _, e, conflicts, unclear = _assign(K, T, pairs, n, tau)
    claims: dict[int, set[int]] = {}
    for k in range(len(pairs.blob)):
        claims.setdefault(int(pairs.lamp[k]), set()).add(int(pairs.blob[k]))
    report, conflict_blobs = [], set()
    for lamp_id, blobs_of in sorted(claims.items()):
        if len(blobs_of) < 2:
            continue
        # a lamp several blobs name, each of them naming only it: a conflict of the decode
        if not all(len(known[b].lamp_ids) == 1 for b in blobs_of):
            continue
        others = [k for k in used if int(pairs.blob[k]) not in blobs_of]
        chosen = None
        if len({int(pairs.lamp[k]) for k in others}) >= 4:
            T_o = _refine(K, T, pairs.X[others], pairs.x[others])
            at = np.flatnonzero(pairs.lamp == lamp_id)
            uv, z = _project(K, T_o, pairs.X[at])
            near = [int(pairs.blob[k]) for k, p, zz in zip(at, uv, z) if zz > 0 and np.linalg.norm(p - pairs.x[k]) <= tau]
            if len(near) == 1:
                chosen = near[0]
        keep = [k for k in used if int(pairs.blob[k]) not in blobs_of]
        if chosen is not None:
            keep += [int(k) for k in np.flatnonzero((pairs.blob == chosen) & (pairs.lamp == lamp_id))]
        used = np.array(sorted(keep), dtype=np.int64)
        conflict_blobs |= blobs_of
        report.append(Conflict(lamp_id, tuple(known[b].pixel_px for b in sorted(blobs_of)),
                               None if chosen is None else known[chosen].pixel_px))
    if report:
        if len(used) < 4:
            return result("too_few_lamps", "after setting aside conflicting blobs fewer than four lamps remain",
                          conflicts=tuple(report))
        T = _refine(K, T, pairs.X[used], pairs.x[used])
        rms = _rms(K, T, pairs.X[used], pairs.x[used])
    used_blobs = {int(pairs.blob[k]) for k in used}
    for b, s in enumerate(known):
        if b in used_blobs:
            continue
        reason = "conflict" if b in conflict_blobs else ("unclear" if b in unclear else "outlier")
        rejected.append(Rejected(s.pixel_px, reason, s.label))
    best = CameraPose(T, tuple(int(pairs.lamp[k]) for k in used), rms)
    uses = tuple(LampUse(int(pairs.lamp[k]), known[int(pairs.blob[k])].pixel_px,
                         float(np.linalg.norm(_project(K, T, pairs.X[k:k + 1])[0][0] - pairs.x[k]))) for k in used)

    # --- degeneracy and ambiguity -----------------------------------------------------------
    if _collinear(pairs.X[used]):
        return result("degenerate", f"the {len(used)} lamps used lie on one line: the rotation about it is free",
                      lamps_used=uses, conflicts=tuple(report))
    _, jac0 = _residuals(K, T, pairs.X[used], pairs.x[used])
    J = jac0()
    N = J.T @ J
    if np.linalg.cond(N) > MAX_CONDITION:
        return result("degenerate", f"the normal matrix is singular (condition {np.linalg.cond(N):.1e})",
                      lamps_used=uses, conflicts=tuple(report))
    rivals = [best]
    for T2, used2, rms2 in refined[1:]:
        if _same(T2, T) or any(_same(T2, c.world_from_camera) for c in rivals):
            continue
        if rms2 <= max(AMBIGUITY_RMS_RATIO * rms, AMBIGUITY_SIGMAS * sigma):
            rivals.append(CameraPose(T2, tuple(int(pairs.lamp[k]) for k in used2), rms2))
    if len(rivals) > 1:
        return result("ambiguous", f"{len(rivals)} poses explain {most} lamps about as well "
                                   f"(RMS {', '.join(f'{c.reprojection_rms_px:.2f}' for c in rivals)} px)",
                      lamps_used=uses, candidates=tuple(rivals), conflicts=tuple(report))
    cov = sigma ** 2 * np.linalg.inv(N)  # P = sigma^2 (J'J)^-1 over (c [m], phi [rad])
    return result("ok", f"{len(used)} lamps, reprojection RMS {rms:.2f} px", pose=best,
                  covariance_m2=cov[:3, :3], lamps_used=uses, candidates=(best,), conflicts=tuple(report))


def locate(grey: np.ndarray, camera: CameraCalibration, lamps: LampMap, scheme: str = "tones",
           packet: ManchesterPacket | None = None, options: LocateOptions = LocateOptions()) -> LocateResult:
    """One photo's camera pose: decode, name, undistort, solve (module docstring).

    grey : array, shape (H, W), uint8, the photo as stored (rows and columns as the camera file's)
    camera : the camera (``positioning.calibration``); its ``scan`` and ``row_time_s``
        say how the shutter ran
    lamps : the lamp map, with ``frequencies_hz`` for scheme "tones"
    """
    found, rejected = decode(grey, camera, lamps, scheme, packet)
    return solve_pose(found, camera.intrinsics, lamps, camera.scan, options, tuple(rejected))


def locate_files(image_path, camera_path, lamps_path, scheme: str = "tones", scan: str | None = None,
                 row_time_s: float | None = None, packet: ManchesterPacket | None = None,
                 options: LocateOptions = LocateOptions(),
                 origin: tuple[float, float, float] | None = None) -> LocateResult:
    """``locate`` on files: an image (PNG or JPEG), a camera file (``scan`` and
    ``row_time_s`` override its keys when given) and a lamp file (``origin``: the
    east-north-up origin of its geodetic lamps, ``positioning.lamps.read_lamps_csv``).
    LocateInputError, one line ``<file>: <field>: <what>``, when one cannot be used."""
    if scheme not in SCHEMES:
        raise LocateInputError(f"scheme: unknown {scheme!r} (have {', '.join(SCHEMES)})")
    try:
        camera = read_camera(camera_path, scan=scan, row_time_s=row_time_s)
        lamps = read_lamps_csv(lamps_path, origin=origin)
    except (CalibrationError, LampFileError) as exc:
        raise LocateInputError(str(exc)) from None
    if scheme == "tones" and lamps.frequencies_hz is None:
        raise LocateInputError(f"{lamps_path}: frequency_hz: missing column (scheme 'tones' names lamps by their tone)")
    if camera.intrinsics.row_time_s <= 0:
        raise LocateInputError(f"{camera_path}: row_time_s: must be > 0 to decode stripes, got {camera.intrinsics.row_time_s}")
    try:
        grey = photo.read_grey(image_path)
    except photo.PhotoError as exc:
        what = str(exc)
        prefix = f"{image_path}: "
        raise LocateInputError(f"{image_path}: image: {what[len(prefix):] if what.startswith(prefix) else what}") from None
    w, h = camera.intrinsics.resolution_px
    if grey.shape != (h, w):
        raise LocateInputError(f"{image_path}: image: is {grey.shape[1]} x {grey.shape[0]} px, the camera file "
                               f"{camera_path} says {w} x {h}")
    return locate(grey, camera, lamps, scheme, packet, options)
