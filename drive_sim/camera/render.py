"""The fast renderer: Algorithm 1's physics, touching only the pixels lamps can reach.

Same sub-periods, row windows, coverage, luminous exposure, noise, grey level and
blooming as the literal ``drive_sim.camera.reference`` (all in ``drive_sim.camera.exposure``); what
differs is the bookkeeping. ``CameraRenderer`` holds one camera's constants and its
own exposure model (built once per drive, ``RigRenderer`` for the rig):

1. Cull: every lamp's centre is projected at 5 instants spread over the frame's
   exposure window, with a bounding circle of its face; lamps whose (motion-padded)
   box misses the image are dropped, and the rest give the rows they can reach.
2. Pairs (lamp, sub-period k) for the sub-periods of those rows only; the 4 corners
   projected with the pose at the middle of sub-period k.
3. Deposits whose running sums along each row are the exposure, per pair and row on
   exposure during k that the quad reaches:
   - ``coverage = "centre"`` (Algorithm 1): the quad's x-span on the pixel-centre line
     y = row gives the covered columns ceil(x_min) .. floor(x_max); +w at the first,
     -w one past the last (w = L * waveform(t_k) * T);
   - ``coverage = "area"``: each quad edge, in the strip of each row it crosses,
     deposits the signed area it sweeps (an anti-aliasing rasteriser's accumulation
     buffer): the running sums are each pixel's covered area, exactly. With a lens
     blur this is done on ``exposure.PSF_SUPERSAMPLING`` cells per pixel side, blurred
     there and summed into pixels (the lens blurs the image before the pixels
     integrate it).
4. Per lamp, a box (all of a frame's boxes in one flat buffer): the deposits summed
   (bincount) and run along the rows (cumsum).
5. Lens blur, blooming on each lamp's padded patch, the noise and the grey level
   (``ExposureModel.frame``).

Lens distortion (``CameraIntrinsics.distortion``): the corners are projected by the
pinhole and then distorted (``exposure.distort_px``, as the reference does), the cull
bounds through the lens too; rows, and so the instants a face is seen, are those of
the distorted image, as on a real sensor.

Coverage "centre" quantises a blob: a horizontal face seen from below at distance d
is h L f / d^2 pixels tall (h height above the camera, L side): Table 1 (h = 5.7 m,
L = 0.3 m, f = 3500 px) gives 0.27 px at 150 m and 0.1 px at 250 m. Such a face
lights a row only while its quad straddles that row's centre line, so it shows as a
1-row streak in some frames and vanishes in others. "area" (the default) shows it as
a dim streak one or two rows tall, as a sensor does. ``visible_truth`` lists every
lamp whose centre is in the image: the receiver must cope with lamps it cannot see.

Waveforms are called with arrays of instants and must be elementwise (the fast
renderer asks only for the instants it needs, the reference for all of them).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import secrets
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from drive_sim.camera import exposure as ex
from drive_sim.camera.projection import project_rolling
from drive_sim.camera.reference import reference_frame
from drive_sim.world.trajectory import Trajectory
from positioning.camera import Rig, RigCamera, frame_time_s, pinhole
from positioning.lamps import LampMap

_CULL_SAMPLES = 5  # instants over the exposure window at which lamps are culled
# A distorted face's cull box: its linear bound times this (the lens's map is not linear
# across a face; 1.25 covers a face of a tenth of the focal length at k1 = -0.3)
_CULL_LENS_MARGIN = 1.25
_MAX_TRIPLES = 1_000_000  # (lamp, sub-period, row) triples handled at once (about)
# Exposure below this fraction of the largest deposit is rounding residue of the row
# sums (they leave ~1e-16 of it where no light is), not light: 1e-9 of a pixel's
# sub-period at a Table 1 lamp is 1e-5 of the first grey step.
_COVERAGE_EPS = 1e-9


@dataclass(frozen=True)
class LampTruth:
    """A lamp whose centre the camera sees: id, rolling-shutter projected centre
    (u, v) [px] (row 0 at the middle of its exposure), and the instant it was seen [s]."""

    lamp_id: int
    centre_px: tuple[float, float]
    t_seen_s: float


class _LampConstants:
    """Per-lamp-map constants: corners (N, 12) [m] (4 corners x xyz), centres, half-diagonals,
    luminance [cd/m^2]. Lamps stand still and show both sides of their faces."""

    __slots__ = ("corners12", "pos", "half", "lum", "ids", "lum_step")
    moving = False

    def __init__(self, lamps: LampMap):
        corners = lamps.corners_m()
        self.corners12 = np.ascontiguousarray(corners.reshape(len(corners), 12))
        self.pos = lamps.positions_m
        self.half = lamps.size_m * np.sqrt(0.5)  # half-diagonal [m]
        self.lum = lamps.luminance_cd_m2
        self.ids = lamps.ids

    def __len__(self) -> int:
        return len(self.ids)

    def centres(self, times_s: np.ndarray) -> np.ndarray:
        """(1, N, 3): the face centres (at every instant) [m]."""
        return self.pos[None, :, :]

    def corners_of(self, idx: np.ndarray, times_s: np.ndarray) -> np.ndarray:
        """(P, 12): the corners of faces ``idx`` (at ``times_s``: they stand still) [m]."""
        return self.corners12.take(idx, axis=0)


class _MovingConstants:
    """Lights that move with their vehicles and face one way (``drive_sim.world.car_lights.
    CarLights``): centres and corners at any instant, and a face drawn only while the camera
    is on its front side."""

    moving = True

    def __init__(self, lights):
        self.lights = lights
        self.half, self.lum, self.ids = lights.half, lights.lum, lights.ids
        self.lum_step = None

    def __len__(self) -> int:
        return len(self.ids)

    def centres(self, times_s: np.ndarray) -> np.ndarray:
        """(S, N, 3): the face centres at ``times_s`` (S,) [m]."""
        return self.lights.centres_at(times_s)

    def corners_of(self, idx: np.ndarray, times_s: np.ndarray) -> np.ndarray:
        """(P, 12): the corners of face ``idx[i]`` at ``times_s[i]`` [m]."""
        return self.lights.corners12_at(times_s, idx)


_NEXT_CORNER = np.array([1, 2, 3, 0])
_C12 = np.array([0, 1, 2] * 4)


class CameraRenderer:
    """One camera's fast renderer, built once per drive: the camera, its own exposure
    model (ISO, f-number, gamma, exposure and the scenario's effects), the lamp map and
    every per-camera constant (intrinsics, sub-period grid).

    camera : the rig camera (intrinsics incl. row time and exposure, mounting)
    model : its ``ExposureModel`` (``ExposureModel.for_camera``)
    lamps : the lamp map
    time_step_s : Algorithm 1's sub-period T [s] (0 = ``exposure.time_step``'s default)
    reference : render with the literal Algorithm 1 (``drive_sim.camera.reference``) instead
    """

    def __init__(self, camera: RigCamera, model: ex.ExposureModel, lamps: LampMap, time_step_s: float = 0.0,
                 reference: bool = False, car_lights=None):
        self.camera, self.model, self.lamps, self.time_step_s, self.reference = camera, model, lamps, time_step_s, reference
        self.lc = _LampConstants(lamps)
        # other vehicles' lights (drive_sim.world.car_lights.CarLights, or None), their waveforms
        self.car_lights = car_lights if car_lights is not None and len(car_lights) else None
        self.mc = None if self.car_lights is None else _MovingConstants(self.car_lights)
        self.car_waveforms = None if self.car_lights is None else self.car_lights.waveforms()
        intr = camera.intrinsics
        self.W, self.H = intr.width, intr.height
        self.f2 = np.array(intr.focal_length_px, float)[:, None, None]  # (2, 1, 1): u, v
        self.c2 = np.array(intr.principal_point_px, float)[:, None, None]
        self.distorted = intr.has_distortion  # corners distorted after the pinhole (ex.distort_px)
        self.last_px = np.array([[self.W - 1.0], [self.H - 1.0]])  # (2, 1)
        self.col_lim = np.array([[0.0], [1.0 - self.W]])  # (2, 1)
        # the sub-period grid (ex.sub_periods without t_frame): step T, middles (k + 1/2) T,
        # cull sample indices, first_k/stop_k per row, first_row / stop_row - 1 per sub-period
        self.step = ex.time_step(intr, time_step_s)
        offsets, _, _, self.first_k, self.stop_k, self.first_row, stop_row = ex._sub_period_grid(
            intr.height, float(intr.row_time_s), float(intr.exposure_s), self.step)
        self.last_row = stop_row - 1
        self.half = (np.arange(len(offsets)) + 0.5) * self.step  # times = t_frame + half (as ex.sub_periods)
        self.cull = np.linspace(0, len(offsets) - 1, _CULL_SAMPLES).round().astype(int)
        self.lum_step = self.lc.lum_step = self.lc.lum * self.step  # L T per lamp [cd s/m^2]
        if self.mc is not None:
            self.mc.lum_step = self.mc.lum * self.step
        # the lens blur (area coverage only): cells per pixel side and its kernel on them
        self.psf_cells = ex.PSF_SUPERSAMPLING
        self.psf_k = ex.psf_kernel(model.psf_sigma_px, self.psf_cells) if model.psf_sigma_px > 0 else None

    @classmethod
    def for_scenario(cls, scenario, camera: RigCamera, lamps: LampMap | None = None, car_lights=None) -> "CameraRenderer":
        lamps = scenario.lamp_map() if lamps is None else lamps
        model = ex.ExposureModel.for_camera(camera.intrinsics, scenario.effects, scenario.seed)
        return cls(camera, model, lamps, scenario.render.time_step_s, scenario.render.renderer == "reference", car_lights)

    def render(self, trajectory: Trajectory, t_frame_s: float, frame_index: int = 0, waveforms: dict | None = None) -> np.ndarray:
        """The camera's rolling-shutter frame, uint8 (H, W).

        trajectory : truth vehicle trajectory
        t_frame_s : start of row 0's exposure [s]
        frame_index : frame number; with the seed and the camera name it seeds the noise
        waveforms : lamp id -> callable(times (K,) [s]) -> relative intensity (K,) in [0, 1];
            lamps without one are constant (fully on)
        """
        if self.reference:
            if self.car_lights is not None:
                raise NotImplementedError("the reference renderer draws no car lights ([traffic] lights)")
            return reference_frame(self.camera, self.model, trajectory, t_frame_s, self.lamps, waveforms, frame_index,
                                   self.time_step_s)
        model = self.model
        if model.noise == "sensor":  # the background's noise on another core meanwhile (its pass releases the GIL)
            background = _background_thread().submit(model.sensor_background, self.camera.name, frame_index, (self.H, self.W))
            try:
                flat, h = self.led_exposure(trajectory, t_frame_s, waveforms)
            finally:
                img, rng = background.result()
            return model.sensor_leds(img, rng, flat, h)
        flat, h = self.led_exposure(trajectory, t_frame_s, waveforms)
        return model.frame(self.camera.name, frame_index, (self.H, self.W), flat, h)

    # --- LED exposure -------------------------------------------------------------
    def led_exposure(self, trajectory: Trajectory, t_frame_s: float, waveforms: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """LED luminous exposure at the pixels lamps reach: (flat pixel indices (M,) into
        the (H, W) frame, row-major, sorted and unique; exposure (M,) [cd s/m^2]),
        blooming and lens blur included. Every pixel not listed has zero LED exposure.
        With car lights (``car_lights``) their light is added, drawn the same way."""
        empty = (np.zeros(0, np.int64), np.zeros(0))
        if len(self.lamps) == 0 and self.mc is None:
            return empty
        times = float(t_frame_s) + self.half  # middles of the sub-periods (ex.sub_periods' times_s)
        # vehicle poses at the middle of every sub-period of the frame (one trajectory call);
        # camera poses (world_from_camera) only where needed
        wv = trajectory.world_from_vehicle(times)
        vfc = self.camera.vehicle_from_camera
        tc = wv.take(self.cull, axis=0) @ vfc
        flats, values = [], []
        if len(self.lamps):
            self._source_exposure(self.lc, times, wv, tc, waveforms, flats, values)
        if self.mc is not None:
            self._source_exposure(self.mc, times, wv, tc, self.car_waveforms, flats, values)
        if not flats:
            return empty
        flat, val = np.concatenate(flats), np.concatenate(values)
        order = np.argsort(flat, kind="stable")
        flat, val = flat[order], val[order]
        if len(flat) > 1 and (flat[1:] == flat[:-1]).any():  # lamps overlapping in the image add up
            uniq, inv = np.unique(flat, return_inverse=True)
            val = np.bincount(inv, val, len(uniq))
            flat = uniq
        return flat, val

    def _source_exposure(self, src, times, wv, tc, waveforms, flats: list, values: list) -> None:
        """The exposure patches of one kind of light (``src``: the lamps' ``_LampConstants``
        or the car lights' ``_MovingConstants``), appended to ``flats``, ``values``."""
        vfc = self.camera.vehicle_from_camera
        lamp_idx, r0, r1 = self._lamp_rows(tc[:, :3, :3], tc[:, :3, 3], src, times.take(self.cull))
        if len(lamp_idx) == 0:
            return
        k_first, k_stop = self.first_k.take(r0), self.stop_k.take(r1)
        # lamps in batches of at most ~_MAX_TRIPLES (lamp, sub-period, row) triples (bound:
        # sub-periods x reachable rows): bounded memory for long exposures (1/15 s at
        # 3600x2400: ~3300 sub-periods per lamp)
        work = ((k_stop - k_first) * (r1 - r0 + 1)).cumsum()
        if work[-1] <= _MAX_TRIPLES:
            batches = [None]
        else:
            batch = np.concatenate([[0], work[:-1]]) // _MAX_TRIPLES
            batches = [batch == b for b in np.unique(batch)]
        for m in batches:
            li, kf, ks = (lamp_idx, k_first, k_stop) if m is None else (lamp_idx[m], k_first[m], k_stop[m])
            k_lo, k_hi = int(kf.min()), int(ks.max())
            if k_hi <= k_lo:
                continue
            T = wv[k_lo:k_hi] @ vfc  # world_from_camera of sub-periods k_lo .. k_hi - 1
            f, v = self._lamps_exposure(times, T, k_lo, li, kf, ks, waveforms, src)
            flats += f
            values += v

    def _lamp_rows(self, R: np.ndarray, c: np.ndarray, src=None, times_s: np.ndarray | None = None):
        """Cull: (kept lamp indices (M,), first row (M,), last row (M,)) of lamps that can
        reach the image, from poses R (S,3,3), c (S,3) at ``_CULL_SAMPLES`` instants spread
        over the exposure window. Each face is bounded by the circle of its half-diagonal
        h seen at depth z - h, padded by the image motion between samples and by the
        lens blur (conservative; a face within h of the camera plane is not drawn, as
        behind-camera faces). u and v are handled together: arrays (2, S, N).
        ``src``: the lamps (default) or the car lights, whose centres at the samples'
        instants ``times_s`` (S,) move with their vehicles (a light off the road: NaN, culled)."""
        lc = self.lc if src is None else src
        pos = lc.pos[None, :, :] if not lc.moving else lc.centres(times_s)  # (1 or S, N, 3)
        p = ((pos - c[:, None, :]) @ R).transpose(2, 0, 1)  # (3, S, N) camera frame [m]
        half = lc.half
        z = p[2]
        near = z - half
        valid = near > 1e-6
        zc = np.where(valid, z, np.nan)
        r = half / np.where(valid, near, np.nan)  # bound of the face's angular radius
        uv = pinhole(p[:2], zc, self.f2, self.c2)
        ruv = self.f2 * r
        if self.distorted:  # the circle's distorted image: its centre and a box from +-r along u and v
            uv, ruv = self._distorted_circles(uv, ruv)
            valid = valid & np.isfinite(uv).all(axis=0) & np.isfinite(ruv).all(axis=0)
        # motion between samples pads the box (NaN steps, from invalid samples, count 0)
        pad = 1.0 + ex.psf_reach_px(self.model.psf_sigma_px, self.psf_cells) + np.fmax.reduce(np.abs(uv[:, 1:] - uv[:, :-1]), axis=1, initial=0.0)
        # (an all-invalid lamp gets inf / -inf bounds and fails the tests below)
        lo = np.minimum.reduce(np.where(valid, uv - ruv, np.inf), axis=1) - pad  # (2, N): u, v
        hi = np.maximum.reduce(np.where(valid, uv + ruv, -np.inf), axis=1) + pad
        r0 = np.maximum(np.ceil(lo[1]), 0)
        r1 = np.minimum(np.floor(hi[1]), self.H - 1)
        inside = (hi >= 0) & (lo <= self.last_px)
        idx = (inside[0] & inside[1] & (r0 <= r1)).nonzero()[0]
        return idx, r0[idx].astype(np.int64), r1[idx].astype(np.int64)

    def _distorted_circles(self, uv: np.ndarray, ruv: np.ndarray):
        """Cull bounds through the lens: centres (2, S, N) and radii (2, S, N) [px] of the
        faces' pinhole circles -> distorted centres and half-sides of a box holding each
        distorted circle: per axis the larger displacement of the points +-r along u plus
        that of +-r along v (a bound for a linear map), times ``_CULL_LENS_MARGIN``, plus
        1 px for the map's curvature across the face."""
        intr = self.camera.intrinsics
        cu, cv = ex.distort_px(intr, uv[0], uv[1])
        half = np.zeros((2,) + cu.shape)
        for axis in (0, 1):
            spread = np.zeros((2,) + cu.shape)
            for sign in (1.0, -1.0):
                q = uv.copy()
                q[axis] = q[axis] + sign * ruv[axis]
                du, dv = ex.distort_px(intr, q[0], q[1])
                spread = np.fmax(spread, np.abs(np.stack([du - cu, dv - cv])))
            half += spread
        return np.stack([cu, cv]), _CULL_LENS_MARGIN * half + 1.0

    def _lamps_exposure(self, times, T, k_lo, lamp_idx, k_first, k_stop, waveforms, src=None):
        """Luminous exposure of the lamps ``lamp_idx`` (sub-periods k_first..k_stop - 1 each;
        T (K, 4, 4): camera poses of sub-periods k_lo ..): lists of (flat pixel indices,
        exposure) per lamp patch (a pixel may appear in several). ``src``: the lamps
        (default) or the car lights (``_MovingConstants``: each face's corners where its
        vehicle is at the middle of sub-period k, drawn only from its front side)."""
        lc = self.lc if src is None else src
        # --- pairs (lamp, sub-period) ---------------------------------------------------
        n_k = k_stop - k_first
        cs = n_k.cumsum()
        n_pairs = int(cs[-1])
        if n_pairs == 0:
            return [], []
        pair_k = np.arange(n_pairs) - (cs - n_k - (k_first - k_lo)).repeat(n_k)  # relative to k_lo
        pair_m = np.arange(len(lamp_idx)).repeat(n_k)  # kept lamp of each pair (pairs are lamp-major)
        pair_lg = lamp_idx.take(pair_m)  # its index in the lamp map
        # LEDS_PROJECTION: corners in the camera frame at the middle of sub-period k
        Tp = T.take(pair_k, axis=0)  # (P, 4, 4) world_from_camera
        corners = lc.corners_of(pair_lg, times[k_lo:].take(pair_k)) if lc.moving else lc.corners12.take(pair_lg, axis=0)
        p = (corners - Tp[:, _C12, 3]).reshape(n_pairs, 4, 3) @ Tp[:, :3, :3]
        pt = p.transpose(2, 1, 0)  # (3, 4 corners, P): rows of v contiguous below
        pz = pt[2]
        z = np.where(pz > 1e-6, pz, np.nan)  # corners behind the camera give NaN (pair not drawn)
        if lc.moving:  # a one-sided face: drawn while the camera (the origin here) is in front of it
            n = np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0])  # its front normal (car_lights' corner order)
            back = ~(np.einsum("pi,pi->p", n, -p[:, 0]) > 0)  # NaN corners (off the road): not drawn either
            z[:, back] = np.nan
        if self.distorted:  # pinhole, then the lens (beyond its fold NaN: not drawn, as the reference)
            u_all, v = ex.distort_px(self.camera.intrinsics, *pinhole(pt[:2], z, self.f2, self.c2))
        else:
            v = pinhole(pt[1], z, self.f2[1], self.c2[1])  # (4, P)
        vmin = np.minimum(np.minimum(v[0], v[1]), np.minimum(v[2], v[3]))
        vmax = np.maximum(np.maximum(v[0], v[1]), np.maximum(v[2], v[3]))
        area = self.model.coverage == "area"
        # rows the face reaches (centre: the row's centre line crosses the quad; area: the
        # row's strip [r - 1/2, r + 1/2] overlaps it) and on exposure during k (NaN, never,
        # for invalid pairs)
        ra = np.maximum(np.floor(vmin + 0.5) if area else np.ceil(vmin), self.first_row[k_lo:].take(pair_k))
        rb = np.minimum(np.ceil(vmax + 0.5) - 1 if area else np.floor(vmax), self.last_row[k_lo:].take(pair_k))
        sel = (rb - ra >= 0).nonzero()[0]
        if len(sel) == 0:
            return [], []
        # weight of each selected pair: L * waveform(t_k) * T
        w_sel = lc.lum_step.take(pair_lg.take(sel))
        if waveforms:
            fns = [waveforms.get(int(i)) for i in lc.ids.take(lamp_idx)]
            w_sel *= ex.lamp_waveform_values(fns, pair_m.take(sel), times[k_lo:].take(pair_k.take(sel)), self.step)
        if self.distorted:
            uv = np.stack([u_all.take(sel, axis=1), v.take(sel, axis=1)])  # (2, 4, S) [px]
        else:
            ps = p.take(sel, axis=0).transpose(2, 1, 0)  # (3, 4, S): all corners in front
            uv = pinhole(ps[:2], ps[2], self.f2, self.c2)  # (2, 4, S) [px]
        # area coverage with a lens blur: on PSF_SUPERSAMPLING cells per pixel side
        cells = self.psf_cells if area and self.model.psf_sigma_px > 0 else 1
        if area:
            dep = self._area_deposits(uv, ra[sel], rb[sel], w_sel, cells)
        else:
            dep = self._centre_deposits(uv, ra[sel], rb[sel], w_sel)
        if dep is None:
            return [], []
        pair_of, rows, cols, val = dep
        return self._boxes(pair_lg.take(sel).take(pair_of), rows, cols, val, cells)

    def _centre_deposits(self, uv, ra, rb, w):
        """Algorithm 1's coverage: for each (pair, row) the quad's x-span on the row's
        centre line y = row gives the covered columns ceil(x_min) .. floor(x_max);
        deposits (pair (D,), row, column, exposure) whose running sums along each row
        are the exposure: +w at the first column, -w one past the last (pair-major order)."""
        n_r = (rb - ra + 1).astype(np.int64)
        cs = n_r.cumsum()
        n_t = int(cs[-1])
        t_sel = np.arange(len(ra)).repeat(n_r)  # triple -> selected pair
        y = (ra - (cs - n_r)).repeat(n_r) + np.arange(n_t)  # pixel-centre line of each triple
        # x-span of the quad on line y (closed; horizontal edges skipped): per selected pair
        # and edge a -> b: E = [min y, max y, slope, x_a, y_a], shape (5, 4 edges, pairs)
        E = np.full((5, 4, len(ra)), -1.0)  # -1: a horizontal edge crosses no line y >= 0
        E[3:] = uv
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
        cols = np.maximum(np.ceil(xm), self.col_lim).astype(np.int64)
        c0, c1 = cols[0], -cols[1]
        keep = (c0 <= c1).nonzero()[0]
        if len(keep) == 0:
            return None
        t_sel, y, c0, c1 = t_sel[keep], y[keep].astype(np.int64), c0[keep], c1[keep]
        w_t = w.take(t_sel)
        two = lambda a, b: np.stack([a, b], axis=1).ravel()  # interleaved: pair-major order kept
        return two(t_sel, t_sel), two(y, y), two(c0, c1 + 1), two(w_t, -w_t)

    def _area_deposits(self, uv, ra, rb, w, cells):
        """Exact area coverage, as an anti-aliasing rasteriser's accumulation buffer (the
        signed-area method of font rasterisers, e.g. font-rs), vectorised: every edge of
        a quad, in the strip of each row it crosses, deposits into the cells it sweeps
        amounts whose running sum along the row is the signed area of the pixel squares
        to the right of the edge; summed over the 4 edges the running sums are the area
        of each cell inside the quad, exactly (convex or not). ``cells`` per pixel side:
        coordinates X = cells (u + 1/2), Y = cells (v + 1/2), so cell (i, j) is [j, j + 1)
        x [i, i + 1) and pixel (r, c) holds cells i // cells = r, j // cells = c. Rows are
        clipped to those on exposure during the pair's sub-period (pixel rows ra .. rb);
        columns to the image +- 1 cell (edge parts outside are moved onto X = -1/2 or
        cells W + 1/2, which changes no cell of the image). Deposits (pair (D,), cell
        row, cell column, exposure [cd s/m^2 per pixel]) in pair-major order."""
        X, Y = cells * (uv[0] + 0.5), cells * (uv[1] + 0.5)  # (4 corners, S)
        # orientation: inside must come out positive (shoelace area < 0 in these axes)
        orient = -np.sign((X * Y[_NEXT_CORNER] - X[_NEXT_CORNER] * Y).sum(axis=0))
        xa, ya = X, Y
        dx, dy = X[_NEXT_CORNER] - xa, Y[_NEXT_CORNER] - ya
        # split each edge where it crosses X = -1/2 and X = W + 1/2: 3 pieces per edge
        XL, XR = -0.5, cells * self.W + 0.5
        tb = np.zeros((4,) + xa.shape)
        tb[3] = 1.0
        for i, xc in ((1, XL), (2, XR)):
            np.divide(xc - xa, dx, out=tb[i], where=dx != 0)
        tb = np.sort(np.clip(tb, 0.0, 1.0), axis=0)
        px = np.clip(xa + tb * dx, XL, XR)  # (4 breakpoints, 4 edges, S)
        py = ya + tb * dy
        # pieces (S, 12), pair-major
        x0, x1 = px[:-1].transpose(2, 1, 0).reshape(-1), px[1:].transpose(2, 1, 0).reshape(-1)
        y0, y1 = py[:-1].transpose(2, 1, 0).reshape(-1), py[1:].transpose(2, 1, 0).reshape(-1)
        piece_pair = np.arange(len(ra)).repeat(12)
        # clip each piece to the rows on exposure: Y in [cells ra, cells (rb + 1)]
        lo_y = np.maximum(np.minimum(y0, y1), cells * ra.take(piece_pair))
        hi_y = np.minimum(np.maximum(y0, y1), cells * (rb.take(piece_pair) + 1.0))
        keep = (hi_y > lo_y).nonzero()[0]
        if len(keep) == 0:
            return None
        x0, x1, y0, y1, lo_y, hi_y, piece_pair = (a[keep] for a in (x0, x1, y0, y1, lo_y, hi_y, piece_pair))
        slope = (x1 - x0) / (y1 - y0)  # dX/dY (pieces with y0 == y1 were dropped)
        sign = np.sign(y1 - y0) * orient.take(piece_pair)
        # (piece, row) items: the piece's part in the strip of row r
        r_first = np.floor(lo_y)
        n_r = (np.ceil(hi_y) - r_first).astype(np.int64)
        cs = n_r.cumsum()
        it = np.arange(len(keep)).repeat(n_r)
        row = r_first.repeat(n_r) + (np.arange(int(cs[-1])) - (cs - n_r).repeat(n_r))
        ys = np.maximum(lo_y.take(it), row)
        ye = np.minimum(hi_y.take(it), row + 1.0)
        xs = x0.take(it) + (ys - y0.take(it)) * slope.take(it)
        xe = x0.take(it) + (ye - y0.take(it)) * slope.take(it)
        d = (ye - ys) * sign.take(it)  # signed height of the item [px]
        xlo, xhi = np.minimum(xs, xe), np.maximum(xs, xe)
        # cells f0 .. max(ceil(xhi), f0 + 1): deposit d (psi(c + 1) - 2 psi(c) + psi(c - 1)),
        # psi(s) = (1 / dX) int ramp(s - x) dx over the item's x-range (its area to the left of s)
        f0 = np.floor(xlo)
        n_c = (np.maximum(np.ceil(xhi), f0 + 1.0) - f0 + 1.0).astype(np.int64)
        cs = n_c.cumsum()
        ic = np.arange(len(it)).repeat(n_c)
        col = f0.take(ic) + (np.arange(int(cs[-1])) - (cs - n_c).repeat(n_c))
        q = col - xlo.take(ic)  # cell position relative to the item's left end [px]
        span = np.maximum(xhi - xlo, 1e-300).take(ic)

        def psi(s):
            return np.where(s <= 0.0, 0.0, np.where(s <= span, s * s / (2.0 * span), s - 0.5 * span))

        acc = d.take(ic) * (psi(q + 1.0) - 2.0 * psi(q) + psi(q - 1.0))
        pair_of = piece_pair.take(it).take(ic)
        return pair_of, row.take(ic).astype(np.int64), col.astype(np.int64), acc * (w.take(pair_of) / cells ** 2)

    def _boxes(self, lamp_of, rows, cols, val, cells=1):
        """Per-lamp boxes from deposits (lamp (D,), grouped by lamp; cell row, cell column,
        exposure; ``cells`` cells per pixel side, > 1 with the lens blur): lists of (flat
        pixel indices, exposure), pixels with light inside the image only (with blooming:
        each lamp's patch).

        A lamp's box spans the pixels of its deposits plus the lens blur's reach m on every
        side. The boxes lie one after another in one flat buffer, each with its own size,
        so that every step is one numpy call for all of them:
        1. the deposits summed (bincount) and run along the buffer (cumsum): every row's
           deposits sum to zero, so each row's running sums are its own, up to rounding
           residue (~1e-16 of the deposits) carried from row to row: not light;
        2. the lens blur along the rows (a row's margins hold its blurred light), each
           pixel's cells summed;
        3. the boxes transposed (column-major) with their margins above and below, the
           blur along the columns, each pixel's cells summed.
        """
        W, H, model = self.W, self.H, self.model
        change = np.empty(len(lamp_of), bool)  # lamp_of is grouped: a box starts where it changes
        change[0] = True
        np.not_equal(lamp_of[1:], lamp_of[:-1], out=change[1:])
        g_first = change.nonzero()[0]
        g_of = change.cumsum() - 1  # box of each deposit
        pr, pc = rows // cells, cols // cells  # pixel of each deposit
        m = ex.psf_reach_px(model.psf_sigma_px, cells)  # margin of each box for the lens blur [px]
        r_lit = np.minimum.reduceat(pr, g_first)  # each box's rows with deposits: r_lit .. + n_lit - 1
        n_lit = np.maximum.reduceat(pr, g_first) + 1 - r_lit
        c0 = np.minimum.reduceat(pc, g_first) - m  # image column of each box's first column
        n_c = np.maximum.reduceat(pc, g_first) + m + 1 - c0  # columns per box [px]
        cw = cells * n_c  # cells per box row
        size = cells * n_lit * cw  # cells per box (steps 1 and 2: rows with deposits only)
        base = size.cumsum() - size  # each box's first cell in the buffer
        at = base.take(g_of) + (rows - cells * r_lit.take(g_of)) * cw.take(g_of) + (cols - cells * c0.take(g_of))
        h = np.bincount(at, val, int(base[-1] + size[-1])).cumsum()
        h[h <= _COVERAGE_EPS * np.abs(val).max()] = 0.0
        for g in ((c0 < 0) | (c0 + n_c > W)).nonzero()[0]:  # light outside the frame is not in it
            box = h[base[g]:base[g] + size[g]].reshape(-1, cw[g])
            box[:, :cells * max(-c0[g], 0)] = 0.0
            box[:, cells * max(W - c0[g], 0):] = 0.0
        if model.blooming_level > 1.0:  # the lit pixels' extent, before the lens blur (blooming's)
            ext_r, ext_c = self._lit_extents(h, base, cw, cells)
        r0, n_r = r_lit - m, n_lit + 2 * m  # image row of each box's first row, rows per box [px]
        if cells > 1:
            h = ndimage.correlate1d(h, self.psf_k, mode="constant", cval=0.0)
            h = _sum_runs(h, cells)  # box g: (cells n_lit, n_c) from base[g] / cells
            # column-major: each box column holds cells n_r cells, the first and last cells m
            # of them the empty margins; box g's cell (i, j) of step 2 goes to cell i + cells m
            # of its column j
            rc = cells * n_r
            col_base = (rc * n_c).cumsum() - rc * n_c
            g_e = np.arange(len(size)).repeat(size // cells)  # box of each cell of step 2
            i, j = np.divmod(np.arange(len(h)) - (base // cells).take(g_e), n_c.take(g_e))
            by_column = np.zeros(int(col_base[-1] + rc[-1] * n_c[-1]))
            by_column[col_base.take(g_e) + j * rc.take(g_e) + (i + cells * m)] = h
            h = _sum_runs(ndimage.correlate1d(by_column, self.psf_k, mode="constant", cval=0.0), cells)
        # pixel (r, c) of box g: buffer base_px[g] + (c - c0) n_r + (r - r0) (column-major,
        # cells > 1) or + (r - r0) n_c + (c - c0) (row-major)
        base_px = (n_r * n_c).cumsum() - n_r * n_c
        inner = n_r if cells > 1 else n_c
        if model.blooming_level <= 1.0:
            lit = (h > 0).nonzero()[0]
            g = np.searchsorted(base_px, lit, side="right") - 1
            a, b = np.divmod(lit - base_px.take(g), inner.take(g))
            (r, c) = (b, a) if cells > 1 else (a, b)
            r, c = r + r0.take(g), c + c0.take(g)
            inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)  # the blur spreads light off the frame too
            return [(r * W + c)[inside]], [h.take(lit)[inside]]
        flats, values = [], []
        for g in range(len(size)):
            if ext_r[g] == 0:
                continue
            sigma = model.blooming_sigma(int(ext_r[g]), int(ext_c[g]))
            rad = ex.bloom_radius(sigma)
            box = h[base_px[g]:base_px[g] + n_r[g] * n_c[g]]
            box = box.reshape(n_c[g], n_r[g]).T if cells > 1 else box.reshape(n_r[g], n_c[g])
            top, bottom = max(r0[g] - rad, 0), min(r0[g] + n_r[g] - 1 + rad, H - 1)
            left, right = max(c0[g] - rad, 0), min(c0[g] + n_c[g] - 1 + rad, W - 1)
            patch = np.zeros((bottom - top + 1, right - left + 1))
            # the box's in-image part
            i0, i1 = max(r0[g], 0), min(r0[g] + n_r[g], H)
            j0, j1 = max(c0[g], 0), min(c0[g] + n_c[g], W)
            patch[i0 - top:i1 - top, j0 - left:j1 - left] = box[i0 - r0[g]:i1 - r0[g], j0 - c0[g]:j1 - c0[g]]
            patch = ex.bloom(patch, sigma)
            rr, cc_ = np.mgrid[top:bottom + 1, left:right + 1]
            flats.append((rr * W + cc_).ravel())
            values.append(patch.ravel())
        return flats, values

    @staticmethod
    def _lit_extents(h, base, cw, cells):
        """Rows and columns (n_boxes,) [px] spanned by each box's lit pixels (0: none lit)
        in the flat buffer of cells ``h`` (``_boxes``: box g from base[g], cw[g] cells a row)."""
        lit = (h > 0).nonzero()[0]
        ext_r, ext_c = np.zeros(len(base), np.int64), np.zeros(len(base), np.int64)
        if len(lit) == 0:
            return ext_r, ext_c
        g = np.searchsorted(base, lit, side="right") - 1
        i, j = np.divmod(lit - base.take(g), cw.take(g))
        i, j = i // cells, j // cells  # pixel row and column in the box
        first = np.flatnonzero(np.diff(g, prepend=-1))
        boxes = g.take(first)
        ext_r[boxes] = np.maximum.reduceat(i, first) - np.minimum.reduceat(i, first) + 1
        ext_c[boxes] = np.maximum.reduceat(j, first) - np.minimum.reduceat(j, first) + 1
        return ext_r, ext_c


def _sum_runs(x: np.ndarray, n: int) -> np.ndarray:
    """(L,) -> (L / n,): each run of n >= 2 consecutive values summed, left to right (the
    values of ``x.reshape(-1, n).sum(axis=1)``, without its per-row overhead)."""
    out = x[0::n] + x[1::n]
    for i in range(2, n):
        out += x[i::n]
    return out


def led_exposure_sparse(camera, trajectory, t_frame_s, lamps, model, waveforms=None, time_step_s=0.0):
    """``CameraRenderer(camera, model, lamps, time_step_s).led_exposure``: (flat pixel
    indices (M,), exposure (M,) [cd s/m^2]) (for tests and analysis)."""
    return CameraRenderer(camera, model, lamps, time_step_s).led_exposure(trajectory, t_frame_s, waveforms)


def led_exposure_image(camera, trajectory, t_frame_s, lamps, model, waveforms=None, time_step_s=0.0) -> np.ndarray:
    """``led_exposure_sparse`` as a full frame (H, W) [cd s/m^2] (for tests and analysis)."""
    intr = camera.intrinsics
    img = np.zeros(intr.height * intr.width)
    flat, val = led_exposure_sparse(camera, trajectory, t_frame_s, lamps, model, waveforms, time_step_s)
    img[flat] = val
    return img.reshape(intr.height, intr.width)


def render_camera(scenario, camera: RigCamera, trajectory: Trajectory, t_frame_s: float, lamps: LampMap | None = None,
                  waveforms: dict | None = None, frame_index: int = 0) -> np.ndarray:
    """One camera frame, uint8 (H, W), by the fast renderer (``CameraRenderer``; a drive
    builds one per camera once, this builds one per call)."""
    return CameraRenderer.for_scenario(scenario.replace(render__renderer="fast"), camera, lamps).render(
        trajectory, t_frame_s, frame_index, waveforms)


_BACKGROUND_THREADS: dict[int, ThreadPoolExecutor] = {}


def _background_thread() -> ThreadPoolExecutor:
    """The thread that draws the frames' background noise (``CameraRenderer.render``):
    one per process, started on first use; per process id, since a forked child (the
    drive's render process) inherits the executor but not its thread."""
    pid = os.getpid()
    if pid not in _BACKGROUND_THREADS:
        _BACKGROUND_THREADS[pid] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="background-noise")
    return _BACKGROUND_THREADS[pid]


class RigRenderer:
    """Every rig camera's renderer, built once per drive (``scenario.render.renderer``:
    "fast", or "reference" for the literal Algorithm 1): one per camera and entry of its
    exposure schedule (``Scenario.exposure_settings``), each with that exposure and ISO."""

    def __init__(self, scenario, lamps: LampMap | None = None, rig: Rig | None = None, car_lights=None):
        """``lamps``, ``rig``: the scenario's, if its drive built them already; ``car_lights``:
        the other vehicles' lights (``drive_sim.world.car_lights.CarLights``), or None."""
        lamps = scenario.lamp_map() if lamps is None else lamps
        self.scenario = scenario
        self.rig = scenario.rig_model() if rig is None else rig
        self.schedules = {cam.name: tuple(
            CameraRenderer.for_scenario(scenario, _exposed(cam, e), lamps, car_lights)
            for e in scenario.exposure_settings[cam.name]) for cam in self.rig}
        self.cameras = tuple(s[0] for s in self.schedules.values())  # each camera's first setting

    def render(self, trajectory: Trajectory, t_frame_s: float, frame_index: int = 0, waveforms: dict | None = None) -> dict[str, np.ndarray]:
        """Every camera's frame {name: uint8 (H, W)}: frame ``frame_index`` of its schedule,
        started at ``t_frame_s`` plus its trigger delay (``Scenario.start_offset_s``: every
        camera's row 0 exposed around one instant); arguments as ``CameraRenderer.render``."""
        sc, k = self.scenario, frame_index
        out = {}
        for name, renderers in self.schedules.items():
            r = renderers[k % len(renderers)]
            out[name] = r.render(trajectory, t_frame_s + sc.start_offset_s(name, k), k, waveforms)
        return out


def _exposed(camera: RigCamera, setting) -> RigCamera:
    """``camera`` with the exposure and ISO of one schedule entry (the camera itself if it has them)."""
    intr = camera.intrinsics
    if (intr.exposure_s, intr.iso) == (setting.exposure_s, setting.iso):
        return camera
    return dataclasses.replace(camera, intrinsics=dataclasses.replace(intr, exposure_s=setting.exposure_s,
                                                                      iso=setting.iso))


def render_rig(scenario, trajectory: Trajectory, t_frame_s: float, frame_index: int = 0, lamps: LampMap | None = None,
               waveforms: dict | None = None) -> dict[str, np.ndarray]:
    """``RigRenderer(scenario, lamps).render(...)`` for one frame (a drive keeps the renderer)."""
    return RigRenderer(scenario, lamps).render(trajectory, t_frame_s, frame_index, waveforms)


def visible_truth(scenario, camera: RigCamera, trajectory: Trajectory, t_frame_s: float, lamps: LampMap | None = None) -> list[LampTruth]:
    """Lamps whose centre is in the image and in front of the camera, with their
    rolling-shutter projected centre (row 0 seen at the frame's time, ``Scenario.frame_time_s``;
    ``scenario`` None: a camera on its own, row 0 seen at t_frame + its exposure / 2)."""
    lamps = scenario.lamp_map() if lamps is None else lamps
    if len(lamps) == 0:
        return []
    t_s = frame_time_s(t_frame_s, camera.intrinsics.exposure_s) if scenario is None else scenario.frame_time_s(t_frame_s)
    uv, t_seen = project_rolling(camera, trajectory, lamps.positions_m, t_s)
    ok = camera.intrinsics.in_image(uv)
    return [LampTruth(int(lamps.ids[i]), (float(uv[i, 0]), float(uv[i, 1])), float(t_seen[i])) for i in np.flatnonzero(ok)]


def write_frames(sc, at_s: float, out_dir) -> Path:
    """Both cameras' frames of scenario ``sc`` at frame start ``at_s`` [s] as
    ``<camera>.png`` plus ``truth.json`` (``drive-sim render``), written to a temporary
    directory and moved into ``out_dir`` (so a failure leaves nothing half-written).
    Returns ``out_dir``.

    The noise uses frame index round(at_s / frame interval), i.e. the drive loop's
    frame at that time. Raise InputError (one line) on bad input: ``ArgumentError``
    naming ``at_s`` for a time that is no frame start of the drive.
    """
    from drive_sim.errors import ArgumentError, InputError
    from drive_sim.world.road import build_world

    if not (isinstance(at_s, (int, float)) and math.isfinite(at_s) and at_s >= 0):
        raise ArgumentError("at_s", f"must be a finite number >= 0, got {at_s!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    parent = out.resolve().parent
    if not parent.is_dir():
        raise InputError(f"{out}: parent directory does not exist")
    last_s = (sc.drive.n_frames - 1) * sc.drive.frame_interval_s
    if at_s > last_s + 1e-9:
        raise ArgumentError("at_s", f"{at_s:g} s is after the drive's last frame start ({last_s:g} s, {sc.source})")
    from drive_sim.world.car_lights import KINDS, CarLights

    world = build_world(sc)
    traj = world.trajectory
    lights = CarLights.for_world(sc, world.traffic)  # [traffic] lights (None without)
    frame_index = int(round(at_s / sc.drive.frame_interval_s))
    images = RigRenderer(sc, car_lights=lights).render(traj, at_s, frame_index=frame_index)
    rig = sc.rig_model()

    def car_lights_seen(cam):
        if lights is None:
            return []
        ids, uv, t = lights.visible(cam, traj, sc.frame_time_s(float(at_s)))
        return [{"id": int(i), "kind": KINDS[int(lights.kind[i])], "centre_px": [float(p[0]), float(p[1])],
                 "t_seen_s": float(ts)} for i, p, ts in zip(ids, uv, t)]
    truth = {
        "scenario": sc.name,
        "t_frame_s": float(at_s),
        "t_s": sc.frame_time_s(float(at_s)),
        "cameras": {
            cam.name: {
                "resolution_px": [cam.intrinsics.width, cam.intrinsics.height],
                "lamps": [{"id": t.lamp_id, "centre_px": list(t.centre_px), "t_seen_s": t.t_seen_s}
                          for t in visible_truth(sc, cam, traj, at_s)],
                "car_lights": car_lights_seen(cam),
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
