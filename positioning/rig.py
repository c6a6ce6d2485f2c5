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

Velocity sources (``RigOptions.velocity``):

- ``"forward_speed"``: ``frame.speed_mps`` (a speedometer, or a tracker's speed) along the vehicle's own *solved* forward axis (the
  rig solve knows its heading; no heading prior is needed). A speed error dv moves
  the fix by about dv * 0.015-0.025 s (the lamps' rows are read that long after row
  0): 10 % at 100 km/h is 4-7 cm, for any single-frame solver (PoseLib with Lemma 1
  too). ``speed_std_fraction > 0`` makes the reading a prior (std = that fraction of
  the reading) and the speed one more unknown: better with a biased speedometer,
  worse with a good one;
- ``"given"``: ``frame.velocity_mps`` (world frame, e.g. a tracker's) as given;
- ``"estimated"``: the forward speed is one more unknown (speedometer-free). The car is
  assumed to move along its forward axis (no side slip). It is observable only
  through the rolling shutter: the lamps are read 14-30 ms after row 0 (of the 0.05 s
  readout), so the speed is known to metres per second, best when a near lamp sits in
  the top rows; the fix is then about as good as with a 10 %-off speedometer.

Yaw rate (``RigOptions.yaw_rate``): ``"gyro"`` (``frame.yaw_rate_rps``; a missing gyro reading is
taken as 0), ``"estimated"`` (one more unknown), or ``"none"`` (0).

Robustness (``RigOptions.ransac``): a RANSAC over lamp correspondences (P3P on one camera's three lamps, with
lamp positions shifted by Lemma 1, MSAC-scored with the full rolling-shutter model on
all cameras, adaptive stop) rejects wrong IDs; a local-optimisation step re-selects
the inliers (3 px) and wins back near lamps a biased first solution pushed out. Each
refinement is plain least squares (MINPACK's Levenberg-Marquardt, called through
``scipy.optimize.leastsq``, the routine ``least_squares(method="lm")`` wraps, without
its overhead per call), then scipy's ``least_squares`` with the robust loss (Huber,
``f_scale_px``) on the inliers -- not run when every residual lies in Huber's quadratic
zone, where the two problems are one. When the first plain solve already explains every
observation, RANSAC is skipped: a clean frame is the cheap case, a frame with wrong IDs
the dear one (figures: docs/performance.md).

The solve runs in named stages (``_RigProblem``): ``initialise`` (the frame's prior,
else PnP), ``first_solve`` (plain least squares on everything: a clean frame ends
here), ``select`` (RANSAC), ``polish`` (the local-optimisation step and the robust
refinement), ``covariance``. Each threshold is a named constant with its reason.

Initialisation (lamps at one height are coplanar, which breaks DLT-style methods):
the frame's prior (``position_prior_m`` + ``heading_rad``: a tracker's prediction or
the previous fix; with ``velocity = "estimated"`` the start speed is the norm of
``frame.velocity_mps`` when given), else planar PnP (OpenCV IPPE; SQPnP for
non-coplanar lamps) on the camera that sees the most lamps, converted to a vehicle pose
through its mounting.

Covariance: sigma^2 (J^T J)^-1 over [position (3) [m], rotation vector (3) [rad]] with
sigma = ``pixel_noise_px``; the error it describes is (p_est - p_true,
log(R_est R_true^T)): a world-frame (left) rotation perturbation,
R_est = exp([e]x) R_true. When speed or yaw rate are estimated, the 6x6 block is their
marginal (it includes their uncertainty). A speedometer error is in it only with
``speed_consider_fraction`` > 0 (or ``speed_std_fraction`` > 0), else a biased
speedometer makes the fixes far more confident than they are. The same "consider" terms
carry the lamp map's survey error (``map_std_m``) and the rig calibration's
(``mount_std_deg``, ``focal_std_fraction``): each error, one per lamp or camera, moves
the fix by its sensitivity (J'J)^-1 J' J_e (``tests/test_rig.py``; the measured NEES
with and without them: docs/design.md, "The rig solver").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
from scipy.optimize import least_squares, leastsq

from positioning import compensation, geometry, reprojection
from positioning.camera import Rig, pinhole
from positioning.lamps import LampMap
from positioning.records import Fix, ObservationFrame, SolveFailure

VELOCITY_MODES = ("forward_speed", "given", "estimated")
YAW_RATE_MODES = ("gyro", "estimated", "none")
LOSSES = ("huber", "soft_l1", "linear", "cauchy")

# --- thresholds, each with its reason ---------------------------------------------------
# Inlier threshold on an observation's residual norm: max(INLIER_FLOOR_PX,
# INLIER_SIGMAS x pixel noise). 3 px is 10 sigma of the 0.3 px noise and leaves room for a
# 10 % speed error's residual on the nearest lamp (~1.5 px); wrong IDs land >= 7 px away
# (the closest are far lamps 25 m apart).
INLIER_FLOOR_PX = 3.0
INLIER_SIGMAS = 8.0
# RANSAC scores a minimal-sample (P3P) pose with a wider threshold, 2 tau + 3 px = 9 px: a
# pose from three lamps extrapolates to the others worse than the refined pose. Measured
# on 40 Table 1 frames (0.3 px, speedometer 10 % high) with clean samples: 80 % of the
# observations lie within 3 px of 75 % of the P3P poses, within 9 px of 93 %.
HYPOTHESIS_SCALE, HYPOTHESIS_SLACK_PX = 2.0, 3.0
# After the LO step, observations within GROW_SCALE x tau (15 px at the 3 px floor) are
# tried again: a near lamp read at the top rows pins the pose at t_s, and a solution
# biased by a speed error can push it to ~10 px before it is included.
GROW_SCALE = 5.0
# With a surveyed map (map_std_m > 0) a lamp's pixel may lie this many of its survey
# error's pixel stds (f map_std / depth, per axis) from the pose's projection and still be
# an inlier, in quadrature with the pixel-noise threshold (a 2D norm: chi2(2) 99.9 % is
# 3.7 sigma)
MAP_SIGMAS = 4.0
# Lamps whose centred positions have s2 / s1 below this lie on one line (1 mm per metre):
# the rotation about that line is not determined.
COLLINEAR_TOL = 1e-3
# With the road prior (RigOptions.road_prior_std): the two lamps of a RANSAC sample (or the
# lamps of the initial pose) met on the road plane must lie this far apart [m] for their
# 2D fit to give a heading (a 1 m error across 5 m is 0.2 rad; lamps on a median row stand
# 60-80 m apart)
ROAD_MIN_BASELINE_M = 5.0
# P3P samples whose three lamps span a triangle smaller than this are skipped [m^2]:
# near-collinear lamps make P3P degenerate (lamps of one row are exactly collinear).
P3P_MIN_AREA_M2 = 1.0
# RANSAC's adaptive stop: P(at least one all-inlier sample) = RANSAC_CONFIDENCE, with the
# inlier ratio floored at RANSAC_MIN_INLIER_RATIO (so a bad first hypothesis cannot ask
# for millions of samples).
RANSAC_CONFIDENCE, RANSAC_MIN_INLIER_RATIO = 0.999, 0.05
# LO step: at most this many refine / re-select rounds while the inlier set changes.
LO_ROUNDS = 4
# Normal matrices J'J with a condition number above this are treated as singular: the
# pose is not determined (1e14 leaves ~2 significant digits of a double's 16).
MAX_CONDITION = 1e14
# After rejecting outliers, the inliers must hold at least this many lamps: any three lamps
# fit a pose exactly (P3P), so with three the rejected one may as well be the right one
# (measured: 4 lamps seen, one with a 2 m map error, gave fixes 4-5 m off at 3 lamps).
MIN_LAMPS_AFTER_REJECTION = 4
# Iteration budgets: evaluations of the first plain solve (from a prior or PnP, a few
# steps suffice; a contaminated frame should fail fast into RANSAC) and of every other.
FIRST_SOLVE_NFEV, REFINE_NFEV = 10, 50


@dataclass(frozen=True)
class RigOptions:
    """Options of the rig solver (see the module docstring for each mode).

    compensation : model the rolling shutter (False: every row seen at ``t_s``)
    velocity : "forward_speed" | "given" | "estimated"
    yaw_rate : "gyro" | "estimated" | "none"
    max_rms_px : fixes whose inlier reprojection RMS exceeds this are ``high_residual`` [px]
    pixel_noise_px : centroid noise std that scales the covariance [px]
    ransac : reject wrong lamp IDs by RANSAC (else: the robust loss only)
    seed : RANSAC sampling seed
    loss : robust loss of the final refinement ("huber", "soft_l1", "cauchy", "linear")
    f_scale_px : its scale [px]
    inlier_px : inlier threshold [px]; None = max(INLIER_FLOOR_PX, INLIER_SIGMAS x noise)
    min_inlier_fraction : fewer inliers than this fraction of the observations is
        ``no_consensus`` [-]
    max_ransac_iterations : RANSAC sample budget
    max_position_std_m : fixes with a larger position std are ``degenerate`` [m]
    speed_std_fraction : 0 = ``frame.speed_mps`` is exact (hard constraint); > 0 = it is
        a prior with this relative std (e.g. 0.10, the paper's typical error) [-]
    speed_consider_fraction : > 0 adds a speed error of this relative std to the
        covariance of a hard-constrained solve ("consider" covariance) [-]
    map_std_m : > 0 adds the lamp map's survey error, this std per axis and lamp, to the
        covariance ("consider": each lamp's error moves the fix by dx/dX_lamp) and to the
        inlier and RMS gates (what it allows at each lamp's depth: ``MAP_SIGMAS``) [m]
    mount_std_deg : > 0 adds each camera's mounting-angle error, this std per axis, to
        the covariance (consider, as ``map_std_m``; one error for all of a camera's
        observations) [deg]
    focal_std_fraction : > 0 adds each camera's focal-length error, this relative std,
        to the covariance (consider) [-]
    road_prior_std : None (default: off) or (z [m], roll [deg], pitch [deg]): the car is
        on the road, so the height of the vehicle origin above the map's road plane
        (z = 0: the map's z are heights above the road) and the body's roll and pitch
        are known to these stds; each is one prior residual (``ROAD_PRIOR``), like the
        speed prior, and lamps on one line (a median row) are then accepted: the prior
        fixes the rotation about their line, the lamps x, y and heading. Without a frame
        prior the pose starts from the lamps' rays met at their heights on that plane
        (``_road_initial``), and RANSAC samples two lamps that way instead of P3P's three
    """

    compensation: bool = True
    velocity: str = "forward_speed"
    yaw_rate: str = "gyro"
    max_rms_px: float = 2.0
    pixel_noise_px: float = 0.3
    ransac: bool = True
    seed: int = 0
    loss: str = "huber"
    f_scale_px: float = 1.0
    inlier_px: float | None = None
    min_inlier_fraction: float = 0.5
    max_ransac_iterations: int = 100
    max_position_std_m: float = 0.5
    speed_std_fraction: float = 0.0
    speed_consider_fraction: float = 0.0
    map_std_m: float = 0.0
    mount_std_deg: float = 0.0
    focal_std_fraction: float = 0.0
    road_prior_std: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        for key, allowed in (("velocity", VELOCITY_MODES), ("yaw_rate", YAW_RATE_MODES), ("loss", LOSSES)):
            if getattr(self, key) not in allowed:
                raise ValueError(f"{key}: must be one of {', '.join(allowed)}, got {getattr(self, key)!r}")
        for key in ("max_rms_px", "pixel_noise_px", "f_scale_px", "max_position_std_m"):
            if not getattr(self, key) > 0:
                raise ValueError(f"{key}: must be > 0, got {getattr(self, key)}")
        if self.inlier_px is not None and not self.inlier_px > 0:
            raise ValueError(f"inlier_px: must be > 0 or None, got {self.inlier_px}")
        if not 0 <= self.min_inlier_fraction <= 1:
            raise ValueError(f"min_inlier_fraction: must be in [0, 1], got {self.min_inlier_fraction}")
        if self.max_ransac_iterations < 1:
            raise ValueError(f"max_ransac_iterations: must be >= 1, got {self.max_ransac_iterations}")
        if self.speed_std_fraction < 0 or self.speed_consider_fraction < 0:
            raise ValueError("speed_std_fraction and speed_consider_fraction: must be >= 0")
        if not (0 <= self.map_std_m < 10):
            raise ValueError(f"map_std_m: must be in [0, 10) m, got {self.map_std_m}")
        if not (0 <= self.mount_std_deg < 10):
            raise ValueError(f"mount_std_deg: must be in [0, 10) deg, got {self.mount_std_deg}")
        if not (0 <= self.focal_std_fraction < 0.5):
            raise ValueError(f"focal_std_fraction: must be in [0, 0.5), got {self.focal_std_fraction}")
        if self.road_prior_std is not None:
            if len(self.road_prior_std) != 3 or not all(0 < float(v) < 10 for v in self.road_prior_std):
                raise ValueError("road_prior_std: must be [z_m, roll_deg, pitch_deg], each in (0, 10), "
                                 f"got {list(self.road_prior_std)}")

    def road_prior_weights(self) -> tuple[float, float, float] | None:
        """The road prior's residual weights (z, roll, pitch) in pixel-noise equivalents:
        pixel_noise_px / std (std in m, rad); None when the prior is off."""
        if self.road_prior_std is None:
            return None
        z, roll, pitch = (float(v) for v in self.road_prior_std)
        return (self.pixel_noise_px / z, self.pixel_noise_px / math.radians(roll),
                self.pixel_noise_px / math.radians(pitch))

    @property
    def tau_px(self) -> float:
        """The inlier threshold [px]."""
        return self.inlier_px if self.inlier_px is not None else max(INLIER_FLOOR_PX, INLIER_SIGMAS * self.pixel_noise_px)


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: exp([phi + d]x) = exp([J d]x) exp([phi]x) to first order,
    J = I + a [phi]x + b [phi]x^2 with a = (1 - cos t) / t^2, b = (t - sin t) / t^3,
    t = |phi| ([phi]x^2 = phi phi' - t^2 I; a, b = 1/2, 0 below t = 1e-8)."""
    x, y, z = phi.tolist()
    t2 = x * x + y * y + z * z
    theta = math.sqrt(t2)
    a, b = (0.5, 0.0) if theta < 1e-8 else ((1 - math.cos(theta)) / t2, (theta - math.sin(theta)) / (t2 * theta))
    c = 1.0 - b * t2
    return np.array([[c + b * x * x, b * x * y - a * z, b * x * z + a * y],
                     [b * x * y + a * z, c + b * y * y, b * y * z - a * x],
                     [b * x * z - a * y, b * y * z + a * x, c + b * z * z]])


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
    w: np.ndarray  # (N,) weight of each observation's residual: pixel_noise_px / its noise_px (1: the solver's noise)

    def subset(self, idx) -> "_Data":
        return _Data(*(getattr(self, k)[idx] for k in self.__dataclass_fields__))


class _Projection(NamedTuple):
    """The rolling-shutter projection of N observations at one parameter vector."""

    R: np.ndarray  # (3, 3) world_from_vehicle rotation at t_s
    speed: float  # [m/s]
    w: float  # yaw rate [rad/s]
    v: np.ndarray  # (3,) world velocity at t_s [m/s]
    a: np.ndarray  # (N,) yaw turned by each observation's time, w dt [rad]
    q: np.ndarray  # (N, 3) shifted lamp minus p, world axes [m]
    pc: np.ndarray  # (N, 3) lamp in its camera's frame [m]
    xy: np.ndarray  # (N, 2) normalised image coordinates pc[:2] / pc[2]
    p: np.ndarray | None = None  # (3,) vehicle position at t_s [m] (the road prior's height residual)


class _Model:
    """Rolling-shutter pixel residuals and their analytic Jacobian.

    Parameter vector x = [p (3) [m], phi (3) [rad], speed [m/s] if estimated,
    yaw rate [rad/s] if estimated]; rotation R = exp([phi]x) R_ref.
    """

    def __init__(self, velocity: str, yaw_rate: str, speed_mps: float, v_world, yaw_rate_rps: float,
                 speed_prior_weight: float = 0.0, road_prior: tuple[float, float, float] | None = None):
        self.velocity, self.yaw_rate = velocity, yaw_rate
        # speed_prior_weight > 0: the speed is an unknown with the speedometer as a prior,
        # residual weight * (speed - speedometer) [px-equivalent]
        self.prior_weight = float(speed_prior_weight) if velocity == "forward_speed" else 0.0
        self.est_speed = velocity == "estimated" or self.prior_weight > 0
        self.est_yaw = yaw_rate == "estimated"
        self.speed = float(speed_mps)
        self.v_world = None if v_world is None else np.asarray(v_world, dtype=float)
        self.omega = float(yaw_rate_rps)
        self.n_params = 6 + self.est_speed + self.est_yaw
        # road_prior: the weights (z, roll, pitch) of the road prior's residuals (RigOptions.
        # road_prior_weights): weight * (z - 0), weight * R[2, 0] (the body's right axis
        # out of the road plane: sin roll), weight * R[2, 1] (its forward axis: sin pitch)
        self.road_prior = None if road_prior is None else np.asarray(road_prior, dtype=float)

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
        """World velocity at t_s [m/s]: given, or ``speed`` along the forward axis of R."""
        if self.velocity == "given":
            return self.v_world
        return speed * R[:, 1]

    def project(self, x, R_ref, d: _Data) -> _Projection:
        """Every observation's lamp through the rolling-shutter model at x (module docstring)."""
        p, R, speed, w = self.unpack(x, R_ref)
        v = self.velocity_of(R, speed)
        a = w * d.dt
        D = d.X - p - compensation.displacement_m(d.dt, v, w)  # (N, 3)
        q = compensation.unrotate_yaw(D, a)  # Rz(-a) D: the shifted lamp minus p (Lemma 1)
        y = q @ R  # R^T q: vehicle frame
        pc = np.einsum("nij,nj->ni", d.R_cv, y - d.t_vc)  # camera frame
        return _Projection(R, speed, w, v, a, q, pc, pc[:, :2] / pc[:, 2:3], p)

    def residuals(self, pr: _Projection, d: _Data) -> np.ndarray:
        """Residuals (2N,) [px] (predicted - observed, each observation's times its weight
        ``d.w``: in units of the solver's pixel noise) of the projection ``pr``; with a
        speed prior one more, weight * (speed - speedometer)."""
        r = ((pinhole(pr.xy, 1.0, d.f, d.c) - d.uv) * d.w[:, None]).ravel()  # xy normalised: z = 1
        if self.prior_weight > 0:
            r = np.append(r, self.prior_weight * (pr.speed - self.speed))
        if self.road_prior is not None:
            r = np.append(r, self.road_prior * np.array([pr.p[2], pr.R[2, 0], pr.R[2, 1]]))
        return r

    def evaluate(self, x, R_ref, d: _Data, jac: bool = False):
        """Residuals (2N,) [px] (predicted - observed) and depths z (N,) [m]; with
        ``jac`` also J (2N, P). With a speed prior, r and J carry one more row."""
        pr = self.project(x, R_ref, d)
        r, z = self.residuals(pr, d), pr.pc[:, 2]
        return (r, z, self.jacobian(x, pr, d)) if jac else (r, z)

    def jacobian(self, x, pr: _Projection, d: _Data) -> np.ndarray:
        """J = d r / d x (2N, P) at x, whose projection is ``pr`` (plus the prior's row)."""
        R, speed, w, v, a, q, pc, xy = pr[:8]
        z = pc[:, 2]
        dt, n = d.dt, len(d.dt)
        J = np.empty((n, 2, self.n_params))
        # G = d pixel / d q = diag(f) / z [I2 | -xy] B, B = R_cv R^T   (N, 2, 3)
        B = d.R_cv @ R.T
        G = (d.f / z[:, None])[:, :, None] * (B[:, :2, :] - xy[:, :, None] * B[:, 2:3, :])
        # H = d pixel / d D = G Rz(-a)
        ca, sa = np.cos(a)[:, None], np.sin(a)[:, None]
        H = np.empty_like(G)
        H[:, :, 0] = G[:, :, 0] * ca - G[:, :, 1] * sa
        H[:, :, 1] = G[:, :, 0] * sa + G[:, :, 1] * ca
        H[:, :, 2] = G[:, :, 2]
        J[:, :, :3] = -H  # D = X - p - dp
        # rotation, R -> exp([e]x) R: y = R^T q moves by R^T [q]x e
        Jrot = G @ _skew_rows(q)
        if self.velocity != "given":
            # v = speed R e_y turns with R: d v / d e = -speed [f]x (f = R e_y); and
            # dp = A v with A = dt I + 1/2 w dt^2 [e_z]x, so d pixel / d v = -H A,
            # row h A = dt h + 1/2 w dt^2 (h x e_z)'
            fwd = R[:, 1]
            half_wdt2 = (0.5 * w * dt**2)[:, None]
            HA = dt[:, None, None] * H
            HA[:, :, 0] += half_wdt2 * H[:, :, 1]
            HA[:, :, 1] -= half_wdt2 * H[:, :, 0]
            Jrot += speed * HA @ geometry.skew(fwd)  # (-H A)(-speed [f]x)
        phi = x[3:6]
        J[:, :, 3:6] = Jrot @ _left_jacobian(phi) if phi.any() else Jrot  # J_l(0) = I
        k = 6
        if self.est_speed:
            J[:, :, k] = -HA @ fwd  # d pixel / d speed = -H A f
            k += 1
        if self.est_yaw:
            # dq/dw = -dt (e_z x q) - Rz(-a) 1/2 dt^2 (e_z x v), so
            # d pixel / d w = -dt G (e_z x q) - 1/2 dt^2 H (e_z x v)
            zxq = G[:, :, 1] * q[:, None, 0] - G[:, :, 0] * q[:, None, 1]  # G (e_z x q)
            hzv = H[:, :, 1] * v[0] - H[:, :, 0] * v[1]  # H (e_z x v)
            J[:, :, k] = -dt[:, None] * zxq - (0.5 * dt**2)[:, None] * hzv
        J = (J * d.w[:, None, None]).reshape(2 * n, -1)
        if self.prior_weight > 0:
            prior_row = np.zeros((1, J.shape[1]))
            prior_row[0, 6] = self.prior_weight
            J = np.vstack([J, prior_row])
        if self.road_prior is not None:
            # R -> exp([J_l(phi) dphi]x) R moves column k by e x R[:, k]: its z by
            # e . (R[:, k] x e_z) = e . (R[1, k], -R[0, k], 0)
            rows = np.zeros((3, J.shape[1]))
            rows[0, 2] = 1.0
            for i, k in ((1, 0), (2, 1)):
                g = np.array([R[1, k], -R[0, k], 0.0])
                rows[i, 3:6] = g @ _left_jacobian(phi) if phi.any() else g
            J = np.vstack([J, self.road_prior[:, None] * rows])
        return J


class _Evaluations:
    """r(x) and J(x) on one set of observations for a least-squares run, each computed
    once for the last x asked (MINPACK asks for r at every trial step, for J only at
    the accepted ones)."""

    def __init__(self, model: _Model, R_ref: np.ndarray, d: _Data):
        self.model, self.R_ref, self.d = model, R_ref, d
        self.key = None

    def projection(self, x: np.ndarray) -> _Projection:
        key = x.tobytes()
        if key != self.key:
            self.key, self.pr, self.J = key, self.model.project(x, self.R_ref, self.d), None
            self.r = self.model.residuals(self.pr, self.d)
        return self.pr

    def fun(self, x: np.ndarray) -> np.ndarray:
        self.projection(x)
        return self.r

    def jac(self, x: np.ndarray) -> np.ndarray:
        self.projection(x)
        if self.J is None:
            self.J = self.model.jacobian(x, self.pr, self.d)
        return self.J


def _gather(frame: ObservationFrame, rig: Rig, lamps: LampMap, compensate: bool, pixel_noise_px: float = 1.0):
    """Observations of the frame whose camera is in the rig and whose lamp is in the map,
    each weighted by ``pixel_noise_px`` over its own ``Detection.noise_px``."""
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
    ra = rig.arrays
    dt = compensation.row_times_s([det.row for det in keep], ra.row_time_s[cam]) if compensate else np.zeros(n)
    X = lamps.position_of(ids) if n else np.zeros((0, 3))
    w = np.array([1.0 if det.noise_px is None else pixel_noise_px / det.noise_px for det in keep], dtype=float)
    return _Data(cam, ids, X, uv, dt, ra.R_cv[cam], ra.t_vc[cam], ra.f[cam], ra.c[cam], w), ""


def _vehicle_from_camera_pose(R_cw: np.ndarray, t_cw: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) of world_from_vehicle from a camera_from_world pose and the mounting:
    R = R_wc R_cv, p = R_wc (t_cv - t_cw) with R_wc = R_cw' and t_cv = -R_cv t_vc."""
    V = camera.vehicle_from_camera
    R_cv = V[:3, :3].T
    return R_cw.T @ R_cv, -R_cw.T @ (R_cv @ V[:3, 3] + t_cw)


def _shifted_points(d: _Data, model: _Model, R: np.ndarray, p: np.ndarray, speed: float, omega: float):
    """Lemma 1 with rotation (``compensation.shift_lamps``): lamp positions as a camera
    at the t_s pose (R, p) would see them."""
    return compensation.shift_lamps(d.X, d.dt, model.velocity_of(R, speed), omega, anchor_m=p)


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


def _road_initial(d: _Data, speed: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The pose on the road plane (vehicle origin at z = 0, no roll or pitch) that puts
    the observations' lamps where the map has them: each observation's ray met at its
    lamp's height gives the lamp in the vehicle frame (moved on by ``speed`` over the
    row time, the car's forward motion), and a 2D rigid fit (Kabsch; Arun et al. 1987) of
    those points, one per lamp, to the map gives x, y and heading. Needs two lamps
    ``ROAD_MIN_BASELINE_M`` apart; None otherwise (or a ray that does not rise to its lamp)."""
    rays = np.concatenate([(d.uv - d.c) / d.f, np.ones((len(d.dt), 1))], axis=1)
    rays = np.einsum("nji,nj->ni", d.R_cv, rays)  # vehicle frame: R_cv' ray
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (d.X[:, 2] - d.t_vc[:, 2]) / rays[:, 2]
    ok = np.isfinite(s) & (s > 0)
    if not ok.any():
        return None
    P = d.t_vc[ok, :2] + s[ok, None] * rays[ok, :2]
    P[:, 1] += speed * d.dt[ok]
    ids, inv = np.unique(d.lamp_ids[ok], return_inverse=True)
    if len(ids) < 2:
        return None
    counts = np.bincount(inv).astype(float)[:, None]
    P = np.stack([np.bincount(inv, P[:, k]) for k in range(2)], axis=1) / counts
    X = np.stack([np.bincount(inv, d.X[ok, k]) for k in range(2)], axis=1) / counts
    if np.ptp(X, axis=0).max() < ROAD_MIN_BASELINE_M:
        return None
    pc, xc = P.mean(axis=0), X.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - pc).T @ (X - xc))  # X = Rz P + t
    Rz = Vt.T @ np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    t = xc - Rz @ pc
    R = geometry.rotation_z(math.atan2(Rz[1, 0], Rz[0, 0]))
    return R, np.array([t[0], t[1], 0.0])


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
        if model.velocity == "given" or speed != 0.0 or omega != 0.0:
            again = _p3p(_shifted_points(sample, model, R, p, speed, omega), sample.uv, camera)
            if again:  # the shift moves the pose by < 1 m: keep the branch nearest to the first
                out.append(min(again, key=lambda h: np.linalg.norm(h[1] - p) + np.linalg.norm(h[0] - R)))
        else:
            out.append((R, p))
    return out


def _msac(r: np.ndarray, z: np.ndarray, tau: float, map_px_m: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Per-observation residual norms e (N,) [px] from residuals r (2N,) and depths z
    (N,) (inf behind a camera), and the MSAC cost sum min(e, tau)^2 [px^2].

    map_px_m : (N,) with a lamp map's survey error: MAP_SIGMAS x focal length x the map's
    std [px m]; a lamp's error then moves its pixel by up to map_px_m / z, and each norm
    is scaled by tau / hypot(tau, map_px_m / z), so the gates, the thresholds of pixel
    noise, widen by what the map allows at each lamp's depth (None: the map is exact)."""
    n = len(z)
    e = np.hypot(r[0 : 2 * n : 2], r[1 : 2 * n : 2])
    e[~(z > 0)] = np.inf
    if map_px_m is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            e = e * (tau / np.hypot(tau, map_px_m / np.where(z > 0, z, np.inf)))
    return e, float(np.sum(np.minimum(e, tau) ** 2))


@dataclass(frozen=True)
class _LsqResult:
    """One least-squares run: its solution x (relative to the hypothesis it started
    from), the projection and residuals there (pr, fun), whether it converged and why
    it stopped, the observations it was solved on (idx) and whether the loss was plain."""

    x: np.ndarray
    pr: _Projection
    fun: np.ndarray
    converged: bool
    message: str
    idx: np.ndarray
    plain: bool


@dataclass
class _Hypothesis:
    """A pose hypothesis of the frame: world_from_vehicle (R, p) at t_s, the speed and
    yaw rate it assumes, the observations it explains (inliers, bool (N,), or None before
    scoring) and the least-squares result that produced it on exactly those inliers
    (None for a hypothesis not yet refined on its inlier set)."""

    R: np.ndarray
    p: np.ndarray
    speed_mps: float
    yaw_rate_rps: float
    inliers: np.ndarray | None = None
    result: _LsqResult | None = None


class _RigProblem:
    """One frame's rig solve, in named stages (see ``solve_rig``)."""

    def __init__(self, d: _Data, model: _Model, rig: Rig, options: RigOptions, speed: float, omega: float):
        self.d, self.model, self.rig, self.o = d, model, rig, options
        self.speed, self.omega = speed, omega  # the sensors' motion (where RANSAC starts)
        self.n_obs = len(d.dt)
        self.n_min = 4 + (model.n_params - 6)  # 2N residuals > P unknowns, plus redundancy
        self.tau = options.tau_px
        self.tau_h = HYPOTHESIS_SCALE * self.tau + HYPOTHESIS_SLACK_PX
        self.grow_px = GROW_SCALE * self.tau
        # a surveyed map (map_std_m > 0): the pixel error each lamp's survey error allows
        # at 1 m depth, for the inlier gates (_msac) and the RMS gate (covariance)
        # (times each observation's weight: its residuals are in units of the solver's noise)
        self.map_px_m = (MAP_SIGMAS * d.f.max(axis=1) * options.map_std_m * d.w) if options.map_std_m > 0 else None

    # --- building blocks ---------------------------------------------------------------
    def observations(self, idx: np.ndarray) -> _Data:
        """The observations ``idx`` (sorted, distinct indices), not copied when that is all."""
        return self.d if len(idx) == self.n_obs else self.d.subset(idx)

    def refine(self, h: _Hypothesis, idx, max_nfev: int = REFINE_NFEV, robust: bool = True) -> _Hypothesis:
        """Least squares on the observations ``idx``, from ``h``: plain first (MINPACK's
        Levenberg-Marquardt, fast from afar), then the robust loss (scipy's TRF crawls in
        its linear region when started far away, so it only polishes).

        Runs that would not move the answer are skipped: the plain one when ``h`` is
        already a converged plain solve on ``idx`` (it would stop where it starts), the
        robust one when the loss is Huber and every residual of the plain solution lies
        in its quadratic zone (|r| <= ``f_scale_px``: there the two problems are the
        same, so the plain minimum is the robust one)."""
        idx = np.asarray(idx)
        ev = _Evaluations(self.model, h.R, self.observations(idx))
        x0 = self.model.pack(h.p, h.speed_mps, h.yaw_rate_rps)
        res = h.result
        if res is None or not (res.plain and res.converged and np.array_equal(res.idx, idx)):
            # MINPACK's lmder, as least_squares(method="lm") calls it, without its wrapper
            x, _, _, message, status = leastsq(ev.fun, x0, Dfun=ev.jac, full_output=True, ftol=1e-10, xtol=1e-10,
                                               gtol=1e-8, maxfev=max_nfev)
            res = _LsqResult(x, ev.projection(x), ev.fun(x), status in (1, 2, 3, 4), message, idx, plain=True)
        else:
            res = dataclasses.replace(res, x=x0)
        o = self.o
        quadratic = o.loss == "huber" and res.converged and bool(np.all(np.abs(res.fun) <= o.f_scale_px))
        # a surveyed map (map_std_m > 0): plain least squares. The inliers were judged
        # against each lamp's pixel noise plus its survey error's (the gates); a loss at
        # f_scale_px, a pixel-noise scale, would take honest lamps 3-10 px off for
        # outliers, and the fix would not move by its lamps' A_L (Fix.map_sensitivity) as
        # its covariance and the tracker's lamp states assume
        if robust and o.loss != "linear" and not quadratic and not o.map_std_m > 0:
            out = least_squares(ev.fun, res.x, jac=ev.jac, loss=o.loss, f_scale=o.f_scale_px, method="trf",
                                x_scale="jac", max_nfev=max_nfev, ftol=1e-6, xtol=1e-9, gtol=1e-8)
            res = _LsqResult(out.x, ev.projection(out.x), ev.fun(out.x), out.status > 0, out.message, idx, plain=False)
        p, R, speed, omega = self.model.unpack(res.x, h.R)
        return _Hypothesis(R, p, speed, omega, h.inliers, res)

    def score(self, h: _Hypothesis, tau: float) -> tuple[np.ndarray, float]:
        """Per-observation residual norms [px] of ``h`` (inf behind a camera) and its MSAC
        cost; from its least-squares result when that was solved on every observation."""
        res = h.result
        if res is not None and len(res.idx) == self.n_obs:
            return _msac(res.fun, res.pr.pc[:, 2], tau, self.map_px_m)
        return _msac(*self.model.evaluate(self.model.pack(h.p, h.speed_mps, h.yaw_rate_rps), h.R, self.d), tau,
                     self.map_px_m)

    # --- stages ------------------------------------------------------------------------
    def initialise(self, frame: ObservationFrame) -> _Hypothesis | None:
        """The frame's prior (position + heading), else PnP on the best camera (lamps
        shifted by Lemma 1 along the heading prior, if any); None if neither."""
        road = None
        if frame.position_prior_m is not None and frame.heading_rad is not None:
            R, p = geometry.rotation_z(float(frame.heading_rad)), np.asarray(frame.position_prior_m, float)
        elif self.o.road_prior_std is not None and (road := _road_initial(self.d, self.speed)) is not None:
            R, p = road
        else:
            Xs = self.d.X
            if frame.heading_rad is not None:
                Xs = _shifted_points(self.d, self.model, geometry.rotation_z(frame.heading_rad), np.zeros(3), self.speed, 0.0)
            init = _pnp_initial(self.d, self.rig, Xs)
            if init is None:
                return None
            R, p = init
        if not np.all(np.isfinite(p)):
            return None
        return _Hypothesis(R, p, self.speed, self.omega)

    def first_solve(self, h0: _Hypothesis) -> _Hypothesis:
        """Plain least squares on everything: if every ID agrees this is the answer
        (refined with the robust loss, ``result`` set); else the inliers it explains
        (``result`` None, to be settled by ``select`` / ``polish``)."""
        everything = np.arange(self.n_obs)
        h = self.refine(h0, everything, max_nfev=FIRST_SOLVE_NFEV, robust=False)
        e, _ = self.score(h, self.tau)
        if (e < self.tau).all():
            h = self.refine(h, everything)
            h.inliers = np.ones(self.n_obs, dtype=bool)
            return h
        h.inliers, h.result = e < self.tau, None
        return h

    def select(self) -> _Hypothesis | SolveFailure:
        """RANSAC: P3P on three lamps of one camera (Lemma 1-aware; with the road prior the
        road-plane fit of two lamps of any cameras, ``_road_initial``), MSAC-scored with the
        full rolling-shutter model on every camera, adaptive stop. Returns the best
        hypothesis with its inliers at ``tau_h`` (not refined), or a failure."""
        d, o = self.d, self.o
        rng = np.random.default_rng(o.seed)
        per_cam = [np.flatnonzero(d.cam == k) for k in range(len(self.rig))]
        road = o.road_prior_std is not None
        m = 2 if road else 3
        # the road prior leaves x, y, heading: two lamps of any cameras are a sample
        usable = [np.arange(self.n_obs)] if road else [s for s in per_cam if len(np.unique(d.lamp_ids[s])) >= 3]
        if not usable:
            return SolveFailure("", "too_few_lamps", "no camera sees 3 distinct lamps for a RANSAC hypothesis")
        weights = np.array([len(s) for s in usable], dtype=float)
        weights /= weights.sum()
        best, best_cost = None, np.inf
        n_needed, it = o.max_ransac_iterations, 0
        while it < min(n_needed, o.max_ransac_iterations):
            it += 1
            sel = usable[rng.choice(len(usable), p=weights)]
            pick = rng.choice(sel, size=m, replace=False)
            if len(set(d.lamp_ids[pick].tolist())) < m:
                continue
            if road:
                pose = _road_initial(d.subset(np.sort(pick)), self.speed)
                hypotheses = [] if pose is None else [pose]
            else:
                (a0, a1, a2), (b0, b1, b2) = (d.X[pick[1:]] - d.X[pick[0]]).tolist()
                if math.hypot(a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0) < P3P_MIN_AREA_M2:  # |a x b|
                    continue
                camera = self.rig.cameras[int(d.cam[pick[0]])]
                hypotheses = _p3p_hypotheses(d.subset(pick), camera, self.model, self.speed, self.omega)
            for R, p in hypotheses:
                h = _Hypothesis(R, p, self.speed, self.omega)
                e, cost = self.score(h, self.tau_h)
                if cost < best_cost:
                    best, best_cost = h, cost
                    h.inliers = e < self.tau_h
                    w = h.inliers.mean()  # adaptive stop
                    n_needed = 1 if w >= 1 else int(np.ceil(
                        np.log(1 - RANSAC_CONFIDENCE) / np.log(min(1 - 1e-9, 1 - max(w, RANSAC_MIN_INLIER_RATIO) ** m))))
        if best is None:
            return SolveFailure("", "no_consensus", f"no RANSAC hypothesis in {it} samples")
        return best

    def polish(self, h: _Hypothesis) -> _Hypothesis | None:
        """Refine on the inliers and re-select them until the set is stable (LO step);
        then try to win back observations just outside the threshold (``GROW_SCALE``);
        finally the robust loss on the final set. None if too few inliers remain."""
        inl, grown = h.inliers, False
        for _ in range(LO_ROUNDS):  # plain least squares while the set changes
            if inl.sum() < self.n_min:
                return None
            h = self.refine(h, np.flatnonzero(inl), robust=False)
            e, _ = self.score(h, self.tau)
            if np.array_equal(e < self.tau, inl):
                near = (e < self.grow_px) & ~inl
                if grown or not near.any():
                    break
                grown = True
                trial = self.refine(h, np.flatnonzero(inl | near))
                e2, _ = self.score(trial, self.tau)
                if (e2 < self.tau).sum() <= inl.sum():
                    break
                h, e = trial, e2
            inl = e < self.tau
        if inl.sum() >= self.n_min and self.o.loss != "linear":
            h = self.refine(h, np.flatnonzero(inl))
        h.inliers = inl
        return h

    def _calibration_consider(self, pr: _Projection, sub: _Data, J: np.ndarray, inv: np.ndarray) -> np.ndarray:
        """The covariance the cameras' calibration errors add: for each camera, each axis
        of its mounting rotation (std ``mount_std_deg``) and its focal scale (std
        ``focal_std_fraction``) moves its pixels by J_c and the solution by
        (J'J)^-1 J' J_c. A rotation e of the camera (camera_from_vehicle -> exp([e]x)
        camera_from_vehicle) moves pc by e x pc, the pixel by -J_pc [pc]x e with
        J_pc = diag(f) / z [I2 | -xy]; a focal scale s moves the pixel by s f xy."""
        o = self.o
        n = len(sub.dt)
        cols, stds = [], []
        if o.mount_std_deg > 0:
            J_pc = np.zeros((n, 2, 3))
            J_pc[:, 0, 0], J_pc[:, 1, 1] = sub.f[:, 0] / pr.pc[:, 2], sub.f[:, 1] / pr.pc[:, 2]
            J_pc[:, :, 2] = -sub.f * pr.xy / pr.pc[:, 2:3]
            cols.append(-J_pc @ _skew_rows(pr.pc))
            stds += [math.radians(o.mount_std_deg)] * 3
        if o.focal_std_fraction > 0:
            cols.append((sub.f * pr.xy)[:, :, None])
            stds.append(o.focal_std_fraction)
        E = np.concatenate(cols, axis=2) * sub.w[:, None, None]  # (N, 2, k): d weighted pixel / d calibration error
        Jn = J.reshape(n, 2, -1)
        out = np.zeros((J.shape[1], J.shape[1]))
        for c in np.unique(sub.cam):
            m = sub.cam == c
            A = inv @ np.einsum("nip,nik->pk", Jn[m], E[m])  # (J'J)^-1 J' J_c
            out += (A * np.square(stds)) @ A.T
        return out

    def covariance(self, h: _Hypothesis, name: str) -> Fix | SolveFailure:
        """The fix at ``h`` on its inliers: RMS gate, sigma^2 (J'J)^-1 (plus the
        speedometer's "consider" term), position-std gate."""
        o, model = self.o, self.model
        lamps_in = np.unique(self.d.lamp_ids[h.inliers])
        n_in = int(h.inliers.sum())
        if n_in < max(self.n_min, int(np.ceil(o.min_inlier_fraction * self.n_obs))) or len(lamps_in) < 3:
            return SolveFailure(name, "no_consensus", f"only {n_in} of {self.n_obs} observations ({len(lamps_in)} lamps) "
                                                      f"agree within {self.tau:.2g} px")
        if n_in < self.n_obs and len(lamps_in) < MIN_LAMPS_AFTER_REJECTION:
            return SolveFailure(name, "no_consensus", f"{self.n_obs - n_in} observations rejected and only "
                                                      f"{len(lamps_in)} lamps agree: not enough to tell which are wrong")
        if not h.result.converged or not np.all(np.isfinite(h.result.x)):
            return SolveFailure(name, "no_convergence", f"least squares stopped: {h.result.message}")
        idx = np.flatnonzero(h.inliers)
        sub = self.observations(idx)
        # the sensitivity to the compensation speed it was given (below) needs d r / d speed:
        # the same residuals with the speed as one more unknown (column 6)
        with_ds = model.velocity == "forward_speed" and not model.est_speed and o.compensation
        at = _Model("estimated", model.yaw_rate, h.speed_mps, None, h.yaw_rate_rps,
                    road_prior=model.road_prior) if with_ds else model
        x = at.pack(h.p, h.speed_mps, h.yaw_rate_rps)  # phi = 0: J is w.r.t. the left perturbation
        # the pose h was solved at, projected by its least squares (if on these observations)
        pr = h.result.pr if np.array_equal(h.result.idx, idx) else at.project(x, h.R, sub)
        r, z, J = at.residuals(pr, sub), pr.pc[:, 2], at.jacobian(x, pr, sub)
        if with_ds:
            Js, J = J[:, 6], np.delete(J, 6, axis=1)
        r_px, over = r[: 2 * len(z)], f"{len(idx)} observations"
        if o.map_std_m > 0:  # the gate on each residual scaled to pixel noise from its noise plus the map's there
            sigma = np.hypot(o.pixel_noise_px, sub.w * o.map_std_m * sub.f.max(axis=1) / np.where(z > 0, z, np.inf))
            r_px, over = r_px * np.repeat(o.pixel_noise_px / sigma, 2), over + " (scaled for the map's survey error)"
        rms = reprojection.gate(name, reprojection.Reprojection(z, r_px), o.max_rms_px, over)
        if isinstance(rms, SolveFailure):
            return rms
        weighted = bool(np.any(sub.w != 1.0))
        if o.map_std_m > 0 or weighted:  # the fix reports the residuals as they are [px]
            raw = r[: 2 * len(z)] / np.repeat(sub.w, 2) if weighted else r[: 2 * len(z)]
            rms = math.sqrt(float(raw @ raw) / len(z))
        JtJ = J.T @ J
        try:
            cov = o.pixel_noise_px**2 * np.linalg.inv(JtJ)  # sigma^2 (J'J)^-1
        except np.linalg.LinAlgError:
            return SolveFailure(name, "degenerate", "the lamps seen do not determine the pose (singular normal matrix)")
        s = np.linalg.svd(JtJ, compute_uv=False)
        if not s[0] <= MAX_CONDITION * s[-1] or not np.all(np.isfinite(cov)):  # condition number s1 / sP
            return SolveFailure(name, "degenerate", "the lamps seen do not determine the pose (ill-conditioned)")
        inv = cov / o.pixel_noise_px**2  # (J'J)^-1
        map_sensitivity = None
        if o.map_std_m > 0:
            # each lamp's survey error e (std map_std_m per axis, the same in every camera
            # that sees it) moves the pixels by d pixel/d X = -d pixel/d p = -J_p on its
            # rows, and the solution by dx/dX = (J'J)^-1 J_L' J_L,p: "consider" covariance
            # cov += map_std^2 sum_L A_L A_L',  A_L = (J'J)^-1 J_L' J_L,p
            _, lamp_of_row = np.unique(np.repeat(sub.lamp_ids, 2), return_inverse=True)
            Jr = J[: 2 * len(z)]
            JtJp = np.zeros((lamp_of_row.max() + 1, J.shape[1], 3))
            np.add.at(JtJp, lamp_of_row, Jr[:, :, None] * Jr[:, None, :3])  # J_L' J_L,p per lamp
            A = inv @ JtJp
            cov = cov + o.map_std_m**2 * np.einsum("lij,lkj->ik", A, A)
            # per lamp (Fix.map_sensitivity): a tracker that keeps each lamp's error from
            # frame to frame takes this term back out and models it
            map_sensitivity = {int(i): np.asarray(a[:6], dtype=float) for i, a in zip(np.unique(sub.lamp_ids), A)}
        if o.mount_std_deg > 0 or o.focal_std_fraction > 0:
            cov = cov + self._calibration_consider(pr, sub, J[: 2 * len(z)], inv)
        dx_ds, consider_std = None, 0.0
        if with_ds:
            # the solution's sensitivity to the compensation speed it was given,
            # dx/ds = -(J'J)^-1 J' J_s (Fix.speed_sensitivity: a tracker models it)
            dx_ds = -np.linalg.solve(JtJ, J.T @ Js)
            if o.speed_consider_fraction > 0:
                # "consider" covariance: the speed's own error (std = fraction x reading)
                consider_std = o.speed_consider_fraction * abs(h.speed_mps)
                cov = cov + consider_std**2 * (dx_ds[:, None] * dx_ds)
        pos_std = np.sqrt(np.clip(np.diag(cov)[:3], 0, None))
        if pos_std.max() > o.max_position_std_m:
            return SolveFailure(name, "degenerate", f"position std {pos_std.max():.3g} m > {o.max_position_std_m:g} m: "
                                                    "geometry too weak")
        v_used = model.velocity_of(h.R, h.speed_mps) if o.compensation else None
        return reprojection.pose_fix(
            name, h.R, h.p, rms, v_used, lamps_in, len(idx),
            covariance=cov[:6, :6],
            yaw_rate_rps=float(h.yaw_rate_rps) if o.compensation else None,
            n_rejected=self.n_obs - len(idx),
            speed_mps=float(h.speed_mps) if dx_ds is not None else None,
            speed_sensitivity=None if dx_ds is None else np.asarray(dx_ds[:6], dtype=float),
            speed_consider_std_mps=consider_std,
            map_sensitivity=map_sensitivity,
            map_consider_std_m=o.map_std_m if map_sensitivity is not None else 0.0,
        )


def _motion(frame: ObservationFrame, o: RigOptions) -> tuple[_Model, float, float] | str:
    """The motion during readout from the frame's sensors: (model, speed [m/s], yaw rate
    [rad/s]) to start from, or the reason it cannot be had (a ``no_prior`` failure)."""
    velocity, yaw_rate = o.velocity, o.yaw_rate
    speed, v_world, omega = 0.0, None, 0.0
    if not o.compensation:
        velocity, yaw_rate = "forward_speed", "none"  # dt = 0: motion does not enter
    elif velocity == "forward_speed":
        if frame.speed_mps is None or not np.isfinite(frame.speed_mps):
            return "velocity='forward_speed' but the frame has no speed_mps (speedometer) reading"
        speed = float(frame.speed_mps)
    elif velocity == "given":
        if frame.velocity_mps is None:
            return "velocity='given' but the frame has no velocity_mps"
        v_world = np.asarray(frame.velocity_mps, dtype=float)
    elif frame.velocity_mps is not None:  # estimated: start from a prior velocity, never the speedometer
        speed = float(np.linalg.norm(frame.velocity_mps))
    if o.compensation and yaw_rate == "gyro" and frame.yaw_rate_rps is not None:
        omega = float(frame.yaw_rate_rps)
    weight = 0.0
    if velocity == "forward_speed" and o.speed_std_fraction > 0 and speed > 0:
        weight = o.pixel_noise_px / (o.speed_std_fraction * speed)  # prior residual in px-equivalents
    return _Model(velocity, yaw_rate, speed, v_world, omega, weight, o.road_prior_weights()), speed, omega


def solve_rig(frame: ObservationFrame, rig: Rig, lamps: LampMap, options: RigOptions = RigOptions(),
              name: str = "rig") -> Fix | SolveFailure:
    """Vehicle pose at ``frame.t_s`` from lamps seen by the rig.

    frame : the observations, sensors (speedometer, gyro) and priors of one frame
    rig : calibrated cameras (intrinsics, ``vehicle_from_camera``)
    lamps : the lamp map; detections of lamps not in it are skipped (a real map can
        miss a lamp), detections of cameras not in the rig are an ``unsupported`` failure
    options : ``RigOptions``; name : the solver name the result carries

    Stages: gather -> motion -> checks -> ``initialise`` -> ``first_solve`` ->
    (``select`` by RANSAC ->) ``polish`` -> ``covariance``.

    Returns a ``Fix`` (reprojection RMS = sqrt(mean |r_i|^2) over the inliers, r_i the
    pixel residual vector of observation i; ``n_observations`` = inlier observations,
    ``lamps_used`` = their lamp ids; ``velocity_mps`` the world velocity at ``t_s`` used
    or estimated, None without compensation) or a ``SolveFailure`` with kind
    too_few_lamps, no_prior, unsupported, no_consensus, no_convergence, high_residual
    or degenerate.
    """
    o = options

    def fail(kind, reason):
        return SolveFailure(name, kind, reason)

    d, why = _gather(frame, rig, lamps, o.compensation, o.pixel_noise_px)
    if d is None:
        return fail("unsupported", why)
    motion = _motion(frame, o)
    if isinstance(motion, str):
        return fail("no_prior", motion)
    model, speed, omega = motion
    problem = _RigProblem(d, model, rig, o, speed, omega)

    first = np.unique(d.lamp_ids, return_index=True)[1]  # one observation of each lamp
    n_obs, n_lamps = problem.n_obs, len(first)
    if n_lamps < 3 or n_obs < problem.n_min:
        return fail("too_few_lamps", f"{n_obs} observations of {n_lamps} known lamps (need >= {problem.n_min} of >= 3)")
    uniq = d.X[first]
    sv = np.linalg.svd(uniq - uniq.mean(axis=0), compute_uv=False)
    if sv[1] < COLLINEAR_TOL * sv[0] and o.road_prior_std is None:  # the road prior fixes the rotation about the line
        return fail("degenerate", f"the {n_lamps} lamps seen are collinear: the rotation about their line is not determined "
                                  "(one row of lamps: [positioning.rig] road_prior_std, the car's height, roll and pitch on the road, "
                                  "determines it)")

    h0 = problem.initialise(frame)
    if h0 is None and not o.ransac:
        return fail("too_few_lamps", "no finite pose prior, no camera sees 4 lamps for the PnP initialiser, and RANSAC is off")
    best = None if h0 is None else problem.first_solve(h0)
    if best is not None and best.result is None and not o.ransac:
        best = problem.polish(best)
    elif o.ransac and (best is None or best.result is None):
        hyp = problem.select()
        if isinstance(hyp, SolveFailure):
            return fail(hyp.kind, hyp.reason)
        if best is not None and best.inliers.sum() > hyp.inliers.sum():
            # the first solve explains more than any sample: polish it at the sensors' motion
            hyp = _Hypothesis(best.R, best.p, speed, omega, best.inliers)
        best = problem.polish(hyp)
    if best is None or best.result is None:
        return fail("no_consensus", "no pose hypothesis explains enough observations")
    return problem.covariance(best, name)
