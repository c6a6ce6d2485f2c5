"""Rolling-shutter compensation (paper Sec. 3.3, Lemma 1, Eq. 13-14): row times and lamp shifts.

Every solver (``dlt``, ``paper_dlt``, ``rig``, ``poselib``) takes the motion during
readout from here; the simulator's truth projection (``drive_sim.camera.projection``) is kept
independent of this module on purpose: it is the physics that this first-order model
approximates, and the tests compare the two.

Time (positioning.records): a detection at row v of a camera with row time t_r was
seen at ``t_s + dt``, ``dt = v t_r`` (Eq. 13; ``t_s`` is the instant row 0 sees the
scene, for blob centroids the middle of row 0's exposure).

Motion: a vehicle at ``p`` with world velocity ``v`` and yaw rate ``w`` at ``t_s``
(constant-turn model to second order) is at

    p(t_s + dt) = p + dp,   dp = v dt + 1/2 w dt^2 (z x v)       (Eq. 14 plus the turn)
    R(t_s + dt) = Rz(w dt) R

Lemma 1: a camera displaced by dp sees a lamp X as the undisplaced camera sees
X - dp. With the rotation during readout, a lamp seen at ``t_s + dt`` looks, to the
vehicle at its ``t_s`` pose, like the *shifted lamp*

    X' = p + Rz(-w dt) (X - p - dp)

exact for the turn about the vehicle origin ``p`` (the anchor; without a yaw rate
the anchor drops out and X' = X - dp, the paper's Eq. 16).

>>> shift_lamps([[0.0, 10.0, 7.0]], row_times_s([1200.0], 0.05 / 2400), [0.0, 27.0, 0.0]).round(3).tolist()
[[0.0, 9.325, 7.0]]
"""

from __future__ import annotations

import numpy as np

from positioning import geometry


def row_times_s(rows_px, row_time_s) -> np.ndarray:
    """Time since ``t_s`` at which each detection was seen: dt = v t_r (Eq. 13) [s].

    rows_px : array, shape (N,): detection rows v [px] (0 = the top row's centre)
    row_time_s : scalar or array, shape (N,): row time of each detection's camera [s]
    """
    return np.asarray(rows_px, dtype=float) * np.asarray(row_time_s, dtype=float)


def velocity_along(heading_rad: float, speed_mps: float) -> np.ndarray:
    """World velocity (3,) [m/s] of a vehicle driving at ``speed_mps`` along its heading."""
    return float(speed_mps) * geometry.forward(heading_rad)


def displacement_m(dt_s, velocity_mps, yaw_rate_rps: float = 0.0) -> np.ndarray:
    """Vehicle displacement dp (N, 3) [m] between ``t_s`` and ``t_s + dt`` (module
    docstring): v dt + 1/2 w dt^2 (z x v).

    dt_s : array, shape (N,) [s]; velocity_mps : (3,) world velocity at t_s [m/s];
    yaw_rate_rps : w [rad/s], counter-clockwise seen from above
    """
    return _displacement(np.asarray(dt_s, dtype=float), np.asarray(velocity_mps, dtype=float).reshape(3), yaw_rate_rps)


def _displacement(dt: np.ndarray, v: np.ndarray, w: float) -> np.ndarray:
    dp = dt[:, None] * v
    if w:
        dp += (0.5 * w * dt**2)[:, None] * (-v[1], v[0], 0.0)
    return dp


def unrotate_yaw(vectors: np.ndarray, angle_rad) -> np.ndarray:
    """Rz(-a) applied to each row of ``vectors`` (N, 3), a (N,) or scalar [rad]."""
    return unrotate_cos_sin(np.asarray(vectors, dtype=float), *cos_sin(angle_rad))


def cos_sin(angle_rad) -> tuple:
    """cos and sin of an angle or of an array of them [rad] (for ``unrotate_cos_sin``)."""
    a = np.asarray(angle_rad, dtype=float)
    return np.cos(a), np.sin(a)


def unrotate_cos_sin(D: np.ndarray, ca, sa) -> np.ndarray:
    """``unrotate_yaw`` of float vectors ``D`` (N, 3) with the angle's cosine and sine
    given (``cos_sin``): for a caller that turns many point sets by one angle."""
    out = np.empty_like(D)
    out[:, 0] = ca * D[:, 0] + sa * D[:, 1]
    out[:, 1] = -sa * D[:, 0] + ca * D[:, 1]
    out[:, 2] = D[:, 2]
    return out


def shift_lamps(points_m, dt_s, velocity_mps, yaw_rate_rps: float = 0.0, anchor_m=None) -> np.ndarray:
    """Lemma 1: lamp positions (N, 3) [m] as the vehicle at its ``t_s`` pose sees them.

    points_m : array, shape (N, 3): lamp positions, world [m]
    dt_s : array, shape (N,): time since t_s of each observation [s] (``row_times_s``)
    velocity_mps : (3,) world velocity at t_s [m/s]
    yaw_rate_rps : yaw rate [rad/s] (0: the paper's pure translation, X - v dt)
    anchor_m : (3,) vehicle origin at t_s [m], the centre of the turn during readout
        (needed only with a yaw rate; default the world origin)
    """
    X = geometry.check_points(points_m, "points_m")
    return shift_lamps_unchecked(X, np.asarray(dt_s, dtype=float), np.asarray(velocity_mps, dtype=float).reshape(3),
                                 yaw_rate_rps, None if anchor_m is None else np.asarray(anchor_m, dtype=float).reshape(3))


def shift_lamps_unchecked(X: np.ndarray, dt: np.ndarray, v: np.ndarray, w: float = 0.0,
                          anchor: np.ndarray | None = None) -> np.ndarray:
    """``shift_lamps`` on arrays that are float and shaped already (X (N, 3), dt (N,),
    v (3,), anchor (3,) or None), without its checks and conversions: for a caller that
    shifts the same points over and over (the identifier's rolling-shutter projection)."""
    dp = _displacement(dt, v, w)
    if not w:
        return X - dp
    p = np.zeros(3) if anchor is None else anchor
    return p + unrotate_cos_sin(X - p - dp, *cos_sin(w * dt))
