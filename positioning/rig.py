"""The rig solver: vehicle pose from lamps seen by calibrated, rolling-shutter cameras.

What it knows: every camera's intrinsics and mounting (``positioning.camera.Rig``),
the lamp map, and the frame's sensors. What it solves: the 6-DoF vehicle pose
``world_from_vehicle`` at the frame time ``t_s`` (the instant row 0 is seen: for blob
centroids the middle of row 0's exposure), by nonlinear least
squares on pixel residuals, each observation at its own time (rolling shutter):

    a detection at row v was seen at  t_i = t_s + dt_i,  dt_i = v * row_time_s
    vehicle at t_i:  R_i = Rz(w dt_i) R,   p_i = p + v dt_i + 1/2 w dt_i^2 (z x v)
    pixel_i = proj(K_c, camera_from_vehicle_c * R_i^T (X_i - p_i))

with ``v`` the world velocity at ``t_s`` and ``w`` the yaw rate. Lemma 1 of the paper
(Do & Yoo 2017) is the translation part of this model (a camera displaced by dc sees
X as a camera at C sees X - dc); the rotation during readout is the yaw term.

Velocity sources (``velocity=``):

- ``"speedometer"``: ``speed_mps`` along the vehicle's own *solved* forward axis (the
  rig solve knows its heading; no heading prior is needed). A speed error dv moves
  the fix by about dv * 0.015-0.025 s (the lamps' rows are read that long after row
  0): 10 % at 100 km/h is 4-7 cm, for any single-frame solver (PoseLib with Lemma 1
  too). ``speed_std_fraction > 0`` makes the reading a prior (std = that fraction of
  the reading) and the speed one more unknown: better with a biased speedometer
  (p50 1.0 vs 3.8 cm at 10 % off), worse with a good one (p95 2.8 vs 1.5 cm);
- ``"tracker"``: ``frame.velocity_mps`` (world frame) as given;
- ``"estimated"``: the forward speed is one more unknown (speedometer-free). The car is
  assumed to move along its forward axis (no side slip). It is observable only
  through the rolling shutter: the lamps are read 14-30 ms after row 0 (of the 0.05 s
  readout), so at 0.3 px noise the speed is known to 0.35-4 m/s (predicted std,
  median 1.35; measured rms 1.6 m/s at 100 km/h), best when a near lamp sits in the
  top rows. Position: p50 0.7 cm, p95 4.7 cm -- like a 10 %-off speedometer
  (3.8 / 6.3 cm), worse than a good one (0.35 / 1.5 cm). tests/test_rig.py.

Yaw rate (``yaw_rate=``): ``"gyro"`` (``frame.yaw_rate_rps``; a missing gyro reading is
taken as 0), ``"estimated"`` (one more unknown), or ``"none"`` (0).

Robustness: a RANSAC over lamp correspondences (P3P on one camera's three lamps, with
lamp positions shifted by Lemma 1, MSAC-scored with the full rolling-shutter model on
all cameras, adaptive stop) rejects wrong IDs; a local-optimisation step re-selects
the inliers (3 px) and wins back near lamps a biased first solution pushed out. Each
refinement is plain Levenberg-Marquardt (fast from afar), then scipy's
``least_squares`` with the robust loss (Huber, ``f_scale_px``) on the inliers. When
the first plain solve already explains every observation, RANSAC is skipped: a clean
frame costs ~2 ms, one with wrong IDs ~6-10 ms (2-core machine).

Initialisation (lamps at one height are coplanar, which breaks DLT-style methods):
``initial`` (a previous ``Fix``, or ``(position_m, heading_rad)``), else the frame's
prior (``position_prior_m`` + ``heading_rad``), else planar PnP (OpenCV IPPE; SQPnP for
non-coplanar lamps) on the camera that sees the most lamps, converted to a vehicle pose
through its mounting.

Covariance: sigma^2 (J^T J)^-1 over [position (3) [m], rotation vector (3) [rad]] with
sigma = ``pixel_noise_px``; the error it describes is (p_est - p_true,
log(R_est R_true^T)): a world-frame (left) rotation perturbation,
R_est = exp([e]x) R_true. When speed or yaw rate are estimated, the 6x6 block is their
marginal (it includes their uncertainty). A speedometer error is in it only with
``speed_consider_fraction`` > 0 (or ``speed_std_fraction`` > 0): at 10 % off the
pixel-only covariance gives NEES ~140 instead of 6.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import cv2
import numpy as np
from scipy.optimize import least_squares

from positioning import geometry
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Fix, ObservationFrame, SolveFailure

SOLVER = "rig"
VELOCITY_MODES = ("speedometer", "tracker", "estimated")
YAW_RATE_MODES = ("gyro", "estimated", "none")
_EZ = np.array([0.0, 0.0, 1.0])


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: exp([phi + d]x) = exp([J d]x) exp([phi]x) to first order."""
    theta = float(np.linalg.norm(phi))
    K = geometry.skew(phi)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * K
    return np.eye(3) + (1 - np.cos(theta)) / theta**2 * K + (theta - np.sin(theta)) / theta**3 * (K @ K)


def _skew_rows(a: np.ndarray) -> np.ndarray:
    """Cross-product matrices of the rows of a (N, 3), shape (N, 3, 3)."""
    out = np.zeros((len(a), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -a[:, 2], a[:, 1]
    out[:, 1, 0], out[:, 1, 2] = a[:, 2], -a[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -a[:, 1], a[:, 0]
    return out


@dataclass
class _Data:
    """The usable observations of one frame as arrays (N observations, C cameras)."""

    cam: np.ndarray  # (N,) camera index
    lamp_ids: np.ndarray  # (N,) lamp id
    X: np.ndarray  # (N, 3) lamp positions, world [m]
    uv: np.ndarray  # (N, 2) observed pixels [px]
    dt: np.ndarray  # (N,) time since t_s at which each was seen [s]
    R_cv: np.ndarray  # (N, 3, 3) camera_from_vehicle rotation of each observation's camera
    t_vc: np.ndarray  # (N, 3) camera centre in the vehicle frame [m]
    f: np.ndarray  # (N, 2) focal lengths [px]
    c: np.ndarray  # (N, 2) principal points [px]

    def subset(self, idx) -> "_Data":
        return _Data(*(getattr(self, k)[idx] for k in self.__dataclass_fields__))


class _Model:
    """Rolling-shutter pixel residuals and their analytic Jacobian.

    Parameter vector x = [p (3) [m], phi (3) [rad], speed [m/s] if estimated,
    yaw rate [rad/s] if estimated]; rotation R = exp([phi]x) R_ref.
    """

    def __init__(self, velocity: str, yaw_rate: str, speed_mps: float, v_world, yaw_rate_rps: float,
                 speed_prior_weight: float = 0.0):
        self.velocity = velocity
        # speed_prior_weight > 0: the speed is an unknown with the speedometer as a prior,
        # residual weight * (speed - speedometer) [px-equivalent]
        self.prior_weight = float(speed_prior_weight) if velocity == "speedometer" else 0.0
        self.est_speed = velocity == "estimated" or self.prior_weight > 0
        self.est_yaw = yaw_rate == "estimated"
        self.speed = float(speed_mps)
        self.v_world = None if v_world is None else np.asarray(v_world, dtype=float)
        self.omega = float(yaw_rate_rps)
        self.n_params = 6 + self.est_speed + self.est_yaw

    def pack(self, p, speed, omega) -> np.ndarray:
        x = list(p) + [0.0, 0.0, 0.0]
        if self.est_speed:
            x.append(speed)
        if self.est_yaw:
            x.append(omega)
        return np.array(x, dtype=float)

    def unpack(self, x, R_ref):
        R = geometry.rotation_from_vector(x[3:6]) @ R_ref
        k = 6
        speed = self.speed
        if self.est_speed:
            speed, k = float(x[k]), k + 1
        omega = float(x[k]) if self.est_yaw else self.omega
        return x[:3].copy(), R, speed, omega

    def velocity_of(self, R, speed) -> np.ndarray:
        if self.velocity == "tracker":
            return self.v_world
        return speed * R[:, 1]

    def evaluate(self, x, R_ref, d: _Data, jac: bool = False):
        """Residuals (2N,) [px] (predicted - observed); with ``jac`` also J (2N, P)."""
        p, R, speed, w = self.unpack(x, R_ref)
        v = self.velocity_of(R, speed)
        dt = d.dt
        zxv = np.array([-v[1], v[0], 0.0])
        dp = dt[:, None] * v + 0.5 * w * (dt**2)[:, None] * zxv
        D = d.X - p - dp  # (N, 3)
        a = w * dt
        ca, sa = np.cos(a), np.sin(a)
        q = np.stack([ca * D[:, 0] + sa * D[:, 1], -sa * D[:, 0] + ca * D[:, 1], D[:, 2]], axis=1)  # Rz(-a) D
        y = q @ R  # R^T q: vehicle frame
        pc = np.einsum("nij,nj->ni", d.R_cv, y - d.t_vc)  # camera frame
        z = pc[:, 2]
        uv = d.f * pc[:, :2] / z[:, None] + d.c
        r = (uv - d.uv).ravel()
        if self.prior_weight > 0:
            r = np.append(r, self.prior_weight * (speed - self.speed))
        if not jac:
            return r, z
        n = len(dt)
        Jp = np.zeros((n, 2, 3))  # d pixel / d camera point
        Jp[:, 0, 0] = d.f[:, 0] / z
        Jp[:, 0, 2] = -d.f[:, 0] * pc[:, 0] / z**2
        Jp[:, 1, 1] = d.f[:, 1] / z
        Jp[:, 1, 2] = -d.f[:, 1] * pc[:, 1] / z**2
        G = np.einsum("nij,njk->nik", Jp, d.R_cv) @ R.T  # d pixel / d q
        M = np.zeros((n, 3, 3))  # Rz(-a)
        M[:, 0, 0], M[:, 0, 1], M[:, 1, 0], M[:, 1, 1], M[:, 2, 2] = ca, sa, -sa, ca, 1.0
        H = np.einsum("nij,njk->nik", G, M)  # d pixel / d D
        cols = [-H]  # p
        Jl = _left_jacobian(x[3:6])
        Jrot = np.einsum("nij,njk->nik", G, _skew_rows(q))  # y = R^T q, R -> exp([e]x) R
        if self.velocity != "tracker":
            # v = speed * R e_y also turns with R: d v / d e = -speed [f]x
            Zs = geometry.skew(_EZ)
            A = dt[:, None, None] * np.eye(3) + 0.5 * w * (dt**2)[:, None, None] * Zs  # d dp / d v
            Jrot = Jrot + speed * np.einsum("nij,njk->nik", H, A) @ geometry.skew(R[:, 1])
        cols.append(Jrot @ Jl)
        if self.est_speed:
            fwd = R[:, 1]
            dpds = dt[:, None] * fwd + 0.5 * w * (dt**2)[:, None] * np.cross(_EZ, fwd)
            cols.append(-np.einsum("nij,nj->ni", H, dpds)[:, :, None])
        if self.est_yaw:
            ezq = np.stack([-q[:, 1], q[:, 0], np.zeros(n)], axis=1)
            dq = -dt[:, None] * ezq - np.einsum("nij,nj->ni", M, 0.5 * (dt**2)[:, None] * zxv)
            cols.append(np.einsum("nij,nj->ni", G, dq)[:, :, None])
        J = np.concatenate(cols, axis=2).reshape(2 * n, -1)
        if self.prior_weight > 0:
            prior_row = np.zeros((1, J.shape[1]))
            prior_row[0, 6] = self.prior_weight
            J = np.vstack([J, prior_row])
        return r, z, J


def _levenberg_marquardt(fun_jac, x0: np.ndarray, max_nfev: int) -> SimpleNamespace:
    """Plain least squares min |r(x)|^2 by Levenberg-Marquardt (Marquardt's diagonal
    scaling); ``fun_jac(x) -> (r, _, J)``. Returns x, status (> 0 converged, 0 not),
    message and nfev, like scipy's OptimizeResult."""
    x = np.asarray(x0, dtype=float).copy()
    r, _, J = fun_jac(x)
    cost, lam, nfev = float(r @ r), 1e-3, 1
    while nfev < max_nfev:
        A, g = J.T @ J, J.T @ r
        try:
            dx = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
        except np.linalg.LinAlgError:
            return SimpleNamespace(x=x, status=0, message="singular normal equations", nfev=nfev)
        xn = x + dx
        rn, _, Jn = fun_jac(xn)
        nfev += 1
        cn = float(rn @ rn)
        if np.isfinite(cn) and cn <= cost:
            small = cost - cn <= 1e-10 * cost or np.linalg.norm(dx) <= 1e-10 * (1.0 + np.linalg.norm(x))
            x, r, J, cost, lam = xn, rn, Jn, cn, max(lam / 10.0, 1e-12)
            if small:
                return SimpleNamespace(x=x, status=1, message="converged", nfev=nfev)
        else:
            lam *= 10.0
            if lam > 1e10:  # no step decreases the cost: at a minimum
                return SimpleNamespace(x=x, status=2, message="converged (no decrease)", nfev=nfev)
    return SimpleNamespace(x=x, status=0, message=f"{max_nfev} evaluations without convergence", nfev=nfev)


def _gather(frame: ObservationFrame, rig: Rig, lamps: LampMap, compensation: bool):
    """Observations of the frame whose camera is in the rig and whose lamp is in the map."""
    names = {cam.name: k for k, cam in enumerate(rig)}
    keep = [det for det in frame.detections if det.camera in names and lamps.has(det.lamp_id)]
    unknown_cams = sorted({det.camera for det in frame.detections if det.camera not in names})
    if unknown_cams:
        return None, f"detections from cameras not in the rig: {unknown_cams}"
    n = len(keep)
    cam = np.array([names[det.camera] for det in keep], dtype=np.int64)
    ids = np.array([det.lamp_id for det in keep], dtype=np.int64)
    uv = np.array([det.pixel for det in keep], dtype=float).reshape(n, 2)
    if not np.all(np.isfinite(uv)):
        return None, "non-finite pixel coordinates"
    cams = list(rig)
    R_cv = np.stack([c.vehicle_from_camera[:3, :3].T for c in cams])
    t_vc = np.stack([c.vehicle_from_camera[:3, 3] for c in cams])
    f = np.array([c.intrinsics.focal_length_px for c in cams], dtype=float)
    c0 = np.array([c.intrinsics.principal_point_px for c in cams], dtype=float)
    row_time = np.array([c.intrinsics.row_time_s for c in cams])
    dt = uv[:, 1] * row_time[cam] if compensation else np.zeros(n)
    X = lamps.position_of(ids) if n else np.zeros((0, 3))
    return _Data(cam, ids, X, uv, dt, R_cv[cam], t_vc[cam], f[cam], c0[cam]), ""


def _vehicle_from_camera_pose(R_cw: np.ndarray, t_cw: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of world_from_vehicle from a camera_from_world pose and the mounting."""
    world_from_camera = geometry.invert(geometry.transform(R_cw, t_cw))
    T = world_from_camera @ camera.camera_from_vehicle
    return T[:3, :3], T[:3, 3]


def _shifted_points(d: _Data, model: _Model, R: np.ndarray, p: np.ndarray, speed: float, omega: float):
    """Lemma 1 with rotation: lamp positions as a camera at the t_s pose would see them.

    X' = p + Rz(-w dt)(X - p - dp): exact for the rotation about ``p`` of an anchor pose.
    """
    v = model.velocity_of(R, speed)
    dp = d.dt[:, None] * v + 0.5 * omega * (d.dt**2)[:, None] * np.array([-v[1], v[0], 0.0])
    D = d.X - p - dp
    a = omega * d.dt
    ca, sa = np.cos(a), np.sin(a)
    return p + np.stack([ca * D[:, 0] + sa * D[:, 1], -sa * D[:, 0] + ca * D[:, 1], D[:, 2]], axis=1)


def _pnp_initial(d: _Data, rig: Rig, Xs: np.ndarray):
    """Planar PnP (IPPE) on the camera seeing the most distinct lamps; SQPnP if the lamps
    are not coplanar. Returns (R, p) of world_from_vehicle, or None."""
    best = None
    for k in range(len(rig)):
        sel = np.flatnonzero(d.cam == k)
        n_lamps = len(np.unique(d.lamp_ids[sel]))
        if n_lamps >= 4 and (best is None or n_lamps > best[1]):
            best = (k, n_lamps, sel)
    if best is None:
        return None
    k, _, sel = best
    obj = Xs[sel]
    sv = np.linalg.svd(obj - obj.mean(axis=0), compute_uv=False)
    planar = sv[2] < 1e-3 * max(sv[0], 1e-9)
    flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
    cam = rig.cameras[k]
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, d.uv[sel].astype(float), cam.intrinsics.K, None, flags=flags)
    except cv2.error:
        return None
    if not ok:
        return None
    return _vehicle_from_camera_pose(cv2.Rodrigues(rvec)[0], tvec.ravel(), cam)


def _p3p(obj: np.ndarray, uv: np.ndarray, camera):
    """Vehicle poses (R, p) from three lamps seen by one camera (OpenCV P3P)."""
    try:
        n, rvecs, tvecs = cv2.solveP3P(obj, uv, camera.intrinsics.K, None, flags=cv2.SOLVEPNP_P3P)
    except cv2.error:
        return []
    return [_vehicle_from_camera_pose(cv2.Rodrigues(rv)[0], tv.ravel(), camera) for rv, tv in zip(rvecs[:n], tvecs[:n])]


def _p3p_hypotheses(sample: _Data, camera, model: _Model, speed: float, omega: float):
    """Rolling-shutter-aware P3P: solve with the lamps where they are, then again with
    the lamps shifted by Lemma 1 along each first solution's own heading and position."""
    out = []
    for R, p in _p3p(sample.X, sample.uv, camera):
        if model.velocity == "tracker" or speed != 0.0 or omega != 0.0:
            again = _p3p(_shifted_points(sample, model, R, p, speed, omega), sample.uv, camera)
            if again:  # the shift moves the pose by < 1 m: keep the branch nearest to the first
                out.append(min(again, key=lambda h: np.linalg.norm(h[1] - p) + np.linalg.norm(h[0] - R)))
        else:
            out.append((R, p))
    return out


def _score(model, R, p, speed, omega, d: _Data, tau: float):
    """Per-observation residual norms [px] of a pose hypothesis (inf behind a camera)."""
    x = model.pack(p, speed, omega)
    r, z = model.evaluate(x, R, d)
    e = np.linalg.norm(r[: 2 * len(z)].reshape(-1, 2), axis=1)
    e[~(z > 0)] = np.inf
    return e, float(np.sum(np.minimum(e, tau) ** 2))  # MSAC cost


def solve_rig(
    frame: ObservationFrame,
    rig: Rig,
    lamps: LampMap,
    compensation: bool = True,
    velocity: str = "speedometer",
    yaw_rate: str = "gyro",
    max_rms_px: float = 2.0,
    pixel_noise_px: float = 0.3,
    ransac: bool = True,
    seed: int = 0,
    initial=None,
    loss: str = "huber",
    f_scale_px: float = 1.0,
    inlier_px: float | None = None,
    min_inlier_fraction: float = 0.5,
    max_ransac_iterations: int = 100,
    max_position_std_m: float = 0.5,
    speed_std_fraction: float = 0.0,
    speed_consider_fraction: float = 0.0,
    solver: str | None = None,
) -> Fix | SolveFailure:
    """Vehicle pose at ``frame.t_s`` from lamps seen by the rig.

    frame : the observations, speedometer, gyro and priors of one frame
    rig : calibrated cameras (intrinsics, ``vehicle_from_camera``)
    lamps : the lamp map; detections of lamps not in it are skipped (a real map can
        miss a lamp), detections of cameras not in the rig are an ``unsupported`` failure
    compensation : model the rolling shutter (False: every row seen at ``t_s``)
    velocity : "speedometer" | "tracker" | "estimated" (see the module docstring)
    yaw_rate : "gyro" | "estimated" | "none"
    speed_std_fraction : 0 = the speedometer is exact (hard constraint); > 0 = it is a
        prior with this relative std (e.g. 0.10, the paper's typical error)
    speed_consider_fraction : > 0 adds the speedometer's error (this relative std) to
        the covariance of a hard-constrained solve ("consider" covariance); 0 = the
        covariance holds the pixel noise only
    max_rms_px : fixes whose inlier reprojection RMS exceeds this are ``high_residual`` [px]
    pixel_noise_px : centroid noise std that scales the covariance [px]
    ransac : reject wrong lamp IDs by RANSAC (else: Huber loss only)
    seed : RANSAC sampling seed
    initial : a previous ``Fix`` or ``(position_m (3,), heading_rad)``; default: the
        frame's ``position_prior_m`` + ``heading_rad`` if both are given, else PnP
    f_scale_px : Huber / soft-L1 scale [px]
    inlier_px : final inlier threshold on an observation's residual norm [px]
        (default max(3, 8 * pixel_noise_px))
    min_inlier_fraction : fewer inliers than this fraction of the observations is
        ``no_consensus``

    Returns a ``Fix`` (reprojection RMS = sqrt(mean |r_i|^2) over the inliers, r_i the
    pixel residual vector of observation i; ``n_observations`` = inlier observations,
    ``lamps_used`` = their lamp ids; ``velocity_mps`` the world velocity at ``t_s`` used
    or estimated, None without compensation) or a ``SolveFailure`` with kind
    too_few_lamps, no_prior, unsupported, no_consensus, no_convergence, high_residual
    or degenerate.
    """
    name = solver or (SOLVER if compensation else "rig_uncompensated")

    def fail(kind, reason):
        return SolveFailure(name, kind, reason)

    if velocity not in VELOCITY_MODES:
        raise ValueError(f"velocity must be one of {VELOCITY_MODES}, got {velocity!r}")
    if yaw_rate not in YAW_RATE_MODES:
        raise ValueError(f"yaw_rate must be one of {YAW_RATE_MODES}, got {yaw_rate!r}")
    if loss not in ("huber", "soft_l1", "linear", "cauchy"):
        raise ValueError(f"unsupported loss {loss!r}")
    d, why = _gather(frame, rig, lamps, compensation)
    if d is None:
        return fail("unsupported", why)

    # --- the motion during readout: speed, world velocity, yaw rate ---------------
    speed, v_world, omega = 0.0, None, 0.0
    init_fix = initial if isinstance(initial, Fix) else None
    if not compensation:
        velocity, yaw_rate = "speedometer", "none"  # dt = 0: motion does not enter
    elif velocity == "speedometer":
        if frame.speed_mps is None or not np.isfinite(frame.speed_mps):
            return fail("no_prior", "velocity='speedometer' but the frame has no speedometer reading")
        speed = float(frame.speed_mps)
    elif velocity == "tracker":
        if frame.velocity_mps is None:
            return fail("no_prior", "velocity='tracker' but the frame has no velocity_mps")
        v_world = np.asarray(frame.velocity_mps, dtype=float)
    else:  # estimated: start from a previous fix's or the tracker's velocity, never the speedometer
        if init_fix is not None and init_fix.velocity_mps is not None:
            speed = float(np.linalg.norm(init_fix.velocity_mps))
        elif frame.velocity_mps is not None:
            speed = float(np.linalg.norm(frame.velocity_mps))
    if compensation and yaw_rate == "gyro" and frame.yaw_rate_rps is not None:
        omega = float(frame.yaw_rate_rps)
    elif yaw_rate == "estimated" and init_fix is not None and init_fix.yaw_rate_rps is not None:
        omega = float(init_fix.yaw_rate_rps)
    weight = 0.0
    if velocity == "speedometer" and speed_std_fraction > 0 and speed > 0:
        weight = pixel_noise_px / (speed_std_fraction * speed)
    model = _Model(velocity, yaw_rate, speed, v_world, omega, weight)

    n_obs, n_lamps = len(d.dt), len(np.unique(d.lamp_ids))
    n_min = 4 + (model.n_params - 6)  # 2N residuals > P unknowns, plus redundancy
    if n_lamps < 3 or n_obs < n_min:
        return fail("too_few_lamps", f"{n_obs} observations of {n_lamps} known lamps (need >= {n_min} of >= 3)")
    uniq = lamps.position_of(np.unique(d.lamp_ids))
    sv = np.linalg.svd(uniq - uniq.mean(axis=0), compute_uv=False)
    if sv[1] < 1e-3 * sv[0]:  # 1 mm per metre: the lamps seen lie on one line (one row)
        return fail("degenerate", f"the {n_lamps} lamps seen are collinear: the rotation about their line is not determined")
    # 3 px: 10 sigma of the noise, and room for a 10 % speed error's residual on the
    # nearest lamp (~1.5 px); wrong IDs land >= 7 px away (the closest are far lamps 25 m apart)
    tau = inlier_px if inlier_px is not None else max(3.0, 8.0 * pixel_noise_px)
    tau_h = 2.0 * tau + 3.0  # hypothesis threshold: minimal-sample poses extrapolate worse
    grow_px = 5.0 * tau  # observations this close are tried again after the LO step

    def refine(R_ref, p, sp, om, idx, max_nfev=50, robust=True):
        sub = d.subset(idx)
        cache = {}

        def run(x):
            key = x.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = model.evaluate(x, R_ref, sub, jac=True)
            return cache[key]

        # plain least squares (a small Levenberg-Marquardt) converges in a few steps from
        # afar; scipy's TRF with the robust loss (which crawls in its linear region when
        # started far away) then polishes from there
        res = _levenberg_marquardt(run, model.pack(p, sp, om), max_nfev)
        if robust and loss != "linear":
            res = least_squares(
                lambda x: run(x)[0], res.x, jac=lambda x: run(x)[2],
                loss=loss, f_scale=f_scale_px, method="trf", x_scale="jac", max_nfev=max_nfev,
                ftol=1e-6, xtol=1e-9, gtol=1e-8,
            )
        p2, R2, sp2, om2 = model.unpack(res.x, R_ref)
        return R2, p2, sp2, om2, res

    # --- initial pose ---------------------------------------------------------------
    R0 = p0 = None
    if initial is not None:
        if init_fix is not None:
            R0, p0 = np.asarray(init_fix.rotation, float), np.asarray(init_fix.position_m, float)
        else:
            pos, head = initial
            R0, p0 = geometry.rotation_z(float(head)), np.asarray(pos, dtype=float)
    elif frame.position_prior_m is not None and frame.heading_rad is not None:
        R0, p0 = geometry.rotation_z(float(frame.heading_rad)), np.asarray(frame.position_prior_m, float)
    if R0 is None:
        Xs = d.X
        if frame.heading_rad is not None:  # Lemma 1 shift along the prior heading
            Xs = _shifted_points(d, model, geometry.rotation_z(frame.heading_rad), np.zeros(3), speed, 0.0)
        init = _pnp_initial(d, rig, Xs)
        if init is None and not ransac:
            return fail("too_few_lamps", "no camera sees 4 lamps for the PnP initialiser and RANSAC is off")
        if init is not None:
            R0, p0 = init

    def polish(R, p, sp, om, inl):
        """Refine on the inliers and re-select them until the set is stable (LO step);
        then try to win back observations just outside the threshold: a near lamp read
        at the top rows pins the pose at t_s, and a solution biased by a speed error can
        push it to ~10 px before it is included."""
        res = None
        grown = False
        for _ in range(4):  # plain least squares while the set changes
            if inl.sum() < n_min:
                return R, p, sp, om, inl, None
            R, p, sp, om, res = refine(R, p, sp, om, np.flatnonzero(inl), robust=False)
            e, _ = _score(model, R, p, sp, om, d, tau)
            if np.array_equal(e < tau, inl):
                near = (e < grow_px) & ~inl
                if grown or not near.any():
                    break
                grown = True
                trial = refine(R, p, sp, om, np.flatnonzero(inl | near))
                e2, _ = _score(model, trial[0], trial[1], trial[2], trial[3], d, tau)
                if (e2 < tau).sum() <= inl.sum():
                    break
                R, p, sp, om, res = trial
                e = e2
            inl = e < tau
        if inl.sum() >= n_min and loss != "linear":  # the robust loss on the final set
            R, p, sp, om, res = refine(R, p, sp, om, np.flatnonzero(inl))
        return R, p, sp, om, inl, res

    best = None  # (R, p, speed, omega, inliers, least-squares result on exactly those inliers)
    if R0 is not None and np.all(np.isfinite(p0)):
        all_in = np.ones(n_obs, dtype=bool)
        # plain least squares on everything: if every ID agrees, this is the answer
        R1, p1, sp1, om1, res = refine(R0, p0, speed, omega, np.flatnonzero(all_in), max_nfev=10, robust=False)
        e, _ = _score(model, R1, p1, sp1, om1, d, tau)
        if (e < tau).all():
            R1, p1, sp1, om1, res = refine(R1, p1, sp1, om1, np.flatnonzero(all_in))
            best = (R1, p1, sp1, om1, all_in, res)  # no RANSAC needed
        elif not ransac:
            best = polish(R1, p1, sp1, om1, e < tau)
        else:
            best = (R1, p1, sp1, om1, e < tau, None)

    if ransac and (best is None or best[5] is None):
        rng = np.random.default_rng(seed)
        sa, oa = speed, omega  # the sensors' motion (a contaminated first solve's is not to be trusted)
        per_cam = [np.flatnonzero(d.cam == k) for k in range(len(rig))]
        usable = [s for s in per_cam if len(np.unique(d.lamp_ids[s])) >= 3]
        if not usable:
            return fail("too_few_lamps", "no camera sees 3 distinct lamps for a RANSAC hypothesis")
        weights = np.array([len(s) for s in usable], dtype=float)
        weights /= weights.sum()
        hyp = None  # (MSAC cost, R, p, inliers)
        n_needed, it = max_ransac_iterations, 0
        while it < min(n_needed, max_ransac_iterations):
            it += 1
            sel = usable[rng.choice(len(usable), p=weights)]
            pick = rng.choice(sel, size=3, replace=False)
            if len(np.unique(d.lamp_ids[pick])) < 3:
                continue
            if np.linalg.norm(np.cross(d.X[pick[1]] - d.X[pick[0]], d.X[pick[2]] - d.X[pick[0]])) < 1.0:
                continue  # ~collinear lamps [m^2]: P3P is degenerate
            for R, p in _p3p_hypotheses(d.subset(pick), rig.cameras[int(d.cam[pick[0]])], model, sa, oa):
                e, cost = _score(model, R, p, sa, oa, d, tau_h)
                if hyp is None or cost < hyp[0]:
                    hyp = (cost, R, p, e < tau_h)
                    w = hyp[3].mean()  # adaptive stop: P(>= one all-inlier sample) = 0.999
                    n_needed = 1 if w >= 1 else int(np.ceil(np.log(1e-3) / np.log(min(1 - 1e-9, 1 - max(w, 0.05) ** 3))))
        if hyp is None:
            return fail("no_consensus", f"no RANSAC hypothesis in {it} samples")
        _, R, p, inl = hyp
        if best is not None and best[4].sum() > inl.sum():
            R, p, inl = best[0], best[1], best[4]
        best = polish(R, p, sa, oa, inl)

    if best is None or best[5] is None:
        return fail("no_consensus", "no pose hypothesis explains enough observations")
    R, p, sp, om, inl, res = best
    n_in, lamps_in = int(inl.sum()), np.unique(d.lamp_ids[inl])
    if n_in < max(n_min, int(np.ceil(min_inlier_fraction * n_obs))) or len(lamps_in) < 3:
        return fail("no_consensus", f"only {n_in} of {n_obs} observations ({len(lamps_in)} lamps) agree within {tau:.2g} px")

    # --- the solution on the inliers, covariance at it -----------------------------------
    idx = np.flatnonzero(inl)
    if res.status <= 0 or not np.all(np.isfinite(res.x)):
        return fail("no_convergence", f"least squares stopped: {res.message}")
    sub = d.subset(idx)
    r, z, J = model.evaluate(model.pack(p, sp, om), R, sub, jac=True)  # phi = 0: J is w.r.t. the left perturbation
    e = np.linalg.norm(r[: 2 * len(z)].reshape(-1, 2), axis=1)
    rms = float(np.sqrt(np.mean(e**2)))
    if not np.all(z > 0):
        return fail("no_convergence", "solution puts lamps behind a camera")
    if rms > max_rms_px:
        return fail("high_residual", f"reprojection RMS {rms:.3g} px > {max_rms_px:g} px over {len(idx)} observations")
    JtJ = J.T @ J
    try:
        cov_full = pixel_noise_px**2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        return fail("degenerate", "the lamps seen do not determine the pose (singular normal matrix)")
    if np.linalg.cond(JtJ) > 1e14 or not np.all(np.isfinite(cov_full)):
        return fail("degenerate", "the lamps seen do not determine the pose (ill-conditioned)")
    if speed_consider_fraction > 0 and model.velocity == "speedometer" and not model.est_speed and compensation:
        # "consider" covariance: the speedometer's own error (std = fraction x reading),
        # propagated through the solution's sensitivity dx/ds = -(J'J)^-1 J' J_s
        with_speed = _Model("estimated", yaw_rate, sp, None, om)
        Js = with_speed.evaluate(with_speed.pack(p, sp, om), R, sub, jac=True)[2][:, 6]
        dx_ds = -np.linalg.solve(JtJ, J.T @ Js)
        cov_full = cov_full + (speed_consider_fraction * sp) ** 2 * np.outer(dx_ds, dx_ds)
    pos_std = np.sqrt(np.clip(np.diag(cov_full)[:3], 0, None))
    if pos_std.max() > max_position_std_m:
        return fail("degenerate", f"position std {pos_std.max():.3g} m > {max_position_std_m:g} m: geometry too weak")
    v_used = model.velocity_of(R, sp) if compensation else None
    return Fix(
        solver=name,
        position_m=p,
        rotation=R,
        heading_rad=geometry.heading_of(R),
        reprojection_rms_px=rms,
        covariance=cov_full[:6, :6],
        velocity_mps=None if v_used is None else np.asarray(v_used, dtype=float).copy(),
        yaw_rate_rps=float(om) if compensation else None,
        lamps_used=tuple(int(i) for i in lamps_in),
        n_observations=len(idx),
    )
