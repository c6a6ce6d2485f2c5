"""Truth projection with the rolling shutter: where, and when, each row saw a point.

A point that lands on row v was seen at ``t0_s + v * row_time_s``; but v itself
depends on where the vehicle was then, so v solves v = proj_v(pose(t0 + v * row_time)).
The map is a contraction (a row time moves the image by far less than a row), so a
few fixed-point iterations converge to 1e-6 px.
"""

from __future__ import annotations

import numpy as np

from drive_sim.world.trajectory import Trajectory
from positioning import geometry
from positioning.camera import RigCamera


def project_rolling(
    camera: RigCamera,
    trajectory: Trajectory,
    points_world: np.ndarray,
    t0_s: float,
    iterations: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """Rolling-shutter projection of world points.

    camera : the rig camera (intrinsics, mounting)
    trajectory : truth vehicle trajectory
    points_world : array, shape (N, 3), world frame [m]
    t0_s : time at which row 0 sees the scene [s] (frame start, or the middle of
        row 0's exposure for blob centroids)

    Returns (uv, t_seen): image pixels (N, 2) [px], through the lens distortion of the
    camera (``CameraIntrinsics.distort``: a row is a row of the sensor), and the instant
    each point was seen (N,) [s]. Points behind the camera (or beyond the lens model's
    fold) give NaN.
    """
    pts = geometry.check_points(points_world, "points_world")
    intr = camera.intrinsics
    t = np.full(len(pts), float(t0_s))
    uv = np.full((len(pts), 2), np.nan)
    for _ in range(iterations):
        T = trajectory.world_from_vehicle(t) @ camera.vehicle_from_camera  # (N, 4, 4) world_from_camera
        R, c = T[:, :3, :3], T[:, :3, 3]
        p_cam = np.einsum("nji,nj->ni", R, pts - c)  # R^T (X - c)
        uv = intr.distort(intr.project(p_cam))  # the image pixel: the lens's (identity without distortion)
        v = np.where(np.isfinite(uv[:, 1]), uv[:, 1], 0.0)
        t_new = t0_s + v * intr.row_time_s
        if np.allclose(t_new, t, atol=1e-12, rtol=0):
            break
        t = t_new
    return uv, t
