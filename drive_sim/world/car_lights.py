"""Other cars' lights (``[traffic] lights = true``): two tail lights on every other
vehicle and, on a two-way road, two headlights, drawn by both renderers' physics into
every camera like the lamps (``drive_sim.camera.render``: same optics, sub-periods and
rolling shutter), but moving with their vehicle and one-sided.

Geometry, in each vehicle's own frame (x right, y forward, z up; origin on the ground
under the rear axle, as the ego's): the body the recording draws
(``drive_sim.output.record``: 1.8 m wide, 4.5 m long from 1.0 m behind the rear axle)
carries

- tail lights: square faces of ``TAIL_SIZE_M`` at x = +-``HALF_TRACK_M``, z =
  ``TAIL_HEIGHT_M``, on the rear face y = ``REAR_Y_M``, facing backward (seen only from
  behind the vehicle);
- headlights (two-way road only): faces of ``HEAD_SIZE_M`` at x = +-``HALF_TRACK_M``, z =
  ``HEAD_HEIGHT_M``, on the front face y = ``FRONT_Y_M``, facing forward.

A face is drawn only while the camera is on its front side (the body occludes the
back; the car bodies themselves are not drawn and occlude nothing: a light behind
another car still shows, and no light hides a lamp).

Light: a tail light's face is ``tail_luminance_cd_m2`` when lit (default 1000 cd/m^2:
LED tail lamps are of order 100-1000 cd/m^2; at the default camera's one-row exposure
and ISO 2400 that is grey ~63 on a background of ~3, the lamps' 4096 cd/m^2 grey 119),
pulsed by its LED driver's PWM: a 50 % square wave of a rate drawn per vehicle,
uniformly in ``tail_pwm_hz`` (default 100-500 Hz), and a random phase, both lights of a
vehicle in step (``PwmWaveform``). A short-exposure rolling shutter sees it as stripes
of 1 / (f row_time) rows a period (4.8 to 0.96 ms: 230 to 46 Table 1 rows), unlike the
lamps' 1.06 kHz packets. Headlights are constant (LED low beams run on constant
current) at ``head_luminance_cd_m2`` (default 1e5 cd/m^2: saturating, 4.6 stops above
the lamps).

Motion: the renderer asks for each face's corners at the middle of every sub-period
it draws (``corners12_at``), so every row sees the light where its vehicle was while that
row was exposed (the same as the ego's own motion). The vehicles' poses come from the
world's traffic sampled at every highway-env sub-step (``Traffic.fine_*``, <= 20 ms
apart), linearly interpolated in position and heading: the error of a chord over dt is
at most a dt^2 / 8 (0.15 mm at 3 m/s^2 and 20 ms; v^2 kappa dt^2 / 8 = 1.5 mm at 30 m/s
on a 30 m ring), far below a 12 cm face.
"""

from __future__ import annotations

import math

import numpy as np

TAIL_HEIGHT_M = 0.8  # tail lights' centre above the ground [m]
HEAD_HEIGHT_M = 0.7  # headlights' centre above the ground [m]
HALF_TRACK_M = 0.7  # each light's centre from the vehicle's centre line [m]
TAIL_SIZE_M = 0.12  # side of a tail light's square face [m]
HEAD_SIZE_M = 0.15  # side of a headlight's square face [m]
REAR_Y_M = -1.0  # the rear face, from the rear axle [m] (the recording's body: centre 1.25, half length 2.25)
FRONT_Y_M = 3.5  # the front face [m]
CAR_LIGHTS_STREAM = 0xCA21  # second seed word of the PWM draws (apart from every other draw)
KINDS = ("tail", "head")


class PwmWaveform:
    """A 50 % duty square wave: level 1 for the first half of each period of ``freq_hz``
    from ``t0_s`` on, 0 for the second. ``mean_over`` is its exact mean over [t - w/2,
    t + w/2] (the renderer's sub-periods integrate every edge exactly)."""

    def __init__(self, freq_hz: float, t0_s: float = 0.0):
        self.freq_hz, self.t0_s = float(freq_hz), float(t0_s)

    def __call__(self, times_s: np.ndarray) -> np.ndarray:
        phase = ((np.asarray(times_s, float) - self.t0_s) * self.freq_hz) % 1.0
        return (phase < 0.5).astype(float)

    def _integral(self, x: np.ndarray) -> np.ndarray:
        """Integral of the level over [0, x] periods (x in periods from t0)."""
        k = np.floor(x)
        return 0.5 * k + np.minimum(x - k, 0.5)

    def mean_over(self, times_s: np.ndarray, width_s: float) -> np.ndarray:
        x = (np.asarray(times_s, float) - self.t0_s) * self.freq_hz
        h = 0.5 * float(width_s) * self.freq_hz
        return np.clip((self._integral(x + h) - self._integral(x - h)) / (2.0 * h), 0.0, 1.0)


def _unwrap(heading: np.ndarray) -> np.ndarray:
    """Headings (K, M) unwrapped along time (NaN rows kept NaN)."""
    out = np.array(heading, dtype=float)
    for m in range(out.shape[1]):
        ok = np.isfinite(out[:, m])
        out[ok, m] = np.unwrap(out[ok, m])
    return out


class CarLights:
    """Every other vehicle's lights over a drive.

    t_s : (K,) sample instants [s] (the traffic's sub-steps); positions_m (K, M, 3),
        headings_rad (K, M): each vehicle's origin and heading then (NaN: not on the road)
    heads : headlights too (a two-way road)
    pwm_hz : (M,) each vehicle's tail-light PWM rate [Hz]; t0_s : (M,) its phase [s]
    tail_luminance_cd_m2, head_luminance_cd_m2 : the faces' luminance when lit

    Lights are numbered 0 .. N-1 (``ids``): vehicle m's left and right tail lights are
    2m, 2m + 1, and with headlights its left and right headlights 2M + 2m, 2M + 2m + 1.
    """

    def __init__(self, t_s, positions_m, headings_rad, heads: bool, pwm_hz, t0_s,
                 tail_luminance_cd_m2: float = 1000.0, head_luminance_cd_m2: float = 1e5):
        self.t_s = np.asarray(t_s, float)
        self.positions_m = np.asarray(positions_m, float)
        self.headings_rad = _unwrap(np.asarray(headings_rad, float))
        M = self.positions_m.shape[1] if self.positions_m.ndim == 3 else 0
        self.n_vehicles = M
        kinds = [0] * (2 * M) + ([1] * (2 * M) if heads else [])
        self.kind = np.array(kinds, dtype=np.int64)  # 0 tail, 1 head
        n = len(self.kind)
        self.vehicle = np.tile(np.arange(M).repeat(2), 2 if heads else 1)[:n]
        side = np.tile([-1.0, 1.0], max(n // 2, 0))
        tail = self.kind == 0
        self.local_m = np.stack([side * HALF_TRACK_M,
                                 np.where(tail, REAR_Y_M, FRONT_Y_M),
                                 np.where(tail, TAIL_HEIGHT_M, HEAD_HEIGHT_M)], axis=1).reshape(n, 3)
        self.size_m = np.where(tail, TAIL_SIZE_M, HEAD_SIZE_M)
        self.half = self.size_m * math.sqrt(0.5)  # half-diagonal [m]
        self.lum = np.where(tail, float(tail_luminance_cd_m2), float(head_luminance_cd_m2))
        self.ids = np.arange(n, dtype=np.int64)
        self.pwm_hz, self.t0_s = np.asarray(pwm_hz, float), np.asarray(t0_s, float)
        # corners in the vehicle frame, (n, 4, 3): a tail light's ordered so that
        # (c1 - c0) x (c3 - c0) points backward (its front), a headlight's forward
        a = 0.5 * self.size_m[:, None]
        du = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        order = np.where(tail[:, None], np.arange(4)[None, :], np.array([0, 3, 2, 1])[None, :])
        off = du[order]  # (n, 4, 2)
        self.local_corners_m = self.local_m[:, None, :] + np.stack(
            [a * off[..., 0], np.zeros((n, 4)), a * off[..., 1]], axis=-1)
        self.normal_local = np.stack([np.zeros(n), np.where(tail, -1.0, 1.0), np.zeros(n)], axis=1)

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def for_world(cls, scenario, traffic) -> "CarLights | None":
        """The lights of ``traffic`` (``drive_sim.world.road.Traffic`` with its sub-step
        samples) under the scenario's ``[traffic]``; None when lights are off or there is
        no traffic. The PWM rates and phases come from ``default_rng([seed,
        CAR_LIGHTS_STREAM])``."""
        cfg = scenario.traffic
        if not cfg.lights or traffic is None or traffic.fine_t_s is None or traffic.fine_positions_m.shape[1] == 0:
            return None
        M = traffic.fine_positions_m.shape[1]
        rng = np.random.default_rng([int(scenario.seed), CAR_LIGHTS_STREAM])
        lo, hi = cfg.tail_pwm_hz
        f = rng.uniform(lo, hi, M)
        t0 = rng.uniform(0.0, 1.0, M) / f
        return cls(traffic.fine_t_s, traffic.fine_positions_m, traffic.fine_headings_rad, scenario.road.two_way,
                   f, t0, cfg.tail_luminance_cd_m2, cfg.head_luminance_cd_m2)

    # --- vehicle poses ---------------------------------------------------------------
    def vehicle_poses(self, times_s: np.ndarray, vehicles: np.ndarray):
        """(positions (P, 3), headings (P,)) of ``vehicles[i]`` at ``times_s[i]``,
        linear between samples (NaN outside them or off the road)."""
        t = np.asarray(times_s, float)
        m = np.asarray(vehicles, np.int64)
        K = len(self.t_s)
        j = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, K - 2)
        t0, t1 = self.t_s[j], self.t_s[j + 1]
        w = (t - t0) / (t1 - t0)
        outside = (w < -1e-9) | (w > 1 + 1e-9)
        p = self.positions_m[j, m] * (1.0 - w)[:, None] + self.positions_m[j + 1, m] * w[:, None]
        h = self.headings_rad[j, m] * (1.0 - w) + self.headings_rad[j + 1, m] * w
        p[outside] = np.nan
        h = np.where(outside, np.nan, h)
        return p, h

    def _to_world(self, local: np.ndarray, times_s: np.ndarray, lights: np.ndarray) -> np.ndarray:
        """Points ``local`` (P, C, 3) of lights ``lights`` (P,) in their vehicle's frame,
        in the world at ``times_s`` (P,)."""
        p, h = self.vehicle_poses(times_s, self.vehicle[lights])
        c, s = np.cos(h)[:, None], np.sin(h)[:, None]
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        # heading 0 = +Y, counter-clockwise: vehicle x (right) -> (cos, sin), y (forward) -> (-sin, cos)
        return np.stack([p[:, None, 0] + c * x - s * y, p[:, None, 1] + s * x + c * y, p[:, None, 2] + z], axis=-1)

    def centres_at(self, times_s: np.ndarray) -> np.ndarray:
        """(S, N, 3): every light's face centre at each of ``times_s`` (S,) [m]."""
        t = np.asarray(times_s, float)
        S, N = len(t), len(self)
        tt, ll = np.repeat(t, N), np.tile(self.ids, S)
        return self._to_world(self.local_m[ll][:, None, :], tt, ll)[:, 0].reshape(S, N, 3)

    def corners12_at(self, times_s: np.ndarray, lights: np.ndarray) -> np.ndarray:
        """(P, 12): the 4 corners (x, y, z each) of light ``lights[i]`` at ``times_s[i]`` [m]."""
        lights = np.asarray(lights, np.int64)
        return self._to_world(self.local_corners_m[lights], times_s, lights).reshape(len(lights), 12)

    def normals_at(self, times_s: np.ndarray, lights: np.ndarray) -> np.ndarray:
        """(P, 3): the unit normal of light ``lights[i]``'s face (its front) at ``times_s[i]``."""
        lights = np.asarray(lights, np.int64)
        _, h = self.vehicle_poses(times_s, self.vehicle[lights])
        ny = self.normal_local[lights, 1]
        return np.stack([-np.sin(h) * ny, np.cos(h) * ny, np.zeros(len(lights))], axis=1)

    def waveforms(self) -> dict:
        """Light id -> waveform: each tail light its vehicle's PWM, headlights constant (absent)."""
        return {int(i): PwmWaveform(self.pwm_hz[self.vehicle[i]], self.t0_s[self.vehicle[i]])
                for i in self.ids if self.kind[i] == 0}

    # --- truth -----------------------------------------------------------------------
    def visible(self, camera, trajectory, t0_s: float, iterations: int = 8):
        """The lights camera ``camera`` sees in its frame whose row 0 is seen at ``t0_s``
        (the middle of row 0's exposure): (ids (L,), rolling-shutter projected face
        centres (L, 2) [px], instants seen (L,) [s]) of every light whose centre is in
        the image, in front of the camera, and facing it. Fixed-point iteration of
        projection -> row -> time -> the light's and the ego's poses then (as
        ``drive_sim.camera.projection.project_rolling`` for the lamps)."""
        N = len(self)
        if N == 0:
            return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0)
        intr = camera.intrinsics
        ids = self.ids
        t = np.full(N, float(t0_s))
        uv = np.full((N, 2), np.nan)
        for _ in range(iterations):
            X = self._to_world(self.local_m[ids][:, None, :], t, ids)[:, 0]
            T = trajectory.world_from_vehicle(t) @ camera.vehicle_from_camera
            R, c = T[:, :3, :3], T[:, :3, 3]
            p_cam = np.einsum("nji,nj->ni", R, np.where(np.isfinite(X), X, 0.0) - c)
            p_cam[~np.isfinite(X).all(axis=1)] = np.nan
            uv = intr.distort(intr.project(p_cam))
            v = np.where(np.isfinite(uv[:, 1]), uv[:, 1], 0.0)
            t_new = t0_s + v * intr.row_time_s
            if np.allclose(t_new, t, atol=1e-12, rtol=0):
                break
            t = t_new
        X = self._to_world(self.local_m[ids][:, None, :], t, ids)[:, 0]
        cam_c = (trajectory.world_from_vehicle(t) @ camera.vehicle_from_camera)[:, :3, 3]
        facing = np.einsum("ni,ni->n", self.normals_at(t, ids), cam_c - X) > 0
        ok = np.isfinite(uv).all(axis=1) & intr.in_image(np.where(np.isfinite(uv), uv, -1e9)) & facing
        return ids[ok], uv[ok], t[ok]
