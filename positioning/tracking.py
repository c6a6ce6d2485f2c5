"""Kalman tracking of the vehicle: the paper's future work (§6), on filterpy's EKF.

The paper's fixes are frame-by-frame; its conclusion expects the vertical errors (15 cm
mean, 150 cm max) to improve "when filters such as Kalman filters, which can fine-tune
the positioning result by using knowledge on the physical model of the vehicle
movement, are applied". This module is that filter.

Model: an extended Kalman filter with a constant-turn-rate-and-velocity (CTRV) motion
model on a flat road (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, 2001, §11.7 "coordinated turn", p. 467), and a speedometer
whose scale is off by a per-run bias (paper, before Fig. 11: "the error of a typical
speedometer in a car is 10%"). State ``x`` (7,):

    x = [X, Y, Z, v, psi, omega, b]
        X, Y, Z : vehicle-frame origin in the world [m] (DESIGN.md frames)
        v       : speed along the heading [m/s]
        psi     : heading [rad], 0 = along +Y, counter-clockwise seen from above
        omega   : yaw rate d psi / dt [rad/s]
        b       : speedometer scale bias [-]: the speedometer reads v (1 + b)

Process noise ``Q``: continuous white inputs (Bar-Shalom et al. 2001, §6.2.2, p. 269-270,
"continuous white noise acceleration") carried through the CTRV dynamics and integrated
over each step (``Tracker._Q``), so one tuning holds at 5 Hz and at 30 Hz: longitudinal
acceleration into v, yaw acceleration into omega, side slip (``lateral_std_mps``) and
vertical velocity as random walks of the position, a tiny random walk of ``b`` (numerical
health). Each std is that of the change over 1 s (PSD q = std^2 x 1 s).

Lamp-bias states (a surveyed map, ``map_errors``): x may carry 3 more per lamp in view
after the 7 above (``Tracker.lamps``), static (F = I, no process noise); ``TrackState``
holds the vehicle's 7.

Measurements ``z`` with their ``H`` and ``R``:
    fix (rig solver): [X, Y, Z, psi]; R from ``Fix.covariance`` (position block and the z
        component of the rotation vector, which is the heading for a level vehicle), or
        ``TrackerParams`` defaults when the solver gives none. A fix solved with a
        compensation speed s_f moves with it (``Fix.speed_sensitivity`` g): h(x) = pose +
        g (s_f - v), H = [pose | -g on v] (``_fix_model``); the solver's speed "consider"
        term is taken back out of R, since the speed is now in the state. A frame stamp
        off by N(0, sigma_t^2) (``SensorSpecs.timestamp_std_s``, the clock's spec) adds
        sigma_t^2 d d' to R, d = (v_x, v_y, 0, omega) (``_timestamp_R``). Gated on the
        3-dof Mahalanobis distance of the position innovation: d^2 = y' S^-1 y >
        ``gate_chi2`` (16.27 = chi^2 3 dof, p = 0.999) rejects the fix; d^2 is the NIS.
    speedometer: s = v (1 + b), nonlinear (H = [.., 1 + b, .., v]); std
        ``SensorSpecs.speedometer_noise_fraction`` x s.
    gyro: omega, linear; std ``SensorSpecs.gyro_noise_rps``. (A per-run gyro bias is not modelled:
        the heading fixes absorb it.)

Limits (what the filter does not model; measurements and the history of each choice:
docs/reliability.md, "The Kalman stage"):
- Braking harder than ``accel_std_mps2`` allows: the speedometer's NIS switches
  the level to ``manoeuvre_accel_std_mps2`` while it disagrees, or while the slope of its
  last 0.5 s of readings shows an acceleration (``Tracker.manoeuvring``,
  ``MANOEUVRE_SLOPE_S``: the NIS alone switched the level off mid-braking once the model
  followed); the switch lags, so a fix can arrive that the cruise level gates. Such a fix is tried
  again from the step's start at the manoeuvre level (``Tracker.step``: a two-model test,
  the IMM's choice made hard); taken there, it switches the level on
  (``MANOEUVRE_NIS_SET``). Measured: braking at 3 m/s^2 during a lane change on the
  default drive, seeds 1-3, re-initialised 3 / 0 / 0 times before and never after,
  Kalman max 1.36 / 1.27 / 1.00 x its fixes' (27 / 9.5 / 9.8 cm before); the two-way
  street's gentle braking in traffic (0.4 m/s^2) had drifted the filter 10 cm along the
  road and re-initialised it (Kalman p95 4.99 against its fixes' 2.54 cm): 1.43 cm now.
- Manoeuvres beyond both levels still gate fixes in a row and re-initialise the filter.
- A lamp map or a rig calibration that is off: tell the rig solver its std
  (``[positioning.rig] map_std_m``, ``mount_std_deg``, ``focal_std_fraction``), else the
  fixes' covariance holds pixel noise alone and the filter runs off. A lamp's map error
  persists over the frames it is seen: with ``map_errors = "lamp_states"`` (default) each
  lamp a fix used (``Fix.map_sensitivity``, A_L) is 3 states e_L of the filter from its
  first fix (prior N(0, std^2 I), independent) until ``LAMP_KEEP_S`` after its last, then
  marginalised out; the fix is z = pose + g (s_f - v) + sum_L A_L e_L + n with R without
  the solver's map consider term. ``"consider"`` holds e_L at its prior (Schmidt-Kalman:
  zero gain rows, Joseph form); ``"white"`` leaves the term in R (the filter before:
  overconfident, NEES 10-19 on the rendered 3 cm drives). The calibration errors are
  still taken as fresh every frame.
- Frame stamps: a fix is of the instant its rows were read; a stamp off by e files it
  -v e along the road. Give the clock's spec (``SensorSpecs.timestamp_std_s``) and it is
  in R (``_timestamp_R``); the filter is then scored at the stamp, the only time the
  car knows.

The tracker sees only what the car has (fixes, speedometer, gyro, time); truth reaches
it never. ``nees`` is for the caller that has truth (the drive loop's metrics).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from positioning import geometry
from positioning.records import Fix

# State indices
IX, IY, IZ, IV, IPSI, IW, IB = range(7)
DIM_X = 7
_POS = slice(IX, IZ + 1)


# Floors on the sensor specs the filter uses: a zero-noise measurement (an exact
# simulated sensor) would make the innovation covariance singular.
SPEED_NOISE_FLOOR = 1e-4  # speedometer noise, fraction of the reading [-]
GYRO_NOISE_FLOOR_RPS = 1e-4  # gyro noise [rad/s]
BIAS_STD_FLOOR = 1e-3  # prior std of the speedometer bias [-]
MAP_ERROR_MODELS = ("lamp_states", "consider", "white")  # TrackerParams.map_errors


@dataclass(frozen=True)
class TrackerParams:
    """Tuning of the tracker: the scenario's ``[tracking]`` table (scenarios/README.md)."""

    enabled: bool = True  # run the tracker (the receiver has none when False)
    # Process noise, continuous white noise (``Tracker._Q``): each std is that of the change
    # it causes over 1 s, so the tuning holds at any frame rate. Values: the highway-env
    # drives (default.toml: speed within 0.1 m/s, longitudinal accel rms 0.06 m/s^2; yaw
    # accel rms 0.11, peak 0.63 rad/s^2 in a lane change; side slip of the rear-axle origin
    # under 5 cm/s; a flat road), chosen so that NEES and NIS sit in their chi^2 bands
    # (tests/test_reliability_filter.py).
    accel_std_mps2: float = 0.05  # longitudinal acceleration: speed change over 1 s [m/s^2 x 1 s]
    manoeuvre_accel_std_mps2: float = 2.0  # the same while the speedometer shows a manoeuvre (braking) [m/s^2 x 1 s]
    yaw_accel_std_rps2: float = 0.1  # yaw acceleration: yaw-rate change over 1 s [rad/s^2 x 1 s]
    lateral_std_mps: float = 0.005  # side slip (white lateral velocity): sideways drift over 1 s / 1 s [m/s]
    vertical_std_mps: float = 0.001  # Z random walk, std of its 1 s increment / 1 s [m/s]
    gate_chi2: float = 16.27  # fix gate on the position innovation (chi^2, 3 dof, p = 0.999)
    speed_bias: bool = True  # estimate the speedometer scale bias (else b is held at 0)
    bias_drift_per_sqrt_s: float = 1e-5  # random walk of the bias [1/sqrt(s)]
    fix_std_m: tuple[float, float, float] = (0.1, 0.1, 0.3)  # fix position std when Fix.covariance is None [m]
    fix_heading_std_rad: float = 0.02  # fix heading std when Fix.covariance is None [rad]
    initial_speed_std_mps: float = 30.0  # prior speed std without a speedometer reading [m/s]
    initial_yaw_rate_std_rps: float = 0.3  # prior yaw-rate std without a gyro reading [rad/s]
    max_gated_fixes: int = 5  # after this many fixes gated in a row, re-initialise on the next one
    # a surveyed lamp map's errors (fixes with Fix.map_sensitivity): "lamp_states" (each
    # lamp's error a state while it is in view: estimated), "consider" (the same states
    # held at their prior: a Schmidt-Kalman filter), "white" (the solver's consider term
    # left in R, as if fresh every frame)
    map_errors: str = "lamp_states"

    def __post_init__(self) -> None:
        for name in ("accel_std_mps2", "manoeuvre_accel_std_mps2", "yaw_accel_std_rps2", "gate_chi2", "fix_heading_std_rad",
                     "initial_speed_std_mps", "initial_yaw_rate_std_rps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("lateral_std_mps", "vertical_std_mps", "bias_drift_per_sqrt_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if len(self.fix_std_m) != 3 or not min(self.fix_std_m) > 0:
            raise ValueError(f"fix_std_m: must be 3 values > 0, got {self.fix_std_m}")
        if self.max_gated_fixes < 1:
            raise ValueError(f"max_gated_fixes: must be >= 1, got {self.max_gated_fixes}")
        if self.map_errors not in MAP_ERROR_MODELS:
            raise ValueError(f"map_errors: must be one of {', '.join(MAP_ERROR_MODELS)}, got {self.map_errors!r}")


@dataclass(frozen=True)
class SensorSpecs:
    """What the car knows of its motion sensors: spec-sheet bounds and noise levels,
    never the errors a simulator drew (the scenario's [speedometer] and [gyro])."""

    speedometer_error_fraction: float = 0.10  # bound of the speedometer's scale bias (paper: 10 %) [-]
    speedometer_noise_fraction: float = 0.005  # per-reading noise std, fraction of the reading [-]
    gyro_noise_rps: float = 0.002  # gyro yaw-rate error std, noise and bias together [rad/s]
    timestamp_std_s: float = 0.0  # error std of the frame timestamps (the camera clock's spec) [s]

    def __post_init__(self) -> None:
        for name in ("speedometer_error_fraction", "speedometer_noise_fraction", "gyro_noise_rps", "timestamp_std_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True, eq=False)
class TrackState:
    """The tracker's estimate at ``t_s`` (after this step's measurements).

    position_m : (3,) vehicle-frame origin in the world [m]
    velocity_mps : (3,) world-frame velocity v (-sin psi, cos psi, 0) [m/s]; feeds the
        rolling-shutter compensation (``velocity = "tracker"``)
    speed_mps [m/s], heading_rad [rad], yaw_rate_rps [rad/s], speed_bias [-]
    covariance : (7, 7) over [X, Y, Z, v, psi, omega, b]; position_covariance its (3, 3)
    fix_accepted : this step's fix was used; gate_distance : its d^2 (None without a fix),
        which is also the filter's NIS (``nis``)
    reason : 'accepted', 'initialised', 'reinitialised after N gated fixes', 'gated: ...',
        'no fix', 'no fix (lost: ...)', 'waiting for a first fix', 'predicted' (predict_state)
    Before the first fix ``initialised`` is False and the numbers are NaN (no estimate is
    emitted); an initialised state is finite, always (``Tracker.step`` resets rather than
    emit a non-finite one).
    """

    t_s: float
    initialised: bool
    position_m: np.ndarray
    velocity_mps: np.ndarray
    speed_mps: float
    heading_rad: float
    yaw_rate_rps: float
    speed_bias: float
    covariance: np.ndarray = field(repr=False)
    position_covariance: np.ndarray = field(repr=False)
    fix_accepted: bool = False
    gate_distance: float | None = None
    reason: str = ""

    @property
    def nis(self) -> float | None:
        """Normalised innovation squared of this step's fix: y' S^-1 y over the position
        innovation y = z - h(x) (3,), S = H P H' + R its predicted covariance (Bar-Shalom
        et al. 2001, §5.4.2, p. 236). chi^2 with 3 dof (mean 3) for a consistent filter;
        the heading row is left out, as in the gate. None without a fix (gated fixes
        count: their innovation is one of the filter's)."""
        return self.gate_distance

    def to_json(self) -> dict:
        """The state as FIXES.json and ``drive-sim replay`` write it (initialised states)."""
        return {"position_m": [float(x) for x in self.position_m],
                "position_std_m": [float(x) for x in np.sqrt(np.diag(self.position_covariance))],
                "velocity_mps": [float(x) for x in self.velocity_mps], "heading_rad": float(self.heading_rad),
                "yaw_rate_rps": float(self.yaw_rate_rps), "speed_bias": float(self.speed_bias),
                "fix_accepted": bool(self.fix_accepted), "reason": self.reason}

    def __repr__(self) -> str:
        if not self.initialised:
            return f"TrackState(t={self.t_s:.3f} s, not initialised: {self.reason})"
        p = self.position_m
        sd = np.sqrt(np.diag(self.position_covariance))
        gate = "" if self.gate_distance is None else f", d2={self.gate_distance:.2f}"
        return (f"TrackState(t={self.t_s:.3f} s, pos=({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m "
                f"+-({sd[0]:.3f}, {sd[1]:.3f}, {sd[2]:.3f}), v={self.speed_mps:.2f} m/s, "
                f"heading={np.degrees(self.heading_rad):.2f} deg, yaw rate={self.yaw_rate_rps:.4f} rad/s, "
                f"bias={100 * self.speed_bias:+.2f} %, {self.reason}{gate})")


def nees(state: TrackState, truth_position_m: np.ndarray) -> float:
    """Normalised estimation error squared of the position: e' P_pos^-1 e, e = estimate -
    truth (3,) [m]. A consistent filter gives chi^2 with 3 dof (mean 3). NaN before the
    first fix. The caller supplies truth; the tracker never sees it."""
    if not state.initialised:
        return float("nan")
    e = state.position_m - np.asarray(truth_position_m, dtype=float).reshape(3)
    return float(e @ np.linalg.solve(state.position_covariance, e))


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi) [rad]."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def ctrv_predict(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """CTRV motion over ``dt`` [s]: the predicted state x' = f(x) and the Jacobian F = df/dx.

    Forward is (-sin psi, cos psi) (heading 0 = +Y, CCW). Integrating v (-sin, cos)(psi + omega t)
    over [0, dt] gives X' = X + v/omega (cos psi1 - cos psi), Y' = Y + v/omega (sin psi1 - sin psi),
    psi1 = psi + omega dt; for |omega| dt < 1e-6 the second-order Taylor form is used.
    """
    X, Y, _, v, psi, w, _ = x
    psi1 = psi + w * dt
    s0, c0, s1, c1 = np.sin(psi), np.cos(psi), np.sin(psi1), np.cos(psi1)
    F = np.eye(DIM_X)
    if abs(w * dt) > 1e-6:
        dX, dY = v / w * (c1 - c0), v / w * (s1 - s0)
        F[IX, IPSI], F[IY, IPSI] = v / w * (s0 - s1), v / w * (c1 - c0)
        F[IX, IV], F[IY, IV] = (c1 - c0) / w, (s1 - s0) / w
        F[IX, IW] = -dX / w - v / w * s1 * dt
        F[IY, IW] = -dY / w + v / w * c1 * dt
    else:  # omega -> 0: X' = X - v sin(psi) dt - v omega cos(psi) dt^2 / 2, etc.
        h = 0.5 * dt * dt
        dX, dY = -v * s0 * dt - v * w * c0 * h, v * c0 * dt - v * w * s0 * h
        F[IX, IPSI], F[IY, IPSI] = -v * c0 * dt + v * w * s0 * h, -v * s0 * dt - v * w * c0 * h
        F[IX, IV], F[IY, IV] = -s0 * dt - w * c0 * h, c0 * dt - w * s0 * h
        F[IX, IW], F[IY, IW] = -v * c0 * h, -v * s0 * h
    F[IPSI, IW] = dt
    x1 = x.copy()
    x1[IX] += dX
    x1[IY] += dY
    x1[IPSI] = wrap_angle(psi1)
    return x1, F


class _CtrvEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the CTRV state propagation (set ``dt`` before ``predict``); the
    state may carry lamp-bias states after the vehicle's 7 (``Tracker`` map errors), which
    stay put (F = I on them, no process noise)."""

    dt = 0.0

    def predict_x(self, u=0):
        if len(self.x) == DIM_X:
            self.x, self.F = ctrv_predict(self.x, self.dt)  # x = f(x); F = df/dx at the prior
            return
        x, F7 = ctrv_predict(self.x[:DIM_X], self.dt)
        self.F = np.eye(len(self.x))
        self.F[:DIM_X, :DIM_X] = F7
        self.x = np.concatenate([x, self.x[DIM_X:]])

    def resize(self, x: np.ndarray, P: np.ndarray) -> None:
        """Set a state of another size (lamp-bias states added or marginalised out)."""
        self.x, self.P = x, P
        self.dim_x = len(x)
        self._I = np.eye(self.dim_x)


def _fix_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    y = z - hx  # y = z - h(x), heading wrapped
    y[3] = wrap_angle(y[3])
    return y


_H_FIX = np.zeros((4, DIM_X))
_H_FIX[0, IX] = _H_FIX[1, IY] = _H_FIX[2, IZ] = _H_FIX[3, IPSI] = 1.0
# Speed manoeuvres (braking behind traffic): the speedometer's NIS (1 dof, mean 1) is
# averaged with a fading memory of MANOEUVRE_MEMORY_S; above MANOEUVRE_NIS the
# longitudinal level switches to ``manoeuvre_accel_std_mps2``. On straight driving the
# average has std ~0.5 around 1, so 3 is a ~4-sigma alarm; braking at 4.6 m/s^2 at 20 Hz
# passes it within a few frames.
MANOEUVRE_MEMORY_S, MANOEUVRE_NIS = 0.5, 3.0
# A fix gated at the cruise level but taken at the manoeuvre level switches the level on
# by setting the speedometer's NIS memory to this (it decays back below MANOEUVRE_NIS in
# about MANOEUVRE_MEMORY_S x ln(2) = 0.35 s without new evidence)
MANOEUVRE_NIS_SET = 1.25 * MANOEUVRE_NIS
# The NIS is the model's own judge: at the manoeuvre level the model follows a braking, the
# NIS falls, the level switches off and the cruise model lags again (seed 1 of the braking
# test: the speed 0.6 m/s behind and two fixes gated 1 s into a 1.3 s braking). So the
# level also stays on while the speedometer itself shows an acceleration: the slope of
# its last MANOEUVRE_SLOPE_S of readings beyond MANOEUVRE_SLOPE_SIGMAS of that slope's std
# for the readings' noise (0.14 m/s at 100 km/h: 0.44 m/s^2 over 0.5 s). A scale bias
# scales both alike: the raw readings serve, and the bias being learned does not move it.
MANOEUVRE_SLOPE_S, MANOEUVRE_SLOPE_SIGMAS = 0.5, 4.0
_GL3_NODES = np.array([-np.sqrt(0.6), 0.0, np.sqrt(0.6)])  # Gauss-Legendre on [-1, 1]
_GL3_WEIGHTS = np.array([5.0, 8.0, 5.0]) / 9.0
_FIX_STATES = [IX, IY, IZ, IPSI]  # what a fix measures
_FIX_ROWS = [0, 1, 2, 5]  # their rows in Fix.covariance: position, rotation-vector z


def _speed_gain(fix: Fix) -> np.ndarray | None:
    """g = d[X, Y, Z, psi]/ds (4,): how the fix moves with the speed its rolling-shutter
    compensation was given [m/(m/s), rad/(m/s)]; None when the solver did not use one."""
    if fix.speed_sensitivity is None or fix.speed_mps is None:
        return None
    return np.asarray(fix.speed_sensitivity, dtype=float).reshape(6)[_FIX_ROWS]


def _fix_model(fix: Fix, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fix's measurement h(x) (4,) and H = dh/dx (4, 7) over [X, Y, Z, psi].

    A rig fix is solved with a compensation speed s_f (the speedometer's, or this
    tracker's prior speed), and moves with it by g = ``_speed_gain``: the lamps are read
    14-30 ms after row 0, so a speed error e moves the fix by about -e x 20 ms along the
    road. So z = pose + g (s_f - v) + n: h(x) = H_pose x + g (s_f - v), H = [H_pose | -g
    on v]. Its error is the filter's own speed error, not white noise: with
    ``velocity = "speedometer"`` every fix carries the same bias b v g, with
    ``velocity = "tracker"`` the prior's speed error. Modelled here, the filter removes
    it (it estimates v and b) and its covariance keeps the correlation (no consider term in R).
    """
    g = _speed_gain(fix)
    if g is None:
        return _H_FIX, _H_FIX @ x
    H = _H_FIX.copy()
    H[:, IV] = -g  # dh/dv
    return H, _H_FIX @ x + g * (fix.speed_mps - x[IV])  # h(x) = pose + g (s_f - v)


_H_GYRO = np.zeros((1, DIM_X))
_H_GYRO[0, IW] = 1.0
# A lamp's bias states stay this long after the last fix that used it [s], then are
# marginalised out (deleted from x and P: no information on the others is lost). A lamp
# the solver left out for a few frames (rejected, hidden by traffic) comes back to its
# own states; one passed overhead never returns.
LAMP_KEEP_S = 2.0


def _padded(H: np.ndarray, n: int) -> np.ndarray:
    """H over the vehicle's 7 states padded with zero columns to an ``n``-state filter."""
    if H.shape[1] == n:
        return H
    out = np.zeros((H.shape[0], n))
    out[:, : H.shape[1]] = H
    return out


def _map_sensitivity(fix: Fix) -> dict[int, np.ndarray]:
    """lamp id -> d[X, Y, Z, psi]/d(lamp's map position) (4, 3) of a fix that carries its
    map's consider term (``Fix.map_sensitivity``); empty otherwise."""
    if fix.map_sensitivity is None or not fix.map_consider_std_m > 0:
        return {}
    return {int(i): np.asarray(a, dtype=float).reshape(6, 3)[_FIX_ROWS] for i, a in fix.map_sensitivity.items()}


class Tracker:
    """Vehicle tracker: ``step`` once a frame with whatever the car measured.

    >>> tr = Tracker(TrackerParams())
    >>> tr.step(0.0, None, 20.0, 0.0).initialised
    False
    """

    def __init__(self, params: TrackerParams = TrackerParams(), sensors: SensorSpecs = SensorSpecs()):
        self.params, self.sensors = params, sensors
        self.speed_noise_fraction = max(sensors.speedometer_noise_fraction, SPEED_NOISE_FLOOR)
        self.gyro_noise_rps = max(sensors.gyro_noise_rps, GYRO_NOISE_FLOOR_RPS)
        self.speed_bias_std = max(sensors.speedometer_error_fraction, BIAS_STD_FLOOR)
        self.ekf = _CtrvEKF(dim_x=DIM_X, dim_z=4)
        self.ekf.x = np.zeros(DIM_X)
        self.t_s: float | None = None
        self.initialised = False
        self.gated_in_a_row = 0
        self.speed_nis_avg = 1.0  # fading-memory mean of the speedometer's NIS (1 dof; 1 expected)
        self._readings: list[tuple[float, float]] = []  # (t_s, speedometer reading): the last MANOEUVRE_SLOPE_S
        self.speed_slope_sigmas = 0.0  # their slope over its std (``MANOEUVRE_SLOPE_SIGMAS``)
        self._q_memo: tuple | None = None  # (key, Q) of the last ``_Q``
        # lamp-bias states (map_errors "lamp_states" / "consider"): the lamp ids in state
        # order (lamp i's map error [m] is x[7 + 3 i : 10 + 3 i]) and when a fix last used each
        self.lamps: list[int] = []
        self._lamp_t: dict[int, float] = {}
        self._prior_memo: tuple | None = None  # (key, x, P) of the last ``predict_state``

    @property
    def manoeuvring(self) -> bool:
        """The speedometer disagrees with the model's speed (its NIS mean is above
        ``MANOEUVRE_NIS``), or its own readings show an acceleration (``speed_slope_sigmas``
        above ``MANOEUVRE_SLOPE_SIGMAS``; from 4 readings in ``MANOEUVRE_SLOPE_S``, so at 6 Hz
        and above): braking or accelerating harder than ``accel_std_mps2`` allows."""
        return self.speed_nis_avg > MANOEUVRE_NIS or self.speed_slope_sigmas > MANOEUVRE_SLOPE_SIGMAS

    def _speed_slope(self, t_s: float, speed_mps: float) -> None:
        """Keep the reading and set ``speed_slope_sigmas``: the least-squares slope of the
        last ``MANOEUVRE_SLOPE_S`` of readings over its std for white readings of the
        speedometer's noise, a fraction of the reading (0 with fewer than 4)."""
        r = self._readings
        if r and r[-1][0] == t_s:  # the same step again (``step``'s retry at the manoeuvre level)
            r.pop()
        r.append((t_s, speed_mps))
        while r and r[0][0] < t_s - MANOEUVRE_SLOPE_S - 1e-9:
            r.pop(0)
        if len(r) < 4:
            self.speed_slope_sigmas = 0.0
            return
        t = np.array([x[0] for x in r])
        v = np.array([x[1] for x in r])
        dt = t - t.mean()
        sxx = float(dt @ dt)
        if sxx <= 0:
            self.speed_slope_sigmas = 0.0
            return
        slope = float(dt @ (v - v.mean())) / sxx
        sd = self.speed_noise_fraction * max(abs(float(v.mean())), 0.1) / math.sqrt(sxx)
        self.speed_slope_sigmas = abs(slope) / sd

    @property
    def accel_std_mps2(self) -> float:
        """The longitudinal level in use: ``manoeuvre_accel_std_mps2`` while manoeuvring
        (Bar-Shalom et al. 2001, §11.2, switching the process-noise level on the NIS)."""
        p = self.params
        return max(p.manoeuvre_accel_std_mps2, p.accel_std_mps2) if self.manoeuvring else p.accel_std_mps2

    def __repr__(self) -> str:
        return f"Tracker(initialised={self.initialised}, t={self.t_s}, x={np.array2string(self.ekf.x, precision=4)})"

    # --- the model ----------------------------------------------------------------
    def _Q(self, dt: float) -> np.ndarray:
        """Process noise over ``dt`` [s]: the continuous white inputs w (Q_c) carried through
        the CTRV dynamics, Q = int_0^dt F(tau) G Q_c G' F(tau)' dtau (Bar-Shalom et al. 2001,
        §6.2.2, p. 269-270, for the CWNA case), F(tau) = df/dx over tau from the current
        state. Integrated by 3-point Gauss-Legendre, exact for the polynomial terms (up to
        tau^4: a yaw acceleration moves the position by v q_w dt^5 / 20 in variance, which
        matters at 5 Hz). Inputs: longitudinal acceleration -> v, yaw acceleration ->
        omega, side-slip velocity -> position (sideways), vertical velocity -> Z, bias drift -> b.
        The same process at any frame rate.

        Kept for the last (dt, state, level): a frame's prior (``predict_state``, asked
        for by the receiver before its solves) and its ``step`` need the same Q."""
        key = (float(dt).hex(), self.ekf.x[:DIM_X].tobytes(), self.accel_std_mps2)
        if self._q_memo is not None and self._q_memo[0] == key:
            return self._q_memo[1].copy()
        Q = self._q(dt)
        self._q_memo = (key, Q.copy())
        return Q

    def _q(self, dt: float) -> np.ndarray:
        """``_Q`` computed."""
        p, psi = self.params, self.ekf.x[IPSI]
        G = np.zeros((DIM_X, 5))  # columns: the five white inputs above
        G[IV, 0] = G[IW, 1] = G[IZ, 3] = G[IB, 4] = 1.0
        G[[IX, IY], 2] = np.cos(psi), np.sin(psi)  # the vehicle's right in the world
        qc = np.array([self.accel_std_mps2, p.yaw_accel_std_rps2, p.lateral_std_mps, p.vertical_std_mps,
                       p.bias_drift_per_sqrt_s if p.speed_bias else 0.0]) ** 2  # PSDs: std^2 x 1 s
        Q = np.zeros((DIM_X, DIM_X))
        for node, weight in zip(_GL3_NODES, _GL3_WEIGHTS):
            tau = 0.5 * dt * (1.0 + node)  # time from the input to the end of the step
            FG = ctrv_predict(self.ekf.x[:DIM_X], tau)[1] @ G
            Q += 0.5 * dt * weight * (FG * qc) @ FG.T  # Q = int F G Q_c G' F' dtau
        return 0.5 * (Q + Q.T)

    def _fix_R(self, fix: Fix) -> np.ndarray:
        """R of a fix over [X, Y, Z, psi]: the position block and rotation-vector z of
        ``Fix.covariance`` (heading = rotation about world Z for a level vehicle), without
        the solver's speed "consider" term when the speed is modelled in H (``_fix_model``)."""
        if fix.covariance is None:
            p = self.params
            return np.diag([*(s * s for s in p.fix_std_m), p.fix_heading_std_rad**2])
        C = np.asarray(fix.covariance, dtype=float)
        if C.shape != (6, 6):
            raise ValueError(f"Fix.covariance must have shape (6, 6), got {C.shape}")
        R = C[np.ix_(_FIX_ROWS, _FIX_ROWS)]
        g = _speed_gain(fix)
        if g is not None and fix.speed_consider_std_mps > 0:
            R = R - fix.speed_consider_std_mps**2 * np.outer(g, g)  # R = C - sigma_s^2 g g': the speed is in H
        return 0.5 * (R + R.T) + 1e-12 * np.eye(4)  # symmetric, never singular

    def _map_R(self, sens: dict[int, np.ndarray], std_m: float) -> np.ndarray:
        """The survey errors' part of a fix's R over [X, Y, Z, psi]: the solver's consider
        term std^2 sum_L A_L A_L' (``Fix.map_sensitivity``), which the lamp states model
        instead."""
        R = np.zeros((4, 4))
        for A in sens.values():
            R += A @ A.T
        return std_m**2 * R

    @property
    def _lamp_model(self) -> bool:
        return self.params.map_errors != "white"

    def _lamp_index(self, lamp: int) -> slice:
        i = DIM_X + 3 * self.lamps.index(lamp)
        return slice(i, i + 3)

    def _add_lamps(self, fix: Fix, sens: dict[int, np.ndarray], t_s: float, cross: bool = False) -> None:
        """States for the fix's lamps not yet in the filter, each at its prior: mean 0,
        covariance std^2 I (3), independent of everything else (one draw per lamp), or,
        with ``cross`` (the fix the filter starts from, pose = z), correlated with the
        pose by -std^2 A_L (its error n + sum A_L e_L against the states' -e_L)."""
        sd2 = fix.map_consider_std_m**2
        new = [lamp for lamp in sorted(sens) if lamp not in self._lamp_t]
        for lamp in sens:
            self._lamp_t[lamp] = t_s
        if not new:
            return
        n0 = len(self.ekf.x)
        n = n0 + 3 * len(new)
        x = np.concatenate([self.ekf.x, np.zeros(n - n0)])
        P = np.zeros((n, n))
        P[:n0, :n0] = self.ekf.P
        for k, lamp in enumerate(new):
            i = n0 + 3 * k
            P[i:i + 3, i:i + 3] = sd2 * np.eye(3)
            if cross:
                P[_FIX_STATES, i:i + 3] = -sd2 * sens[lamp]
                P[i:i + 3, _FIX_STATES] = -sd2 * sens[lamp].T
        self.lamps += new
        self.ekf.resize(x, P)

    def _drop_lamps(self, t_s: float) -> None:
        """Marginalise out the lamps no fix has used for ``LAMP_KEEP_S``: their rows and
        columns deleted (the Gaussian's marginal on the rest)."""
        old = [lamp for lamp in self.lamps if self._lamp_t[lamp] < t_s - LAMP_KEEP_S]
        if not old:
            return
        keep = np.ones(len(self.ekf.x), dtype=bool)
        for lamp in old:
            keep[self._lamp_index(lamp)] = False
            del self._lamp_t[lamp]
        self.lamps = [lamp for lamp in self.lamps if lamp not in old]
        self.ekf.resize(self.ekf.x[keep], self.ekf.P[np.ix_(keep, keep)])

    def _clear_lamps(self) -> None:
        if self.lamps:
            self.lamps, self._lamp_t = [], {}
            self.ekf.resize(self.ekf.x[:DIM_X].copy(), self.ekf.P[:DIM_X, :DIM_X].copy())

    def _timestamp_R(self, x: np.ndarray) -> np.ndarray:
        """What a stamp error adds to a fix's R over [X, Y, Z, psi]: the fix is of the
        instant the rows were read, t, filed at the stamp t + e, e ~ N(0, sigma_t^2)
        (``SensorSpecs.timestamp_std_s``), so it sits -d e from the state at the stamp,
        d = (v_x, v_y, 0, omega) the rates of state ``x``: R_t = sigma_t^2 d d'."""
        sigma = self.sensors.timestamp_std_s
        if sigma <= 0:
            return np.zeros((4, 4))
        d = np.array([*(x[IV] * geometry.forward(x[IPSI]))[:2], 0.0, x[IW]])
        return sigma**2 * np.outer(d, d)  # R_t = sigma_t^2 d d'

    def _initialise(self, fix: Fix, speed_mps: float | None, yaw_rate_rps: float | None) -> None:
        p = self.params
        x = np.zeros(DIM_X)
        P = np.zeros((DIM_X, DIM_X))
        x[_POS] = fix.position_m
        x[IPSI] = wrap_angle(fix.heading_rad)
        P[np.ix_(_FIX_STATES, _FIX_STATES)] = self._fix_R(fix)
        sb = self.speed_bias_std if p.speed_bias else 0.0
        if speed_mps is not None:
            # s = v (1 + b) with b ~ N(0, sb^2): v = s, Var v = (s sb)^2 + noise, Cov(v, b) = -s sb^2
            x[IV] = speed_mps
            P[IV, IV] = (speed_mps * sb) ** 2 + (self.speed_noise_fraction * speed_mps) ** 2 + 1e-6
            P[IV, IB] = P[IB, IV] = -speed_mps * sb**2
        else:
            P[IV, IV] = p.initial_speed_std_mps**2
        P[IB, IB] = sb**2
        if yaw_rate_rps is not None:
            x[IW], P[IW, IW] = yaw_rate_rps, self.gyro_noise_rps**2
        else:
            P[IW, IW] = p.initial_yaw_rate_std_rps**2
        g = _speed_gain(fix)
        if g is not None:
            # the fix was solved with speed s_f: z = pose + g (s_f - v) + n, so the pose is
            # z - g (s_f - v0) and its error n + g e_v: x0 = x + M (0, .., s_f - v0, ..)
            # with M = I + g on the v column; P0 = M P M' (Cov(pose, v) = g P_vv)
            M = np.eye(DIM_X)
            M[_FIX_STATES, IV] = g
            x[_FIX_STATES] -= g * (fix.speed_mps - x[IV])
            x[IPSI] = wrap_angle(x[IPSI])
            P = M @ P @ M.T  # P = M P M'
        P[np.ix_(_FIX_STATES, _FIX_STATES)] += self._timestamp_R(x)  # the first fix's stamp is off too
        self.ekf.x, self.ekf.P = x, P
        self._clear_lamps()
        sens = _map_sensitivity(fix) if self._lamp_model else {}
        if sens:  # the pose's map part moves into its lamps' states (its covariance stays)
            self._add_lamps(fix, sens, self.t_s, cross=True)
        self.initialised = True
        self.gated_in_a_row = 0
        self.speed_nis_avg = 1.0
        self._readings, self.speed_slope_sigmas = [], 0.0

    # --- one frame ------------------------------------------------------------------
    def predict_state(self, t_s: float) -> TrackState:
        """The prior at ``t_s`` [s] without changing the tracker (nothing is measured):
        heading and ``velocity_mps`` for the rolling-shutter compensation of the frame
        about to be solved (``velocity = "tracker"``). Not initialised before a first fix."""
        t_s = float(t_s)
        if not self.initialised:
            return self._not_initialised(t_s)
        dt = t_s - self.t_s
        if dt < 0:
            raise ValueError(f"time went backwards: {t_s} < {self.t_s}")
        # the receiver asks twice a frame (its identifier's prior, its solvers'): computed once
        key = (float(dt).hex(), self.ekf.x.tobytes(), self.ekf.P.tobytes(), self.accel_std_mps2)
        if self._prior_memo is not None and self._prior_memo[0] == key:
            _, x, P = self._prior_memo
        else:
            x, F = ctrv_predict(self.ekf.x[:DIM_X], dt)  # x = f(x) (the lamp states stay put)
            P = F @ self.ekf.P[:DIM_X, :DIM_X] @ F.T + self._Q(dt)  # P = F P F' + Q
            self._prior_memo = (key, x, P)
        return _make_state(t_s, x, P, False, None, "predicted")  # (copies x and P)

    def step(self, t_s: float, fix: Fix | None, speed_mps: float | None = None,
             yaw_rate_rps: float | None = None) -> TrackState:
        """Predict to ``t_s`` [s], then update with the speedometer [m/s], the gyro [rad/s]
        and the fix (if it passes the gate); any of them may be None (coasting = predict
        only, the covariance grows). Times must not decrease. Initialises on the first fix."""
        t_s = float(t_s)
        if not np.isfinite(t_s):
            raise ValueError(f"t_s: must be finite, got {t_s}")
        if self.t_s is not None and t_s < self.t_s:
            raise ValueError(f"time went backwards: {t_s} < {self.t_s}")
        # a reading or fix that is not finite is not a measurement: left out, never fused
        speed_mps = speed_mps if speed_mps is not None and np.isfinite(speed_mps) else None
        yaw_rate_rps = yaw_rate_rps if yaw_rate_rps is not None and np.isfinite(yaw_rate_rps) else None
        finite_fix = fix is None or _finite_fix(fix)
        before = self.ekf.x.copy(), self.ekf.P.copy(), list(self.lamps), dict(self._lamp_t)
        kept = self.t_s, self.gated_in_a_row, self.speed_nis_avg
        state = self._step(t_s, fix if finite_fix else None, speed_mps, yaw_rate_rps)
        if state.initialised and not state.fix_accepted and state.gate_distance is not None and not self.manoeuvring \
                and self.params.manoeuvre_accel_std_mps2 > self.params.accel_std_mps2:
            # a fix gated at the cruise level: is it a manoeuvre the cruise model does not
            # allow (the speed changing under traffic, braking)? The same step again at
            # the manoeuvre level (``manoeuvre_accel_std_mps2``, as the speedometer's NIS
            # switches it): if the fix fits that prediction, it is taken and the level held
            # while the fading NIS memory decays (``MANOEUVRE_MEMORY_S``); if not, the step
            # stays gated, at the wider prediction
            x, P, self.lamps, self._lamp_t = before[0].copy(), before[1].copy(), list(before[2]), dict(before[3])
            self.ekf.resize(x, P)
            self.t_s, self.gated_in_a_row = kept[0], kept[1]
            self.speed_nis_avg = max(kept[2], MANOEUVRE_NIS_SET)
            self._prior_memo = None
            state = self._step(t_s, fix if finite_fix else None, speed_mps, yaw_rate_rps)
            if state.fix_accepted:
                state = dataclasses.replace(state, reason=f"{state.reason} at the manoeuvre level (gated at cruise)")
        if state.initialised and not (np.all(np.isfinite(self.ekf.x)) and np.all(np.isfinite(self.ekf.P))):
            # never emit a non-finite estimate: forget it and re-initialise on the next fix
            x, P, self.lamps, self._lamp_t = before
            self.ekf.resize(x, P)
            self.initialised = False
            return dataclasses.replace(self._not_initialised(t_s), reason="reset: the update was not finite")
        if not finite_fix:
            state = dataclasses.replace(state, reason=f"{state.reason} (the fix was not finite: left out)")
        return state

    def _step(self, t_s, fix, speed_mps, yaw_rate_rps) -> TrackState:
        lost = self.initialised and self.gated_in_a_row >= self.params.max_gated_fixes
        if lost and fix is None:  # keep coasting until a fix arrives to re-initialise on
            return self._coast_and_update(t_s, None, speed_mps, yaw_rate_rps, "no fix (lost: re-initialising on the next fix)")
        if not self.initialised or lost:
            self.t_s = t_s
            if fix is None:
                return self._not_initialised(t_s)
            n = self.gated_in_a_row
            self._initialise(fix, speed_mps, yaw_rate_rps)
            return self._state(t_s, True, None, f"reinitialised after {n} gated fixes" if lost else "initialised")
        return self._coast_and_update(t_s, fix, speed_mps, yaw_rate_rps, None)

    def _coast_and_update(self, t_s, fix, speed_mps, yaw_rate_rps, reason):
        ekf, p = self.ekf, self.params
        dt = t_s - self.t_s if self.t_s is not None else 0.0
        self.t_s = t_s
        if dt > 0:
            ekf.dt = dt
            ekf.Q = _padded(_padded(self._Q(dt), len(ekf.x)).T, len(ekf.x))  # no process noise on the lamps
            ekf.predict()  # x = f(x); P = F P F' + Q
        n = len(ekf.x)
        if speed_mps is not None:
            R = np.array([[(self.speed_noise_fraction * max(abs(speed_mps), 0.1)) ** 2]])
            ekf.update(np.array([speed_mps]), lambda x: _padded(_speed_H(x), n), _speed_h, R=R)  # K = P H' S^-1; x = x + K y
            # speed manoeuvre detection: fading-memory mean of eps = y' S^-1 y over ~0.5 s
            a = np.exp(-dt / MANOEUVRE_MEMORY_S) if dt > 0 else 1.0
            eps = float(ekf.y[0] ** 2 / ekf.S[0, 0])  # eps = y' S^-1 y (1 dof)
            self.speed_nis_avg = a * self.speed_nis_avg + (1.0 - a) * eps
            self._speed_slope(t_s, speed_mps)
        if yaw_rate_rps is not None:
            ekf.update(np.array([yaw_rate_rps]), lambda x: _padded(_H_GYRO, n), lambda x: _H_GYRO @ x[:DIM_X],
                       R=np.array([[self.gyro_noise_rps**2]]))
        self._drop_lamps(t_s)
        if fix is None:
            return self._state(t_s, False, None, reason or "no fix")
        sens = _map_sensitivity(fix) if self._lamp_model else {}
        if sens or self.lamps:
            return self._fix_update_with_lamps(t_s, fix, sens)
        z = np.array([*fix.position_m, fix.heading_rad], dtype=float)
        R = self._fix_R(fix) + self._timestamp_R(ekf.x)
        H, hx = _fix_model(fix, ekf.x)
        y = _fix_residual(z, hx)  # innovation y = z - h(x)
        S = H @ ekf.P @ H.T + R  # S = H P H' + R
        d2 = float(y[:3] @ np.linalg.solve(S[:3, :3], y[:3]))  # d^2 = y' S^-1 y (position, 3 dof)
        if d2 > p.gate_chi2:
            self.gated_in_a_row += 1
            return self._state(t_s, False, d2, f"gated: d2 = {d2:.1f} > {p.gate_chi2:g}")
        ekf.update(z, lambda x: H, lambda x: hx, R=R, residual=_fix_residual)
        ekf.x[IPSI] = wrap_angle(ekf.x[IPSI])
        self.gated_in_a_row = 0
        return self._state(t_s, True, d2, "accepted")

    def _fix_update_with_lamps(self, t_s: float, fix: Fix, sens: dict[int, np.ndarray]) -> TrackState:
        """The fix's update with its lamps' map errors as states: z = pose + g (s_f - v) +
        sum_L A_L e_L + n (``_fix_model``; A_L = ``Fix.map_sensitivity``), R the fix's
        covariance without the solver's map consider term (its pixel noise, calibration,
        stamp). ``lamp_states``: the Kalman update of every state, lamps included;
        ``consider`` (Schmidt-Kalman): the lamps' rows of the gain are zero, so their
        states stay at their prior and only their correlation with the vehicle is kept
        (Joseph form, valid for any gain)."""
        ekf, p = self.ekf, self.params
        self._add_lamps(fix, sens, t_s)
        n = len(ekf.x)
        z = np.array([*fix.position_m, fix.heading_rad], dtype=float)
        R = self._fix_R(fix) + self._timestamp_R(ekf.x)
        if sens:
            R = R - self._map_R(sens, fix.map_consider_std_m)
            R = 0.5 * (R + R.T)
        H7, hx = _fix_model(fix, ekf.x[:DIM_X])
        H = _padded(H7, n)
        for lamp, A in sens.items():
            i = self._lamp_index(lamp)
            H[:, i] = A
            hx = hx + A @ ekf.x[i]  # h(x) = pose + g (s_f - v) + sum_L A_L e_L
        y = _fix_residual(z, hx)  # innovation y = z - h(x)
        PHt = ekf.P @ H.T
        S = H @ PHt + R  # S = H P H' + R
        d2 = float(y[:3] @ np.linalg.solve(S[:3, :3], y[:3]))  # d^2 = y' S^-1 y (position, 3 dof)
        if d2 > p.gate_chi2:
            self.gated_in_a_row += 1
            return self._state(t_s, False, d2, f"gated: d2 = {d2:.1f} > {p.gate_chi2:g}")
        K = np.linalg.solve(S, PHt.T).T  # K = P H' S^-1
        if p.map_errors == "consider":
            K[DIM_X:] = 0.0  # Schmidt: the lamps' states are considered, never estimated
        ekf.x = ekf.x + K @ y
        ekf.x[IPSI] = wrap_angle(ekf.x[IPSI])
        I_KH = np.eye(n) - K @ H
        P = I_KH @ ekf.P @ I_KH.T + K @ R @ K.T  # Joseph form
        ekf.P = 0.5 * (P + P.T)
        self.gated_in_a_row = 0
        return self._state(t_s, True, d2, "accepted")

    def _not_initialised(self, t_s: float) -> TrackState:
        nan3 = np.full(3, np.nan)
        return TrackState(t_s, False, nan3, nan3.copy(), np.nan, np.nan, np.nan, np.nan,
                          np.full((DIM_X, DIM_X), np.nan), np.full((3, 3), np.nan),
                          reason="waiting for a first fix")

    def _state(self, t_s: float, accepted: bool, d2: float | None, reason: str) -> TrackState:
        return _make_state(t_s, self.ekf.x, self.ekf.P, accepted, d2, reason)


def _make_state(t_s, x, P, accepted, d2, reason) -> TrackState:
    x, P = np.array(x[:DIM_X], dtype=float), np.array(P[:DIM_X, :DIM_X], dtype=float)  # the vehicle's (no lamp states)
    v, psi = x[IV], x[IPSI]
    return TrackState(
        t_s, True, x[_POS].copy(), v * geometry.forward(psi),
        float(v), float(psi), float(x[IW]), float(x[IB]), P, P[_POS, _POS].copy(),
        fix_accepted=accepted, gate_distance=d2, reason=reason,
    )


def _finite_fix(fix: Fix) -> bool:
    """Position, heading and covariance (if any) of the fix are all finite."""
    parts = [np.asarray(fix.position_m, dtype=float), np.asarray([fix.heading_rad], dtype=float)]
    parts += [np.asarray(a, dtype=float) for a in (fix.covariance, fix.speed_sensitivity) if a is not None]
    parts += [np.asarray(a, dtype=float) for a in (fix.map_sensitivity or {}).values()]
    if fix.speed_mps is not None:
        parts.append(np.asarray([fix.speed_mps], dtype=float))
    return all(np.all(np.isfinite(a)) for a in parts)


def _speed_h(x: np.ndarray) -> np.ndarray:
    return np.array([x[IV] * (1.0 + x[IB])])  # speedometer reads s = v (1 + b)


def _speed_H(x: np.ndarray) -> np.ndarray:
    H = np.zeros((1, DIM_X))
    H[0, IV], H[0, IB] = 1.0 + x[IB], x[IV]  # ds/dv, ds/db
    return H
