"""Held-out check of the camera model: rendered, detected blob centroids against the
independent rolling-shutter truth projection (``drive_sim.camera.projection``).

The renderer and the truth projection share no code past the pinhole: the renderer
projects each face's corners per sub-period and integrates coverage; the truth solves
v = proj_v(pose(t0 + v row_time)) for the face centre. A blob's centroid and the
projected centre differ by the pixel sampling (what this measures) and by the
perspective of the face (its image's area centroid is not the image of its centre:
about 0.1 px at 13 m, below 0.01 px beyond 40 m on Table 1, ``perspective_offset_px``).

Used by ``tests/test_render_camera.py`` (acceptance bounds) and
``docs/centroid_error.py`` (the plot in docs/results.md).
"""

from __future__ import annotations

import dataclasses

from dataclasses import dataclass

import numpy as np

from drive_sim.run import ids as ids_mod
from drive_sim.camera import render
from drive_sim.world.road import build_world
from positioning.camera import face_offset_px
from positioning.detect import detect


@dataclass(frozen=True)
class CentroidCheck:
    """Every lamp the truth projection puts in a camera's image, over a drive's frames.

    distance_m : (N,) distance from the camera to the lamp centre [m]
    width_px : (N,) the face's image width, size * f / depth [px]
    error_px : (N, 2) detected centroid (``Blob.pixel``) minus the projected centre
        (u, v) [px]; NaN where no blob was labelled with the lamp (missing)
    """

    distance_m: np.ndarray
    width_px: np.ndarray
    error_px: np.ndarray

    @property
    def detected(self) -> np.ndarray:
        return np.isfinite(self.error_px[:, 0])

    @property
    def error_norm_px(self) -> np.ndarray:
        return np.linalg.norm(self.error_px, axis=1)


def check_centroids(scenario, frames: int, min_pixels: int | None = None) -> CentroidCheck:
    """Render ``frames`` frames of ``scenario`` (both cameras), detect the blobs
    (the receiver's detector with the scenario's ``[positioning.detect]``, ``min_pixels``
    in place of its own if given),
    label them with the truth lamp they cover (``drive_sim.run.ids``) and compare each
    centroid with the lamp's rolling-shutter projected centre."""
    options = scenario.positioning.detect
    if min_pixels is not None:
        options = dataclasses.replace(options, min_pixels=min_pixels)
    traj = build_world(scenario).trajectory
    lamps = scenario.lamp_map()
    renderer = render.RigRenderer(scenario, lamps)
    interval = scenario.drive.frame_interval_s
    size_m = np.broadcast_to(lamps.size_m, (len(lamps),))
    dist, width, err = [], [], []
    for k in range(frames):
        t_frame = k * interval
        images = renderer.render(traj, t_frame, frame_index=k)
        for cam in renderer.rig:
            truth = {t.lamp_id: t for t in render.visible_truth(scenario, cam, traj, t_frame, lamps)}
            blobs = detect(images[cam.name], options, cam.intrinsics.gamma).blobs
            labelled, _ = ids_mod.truth_ids(cam.name, blobs, {i: t.centre_px for i, t in truth.items()})
            seen = {d.lamp_id: d.pixel for d in labelled}
            for lamp_id, t in truth.items():
                j = int(np.flatnonzero(lamps.ids == lamp_id)[0])
                T = traj.world_from_vehicle(np.array([t.t_seen_s]))[0] @ cam.vehicle_from_camera
                p = T[:3, :3].T @ (lamps.positions_m[j] - T[:3, 3])  # camera frame [m]
                dist.append(float(np.linalg.norm(p)))
                width.append(float(size_m[j] * cam.intrinsics.focal_length_px[0] / p[2]))
                pix = seen.get(lamp_id)
                err.append((np.nan, np.nan) if pix is None else (pix[0] - t.centre_px[0], pix[1] - t.centre_px[1]))
    return CentroidCheck(np.array(dist), np.array(width), np.array(err, float).reshape(-1, 2))


def perspective_offset_px(camera, world_from_vehicle: np.ndarray, corners_world: np.ndarray, centre_world: np.ndarray) -> np.ndarray:
    """Area centroid of a face's projected quad minus the projection of its centre (u, v)
    [px], for a static camera: where a uniformly bright face's blob centroid sits
    relative to the projected centre (``positioning.camera.face_offset_px``, which the
    receiver's ``face_centroid`` applies; ``centre_world`` is the corners' mean)."""
    return face_offset_px(camera, world_from_vehicle, np.asarray(corners_world, float)[None])[0]
