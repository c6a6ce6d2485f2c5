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

import functools
from dataclasses import dataclass

import numpy as np

from positioning import compensation, reprojection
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


@functools.lru_cache(maxsize=16)
def _poselib_rig(rig: Rig) -> tuple[list, list]:
    """The rig in PoseLib's terms, once per rig (a Rig is immutable): its camera dicts
    (PINHOLE [fx, fy, cx, cy]) and ``poselib.CameraPose`` cam_from_rig of each, the rig
    frame being the vehicle frame."""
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

    index = {cam.name: k for k, cam in enumerate(rig)}
    alien = sorted({d.camera for d in frame.detections if d.camera not in index})
    if alien:
        return SolveFailure(name, "unsupported", f"detections from cameras not in the rig: {alien}")
    known = [d for d in frame.detections if lamps.has(d.lamp_id)]
    by_camera = np.argsort([index[d.camera] for d in known], kind="stable")  # each camera's in the frame's order
    keep = [known[i] for i in by_camera]
    n_obs, n_lamps = len(keep), len({d.lamp_id for d in keep})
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
    pl_cameras, pl_exts = _poselib_rig(rig)
    ra = rig.arrays
    cam = np.array([index[d.camera] for d in keep], dtype=np.int64)
    split = np.cumsum(np.bincount(cam, minlength=len(rig)))[:-1]  # where each camera's observations start
    uv = np.array([d.pixel for d in keep], dtype=float)
    X = lamps.position_of([d.lamp_id for d in keep])
    dt = compensation.row_times_s([d.row for d in keep], ra.row_time_s[cam])
    ransac = {"max_reproj_error": float(o.max_reproj_error_px), "seed": int(o.seed)}

    def shifted(w, anchor):
        return X if velocity is None else compensation.shift_lamps(X, dt, velocity, w, anchor)

    def estimate(points3):
        pose, info = poselib.estimate_generalized_absolute_pose(np.split(uv, split), np.split(points3, split),
                                                                pl_exts, pl_cameras, ransac, {})
        return np.asarray(pose.R), np.asarray(pose.t), info  # vehicle_from_world

    anchor = None if frame.position_prior_m is None else np.asarray(frame.position_prior_m, dtype=float)
    if yaw_rate and anchor is None and velocity is not None:  # the turn's anchor from a first solve
        R_vw, t_vw, _ = estimate(shifted(0.0, None))
        anchor = -R_vw.T @ t_vw
    pts3 = shifted(yaw_rate, anchor)
    R_vw, t_vw, info = estimate(pts3)
    inl = np.flatnonzero(np.concatenate([np.asarray(m, dtype=bool) for m in info.get("inliers", [])] or [[]]))
    n_in = len(inl)
    if n_in < o.min_inliers:
        return SolveFailure(name, "no_consensus", f"{n_in} of {n_obs} observations are PoseLib inliers "
                                                  f"(need {o.min_inliers})")
    R = R_vw.T  # world_from_vehicle
    return reprojection.finish(
        name, rig, cam[inl], pts3[inl], uv[inl], R, -R @ t_vw, o.max_rms_px, f"{n_in} inliers",
        velocity_mps=velocity, lamps_used=[keep[i].lamp_id for i in inl], n_observations=n_in,
        yaw_rate_rps=yaw_rate if o.compensation else None, n_rejected=n_obs - n_in)
