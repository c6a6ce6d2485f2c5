"""The end of a solve, the same in every solver: the pose's reprojection through the
rig, the reprojection gate, and the ``Fix``.

Once a solver has a vehicle pose it projects the lamps it used through the rig (each
camera's camera_from_vehicle and ``positioning.camera.pinhole``, on ``Rig.arrays``),
fails if one lands behind its camera, fails ``high_residual`` if the RMS of the pixel
residuals exceeds its ``max_rms_px``, and otherwise reports a ``Fix``:

- ``finish``: all three, for a rigid projection of points already seen from the pose at
  ``t_s`` (the DLTs' and PoseLib's Lemma 1-shifted lamps);
- ``reproject``, ``gate``, ``pose_fix``: the parts, for a solver with a projection of
  its own (the rig solver's rolling-shutter model feeds its residuals to ``gate`` and
  builds its ``Fix``, with a covariance, by ``pose_fix``).

What a point behind a camera means is the solver's to say (its failure kind and
message); the RMS is over the points given, sqrt(sum |residual|^2 / N) [px].
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from positioning import geometry
from positioning.camera import Rig, pinhole
from positioning.records import Fix, SolveFailure

BEHIND = "solution puts lamps behind a camera"  # ``gate``'s default message for a point behind a camera


class Reprojection(NamedTuple):
    """N points projected into their cameras."""

    depth_m: np.ndarray  # (N,) along each camera's optical axis [m]
    residual_px: np.ndarray  # (2N,) predicted - observed pixels, (u, v) per point [px]


def reproject(rig: Rig, camera: np.ndarray, points_m: np.ndarray, pixels: np.ndarray,
              rotation: np.ndarray, position_m: np.ndarray) -> Reprojection:
    """World points seen by the vehicle at pose world_from_vehicle = (``rotation``,
    ``position_m``), projected into the rig cameras that saw them.

    camera : (N,) rig camera index of each point; points_m : (N, 3) world [m];
    pixels : (N, 2) where they were seen [px]
    """
    ra = rig.arrays
    R_jw = ra.R_cv @ rotation.T  # camera_from_world of each camera
    t_jw = ra.R_cv @ (-rotation.T @ position_m) + ra.t_cv
    p_cam = np.einsum("nij,nj->ni", R_jw[camera], points_m) + t_jw[camera]
    uv = pinhole(p_cam[:, :2], p_cam[:, 2:], ra.f[camera], ra.c[camera])
    return Reprojection(p_cam[:, 2], (uv - pixels).ravel())


def gate(solver: str, reprojection: Reprojection, max_rms_px: float, over: str,
         behind_kind: str = "no_convergence",
         behind_reason: Callable[[int], str] = lambda k: BEHIND) -> float | SolveFailure:
    """The reprojection RMS [px], or why the solve fails: ``behind_kind`` (the solver's
    kind) when a point is not in front of its camera, ``behind_reason(k)`` saying so of
    the first such point k; ``high_residual`` when the RMS exceeds ``max_rms_px``
    (math.inf: no gate), the message ending "over ``over``"."""
    behind = np.flatnonzero(~(reprojection.depth_m > 0))
    if len(behind):
        return SolveFailure(solver, behind_kind, behind_reason(int(behind[0])))
    e = reprojection.residual_px
    rms = math.sqrt(float(e @ e) / len(reprojection.depth_m))
    if rms > max_rms_px:
        return SolveFailure(solver, "high_residual", f"reprojection RMS {rms:.3g} px > {max_rms_px:g} px over {over}")
    return rms


def pose_fix(solver: str, rotation: np.ndarray, position_m: np.ndarray, rms_px: float, velocity_mps,
             lamps_used, n_observations: int, **fields) -> Fix:
    """The ``Fix`` of the vehicle pose world_from_vehicle = (``rotation``, ``position_m``):
    its heading, the velocity the solve used (a float copy; None: none), the distinct ids
    of ``lamps_used`` in order; ``fields``: the solver's other ``Fix`` fields."""
    return Fix(
        solver=solver,
        position_m=position_m,
        rotation=rotation,
        heading_rad=geometry.heading_of(rotation),
        reprojection_rms_px=rms_px,
        velocity_mps=None if velocity_mps is None else np.array(velocity_mps, dtype=float),
        lamps_used=tuple(int(i) for i in np.unique(np.asarray(lamps_used, dtype=np.int64))),
        n_observations=int(n_observations),
        **fields,
    )


def finish(solver: str, rig: Rig, camera: np.ndarray, points_m: np.ndarray, pixels: np.ndarray,
           rotation: np.ndarray, position_m: np.ndarray, max_rms_px: float, over: str, *,
           velocity_mps, lamps_used, n_observations: int, behind_kind: str = "no_convergence",
           behind_reason: Callable[[int], str] = lambda k: BEHIND, **fields) -> Fix | SolveFailure:
    """``reproject`` the points from the pose, ``gate`` the result, and the ``pose_fix``
    of the pose (the arguments are theirs)."""
    rms = gate(solver, reproject(rig, camera, points_m, pixels, rotation, position_m), max_rms_px, over,
               behind_kind, behind_reason)
    if isinstance(rms, SolveFailure):
        return rms
    return pose_fix(solver, rotation, position_m, rms, velocity_mps, lamps_used, n_observations, **fields)
