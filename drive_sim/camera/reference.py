"""Algorithm 1 of the paper (LED image replication), implemented literally: the oracle.

For every global sub-period T_i of the frame's exposure window: the camera pose from
the trajectory at that instant, the projection of the 4 corners of every lamp
(LEDS_PROJECTION), the mask of pixels whose centre is inside a lamp's projected quad
(exposed_pxs), the mask of rows on exposure (on_exp_pxs), and LED_exptime += T_i where
both hold, weighted by the lamp's luminance and waveform (``drive_sim.camera.exposure``).
``coverage = "area"``: += T_i times each pixel's covered fraction, by brute force
(16 x 16 samples per pixel), with the lens blur spreading each sample's light.
Then BG_exptime = ones * exp_time, the noise, and GRAY_SCALE.

It touches the whole frame at every sub-period, so it is slow by nature (about 0.5 s
a frame at 900x600, 5 s at 3600x2400 for Table 1); use it at small resolutions to
check ``drive_sim.camera.render`` against. The one
liberty taken: the point-in-quad test is evaluated only for the pixel centres (or
samples) inside the quad's bounding box (no other can be inside), then written into
the frame.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from drive_sim.camera import exposure as ex
from drive_sim.world.trajectory import Trajectory
from positioning.camera import RigCamera
from positioning.lamps import LampMap


AREA_SAMPLES = 16  # area coverage: samples per pixel side (16 x 16 per pixel, brute force)


def _inside_quad(quad: np.ndarray, width: int, height: int, samples: int = 1):
    """Pixels covered by the convex quad (4,2) [px]: (first row, first column, inside
    mask of the box's samples (rows * samples, cols * samples)), or None when the box
    misses the frame. ``samples = 1``: the pixel centres (Algorithm 1); n: the centres of
    each pixel's n x n sub-squares. Inside includes the edges."""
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
    return v0, u0, pos | neg


def _response(start: int, n_px: int, samples: int, sigma_px: float, size: int) -> tuple[int, np.ndarray]:
    """(first pixel, matrix (pixels, n_px * samples)): the share of each sample's light
    (a point at its position, weight 1 / samples) that pixel p receives along one axis:
    its interval [p - 1/2, p + 1/2] under a Gaussian of sigma_px [px] centred on the
    sample (sigma 0: 1 in the sample's own pixel). Pixels within the frame (0 .. size - 1)."""
    y = start + ((np.arange(n_px * samples) + 0.5) / samples - 0.5)  # sample positions [px]
    reach = int(np.ceil(4.0 * sigma_px + 1.0)) if sigma_px > 0 else 0
    p0, p1 = max(start - reach, 0), min(start + n_px - 1 + reach, size - 1)
    p = np.arange(p0, p1 + 1, dtype=float)[:, None]
    if sigma_px > 0:
        share = stats.norm.cdf((p + 0.5 - y) / sigma_px) - stats.norm.cdf((p - 0.5 - y) / sigma_px)
    else:
        share = (np.floor(y + 0.5) == p).astype(float)
    return p0, share / samples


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
    model's coverage (``AREA_SAMPLES`` x ``AREA_SAMPLES`` supersampling for "area"; the
    lens blur spreads each sample's light over the pixels, an exact Gaussian integral
    per pixel) and blooming."""
    intr = camera.intrinsics
    W, H = intr.width, intr.height
    samples = AREA_SAMPLES if model.coverage == "area" else 1
    sp = ex.sub_periods(intr, t_frame_s, time_step_s)
    corners = lamps.corners_m()
    waveforms = waveforms or {}
    weights = np.stack([  # (N, n) L_j * w_j(t_k) * T_i
        lamps.luminance_cd_m2[j] * ex.waveform_values(waveforms.get(int(i)), sp.times_s, sp.step_s) * sp.step_s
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
            hit = _inside_quad(uv[j], W, H, samples)  # exposed_pxs of lamp j (its samples)
            if hit is None:
                continue
            v0, u0, inside = hit
            inside = inside & np.repeat(on_exp[v0:v0 + inside.shape[0] // samples], samples)[:, None]  # eff_exp_pxs
            if not inside.any():
                continue
            # its light on the pixels: each sample's share (lens blur included), summed
            r0, Ry = _response(v0, inside.shape[0] // samples, samples, model.psf_sigma_px, H)
            c0, Rx = _response(u0, inside.shape[1] // samples, samples, model.psf_sigma_px, W)
            cover = Ry @ inside @ Rx.T
            rs, cs = slice(r0, r0 + cover.shape[0]), slice(c0, c0 + cover.shape[1])
            target = led
            if blooming:
                target = per_lamp.setdefault(j, np.zeros((H, W)))
                n_r, n_c = inside.shape[0] // samples, inside.shape[1] // samples  # lit pixels (before the blur)
                lit.setdefault(j, np.zeros((H, W), bool))[v0:v0 + n_r, u0:u0 + n_c] |= inside.reshape(
                    n_r, samples, n_c, samples).any(axis=(1, 3))
            target[rs, cs] += cover * weights[j, k]  # LED_exptime[eff] += T_i
    for j, hj in per_lamp.items():
        rows, cols = np.flatnonzero(lit[j].any(axis=1)), np.flatnonzero(lit[j].any(axis=0))
        sigma = model.blooming_sigma(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1)
        led += ex.bloom(hj, sigma)
    return led


def reference_frame(camera: RigCamera, model: ex.ExposureModel, trajectory: Trajectory, t_frame_s: float, lamps: LampMap,
                    waveforms: dict | None = None, frame_index: int = 0, time_step_s: float = 0.0) -> np.ndarray:
    """One camera frame (H, W) uint8 by the literal Algorithm 1 with the camera's model."""
    intr = camera.intrinsics
    led = led_exposure_reference(camera, trajectory, t_frame_s, lamps, model, waveforms, time_step_s).ravel()
    flat = np.flatnonzero(led)
    # BG_exptime = ones * exp_time, LED_exptime, the noise, GRAY_SCALE
    return model.frame(camera.name, frame_index, (intr.height, intr.width), flat, led[flat])


def render_camera_reference(
    scenario,
    camera: RigCamera,
    trajectory: Trajectory,
    t_frame_s: float,
    lamps: LampMap | None = None,
    waveforms: dict | None = None,
    frame_index: int = 0,
) -> np.ndarray:
    """``reference_frame`` with the camera's model from the scenario (same signature and,
    within rounding ties, same pixels as ``drive_sim.camera.render.render_camera`` in "centre"
    coverage; within the supersampling error in "area")."""
    lamps = scenario.lamp_map() if lamps is None else lamps
    model = ex.ExposureModel.for_camera(camera.intrinsics, scenario.effects, scenario.seed)
    return reference_frame(camera, model, trajectory, t_frame_s, lamps, waveforms, frame_index, scenario.render.time_step_s)
