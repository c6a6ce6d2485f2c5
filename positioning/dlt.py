"""The DLT solvers: single-camera DLT (Eq. 3-5) and the paper's fused two-camera DLT
with rolling-shutter compensation (Eq. 10, 13-16, 18).

Both solve the 12 entries of P = K [R | -R C] from x ~ P X by SVD (Eq. 5), with
Hartley normalisation of the pixels and of the points (Hartley & Zisserman, 2nd ed.,
Sec. 4.4 and 7.1). The camera centre C is the null vector of P (H&Z Sec. 6.2.4); R is
the rotation nearest to K^-1 P[:, :3] (K known from calibration).

Lemma 1 turns every camera displacement into a lamp displacement: a lamp X seen from
C + d looks the same as X - d seen from C. So an observation becomes an *effective
point* X_eff seen by camera 1 at the frame start:

- camera 1:  X_eff = X - dc_i          (Eq. 16)
- camera 2:  X_eff = X - dc_i - dC     (Eq. 18)

with dc_i = v * r_i * t_r (Eq. 13-14: r_i the detection row, t_r the row time, v the
vehicle velocity) and dC = C2 - C1 in the WORLD frame, which is the rig's camera
offset rotated by the vehicle heading: the paper's Eq. 10 silently needs a heading,
taken here from ``frame.heading_rad`` (tracker or previous fix).

The paper's model gives both cameras one K and one R. A rig whose camera 2 has other
intrinsics or another mounting rotation is handled exactly by re-imaging camera 2's
pixels into a virtual camera with camera 1's K and orientation at camera 2's centre:
x' ~ K1 R_c1_from_c2 K2^-1 x2 (a pure-rotation homography; the rig gives R_c1_from_c2).

Degeneracy (DESIGN.md, "A fact about the paper's solver"): if the effective points
are coplanar (all lamps at one height, both cameras at one height, horizontal speed)
only Z0 p3 + p4 is observable and the DLT has a 4-dimensional null space. The solvers
run three singular-value tests and return ``SolveFailure(kind="degenerate")`` when one
fails (never a garbage position):

1. Effective point cloud: singular values s1 >= s2 >= s3 of the centred points.
   s3 / s1 < ``PLANAR_TOL`` = 1e-6 means coplanar, s2 / s1 < 1e-6 collinear. Exactly
   coplanar points give ~1e-16 in double precision; 1e-6 is 0.1 mm over 100 m, far
   below any lamp survey. This test catches the exact case deterministically.
2. Design matrix (normalised, 2N x 12), singular values sigma_1 >= ... >= sigma_12:
   the solution is the right singular vector of sigma_12, and it is determined only if
   sigma_11 stands clear of it. Fail if sigma_11 / sigma_1 < ``RANK_TOL`` = 1e-9
   (an exact second null vector, noise-free data) or sigma_11 / sigma_12 <
   ``MIN_GAP`` = 3 (with noisy data a degenerate system has sigma_9..sigma_12 all at
   the noise level, ratios ~1-2; a determined one has sigma_12 at the noise level and
   sigma_11 at the geometry level). Measured on the Table 1 drive with the paper
   selection, 0.3 px: default rig (heights 1.3 / 1.6 m) sigma11/sigma12 min 14.5,
   median 71 over 50 frames; equal heights with the lamp heights scattered by 1 mm
   (not exactly coplanar, so test 1 passes) median 4.4, min 1.4. Noise-free equal
   heights: sigma_9..sigma_12 / sigma_1 ~ 1e-17 (the 4-D null space).
3. Calibration consistency (after the solve): K^-1 P[:, :3] must be a scaled rotation;
   its singular-value spread s1/s3 is 1 for a true camera. Above ``MAX_ANISOTROPY`` = 2
   the linear solution is not a camera with the calibrated K and no pose can be read
   from it. Measured on the Table 1 drive (0.3 px, 10 % speed error, paper selection):
   median 1.2, and a few frames with ~1e4 whose "fixes" are 1 km off with a 3e4 px
   reprojection RMS -- six points near a critical configuration fit exactly (12
   equations, 11 unknowns) by a P that is no camera, so tests 1-2 pass. On the
   1 mm-scatter equal-height case tests 2 and 3 together reject all 50 frames (18 by
   the gap, 32 by the anisotropy).

Frame time (positioning.records): a detection at row v was seen at
``frame.t_s + v * row_time_s``; the returned pose is the vehicle's at ``frame.t_s``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from positioning import compensation, geometry, reprojection
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Fix, ObservationFrame, SolveFailure

PLANAR_TOL = 1e-6  # s3/s1 (s2/s1) of the centred effective points below this: coplanar (collinear)
RANK_TOL = 1e-9  # sigma_11/sigma_1 of the normalised design matrix below this: exact 2-D null space
MIN_GAP = 3.0  # sigma_11/sigma_12 below this: the null vector is not determined by the data
MAX_ANISOTROPY = 2.0  # s1/s3 of K^-1 P[:, :3] above this: the linear P is not a calibrated camera
# Fixes whose reprojection RMS exceeds this are ``high_residual`` [px]. The RMS is of the
# decomposed camera (calibrated K, a rotation, a centre), not of the 12-unknown P: on
# Table 1 geometry 10 px is a few cm, and the fused DLT's metre-level fixes reproject at
# hundreds of px (measured on the default drive: 7.5 px -> 2 cm, 87 px -> 31 cm, 340 px -> 1.2 m).
MAX_RMS_PX = 10.0
MIN_POINTS = 6  # 12 equations for the 11 degrees of freedom of P (Sec. 2.2.2)
EXHAUSTIVE_MAX = 10  # paper selection: try all 2^n camera choices up to this many lamps


@dataclass(frozen=True)
class DltOptions:
    """Options of the DLT solvers.

    compensation : shift every lamp by the camera displacement since the frame start
        (Eq. 13-16, 18; needs frame.velocity_mps, or speed_mps and heading_rad)
    camera : ``dlt`` only: the rig camera it uses (None: the rig's first)
    max_lamps : ``paper_dlt`` only: the nearest lamps it keeps (None: every lamp seen)
    max_anisotropy : s1/s3 of K^-1 P[:, :3] above this is ``degenerate`` (module docstring)
    max_rms_px : fixes whose reprojection RMS exceeds this are ``high_residual`` [px];
        ``math.inf`` = no gate (the paper reports every solve)
    """

    compensation: bool = True
    camera: str | None = None
    max_lamps: int | None = 6
    max_anisotropy: float = MAX_ANISOTROPY
    max_rms_px: float = MAX_RMS_PX

    def __post_init__(self) -> None:
        if self.max_lamps is not None and self.max_lamps < 3:
            raise ValueError(f"max_lamps: must be >= 3 or None, got {self.max_lamps}")
        if not self.max_anisotropy >= 1:
            raise ValueError(f"max_anisotropy: must be >= 1, got {self.max_anisotropy}")
        if not self.max_rms_px > 0:
            raise ValueError(f"max_rms_px: must be > 0 (math.inf = no gate), got {self.max_rms_px}")


@dataclass(frozen=True)
class _Obs:
    """N detections ready for the DLT, as arrays: each pixel in camera 1's virtual
    image and its effective point (Lemma 1)."""

    camera: np.ndarray  # (N,) index in the rig
    lamp_id: np.ndarray  # (N,)
    lamp_m: np.ndarray  # (N, 3) the lamp's position, world [m]
    pixel: np.ndarray  # (N, 2) as observed by its own camera [px]
    pixel_c1: np.ndarray  # (N, 2) re-imaged into camera 1's K and orientation [px]
    point_eff: np.ndarray  # (N, 3) effective world point [m]
    dc: np.ndarray  # (N, 3) camera displacement since the frame start (Eq. 14) [m]
    elevation_rad: np.ndarray  # (N,) elevation of the ray in the vehicle frame (nearness proxy)
    range_m: np.ndarray  # (N,) horizontal range where the ray meets its lamp's mapped height [m] (inf: never)

    def __len__(self) -> int:
        return len(self.lamp_id)

    def subset(self, idx) -> "_Obs":
        return _Obs(*(getattr(self, k)[idx] for k in self.__dataclass_fields__))


# --- linear algebra ------------------------------------------------------------------

def _normalise(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hartley normalisation of (N, d) points: centroid to 0, mean distance sqrt(d).
    Returns the normalised homogeneous points (N, d + 1) and the (d+1, d+1) matrix."""
    n, d = points.shape
    centre = points.sum(axis=0) / n
    diff = points - centre
    mean_dist = float(np.sqrt((diff * diff).sum(axis=1)).sum()) / n
    s = math.sqrt(d) / mean_dist if mean_dist > 0 else 1.0
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * centre
    homog = np.hstack([points, np.ones((n, 1))]) @ T.T
    return homog, T


def dlt_matrix(pixels: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P from x ~ P X by normalised DLT (Eq. 3-5).

    pixels : array, shape (N, 2) [px]; points : array, shape (N, 3), world [m]

    Returns P (3, 4), scaled to unit Frobenius norm, and the 12 singular values of the
    normalised design matrix, largest first (zeros appended when 2N < 12).
    """
    xn, T = _normalise(np.asarray(pixels, float))
    Xn, U = _normalise(geometry.check_points(points))
    n = len(Xn)
    A = np.zeros((2 * n, 12))
    # Eq. (2): [0, -X^T, y X^T; X^T, 0, -x X^T] (p1; p2; p3) = 0, x and X normalised
    A[0::2, 4:8] = -Xn
    A[0::2, 8:12] = xn[:, 1:2] * Xn
    A[1::2, 0:4] = Xn
    A[1::2, 8:12] = -xn[:, 0:1] * Xn
    _, sv, Vt = np.linalg.svd(A, full_matrices=True)
    if len(sv) < 12:
        sv = np.concatenate([sv, np.zeros(12 - len(sv))])
    P = np.linalg.inv(T) @ Vt[-1].reshape(3, 4) @ U  # undo the normalisation
    return P / np.linalg.norm(P), sv


def degeneracy(points: np.ndarray, sv: np.ndarray) -> str | None:
    """The two singular-value tests of the module docstring; a reason, or None.

    points : array, shape (N, 3) effective points [m]; sv : (12,) from ``dlt_matrix``
    """
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if len(s) < 3:
        s = np.concatenate([s, np.zeros(3 - len(s))])
    if s[1] <= PLANAR_TOL * s[0]:
        return f"effective points are collinear (s2/s1 = {s[1] / s[0]:.1e} < {PLANAR_TOL:.0e})"
    if s[2] <= PLANAR_TOL * s[0]:
        return f"effective points are coplanar (s3/s1 = {s[2] / s[0]:.1e} < {PLANAR_TOL:.0e})"
    if sv[10] <= RANK_TOL * sv[0]:
        return f"design matrix has a >= 2-D null space (sigma11/sigma1 = {sv[10] / sv[0]:.1e})"
    if sv[10] < MIN_GAP * sv[11]:
        return (f"null vector not determined: sigma11/sigma12 = {sv[10] / sv[11]:.2f} < {MIN_GAP} "
                f"(points s3/s1 = {s[2] / s[0]:.1e})")
    return None


_MINORS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])  # row i: the columns of P but column i


def camera_from_projection(P: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Camera pose from P ~ K [R | -R C] with K known.

    Returns (camera_from_world rotation R (3, 3), centre C (3,) world [m], anisotropy).
    C is the right null vector of P, (det[p2 p3 p4], -det[p1 p3 p4], det[p1 p2 p4],
    -det[p1 p2 p3]) with p_i its columns (H&Z eq. 6.13); R is the rotation nearest to
    K^-1 P[:, :3] with the sign of P fixed so that det > 0. ``anisotropy`` = s1/s3 of
    K^-1 P[:, :3]: 1 for a P that is a camera with this K, large when the linear
    solution is not one. A camera at infinity (null vector with w = 0) raises ValueError.

    >>> K = np.diag([1000.0, 1000.0, 1.0]); R0 = geometry.rotation_x(0.1)
    >>> R, C, a = camera_from_projection(-2 * K @ np.hstack([R0, -R0 @ [[1.0], [2.0], [3.0]]]), K)
    >>> np.allclose(R, R0), np.allclose(C, [1, 2, 3]), round(a, 12)
    (True, True, 1.0)
    """
    c = np.linalg.det(P[:, _MINORS].transpose(1, 0, 2)) * [1.0, -1.0, 1.0, -1.0]
    if abs(c[3]) < 1e-12 * np.linalg.norm(c):
        raise ValueError("P has its centre at infinity")
    C = c[:3] / c[3]
    M = np.linalg.solve(K, P[:, :3])
    if c[3] > 0:  # det M = det(P[:, :3]) / det K = -c4 / (fx fy)
        M = -M
    U, s, Wt = np.linalg.svd(M)
    return U @ Wt, C, float(s[0] / s[2])  # det(U Wt) = sign det(M) = +1


# --- observations --------------------------------------------------------------------

def _velocity(frame: ObservationFrame) -> np.ndarray | None:
    """World velocity [m/s]: frame.velocity_mps, else the speedometer along the heading."""
    if frame.velocity_mps is not None:
        return np.asarray(frame.velocity_mps, dtype=float)
    if frame.speed_mps is None or frame.heading_rad is None:
        return None
    return compensation.velocity_along(frame.heading_rad, frame.speed_mps)


class _Reference(NamedTuple):
    """The rig's cameras (C of them) relative to a reference camera."""

    rays_to: np.ndarray  # (C, 6, 3) per camera j: K_ref R_ref_from_j (re-images its rays into the
    #                       reference camera) over R_vehicle_from_j
    offset: np.ndarray  # (C, 3) camera centre minus the reference camera's, vehicle frame [m]


@functools.lru_cache(maxsize=16)
def _reference(rig: Rig, ref: int) -> _Reference:
    """``_Reference`` of ``rig`` with camera ``ref`` as the reference (a rig is
    immutable: computed once per rig)."""
    cams, c1 = rig.cameras, rig.cameras[ref]
    return _Reference(
        rays_to=np.stack([np.vstack([c1.intrinsics.K @ (c1.camera_from_vehicle @ c.vehicle_from_camera)[:3, :3],
                                     c.vehicle_from_camera[:3, :3]]) for c in cams]),
        offset=np.stack([c.vehicle_from_camera[:3, 3] - c1.vehicle_from_camera[:3, 3] for c in cams]),
    )


def _observations(
    frame: ObservationFrame,
    rig: Rig,
    lamps: LampMap,
    cameras: list[int],
    velocity: np.ndarray | None,
    heading_rad: float | None,
) -> _Obs:
    """Effective points of every detection of ``cameras`` (rig indices) whose lamp is
    in the map, in the frame's order; the first detection of a lamp in a camera is kept
    (duplicates from wrong IDs are dropped). ``velocity`` None = no compensation;
    ``heading_rad`` is needed for any camera other than ``cameras[0]`` (dC in world
    coordinates)."""
    index = {name: j for j, name in enumerate(rig.names)}
    keep, seen = [], set()
    for d in frame.detections:
        j = index.get(d.camera)
        if j is None or j not in cameras or (j, d.lamp_id) in seen or not lamps.has(d.lamp_id):
            continue
        seen.add((j, d.lamp_id))
        keep.append((j, d))
    n = len(keep)
    cam = np.array([j for j, _ in keep], dtype=np.int64)
    ids = np.array([d.lamp_id for _, d in keep], dtype=np.int64)
    px = np.array([d.pixel for _, d in keep], dtype=float).reshape(n, 2)
    ra, ref = rig.arrays, _reference(rig, cameras[0])
    dc = (np.zeros((n, 3)) if velocity is None  # Eq. 13-14
          else compensation.displacement_m(compensation.row_times_s([d.row for _, d in keep], ra.row_time_s[cam]),
                                           velocity))
    X = lamps.position_of(ids) if n else np.zeros((0, 3))
    point = X - dc
    if heading_rad is not None:
        # Eq. 10/18: dC = C_j - C_1 in the world, from the rig offset and the heading
        Rz = geometry.rotation_z(heading_rad)
        for j in set(cameras[1:]) & set(cam.tolist()):
            point[cam == j] -= Rz @ ref.offset[j]
    ray = np.ones((n, 3))  # camera-frame bearings, z = 1 (CameraIntrinsics.rays)
    ray[:, :2] = (px - ra.c[cam]) / ra.f[cam]
    h = np.einsum("nij,nj->ni", ref.rays_to[cam], ray)  # camera j's ray re-imaged into camera 1, and in the vehicle
    elevation = np.arctan2(h[:, 5], np.hypot(h[:, 3], h[:, 4]))
    rise = X[:, 2] - ra.t_vc[cam, 2] if n else np.zeros(0)  # the lamp above its camera [m] (flat road)
    with np.errstate(divide="ignore", invalid="ignore"):
        range_m = np.where((h[:, 5] > 0) & (rise > 0), rise * np.hypot(h[:, 3], h[:, 4]) / h[:, 5], np.inf)
    return _Obs(cam, ids, X, px, h[:, :2] / h[:, 2:3], point, dc, elevation, range_m)


@functools.lru_cache(maxsize=None)
def _choices(n: int) -> np.ndarray:
    """Every choice of one of two copies for n lamps, (2^n, n) of 0/1, the first lamp's
    bit the most significant (itertools.product order)."""
    out = (np.arange(2**n)[:, None] >> np.arange(n - 1, -1, -1)) & 1
    out.flags.writeable = False
    return out


def _thickness(points: np.ndarray) -> np.ndarray:
    """Smallest singular value of centred point sets, points (..., N, 3) -> (...)."""
    centred = points - points.mean(axis=-2, keepdims=True)
    return np.linalg.svd(centred, compute_uv=False)[..., -1]


def _thickest(points: np.ndarray) -> int:
    """The first of K point sets, points (K, N, 3), with the largest ``_thickness``.

    The SVD settles it only among the sets whose estimate sqrt(lambda_min(C'C)) (C the
    centred points) is within 1e-6 |C| of the best: the computed lambda_min is off by
    at most ~20 eps |C|^2, its root by ~7e-8 |C|, so every set the SVD could rank
    first is among them and the pick -- exact ties included -- is the SVD's."""
    centred = points - points.mean(axis=-2, keepdims=True)
    lam = np.linalg.eigvalsh(np.swapaxes(centred, -1, -2) @ centred)  # (K, 3), ascending
    estimate = np.sqrt(np.maximum(lam[:, 0], 0.0))
    near = np.flatnonzero(estimate >= estimate.max() - 1e-6 * np.sqrt(lam.sum(axis=1).max()))  # |C|^2 = trace C'C
    if len(near) == 1:
        return int(near[0])
    return int(near[np.argmax(np.linalg.svd(centred[near], compute_uv=False)[:, -1])])


def select_paper(obs: _Obs, max_lamps: int | None = 6) -> _Obs:
    """The LED selection of Sec. 3.3.2 (and Fig. 10), as implemented here.

    1. Nearer lamps first (Fig. 10: a near lamp's pixel carries more metres). The
       receiver has no position, so nearness is ranked by the elevation of the lamp's
       ray in the vehicle frame (rig calibration only): for lamps at one height above
       the cameras a steeper ray is a nearer lamp. The ``max_lamps`` highest are kept
       (None = all). Lamps of several heights (a surveyed street) are ranked by the
       range at which each ray meets its own lamp's mapped height instead (a 10 m lamp
       40 m off looks steeper than a 6 m one 25 m off); with one height the elevation
       order is kept as it was (the same ranking for one camera).
    2. If at least 6 lamps remain, each contributes ONE of its effective LEDs (paper:
       "only one of them is selected"); which camera's copy is chosen so that the
       effective points are "apart as much as possible": the choice that maximises the
       smallest singular value of the centred effective points (their thickness out of
       the best-fit plane -- the direction the fused DLT needs). All 2^n choices are
       tried for up to ``EXHAUSTIVE_MAX`` lamps seen by both cameras; beyond that the
       nearest ``EXHAUSTIVE_MAX`` are chosen exhaustively and each farther lamp
       greedily, in order.
    3. With fewer than 6 lamps every copy is used (paper: "the camera position can be
       determined with only 3 LEDs", 4 equations each).
    """
    copies: dict[int, list[int]] = {}  # each lamp's detections, in order
    for k, i in enumerate(obs.lamp_id.tolist()):
        copies.setdefault(i, []).append(k)
    if len(obs) and np.ptp(obs.lamp_m[:, 2]) > 0:  # lamps of several heights: by each one's own range
        range_m = obs.range_m.tolist()
        order = sorted(copies, key=lambda i: min(range_m[k] for k in copies[i]))[:max_lamps]  # nearest first
    else:
        elevation = obs.elevation_rad.tolist()
        order = sorted(copies, key=lambda i: -max(elevation[k] for k in copies[i]))[:max_lamps]  # steepest first
    if len(order) < MIN_POINTS:
        return obs.subset(np.array([k for i in order for k in copies[i]], dtype=np.int64))
    chosen = [copies[i][0] for i in order if len(copies[i]) == 1]
    both = np.array([copies[i][:2] for i in order if len(copies[i]) >= 2], dtype=np.int64).reshape(-1, 2)
    head, tail = both[:EXHAUSTIVE_MAX], both[EXHAUSTIVE_MAX:]
    X = obs.point_eff
    if len(head):
        n = len(head)
        picked = head[np.arange(n), _choices(n)]  # (2^n, n) detection indices
        cand = np.concatenate([np.broadcast_to(X[chosen], (len(picked), len(chosen), 3)), X[picked]], axis=1)
        chosen += picked[_thickest(cand)].tolist()
    for pair in tail:
        score = [_thickness(np.vstack([X[chosen], X[i]])) for i in pair]
        chosen.append(int(pair[int(np.argmax(score))]))
    return obs.subset(np.array(chosen, dtype=np.int64))


# --- the fix ---------------------------------------------------------------------------

def _fix(
    solver: str,
    P: np.ndarray,
    rig: Rig,
    ref: int,
    used: _Obs,
    all_obs: _Obs,
    velocity: np.ndarray | None,
    max_anisotropy: float,
    max_rms_px: float,
) -> Fix | SolveFailure:
    """Vehicle pose from P (camera ``ref`` at the frame start) and its reprojection
    (``positioning.reprojection.finish``): ``degenerate`` when a lamp is behind a camera,
    ``high_residual`` when the RMS over every detection of the lamps used exceeds
    ``max_rms_px`` (math.inf: no gate, as the paper reports every solve)."""
    cam1 = rig.cameras[ref]
    try:
        R_cw, C, anisotropy = camera_from_projection(P, cam1.intrinsics.K)
    except ValueError as exc:
        return SolveFailure(solver, "degenerate", str(exc))
    if anisotropy > max_anisotropy:
        return SolveFailure(solver, "degenerate", (
            f"linear solution is not a camera with the calibrated K: s1/s3 of K^-1 P[:, :3] "
            f"= {anisotropy:.3g} > {max_anisotropy} (near-critical lamp configuration)"))
    ra = rig.arrays
    R_wv, t_wv = R_cw.T @ ra.R_cv[ref], R_cw.T @ ra.t_cv[ref] + C  # world_from_vehicle = world_from_c1 c1_from_vehicle
    ids = np.unique(used.lamp_id)
    check = np.flatnonzero((all_obs.lamp_id[:, None] == ids).any(axis=1))  # every detection of those lamps
    # Lemma 1: seen from C_j + dc is seen as X - dc from the start pose
    return reprojection.finish(
        solver, rig, all_obs.camera[check], all_obs.lamp_m[check] - all_obs.dc[check], all_obs.pixel[check],
        R_wv, t_wv, max_rms_px, "the lamps used", velocity_mps=velocity, lamps_used=ids, n_observations=len(used),
        behind_kind="degenerate",
        behind_reason=lambda k: (f"solution puts lamp {all_obs.lamp_id[check[k]]} behind camera "
                                 f"{rig.cameras[all_obs.camera[check[k]]].name}"))


def _solve(solver: str, used: _Obs, rig, ref, all_obs, velocity, max_anisotropy,
           max_rms_px) -> Fix | SolveFailure:
    if len(used) < MIN_POINTS:
        return SolveFailure(solver, "too_few_lamps", f"{len(used)} effective points, need {MIN_POINTS}")
    pts = used.point_eff
    P, sv = dlt_matrix(used.pixel_c1, pts)
    reason = degeneracy(pts, sv)
    if reason is not None:
        return SolveFailure(solver, "degenerate", reason)
    return _fix(solver, P, rig, ref, used, all_obs, velocity, max_anisotropy, max_rms_px)


def solve_dlt(frame: ObservationFrame, rig: Rig, lamps: LampMap, options: DltOptions = DltOptions(compensation=False),
              name: str = "dlt") -> Fix | SolveFailure:
    """Single-camera DLT, Eq. (3)-(5), every lamp the camera (``options.camera``) sees.

    Fails with ``too_few_lamps`` (< 6 distinct lamps), ``degenerate`` (collinear or
    coplanar lamps -- e.g. two rows of street lights at one height), ``no_prior``
    (compensation without a velocity), ``unsupported`` (unknown camera name),
    ``high_residual`` (reprojection RMS above ``options.max_rms_px``).
    """
    o = options
    if o.camera is None:
        ref = 0
    elif o.camera in rig.names:
        ref = rig.names.index(o.camera)
    else:
        return SolveFailure(name, "unsupported", f"no camera {o.camera!r} in the rig ({rig.names})")
    velocity = _velocity(frame) if o.compensation else None
    if o.compensation and velocity is None:
        return SolveFailure(name, "no_prior", "compensation needs velocity_mps, or speed_mps and heading_rad")
    obs = _observations(frame, rig, lamps, [ref], velocity, None)
    return _solve(name, obs, rig, ref, obs, velocity, o.max_anisotropy, o.max_rms_px)


def solve_paper_dlt(frame: ObservationFrame, rig: Rig, lamps: LampMap, options: DltOptions = DltOptions(),
                    name: str = "paper_dlt") -> Fix | SolveFailure:
    """The paper's fused two-camera DLT, Eq. (10); with compensation Eq. (13)-(16), (18).

    Cameras 1 and 2 are the rig's first two. Each effective point is X - dc - dC (module
    docstring) with dC from ``frame.heading_rad`` and dc from ``frame.velocity_mps`` or
    the speedometer along the heading. LED selection: ``select_paper`` (nearest
    ``options.max_lamps`` lamps, one effective LED each; None = every lamp seen).

    Fails with ``no_prior`` (no heading; or compensation without a speed),
    ``too_few_lamps`` (< 6 effective points), ``degenerate`` (the singular-value tests
    of the module docstring), ``unsupported`` (a rig of fewer than two cameras),
    ``high_residual`` (reprojection RMS above ``options.max_rms_px`` -- at 0.3 px noise
    on Table 1 geometry most fused DLT fixes reproject at tens to hundreds of px,
    metres off).
    """
    o = options
    if len(rig) < 2:
        return SolveFailure(name, "unsupported", f"needs two cameras, the rig has {len(rig)}")
    if frame.heading_rad is None:
        return SolveFailure(name, "no_prior", "dC of Eq. 10 is in world coordinates: needs heading_rad")
    velocity = _velocity(frame) if o.compensation else None
    if o.compensation and velocity is None:
        return SolveFailure(name, "no_prior", "compensation needs velocity_mps or speed_mps")
    obs = _observations(frame, rig, lamps, [0, 1], velocity, frame.heading_rad)
    used = select_paper(obs, o.max_lamps)
    return _solve(name, used, rig, 0, obs, velocity, o.max_anisotropy, o.max_rms_px)
