"""Projected-point observations (no images): the fast path for solver tests, the
solver comparison and the paper's sweeps.

Each visible lamp centre is projected with the rolling shutter (``project_rolling``),
perturbed by Gaussian centroid noise, optionally given a wrong lamp ID, and handed to
the receiver as an ``ObservationFrame`` with a biased speedometer and a gyro reading.
"""

from __future__ import annotations

import numpy as np

from drive_sim.camera.projection import project_rolling
from drive_sim.world.trajectory import Trajectory, VehicleState
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Detection, ObservationFrame


def observe(
    rig: Rig,
    lamps: LampMap,
    trajectory: Trajectory,
    t0_s: float,
    rng: np.random.Generator,
    noise_px: float = 0.3,
    speed_scale: float = 1.0,
    wrong_id_fraction: float = 0.0,
    gyro_noise_rps: float = 0.0,
    margin_px: float = 2.0,
    max_range_m: float = 250.0,
) -> tuple[ObservationFrame, VehicleState]:
    """One rig frame of projected lamp centres.

    t0_s : time row 0 sees the scene [s] (the frame's ``t_s`` for the receiver)
    noise_px : std of the Gaussian centroid noise per axis [px]
    speed_scale : speedometer reading / true speed (1.10 = reads 10 % high)
    wrong_id_fraction : fraction of detections whose lamp ID is replaced by another
        lamp's (of the same frame) -- what a failed VLC decode does
    max_range_m : lamps farther than this from the vehicle are not seen [m]

    Returns the observation frame and the truth state at ``t0_s``.
    """
    truth = trajectory.state(t0_s)
    near = np.linalg.norm(lamps.positions_m[:, :2] - truth.position_m[:2], axis=1) < max_range_m
    ids, pos = lamps.ids[near], lamps.positions_m[near]
    detections: list[Detection] = []
    for cam in rig:
        uv, _ = project_rolling(cam, trajectory, pos, t0_s)
        ok = cam.intrinsics.in_image(uv, margin_px)
        uv = uv[ok] + rng.normal(0.0, noise_px, size=(int(ok.sum()), 2))
        for lamp_id, (u, v) in zip(ids[ok], uv):
            detections.append(Detection(cam.name, int(lamp_id), (float(u), float(v))))
    if wrong_id_fraction > 0 and len(detections) > 1:
        seen = sorted({d.lamp_id for d in detections})
        n_wrong = int(round(wrong_id_fraction * len(detections)))
        for k in rng.choice(len(detections), size=n_wrong, replace=False):
            d = detections[k]
            others = [i for i in seen if i != d.lamp_id] or [int(lamps.ids[0])]
            detections[k] = Detection(d.camera, int(rng.choice(others)), d.pixel)
    frame = ObservationFrame(
        t_s=float(t0_s),
        detections=tuple(detections),
        speed_mps=truth.speed_mps * speed_scale,
        heading_rad=truth.heading_rad,
        yaw_rate_rps=truth.yaw_rate_rps + (rng.normal(0.0, gyro_noise_rps) if gyro_noise_rps > 0 else 0.0),
    )
    return frame, truth
