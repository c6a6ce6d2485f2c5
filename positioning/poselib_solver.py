"""PoseLib as a solver: generalized (multi-camera) absolute pose with Lemma 1-shifted lamps.

PoseLib (PyPI ``poselib``, the ``compare`` extra) solves
``estimate_generalized_absolute_pose``: gp3p inside LO-RANSAC, then a bundle
refinement, for a rig of pinhole cameras -- the well-kept peer of the rig solver. It has
no rolling-shutter model, so compensation (``positioning.compensation``) hands it the
lamps as the vehicle at ``t_s`` sees them (Lemma 1): X' = p + Rz(-w dt)(X - p - dp),
dt = v_row * t_r, with the velocity from ``frame.velocity_mps`` or the speedometer along
the frame's heading prior (so it needs a heading, like the paper's DLT), and the yaw
rate from the gyro. The turn's anchor p (the vehicle origin) is the frame's position
prior, else a first uncompensated-for-turn solve's answer (an anchor 1 m off moves a
shifted lamp by w dt x 1 m, ~6 mm at 0.2 rad/s).

Its cameras are the rig's (PINHOLE [fx, fy, cx, cy], camera_ext = cam_from_rig with the
rig frame = the vehicle frame), so its answer rig_from_world is the vehicle pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from positioning import compensation, geometry
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Fix, ObservationFrame, SolveFailure

MODULE = "poselib"  # the optional import (pip install -e '.[compare]')


@dataclass(frozen=True)
class PoseLibOptions:
    """Options of the PoseLib solver.

    compensation : shift the lamps by Lemma 1 (False: every row seen at ``t_s``)
    max_reproj_error_px : PoseLib's RANSAC inlier threshold [px] (4 px: between the rig
        solver's inlier threshold, 3 px, and its hypothesis threshold, 9 px)
    max_rms_px : fixes whose inlier reprojection RMS exceeds this are ``high_residual`` [px]
    min_inliers : fewer inlier observations than this is ``no_consensus`` (4: one more
        than gp3p's minimal sample, so the answer is checked by at least one point)
    seed : PoseLib's RANSAC seed
    """

    compensation: bool = True
    max_reproj_error_px: float = 4.0
    max_rms_px: float = 2.0
    min_inliers: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        if not (self.max_reproj_error_px > 0 and self.max_rms_px > 0):
            raise ValueError("max_reproj_error_px and max_rms_px: must be > 0")
        if self.min_inliers < 4:
            raise ValueError(f"min_inliers: must be >= 4, got {self.min_inliers}")


def unavailable_reason() -> str | None:
    """None if PoseLib imports, else why not (one line)."""
    try:
        import poselib  # noqa: F401
    except ImportError as exc:
        return f"PoseLib is not installed ({exc}); install the 'compare' extra: pip install -e '.[compare]'"
    return None


def _poselib_rig(rig: Rig):
    import poselib

    cameras, exts = [], []
    for cam in rig:
        intr = cam.intrinsics
        cameras.append({"model": "PINHOLE", "width": intr.width, "height": intr.height,
                        "params": [*intr.focal_length_px, *intr.principal_point_px]})
        T = cam.camera_from_vehicle  # cam_from_rig: the rig frame is the vehicle frame
        ext = poselib.CameraPose()
        ext.R, ext.t = T[:3, :3], T[:3, 3]
        exts.append(ext)
    return cameras, exts


def solve_poselib(frame: ObservationFrame, rig: Rig, lamps: LampMap, options: PoseLibOptions = PoseLibOptions(),
                  name: str = "poselib") -> Fix | SolveFailure:
    """Vehicle pose at ``frame.t_s`` by PoseLib's generalized absolute pose.

    Fails with ``unsupported`` (PoseLib not installed; a camera not in the rig),
    ``no_prior`` (compensation without a heading or a speed), ``too_few_lamps`` (fewer
    than 4 observations of 3 known lamps), ``no_consensus`` (too few inliers),
    ``high_residual`` (inlier RMS above ``options.max_rms_px``).
    """
    o = options
    missing = unavailable_reason()
    if missing:
        return SolveFailure(name, "unsupported", missing)
    import poselib

    names = set(rig.names)
    alien = sorted({d.camera for d in frame.detections if d.camera not in names})
    if alien:
        return SolveFailure(name, "unsupported", f"detections from cameras not in the rig: {alien}")
    per_cam = [[d for d in frame.detections if d.camera == cam.name and lamps.has(d.lamp_id)] for cam in rig]
    n_obs = sum(len(p) for p in per_cam)
    n_lamps = len({d.lamp_id for p in per_cam for d in p})
    if n_obs < 4 or n_lamps < 3:
        return SolveFailure(name, "too_few_lamps", f"{n_obs} observations of {n_lamps} known lamps (need >= 4 of >= 3)")
    velocity = None
    if o.compensation:
        if frame.velocity_mps is not None:
            velocity = np.asarray(frame.velocity_mps, dtype=float)
        elif frame.speed_mps is None or frame.heading_rad is None:
            return SolveFailure(name, "no_prior", "compensation needs velocity_mps, or speed_mps and heading_rad")
        else:
            velocity = compensation.velocity_along(frame.heading_rad, frame.speed_mps)
    yaw_rate = float(frame.yaw_rate_rps or 0.0) if o.compensation else 0.0
    uv = [np.array([d.pixel for d in p], dtype=float).reshape(-1, 2) for p in per_cam]
    X = [lamps.position_of([d.lamp_id for d in p]) if p else np.zeros((0, 3)) for p in per_cam]
    dt = [compensation.row_times_s([d.row for d in p], cam.intrinsics.row_time_s) for p, cam in zip(per_cam, rig)]
    cameras, exts = _poselib_rig(rig)
    ransac = {"max_reproj_error": float(o.max_reproj_error_px), "seed": int(o.seed)}

    def shifted(w, anchor):
        if velocity is None:
            return X
        return [compensation.shift_lamps(x, t, velocity, w, anchor) if len(x) else x for x, t in zip(X, dt)]

    def estimate(points3):
        pose, info = poselib.estimate_generalized_absolute_pose(uv, points3, exts, cameras, ransac, {})
        return geometry.invert(geometry.transform(np.asarray(pose.R), np.asarray(pose.t))), info

    anchor = None if frame.position_prior_m is None else np.asarray(frame.position_prior_m, dtype=float)
    if yaw_rate and anchor is None and velocity is not None:  # the turn's anchor from a first solve
        anchor = estimate(shifted(0.0, None))[0][:3, 3]
    pts3 = shifted(yaw_rate, anchor)
    world_from_vehicle, info = estimate(pts3)
    inliers = [np.asarray(m, dtype=bool) for m in info.get("inliers", [])]
    n_in = int(sum(m.sum() for m in inliers))
    if n_in < o.min_inliers:
        return SolveFailure(name, "no_consensus", f"{n_in} of {n_obs} observations are PoseLib inliers "
                                                  f"(need {o.min_inliers})")
    errors, used = [], set()
    for cam, u, x, p, m in zip(rig, uv, pts3, per_cam, inliers):
        if not m.any():
            continue
        px = cam.project_world(world_from_vehicle, x[m])
        errors.append(np.linalg.norm(px - u[m], axis=1))
        used |= {d.lamp_id for d, keep in zip(p, m) if keep}
    e = np.concatenate(errors)
    rms = float(np.sqrt(np.mean(e**2)))
    if not np.isfinite(rms):
        return SolveFailure(name, "no_convergence", "solution puts lamps behind a camera")
    if rms > o.max_rms_px:
        return SolveFailure(name, "high_residual", f"reprojection RMS {rms:.3g} px > {o.max_rms_px:g} px over {n_in} inliers")
    R = world_from_vehicle[:3, :3]
    return Fix(
        solver=name,
        position_m=world_from_vehicle[:3, 3].copy(),
        rotation=R,
        heading_rad=geometry.heading_of(R),
        reprojection_rms_px=rms,
        velocity_mps=None if velocity is None else velocity.copy(),
        yaw_rate_rps=yaw_rate if o.compensation else None,
        lamps_used=tuple(sorted(int(i) for i in used)),
        n_observations=n_in,
        n_rejected=n_obs - n_in,
    )
