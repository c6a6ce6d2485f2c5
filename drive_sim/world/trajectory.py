"""Vehicle trajectories: truth pose and velocity at any time.

Every renderer asks for the pose at many instants inside one frame (each row is
exposed at its own time), so trajectories are continuous in time: closed form for the
scripted paths, Hermite interpolation of position/velocity and heading/yaw rate for a
sampled one (highway-env, stepped at the camera frame rate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicHermiteSpline

from positioning import geometry


@dataclass(frozen=True, eq=False)
class VehicleState:
    """Truth state of the ego vehicle at ``t_s``.

    position_m : (3,) vehicle-frame origin in the world [m]
    heading_rad : 0 = along +Y, counter-clockwise seen from above [rad]
    velocity_mps : (3,) world-frame velocity of the vehicle origin [m/s]
    yaw_rate_rps : d heading / dt [rad/s]
    """

    t_s: float
    position_m: np.ndarray
    heading_rad: float
    velocity_mps: np.ndarray
    yaw_rate_rps: float

    @property
    def speed_mps(self) -> float:
        return float(np.linalg.norm(self.velocity_mps))

    @property
    def world_from_vehicle(self) -> np.ndarray:
        return geometry.world_from_vehicle(self.position_m, self.heading_rad)


class Trajectory:
    """Base class: subclasses give ``sample(t_s) -> (positions (K,3), headings (K,))``
    and ``velocity(t_s) -> (velocities (K,3), yaw_rates (K,))`` for times (K,) [s]."""

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def velocity(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def state(self, t_s: float) -> VehicleState:
        p, h = self.sample(np.array([t_s], dtype=float))
        v, w = self.velocity(np.array([t_s], dtype=float))
        return VehicleState(float(t_s), p[0], float(h[0]), v[0], float(w[0]))

    def world_from_vehicle(self, t_s: np.ndarray) -> np.ndarray:
        """Vehicle poses at times (K,) [s], shape (K, 4, 4)."""
        p, h = self.sample(np.atleast_1d(np.asarray(t_s, dtype=float)))
        c, s = np.cos(h), np.sin(h)
        T = np.zeros((len(h), 4, 4))
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, 2, 2] = T[:, 3, 3] = 1.0
        T[:, :3, 3] = p
        return T


@dataclass(frozen=True, eq=False)
class ConstantTurn(Trajectory):
    """Constant speed and yaw rate on a flat road (yaw rate 0 = straight line).

    start_m : (3,) position at t = 0 [m]; heading0_rad at t = 0 [rad];
    speed_mps [m/s]; yaw_rate_rps [rad/s]. 20 m/s for 2 s straight is 40 m.
    """

    start_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    speed_mps: float = 0.0
    heading0_rad: float = 0.0
    yaw_rate_rps: float = 0.0

    def sample(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        h = self.heading0_rad + self.yaw_rate_rps * t
        w = self.yaw_rate_rps
        if abs(w) < 1e-12:
            along = self.speed_mps * t
            dx, dy = -np.sin(self.heading0_rad) * along, np.cos(self.heading0_rad) * along
        else:
            # integral of v * (-sin h, cos h) dt
            r = self.speed_mps / w
            dx = r * (np.cos(h) - np.cos(self.heading0_rad))
            dy = r * (np.sin(h) - np.sin(self.heading0_rad))
        p = np.stack([dx, dy, np.zeros_like(t)], axis=1) + np.asarray(self.start_m, dtype=float)
        return p, h

    def velocity(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        h = self.heading0_rad + self.yaw_rate_rps * t
        v = self.speed_mps * np.stack([-np.sin(h), np.cos(h), np.zeros_like(t)], axis=1)
        return v, np.full(len(t), self.yaw_rate_rps)


class SampledTrajectory(Trajectory):
    """A trajectory known at sample times (e.g. highway-env steps), interpolated by
    cubic Hermite splines: position with velocity, heading with yaw rate.

    t_s : (K,) increasing sample times [s]
    positions_m : (K, 3) [m]; velocities_mps : (K, 3) [m/s]
    headings_rad : (K,) [rad] (unwrapped here); yaw_rates_rps : (K,) [rad/s]
    """

    def __init__(self, t_s, positions_m, velocities_mps, headings_rad, yaw_rates_rps):
        t = np.asarray(t_s, dtype=float)
        if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("t_s must be increasing with at least 2 samples")
        self.t_s = t
        self._pos = CubicHermiteSpline(t, np.asarray(positions_m, float), np.asarray(velocities_mps, float), axis=0)
        self._head = CubicHermiteSpline(t, np.unwrap(np.asarray(headings_rad, float)), np.asarray(yaw_rates_rps, float))

    def _clip(self, t_s):
        return np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), self.t_s[0], self.t_s[-1])

    def sample(self, t_s):
        t = self._clip(t_s)
        return self._pos(t), self._head(t)

    def velocity(self, t_s):
        t = self._clip(t_s)
        # nu=1 evaluates the derivative in place; .derivative() would copy every coefficient
        # (13 MB per call on an hour's drive, a peak that grew with the drive)
        return self._pos(t, nu=1), self._head(t, nu=1)
