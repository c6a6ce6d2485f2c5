"""Algorithm 1 of the paper (LED image replication), implemented literally: the oracle.

For every global sub-period T_i of the frame's exposure window: the camera pose from
the trajectory at that instant, the projection of the 4 corners of every lamp
(LEDS_PROJECTION), the mask of pixels whose centre is inside a lamp's projected quad
(exposed_pxs), the mask of rows on exposure (on_exp_pxs), and LED_exptime += T_i where
both hold (``coverage = "area"``: += T_i times each pixel's covered fraction, by brute
force 16 x 16 supersampling) (weighted by the lamp's luminance and waveform, ``drive_sim.exposure``).
Then BG_exptime = ones * exp_time, the noise, and GRAY_SCALE.

It touches the whole frame at every sub-period, so it is slow by nature (about 0.5 s
a frame at 900x600, 5 s at 3600x2400 for Table 1); use it at small resolutions to
check ``drive_sim.render`` against. The one
liberty taken: the point-in-quad test is evaluated only for pixel centres inside the
quad's bounding box (no other pixel can be inside), then written into the frame mask.
"""

from __future__ import annotations

import numpy as np

from drive_sim import exposure as ex
from drive_sim.trajectory import Trajectory
from positioning.camera import RigCamera
from positioning.lamps import LampMap


AREA_SAMPLES = 16  # area coverage: samples per pixel side (16 x 16 per pixel, brute force)


def _inside_quad(quad: np.ndarray, width: int, height: int, samples: int = 1) -> tuple[slice, slice, np.ndarray] | None:
    """Coverage of pixels by the convex quad (4,2) [px]: (row slice, col slice, coverage
    of that box in [0, 1]), or None when the box misses the frame. ``samples = 1``: 1 where
    the pixel centre is inside (or on) the quad (Algorithm 1); n: the fraction of n x n
    points at the centres of the pixel's n x n sub-squares that are inside."""
    u0, v0 = np.floor(quad.min(axis=0) + 0.5).astype(int)  # pixels whose square meets the box
    u1, v1 = np.ceil(quad.max(axis=0) - 0.5).astype(int)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, width - 1), min(v1, height - 1)
    if u0 > u1 or v0 > v1:
        return None
    sub = (np.arange(samples) + 0.5) / samples - 0.5  # sample offsets from the pixel centre [px]
    uu, vv = np.meshgrid((np.arange(u0, u1 + 1)[:, None] + sub).ravel(), (np.arange(v0, v1 + 1)[:, None] + sub).ravel())
    pos = np.ones(uu.shape, bool)
    neg = np.ones(uu.shape, bool)
    for a, b in zip(quad, np.roll(quad, -1, axis=0)):
        cross = (b[0] - a[0]) * (vv - a[1]) - (b[1] - a[1]) * (uu - a[0])  # (b - a) x (p - a)
        pos &= cross >= 0
        neg &= cross <= 0
    inside = pos | neg
    cover = inside.reshape(v1 - v0 + 1, samples, u1 - u0 + 1, samples).mean(axis=(1, 3))
    return slice(v0, v1 + 1), slice(u0, u1 + 1), cover


def led_exposure_reference(
    camera: RigCamera,
    trajectory: Trajectory,
    t_frame_s: float,
    lamps: LampMap,
    model: ex.ExposureModel,
    waveforms: dict | None = None,
    time_step_s: float = 0.0,
) -> np.ndarray:
    """LED luminous exposure (H, W) [cd s/m^2] by Algorithm 1 (lines 8-19), with the
    model's coverage (``AREA_SAMPLES`` x ``AREA_SAMPLES`` supersampling for "area"),
    blooming and lens blur included."""
    intr = camera.intrinsics
    W, H = intr.width, intr.height
    samples = AREA_SAMPLES if model.coverage == "area" else 1
    sp = ex.sub_periods(intr, t_frame_s, time_step_s)
    corners = lamps.corners_m()
    waveforms = waveforms or {}
    weights = np.stack([  # (N, n) L_j * w_j(t_k) * T_i
        lamps.luminance_cd_m2[j] * ex.waveform_values(waveforms.get(int(i)), sp.times_s) * sp.step_s
        for j, i in enumerate(lamps.ids)
    ]) if len(lamps) else np.zeros((0, len(sp.times_s)))
    blooming = model.blooming_level > 1.0
    led = np.zeros((H, W))  # LED_exptime (as luminous exposure)
    per_lamp: dict[int, np.ndarray] = {}  # each lamp's own exposure, for blooming
    lit: dict[int, np.ndarray] = {}
    for k in range(len(sp.offsets_s)):  # while current_time < T_end
        on_exp = sp.rows_on_exposure(k)  # on_exp_pxs (rows)
        if not on_exp.any():
            continue
        pose = trajectory.world_from_vehicle(np.array([sp.times_s[k]]))  # cam_pos at T_i
        R, c = ex.camera_from_world(camera, pose)
        uv, valid = ex.project_faces(camera, np.repeat(R, len(corners), 0), np.repeat(c, len(corners), 0), corners)
        for j in np.flatnonzero(valid):
            hit = _inside_quad(uv[j], W, H, samples)  # exposed_pxs of lamp j (its coverage)
            if hit is None:
                continue
            rs, cs, cover = hit
            eff = cover * on_exp[rs, None]  # eff_exp_pxs
            if not eff.any():
                continue
            target = led
            if blooming:
                target = per_lamp.setdefault(j, np.zeros((H, W)))
                lit.setdefault(j, np.zeros((H, W), bool))[rs, cs] |= eff > 0
            target[rs, cs] += eff * weights[j, k]  # LED_exptime[eff] += T_i
    for j, hj in per_lamp.items():
        rows, cols = np.flatnonzero(lit[j].any(axis=1)), np.flatnonzero(lit[j].any(axis=0))
        sigma = model.blooming_sigma(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1)
        led += ex.spread(hj, sigma, 0.0)
    return ex.spread(led, 0.0, model.psf_sigma_px)


def render_camera_reference(
    scenario,
    camera: RigCamera,
    trajectory: Trajectory,
    t_frame_s: float,
    lamps: LampMap | None = None,
    waveforms: dict | None = None,
    frame_index: int = 0,
) -> np.ndarray:
    """One camera frame (H, W) uint8 by the literal Algorithm 1 (same signature and,
    within rounding ties, same pixels as ``drive_sim.render.render_camera`` in "centre"
    coverage; within the supersampling error in "area")."""
    from drive_sim.render import CameraRenderer  # (render imports this module lazily too)

    return CameraRenderer.for_scenario(scenario.replace(render__renderer="reference"), camera, lamps).render(
        trajectory, t_frame_s, frame_index, waveforms)
