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


class _CameraConstants:
    """Per-camera constants of the fast renderer (intrinsics are immutable)."""

    __slots__ = ("W", "H", "fx", "fy", "cx", "cy", "f2", "c2", "last_px", "col_lim", "wrap_rows", "wrap_cols", "grids", "__weakref__")

    def __init__(self, camera: RigCamera):
        intr = camera.intrinsics
        self.W, self.H = intr.width, intr.height
        (self.fx, self.fy), (self.cx, self.cy) = intr.focal_length_px, intr.principal_point_px
        self.f2 = np.array([self.fx, self.fy], float)[:, None, None]  # (2, 1, 1): u, v
        self.c2 = np.array([self.cx, self.cy], float)[:, None, None]
        self.last_px = np.array([[self.W - 1.0], [self.H - 1.0]])  # (2, 1)
        self.col_lim = np.array([[0.0], [1.0 - self.W]])  # (2, 1)
        # torus lookups of the noise texture without a modulo: row r + dy (< 2H) -> flat
        # row start ((r + dy) mod H) W, column c + dx (< 2W) -> (c + dx) mod W
        self.wrap_rows = np.arange(2 * self.H) % self.H * self.W
        self.wrap_cols = np.arange(2 * self.W) % self.W
        self.grids: dict = {}


class _FrameGrid:
    """A camera's sub-period grid for one ``time_step_s`` (``ex.sub_periods`` without t_frame):
    step T, middles (k + 1/2) T, cull sample indices, first_k/stop_k per row, first_row /
    stop_row - 1 per sub-period."""

    __slots__ = ("step", "half", "cull", "first_k", "stop_k", "first_row", "last_row")

    def __init__(self, intr, time_step_s: float):
        step = ex.time_step(intr, time_step_s)
        offsets, _, _, fk, sk, fr, sr = ex._sub_period_grid(
            intr.height, float(intr.row_time_s), float(intr.exposure_s), step)
        self.step = step
        self.half = (np.arange(len(offsets)) + 0.5) * step  # times = t_frame + half (as ex.sub_periods)
        self.cull = np.linspace(0, len(offsets) - 1, _CULL_SAMPLES).round().astype(int)
        self.first_k, self.stop_k, self.first_row, self.last_row = fk, sk, fr, sr - 1


_CAMERAS: "weakref.WeakKeyDictionary[RigCamera, _CameraConstants]" = weakref.WeakKeyDictionary()


def _cached(cache, key, make):
    """``cache[key]``, made by ``make(key)`` the first time (caches keyed on the objects,
    never on frames or times)."""
    value = cache.get(key)
    if value is None:
        value = cache[key] = make(key)
    return value


def _camera_constants(camera: RigCamera) -> _CameraConstants:
    return _cached(_CAMERAS, camera, _CameraConstants)


def _frame_grid(camera: RigCamera, cc: _CameraConstants, time_step_s: float) -> _FrameGrid:
    return _cached(cc.grids, time_step_s, lambda step: _FrameGrid(camera.intrinsics, step))


class _LampConstants:
    """Per-lamp-map constants: corners (N, 12) [m] (4 corners x xyz), centres, half-diagonals,
    luminance x T per sub-period length T."""

    __slots__ = ("corners12", "pos", "half", "lum", "lum_step", "__weakref__")

    def __init__(self, lamps: LampMap):
        corners = lamps.corners_m()
        self.corners12 = np.ascontiguousarray(corners.reshape(len(corners), 12))
        self.pos = lamps.positions_m
        self.half = lamps.size_m * np.sqrt(0.5)  # half-diagonal [m]
        self.lum = lamps.luminance_cd_m2
        self.lum_step: dict = {}

    def weights(self, step: float) -> np.ndarray:
        return _cached(self.lum_step, step, lambda s: self.lum * s)


_LAMPS: "weakref.WeakKeyDictionary[LampMap, _LampConstants]" = weakref.WeakKeyDictionary()


def _lamp_constants(lamps: LampMap) -> _LampConstants:
    return _cached(_LAMPS, lamps, _LampConstants)


def _lamp_rows(cc: _CameraConstants, R: np.ndarray, c: np.ndarray, lc: _LampConstants):
    """Cull: (kept lamp indices (M,), first row (M,), last row (M,)) of lamps that can
    reach the image, from poses R (S,3,3), c (S,3) at ``_CULL_SAMPLES`` instants spread
    over the exposure window. Each face is bounded by the circle of its half-diagonal
    h seen at depth z - h, padded by the image motion between samples (conservative;
    a face within h of the camera plane is not drawn, as behind-camera faces).
    u and v are handled together: arrays (2, S, N)."""
    p = ((lc.pos[None, :, :] - c[:, None, :]) @ R).transpose(2, 0, 1)  # (3, S, N) camera frame [m]
    half = lc.half
    z = p[2]
    near = z - half
    valid = near > 1e-6
    zc = np.where(valid, z, np.nan)
    r = half / np.where(valid, near, np.nan)  # bound of the face's angular radius
    uv = cc.f2 * p[:2] / zc + cc.c2
    ruv = cc.f2 * r
    # motion between samples pads the box (NaN steps, from invalid samples, count 0)
    pad = 1.0 + np.fmax.reduce(np.abs(uv[:, 1:] - uv[:, :-1]), axis=1, initial=0.0)
    # (an all-invalid lamp gets inf / -inf bounds and fails the tests below)
    lo = np.minimum.reduce(np.where(valid, uv - ruv, np.inf), axis=1) - pad  # (2, N): u, v
    hi = np.maximum.reduce(np.where(valid, uv + ruv, -np.inf), axis=1) + pad
    r0 = np.maximum(np.ceil(lo[1]), 0)
    r1 = np.minimum(np.floor(hi[1]), cc.H - 1)
    inside = (hi >= 0) & (lo <= cc.last_px)
    idx = (inside[0] & inside[1] & (r0 <= r1)).nonzero()[0]
    return idx, r0[idx].astype(np.int64), r1[idx].astype(np.int64)


_NEXT_CORNER = np.array([1, 2, 3, 0])
_C12 = np.array([0, 1, 2] * 4)


def _lamps_exposure(cc, g, times, T, k_lo, lc, lamps, lamp_idx, k_first, k_stop, model, waveforms):
    """Luminous exposure of the lamps ``lamp_idx`` (sub-periods k_first..k_stop - 1 each;
    T (K, 4, 4): camera poses of sub-periods k_lo ..): lists of (flat pixel indices,
    exposure) per lamp patch (a pixel may appear in several)."""
    W, H = cc.W, cc.H
    # --- pairs (lamp, sub-period) ---------------------------------------------------
    n_k = k_stop - k_first
    cs = n_k.cumsum()
    n_pairs = int(cs[-1])
    if n_pairs == 0:
        return [], []
    pair_k = np.arange(n_pairs) - (cs - n_k - (k_first - k_lo)).repeat(n_k)  # relative to k_lo
    pair_lg = lamp_idx.repeat(n_k)  # lamp of each pair (pairs are lamp-major)
    # LEDS_PROJECTION: corners in the camera frame at the middle of sub-period k
    Tp = T.take(pair_k, axis=0)  # (P, 4, 4) world_from_camera
    p = (lc.corners12.take(pair_lg, axis=0) - Tp[:, _C12, 3]).reshape(n_pairs, 4, 3) @ Tp[:, :3, :3]
    pt = p.transpose(2, 1, 0)  # (3, 4 corners, P): rows of v contiguous below
    pz = pt[2]
    z = np.where(pz > 1e-6, pz, np.nan)  # corners behind the camera give NaN (pair not drawn)
    v = cc.fy * pt[1] / z + cc.cy  # (4, P)

    # --- triples (lamp, sub-period, row) ----------------------------------------------
    # rows crossed by the quad and on exposure during k (NaN, never, for invalid pairs)
    ra = np.maximum(np.ceil(np.minimum(np.minimum(v[0], v[1]), np.minimum(v[2], v[3]))),
                    g.first_row[k_lo:].take(pair_k))
    rb = np.minimum(np.floor(np.maximum(np.maximum(v[0], v[1]), np.maximum(v[2], v[3]))),
                    g.last_row[k_lo:].take(pair_k))
    d = rb - ra
    sel = (d >= 0).nonzero()[0]
    if len(sel) == 0:
        return [], []
    n_r = (d[sel] + 1).astype(np.int64)
    cs = n_r.cumsum()
    n_t = int(cs[-1])
    t_sel = np.arange(len(sel)).repeat(n_r)  # triple -> selected pair
    y = (ra[sel] - (cs - n_r)).repeat(n_r) + np.arange(n_t)  # pixel-centre line of each triple
    # x-span of the quad on line y (closed; horizontal edges skipped): per selected pair
    # and edge a -> b: E = [min y, max y, slope, x_a, y_a], shape (5, 4 edges, pairs)
    E = np.full((5, 4, len(sel)), -1.0)  # -1: a horizontal edge crosses no line y >= 0
    ps = p.take(sel, axis=0).transpose(2, 1, 0)  # (3, 4, S): all corners in front
    np.add(cc.f2 * ps[:2] / ps[2], cc.c2, out=E[3:])  # u, v as above
    ya = E[4]
    d = E[3:, _NEXT_CORNER] - E[3:]  # (dx, dy) of each edge
    dy = d[1]
    nh = dy != 0
    yb = E[4, _NEXT_CORNER]
    np.minimum(ya, yb, out=E[0], where=nh)
    np.maximum(ya, yb, out=E[1], where=nh)
    np.divide(d[0], dy, out=E[2], where=nh)
    Et = E.take(t_sel, axis=2)  # (5, 4, n_t)
    crosses = (Et[0] <= y) & (y <= Et[1])
    xx = np.empty((2, 4, n_t))
    np.add(Et[3], (y - Et[4]) * Et[2], out=xx[0])
    np.negative(xx[0], out=xx[1])
    xx = np.where(crosses, xx, np.inf)  # [x; -x] on crossing edges
    xm = np.minimum(np.minimum(xx[:, 0], xx[:, 1]), np.minimum(xx[:, 2], xx[:, 3]))  # [x_lo; -x_hi]
    # [c0; -c1] = [max(ceil(x_lo), 0); -min(floor(x_hi), W - 1)]
    cols = np.maximum(np.ceil(xm), cc.col_lim).astype(np.int64)
    c0 = cols[0]
    c1 = -cols[1]
    ok = c0 <= c1
    t_pair = sel[t_sel]
    if not ok.all():
        keep = ok.nonzero()[0]
        if len(keep) == 0:
            return [], []
        t_pair, y, c0, c1 = t_pair[keep], y[keep], c0[keep], c1[keep]
    y = y.astype(np.int64)

    t_lamp = pair_lg.take(t_pair)  # triples stay grouped by lamp (pairs are lamp-major)
    # weight of each triple: L * waveform(t_k) * T
    if waveforms:
        w_pair = lc.weights(g.step).take(pair_lg)
        kept = {int(lamps.ids[j]): m for m, j in enumerate(lamp_idx)}
        for lamp_id, fn in waveforms.items():
            m = kept.get(int(lamp_id))
            if m is not None and fn is not None:
                at = pair_lg == lamp_idx[m]
                w_pair[at] *= ex.waveform_values(fn, times[k_lo:][pair_k[at]])
        w = w_pair.take(t_pair)
    else:
        w = lc.weights(g.step).take(t_lamp)

    # --- per-lamp boxes, difference arrays, cumulative sums ----------------------------
    n_t = len(t_lamp)
    change = np.empty(n_t, bool)  # t_lamp is sorted: group starts where it changes
    change[0] = True
    np.not_equal(t_lamp[1:], t_lamp[:-1], out=change[1:])
    g_first = change.nonzero()[0]
    g_rmin = np.minimum.reduceat(y, g_first)
    g_rmax = np.maximum.reduceat(y, g_first)
    g_cmin = np.minimum.reduceat(c0, g_first)
    g_cmax = np.maximum.reduceat(c1, g_first)
    g_rows = g_rmax - g_rmin + 1
    g_base = g_rows.cumsum() - g_rows
    width = int((g_cmax - g_cmin).max()) + 2
    n_rows = int(g_base[-1] + g_rows[-1])
    g_of_t = change.cumsum() - 1  # group of each triple
    at = y * width + ((g_base - g_rmin) * width - g_cmin).take(g_of_t)  # box row start of each triple
    i0 = at + c0
    i1 = at + c1 + 1
    size = n_rows * width
    h = (np.bincount(i0, w, size) - np.bincount(i1, w, size)).reshape(n_rows, width).cumsum(axis=1)
    cnt = (np.bincount(i0, minlength=size) - np.bincount(i1, minlength=size)).reshape(n_rows, width).cumsum(axis=1)

    flats, values = [], []
    if model.blooming_level > 1.0:
        for g in range(len(g_first)):
            rows_g, cols_g = int(g_rows[g]), int(g_cmax[g] - g_cmin[g] + 1)
            block = np.where(cnt[g_base[g]:g_base[g] + rows_g, :cols_g] > 0, h[g_base[g]:g_base[g] + rows_g, :cols_g], 0.0)
            sigma = model.blooming_sigma(rows_g, cols_g)
            rad = ex.bloom_radius(sigma)
            top, left = max(int(g_rmin[g]) - rad, 0), max(int(g_cmin[g]) - rad, 0)
            bottom, right = min(int(g_rmax[g]) + rad, H - 1), min(int(g_cmax[g]) + rad, W - 1)
            patch = np.zeros((bottom - top + 1, right - left + 1))
            patch[g_rmin[g] - top:g_rmin[g] - top + rows_g, g_cmin[g] - left:g_cmin[g] - left + cols_g] = block
            patch = ex.bloom(patch, sigma)
            rr, cc_ = np.mgrid[top:bottom + 1, left:right + 1]
            flats.append((rr * W + cc_).ravel())
            values.append(patch.ravel())
    else:
        cr, ccol = (cnt > 0).nonzero()
        # image flat index of each box row's first column
        row_flat = np.arange(n_rows) * W + ((g_rmin - g_base) * W + g_cmin).repeat(g_rows)
        flats.append(row_flat.take(cr) + ccol)
        values.append(h[cr, ccol])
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
    empty = (np.zeros(0, np.int64), np.zeros(0))
    if len(lamps) == 0:
        return empty
    cc = _camera_constants(camera)
    g = _frame_grid(camera, cc, time_step_s)
    lc = _lamp_constants(lamps)
    times = float(t_frame_s) + g.half  # middles of the sub-periods (ex.sub_periods' times_s)
    # vehicle poses at the middle of every sub-period of the frame (one trajectory call);
    # camera poses (world_from_camera) only where needed
    wv = trajectory.world_from_vehicle(times)
    vfc = camera.vehicle_from_camera
    tc = wv.take(g.cull, axis=0) @ vfc
    lamp_idx, r0, r1 = _lamp_rows(cc, tc[:, :3, :3], tc[:, :3, 3], lc)
    if len(lamp_idx) == 0:
        return empty
    k_first, k_stop = g.first_k.take(r0), g.stop_k.take(r1)
    # lamps in batches of at most ~_MAX_TRIPLES (lamp, sub-period, row) triples (bound:
    # sub-periods x reachable rows): bounded memory for long exposures (1/15 s at
    # 3600x2400: ~3300 sub-periods per lamp)
    work = ((k_stop - k_first) * (r1 - r0 + 1)).cumsum()
    if work[-1] <= _MAX_TRIPLES:
        batches = [None]
    else:
        batch = np.concatenate([[0], work[:-1]]) // _MAX_TRIPLES
        batches = [batch == b for b in np.unique(batch)]
    flats, values = [], []
    for m in batches:
        li, kf, ks = (lamp_idx, k_first, k_stop) if m is None else (lamp_idx[m], k_first[m], k_stop[m])
        k_lo, k_hi = int(kf.min()), int(ks.max())
        if k_hi <= k_lo:
            continue
        T = wv[k_lo:k_hi] @ vfc  # world_from_camera of sub-periods k_lo .. k_hi - 1
        f, v = _lamps_exposure(cc, g, times, T, k_lo, lc, lamps, li, kf, ks, model, waveforms)
        flats += f
        values += v
    if not flats:
        return empty
    flat, val = (flats[0], values[0]) if len(flats) == 1 else (np.concatenate(flats), np.concatenate(values))
    if len(flat) > 1:
        s = np.sort(flat)
        if (s[1:] == s[:-1]).any():  # lamps overlapping in the image add up
            uniq, inv = np.unique(flat, return_inverse=True)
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
    model = _exposure_model(scenario)
    intr = camera.intrinsics
    H, W = intr.height, intr.width
    bg_off, led_off = ex.noise_offsets(model.seed, camera.name, frame_index, H, W)
    img = ex.background_image(model, intr.exposure_s, H, W, bg_off)
    flat, h = led_exposure_sparse(camera, trajectory, t_frame_s, lamps, model, waveforms, scenario.render.time_step_s)
    if len(flat):
        nf = model.noise_fraction
        h_bg = model.background_luminance_cd_m2 * intr.exposure_s
        if nf > 0:
            # both draws at once: row 0 the LED's, row 1 the background's (ex.noise_at)
            cc = _camera_constants(camera)
            rows, cols = np.divmod(flat, W)
            at = (cc.wrap_rows.take(rows + np.array([[led_off[0]], [bg_off[0]]]))
                  + cc.wrap_cols.take(cols + np.array([[led_off[1]], [bg_off[1]]])))
            a = 1.0 + nf * ex.noise_texture(model.seed, H, W).ravel().take(at)  # (ex.ExposureModel.pixel_grey)
            img.ravel()[flat] = model.grey(h * a[0] + h_bg * a[1])
        else:
            img.ravel()[flat] = model.grey(h + h_bg)
    return img


_LAST_MODEL: list = [None, None]  # [weak reference to the last scenario, its ExposureModel]


def _exposure_model(scenario) -> ex.ExposureModel:
    """``ExposureModel.from_scenario``, reused while the same (frozen) scenario renders."""
    ref, model = _LAST_MODEL
    if ref is None or ref() is not scenario:
        model = ex.ExposureModel.from_scenario(scenario)
        try:
            _LAST_MODEL[:] = [weakref.ref(scenario), model]
        except TypeError:  # not weak-referenceable: no reuse
            pass
    return model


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


def write_frames(sc, at_s: float, out_dir) -> Path:
    """Both cameras' frames of scenario ``sc`` at frame start ``at_s`` [s] as
    ``<camera>.png`` plus ``truth.json`` (``drive-sim render``), written to a temporary
    directory and moved into ``out_dir`` (so a failure leaves nothing half-written).
    Returns ``out_dir``.

    The noise uses frame index round(at_s / frame interval), i.e. the drive loop's
    frame at that time. Raise InputError (one line) on bad input.
    """
    from drive_sim.errors import InputError
    from drive_sim.world import build_world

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
