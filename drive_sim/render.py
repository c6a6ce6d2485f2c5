"""The fast renderer: Algorithm 1's physics, touching only the pixels lamps can reach.

Same sub-periods, row windows, coverage rule, luminous exposure, noise, grey level and
blooming as the literal ``drive_sim.reference`` (all in ``drive_sim.exposure``); what
differs is the bookkeeping:

1. Cull: every lamp's centre is projected at 5 instants spread over the frame's
   exposure window, with a bounding circle of its face; lamps whose (motion-padded)
   box misses the image are dropped, and the rest give the rows they can reach.
2. Pairs (lamp, sub-period k) for the sub-periods of those rows only; the 4 corners
   projected with the pose at the middle of sub-period k.
3. Triples (lamp, k, row) for rows both on exposure during k and crossed by the quad;
   on each such row the quad's x-span on the pixel-centre line y = row gives the
   covered columns ceil(x_min) .. floor(x_max) (pixel centres inside or on the quad).
4. Per lamp, a difference array over its own box (+w at the first column, -w one past
   the last; w = L * waveform(t_k) * T) and a cumulative sum along rows gives the
   luminous exposure; an integer twin counts covering sub-periods, so "lit" is exact.
5. Blooming on each lamp's padded patch, noise looked up from the seeded texture at the
   lit pixels only, grey level; the background is one flat fill (or the cached
   noisy background rolled to the frame's offset when the noise can change its level).

Coverage: a pixel is lit during a sub-period iff its centre is inside the projected
face (point sampling, as Algorithm 1). A horizontal face seen from below at distance d
is h L f / d^2 pixels tall (h height above the camera, L side): Table 1 (h = 5.7 m,
L = 0.3 m, f = 3500 px) gives 0.27 px at 150 m and 0.1 px at 250 m. Such a face
lights a row only while its quad straddles that row's centre line, so it shows as a
1-row streak in some frames and vanishes in others (it flickers as it moves). On the
Table 1 drive (cam1, 20 frames) lamps in view rendered at least one pixel: 100 % within
50 m, 93 % at 50-100 m, 38 % at 100-150 m, 25 % at 150-200 m, about 10 % beyond.
Real pixels integrate area and would show a dim dot instead; an area-coverage
(supersampled) mode is not implemented. ``visible_truth`` still lists such lamps
(their centre is in the image): the receiver must cope with lamps it cannot see.

Waveforms are called with arrays of instants and must be elementwise (the fast
renderer asks only for the instants it needs, the reference for all of them).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import secrets
import weakref
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drive_sim import exposure as ex
from drive_sim.projection import project_rolling
from drive_sim.trajectory import Trajectory
from positioning.camera import RigCamera
from positioning.lamps import LampMap

_CULL_SAMPLES = 5  # instants over the exposure window at which lamps are culled
_MAX_TRIPLES = 1_000_000  # (lamp, sub-period, row) triples handled at once (about)


@dataclass(frozen=True)
class LampTruth:
    """A lamp whose centre the camera sees: id, rolling-shutter projected centre
    (u, v) [px] (row 0 at the middle of its exposure), and the instant it was seen [s]."""

    lamp_id: int
    centre_px: tuple[float, float]
    t_seen_s: float


def _lamp_rows(camera: RigCamera, R: np.ndarray, c: np.ndarray, lamps: LampMap):
    """Cull: (kept lamp indices (M,), first row (M,), last row (M,)) of lamps that can
    reach the image, from poses R (S,3,3), c (S,3) at ``_CULL_SAMPLES`` instants spread
    over the exposure window. Each face is bounded by the circle of its half-diagonal
    h seen at depth z - h, padded by the image motion between samples (conservative;
    a face within h of the camera plane is not drawn, as behind-camera faces)."""
    intr = camera.intrinsics
    W, H = intr.width, intr.height
    (fx, fy), (cx, cy) = intr.focal_length_px, intr.principal_point_px
    p = (lamps.positions_m[None, :, :] - c[:, None, :]) @ R  # (S, N, 3) camera frame [m]
    half = lamps.size_m * np.sqrt(0.5)  # half-diagonal [m]
    z = p[..., 2]
    near = z - half
    valid = near > 1e-6
    zc = np.where(valid, z, np.nan)
    r = half / np.where(valid, near, np.nan)  # bound of the face's angular radius
    u, v = fx * p[..., 0] / zc + cx, fy * p[..., 1] / zc + cy
    ru, rv = fx * r, fy * r
    step_u = np.abs(np.diff(u, axis=0))  # motion between samples pads the box
    step_v = np.abs(np.diff(v, axis=0))
    pad_u = 1.0 + np.where(np.isnan(step_u), 0.0, step_u).max(axis=0)
    pad_v = 1.0 + np.where(np.isnan(step_v), 0.0, step_v).max(axis=0)
    u_lo = np.where(valid, u - ru, np.inf).min(axis=0) - pad_u
    u_hi = np.where(valid, u + ru, -np.inf).max(axis=0) + pad_u
    v_lo = np.where(valid, v - rv, np.inf).min(axis=0) - pad_v
    v_hi = np.where(valid, v + rv, -np.inf).max(axis=0) + pad_v
    keep = valid.any(axis=0) & (u_hi >= 0) & (u_lo <= W - 1) & (v_hi >= 0) & (v_lo <= H - 1)
    idx = np.flatnonzero(keep)
    r0 = np.maximum(np.ceil(v_lo[idx]), 0).astype(np.int64)
    r1 = np.minimum(np.floor(v_hi[idx]), H - 1).astype(np.int64)
    ok = r0 <= r1
    return idx[ok], r0[ok], r1[ok]


def _x_spans(uv: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x-span (x_min, x_max) of convex quads uv (T,4,2) on the lines y (T,) [px].

    Closed: a line through a vertex or along an edge touches it. Horizontal edges are
    skipped -- their ends are the ends of the neighbouring edges (a quad flattened to a
    line, seen exactly edge-on, therefore covers nothing)."""
    a, b = uv, uv[:, [1, 2, 3, 0]]
    ya, yb, xa = a[..., 1], b[..., 1], a[..., 0]
    yy = y[:, None]
    crosses = (np.minimum(ya, yb) <= yy) & (yy <= np.maximum(ya, yb)) & (ya != yb)
    slope = np.divide(b[..., 0] - xa, yb - ya, out=np.zeros_like(xa), where=crosses)
    x = xa + (yy - ya) * slope
    lo, hi = np.where(crosses, x, np.inf), np.where(crosses, x, -np.inf)
    return (np.minimum(np.minimum(lo[:, 0], lo[:, 1]), np.minimum(lo[:, 2], lo[:, 3])),
            np.maximum(np.maximum(hi[:, 0], hi[:, 1]), np.maximum(hi[:, 2], hi[:, 3])))


_CORNERS: "weakref.WeakKeyDictionary[LampMap, np.ndarray]" = weakref.WeakKeyDictionary()


def _corners(lamps: LampMap) -> np.ndarray:
    """``lamps.corners_m()``, computed once per lamp map."""
    out = _CORNERS.get(lamps)
    if out is None:
        out = _CORNERS[lamps] = lamps.corners_m()
    return out


def _lamps_exposure(camera, sp, R_all, c_all, corners, lamps, lamp_idx, r0, r1, model, waveforms):
    """Luminous exposure of the lamps ``lamp_idx`` (rows r0..r1 reachable): lists of
    (flat pixel indices, exposure) per lamp patch (a pixel may appear in several)."""
    W, H = camera.intrinsics.width, camera.intrinsics.height
    # --- pairs (lamp, sub-period) ---------------------------------------------------
    k_first, k_stop = sp.first_k[r0], sp.stop_k[r1]
    n_k = np.maximum(k_stop - k_first, 0)
    pair_lamp = np.repeat(np.arange(len(lamp_idx)), n_k)  # index into lamp_idx
    starts = np.repeat(np.cumsum(n_k) - n_k, n_k)
    pair_k = np.repeat(k_first, n_k) + (np.arange(len(pair_lamp)) - starts)
    if len(pair_k) == 0:
        return [], []
    uv, valid = ex.project_faces(camera, R_all[pair_k], c_all[pair_k], corners[lamp_idx[pair_lamp]])

    # --- triples (lamp, sub-period, row) ----------------------------------------------
    v = uv[..., 1]  # (4 columns reduced explicitly: much faster than .min(axis=1) on (P, 4))
    ra = np.maximum(np.ceil(np.minimum(np.minimum(v[:, 0], v[:, 1]), np.minimum(v[:, 2], v[:, 3]))),
                    sp.first_row[pair_k])  # NaN for invalid pairs
    rb = np.minimum(np.floor(np.maximum(np.maximum(v[:, 0], v[:, 1]), np.maximum(v[:, 2], v[:, 3]))),
                    sp.stop_row[pair_k] - 1)
    ra = np.maximum(ra, 0)
    rb = np.minimum(rb, H - 1)
    n_r = np.where(valid & (rb >= ra), rb - ra + 1, 0).astype(np.int64)
    sel = np.flatnonzero(n_r)
    if len(sel) == 0:
        return [], []
    n_r = n_r[sel]
    t_pair = np.repeat(sel, n_r)
    t_start = np.repeat(np.cumsum(n_r) - n_r, n_r)
    y = np.repeat(ra[sel], n_r) + (np.arange(len(t_pair)) - t_start)
    x_lo, x_hi = _x_spans(uv[t_pair], y)
    c0 = np.maximum(np.ceil(x_lo), 0).astype(np.int64)
    c1 = np.minimum(np.floor(x_hi), W - 1).astype(np.int64)
    ok = c0 <= c1
    t_pair, y, c0, c1 = t_pair[ok], y[ok].astype(np.int64), c0[ok], c1[ok]
    if len(t_pair) == 0:
        return [], []

    # weight of each triple: L * waveform(t_k) * T
    lum = lamps.luminance_cd_m2[lamp_idx]
    w_pair = lum[pair_lamp] * sp.step_s
    if waveforms:
        kept = {int(lamps.ids[j]): m for m, j in enumerate(lamp_idx)}
        for lamp_id, fn in waveforms.items():
            m = kept.get(int(lamp_id))
            if m is not None and fn is not None:
                at = pair_lamp == m
                w_pair[at] *= ex.waveform_values(fn, sp.times_s[pair_k[at]])
    w = w_pair[t_pair]
    t_lamp = pair_lamp[t_pair]  # triples stay grouped by lamp (pairs are lamp-major)

    # --- per-lamp boxes, difference arrays, cumulative sums ----------------------------
    change = np.ones(len(t_lamp), bool)  # t_lamp is sorted: group starts where it changes
    change[1:] = t_lamp[1:] != t_lamp[:-1]
    g_first = np.flatnonzero(change)
    g_lamp = t_lamp[g_first]
    g_rmin = np.minimum.reduceat(y, g_first)
    g_rmax = np.maximum.reduceat(y, g_first)
    g_cmin = np.minimum.reduceat(c0, g_first)
    g_cmax = np.maximum.reduceat(c1, g_first)
    g_rows = g_rmax - g_rmin + 1
    g_base = np.cumsum(g_rows) - g_rows
    width = int((g_cmax - g_cmin).max()) + 2
    g_of_t = np.cumsum(change) - 1  # group of each triple
    crow = g_base[g_of_t] + (y - g_rmin[g_of_t])
    i0 = crow * width + (c0 - g_cmin[g_of_t])
    i1 = crow * width + (c1 + 1 - g_cmin[g_of_t])
    size = int(g_rows.sum()) * width
    h = (np.bincount(i0, w, size) - np.bincount(i1, w, size)).reshape(-1, width).cumsum(axis=1)
    cnt = (np.bincount(i0, minlength=size) - np.bincount(i1, minlength=size)).reshape(-1, width).cumsum(axis=1)

    flats, values = [], []
    if model.blooming_level > 1.0:
        for g in range(len(g_lamp)):
            rows_g, cols_g = int(g_rows[g]), int(g_cmax[g] - g_cmin[g] + 1)
            block = np.where(cnt[g_base[g]:g_base[g] + rows_g, :cols_g] > 0, h[g_base[g]:g_base[g] + rows_g, :cols_g], 0.0)
            sigma = model.blooming_sigma(rows_g, cols_g)
            rad = ex.bloom_radius(sigma)
            top, left = max(int(g_rmin[g]) - rad, 0), max(int(g_cmin[g]) - rad, 0)
            bottom, right = min(int(g_rmax[g]) + rad, H - 1), min(int(g_cmax[g]) + rad, W - 1)
            patch = np.zeros((bottom - top + 1, right - left + 1))
            patch[g_rmin[g] - top:g_rmin[g] - top + rows_g, g_cmin[g] - left:g_cmin[g] - left + cols_g] = block
            patch = ex.bloom(patch, sigma)
            rr, cc = np.mgrid[top:bottom + 1, left:right + 1]
            flats.append((rr * W + cc).ravel())
            values.append(patch.ravel())
    else:
        cr, cc = np.nonzero(cnt > 0)
        g = np.searchsorted(g_base, cr, side="right") - 1
        flats.append((g_rmin[g] + cr - g_base[g]) * W + g_cmin[g] + cc)
        values.append(h[cr, cc])
    return flats, values


def led_exposure_sparse(
    camera: RigCamera,
    trajectory: Trajectory,
    t_frame_s: float,
    lamps: LampMap,
    model: ex.ExposureModel,
    waveforms: dict | None = None,
    time_step_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """LED luminous exposure at the pixels lamps reach: (flat pixel indices (M,) into
    the (H, W) frame, row-major; exposure (M,) [cd s/m^2]), blooming included.
    Every pixel not listed has zero LED exposure."""
    intr = camera.intrinsics
    empty = (np.zeros(0, np.int64), np.zeros(0))
    if len(lamps) == 0:
        return empty
    sp = ex.sub_periods(intr, t_frame_s, time_step_s)
    corners = _corners(lamps)
    # camera poses at the middle of every sub-period of the frame (one trajectory call)
    R_all, c_all = ex.camera_from_world(camera, trajectory.world_from_vehicle(sp.times_s))
    cull = np.linspace(0, len(sp.times_s) - 1, _CULL_SAMPLES).round().astype(int)
    lamp_idx, r0, r1 = _lamp_rows(camera, R_all[cull], c_all[cull], lamps)
    if len(lamp_idx) == 0:
        return empty
    # lamps in batches of at most ~_MAX_TRIPLES (lamp, sub-period, row) triples (bound:
    # sub-periods x reachable rows): bounded memory for long exposures (1/15 s at
    # 3600x2400: ~3300 sub-periods per lamp)
    work = np.cumsum((sp.stop_k[r1] - sp.first_k[r0]) * (r1 - r0 + 1))
    if work[-1] <= _MAX_TRIPLES:
        flats, values = _lamps_exposure(camera, sp, R_all, c_all, corners, lamps, lamp_idx, r0, r1, model, waveforms)
    else:
        batch = np.concatenate([[0], work[:-1]]) // _MAX_TRIPLES
        flats, values = [], []
        for b in np.unique(batch):
            m = batch == b
            f, v = _lamps_exposure(camera, sp, R_all, c_all, corners, lamps, lamp_idx[m], r0[m], r1[m], model, waveforms)
            flats += f
            values += v
    if not flats:
        return empty
    flat, val = (flats[0], values[0]) if len(flats) == 1 else (np.concatenate(flats), np.concatenate(values))
    uniq, inv = np.unique(flat, return_inverse=True)
    if len(uniq) != len(flat):  # lamps overlapping in the image add up
        val = np.bincount(inv, val, len(uniq))
        flat = uniq
    return flat, val


def led_exposure_image(camera, trajectory, t_frame_s, lamps, model, waveforms=None, time_step_s=0.0) -> np.ndarray:
    """``led_exposure_sparse`` as a full frame (H, W) [cd s/m^2] (for tests and analysis)."""
    intr = camera.intrinsics
    img = np.zeros(intr.height * intr.width)
    flat, val = led_exposure_sparse(camera, trajectory, t_frame_s, lamps, model, waveforms, time_step_s)
    img[flat] = val
    return img.reshape(intr.height, intr.width)


def render_camera(
    scenario,
    camera: RigCamera,
    trajectory: Trajectory,
    t_frame_s: float,
    lamps: LampMap | None = None,
    waveforms: dict | None = None,
    frame_index: int = 0,
) -> np.ndarray:
    """One rolling-shutter camera frame, uint8 (H, W), by the fast renderer.

    scenario : the Scenario (camera ISO/aperture/gamma, effects, render.time_step_s, seed)
    camera : the rig camera (intrinsics incl. row time and exposure, mounting)
    trajectory : truth vehicle trajectory
    t_frame_s : start of row 0's exposure [s]
    lamps : lamp map (default ``scenario.lamp_map()``)
    waveforms : lamp id -> callable(times (K,) [s]) -> relative intensity (K,) in [0, 1];
        lamps without one are constant (fully on)
    frame_index : frame number; with the scenario seed and camera name it seeds the noise
    """
    lamps = scenario.lamp_map() if lamps is None else lamps
    model = ex.ExposureModel.from_scenario(scenario)
    intr = camera.intrinsics
    H, W = intr.height, intr.width
    bg_off, led_off = ex.noise_offsets(model.seed, camera.name, frame_index, H, W)
    img = ex.background_image(model, intr.exposure_s, H, W, bg_off)
    flat, h = led_exposure_sparse(camera, trajectory, t_frame_s, lamps, model, waveforms, scenario.render.time_step_s)
    if len(flat):
        if model.noise_fraction > 0:
            rows, cols = np.divmod(flat, W)
            tex = ex.noise_texture(model.seed, H, W)
            u_led, u_bg = ex.noise_at(tex, led_off, rows, cols), ex.noise_at(tex, bg_off, rows, cols)
        else:
            u_led = u_bg = None
        img.ravel()[flat] = model.pixel_grey(h, intr.exposure_s, u_led, u_bg)
    return img


def render_rig(
    scenario,
    trajectory: Trajectory,
    t_frame_s: float,
    frame_index: int = 0,
    lamps: LampMap | None = None,
    waveforms: dict | None = None,
) -> dict[str, np.ndarray]:
    """Every rig camera's frame {name: uint8 (H, W)}, by ``scenario.render.renderer``
    ("fast": ``render_camera``; "reference": the literal Algorithm 1)."""
    lamps = scenario.lamp_map() if lamps is None else lamps
    if scenario.render.renderer == "reference":
        from drive_sim.reference import render_camera_reference as fn
    else:
        fn = render_camera
    return {cam.name: fn(scenario, cam, trajectory, t_frame_s, lamps, waveforms, frame_index)
            for cam in scenario.rig_model()}


def visible_truth(scenario, camera: RigCamera, trajectory: Trajectory, t_frame_s: float, lamps: LampMap | None = None) -> list[LampTruth]:
    """Lamps whose centre is in the image and in front of the camera, with their
    rolling-shutter projected centre (row 0 seen at t_frame + exposure / 2)."""
    lamps = scenario.lamp_map() if lamps is None else lamps
    if len(lamps) == 0:
        return []
    uv, t_seen = project_rolling(camera, trajectory, lamps.positions_m, t_frame_s + camera.intrinsics.exposure_s / 2)
    ok = camera.intrinsics.in_image(uv)
    return [LampTruth(int(lamps.ids[i]), (float(uv[i, 0]), float(uv[i, 1])), float(t_seen[i])) for i in np.flatnonzero(ok)]


def render_command(scenario_path, at_s: float, out_dir) -> Path:
    """``drive-sim render``: both cameras' frames at frame start ``at_s`` [s] as
    ``<camera>.png`` plus ``truth.json``, written to a temporary directory and moved
    into ``out_dir`` (so a failure leaves nothing half-written). Returns ``out_dir``.

    The noise uses frame index round(at_s / frame interval), i.e. the drive loop's
    frame at that time. Raise ScenarioError / InputError (one line) on bad input.
    """
    from drive_sim import scenario as scenario_mod
    from drive_sim.cli import InputError
    from drive_sim.world import build_world

    sc = scenario_mod.load(scenario_path)
    if not (isinstance(at_s, (int, float)) and math.isfinite(at_s) and at_s >= 0):
        raise InputError(f"--at-s: must be a finite number >= 0, got {at_s!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    parent = out.resolve().parent
    if not parent.is_dir():
        raise InputError(f"{out}: parent directory does not exist")
    last_s = (sc.drive.n_frames - 1) * sc.drive.frame_interval_s
    if at_s > last_s + 1e-9:
        raise InputError(f"--at-s: {at_s:g} s is after the drive's last frame start ({last_s:g} s)")
    traj = build_world(sc).trajectory
    frame_index = int(round(at_s / sc.drive.frame_interval_s))
    images = render_rig(sc, traj, at_s, frame_index=frame_index)
    rig = sc.rig_model()
    exposure_s = rig.cameras[0].intrinsics.exposure_s
    truth = {
        "scenario": sc.name,
        "t_frame_s": float(at_s),
        "t_s": float(at_s) + exposure_s / 2,
        "cameras": {
            cam.name: {
                "resolution_px": [cam.intrinsics.width, cam.intrinsics.height],
                "lamps": [{"id": t.lamp_id, "centre_px": list(t.centre_px), "t_seen_s": t.t_seen_s}
                          for t in visible_truth(sc, cam, traj, at_s)],
            }
            for cam in rig
        },
    }
    tmp = parent / f".{out.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    tmp.mkdir()  # (not mkdtemp: the renamed directory keeps the umask's permissions)
    try:
        for name, img in images.items():
            if not cv2.imwrite(str(tmp / f"{name}.png"), img):
                raise InputError(f"{out}: cannot write {name}.png")
        (tmp / "truth.json").write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
        if not out.exists():
            os.replace(tmp, out)
        else:  # existing directory: replace our files one by one (each atomically)
            for f in tmp.iterdir():
                os.replace(f, out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
