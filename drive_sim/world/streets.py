"""Road shapes and street-lamp layouts: the ``[road]`` table and ``[lights] layout``.

The road's **centre line** is a curve in the world's ground plane (X right, Y along the
road at its start, DESIGN.md), parametrised by its arc length s [m]; a point at lateral
offset d [m] (to the right of travel, d < 0 left) is ``offset(s, d)``:

- ``straight``: X = 0, Y = s (today's road; s is world Y);
- ``curve`` of signed radius R (R > 0 bends left): it starts at the origin heading +Y
  and turns about the centre (-R, 0): point (R (cos(s/R) - 1), R sin(s/R)), heading s/R;
- ``roundabout``: the same circle, closed (s modulo 2 pi R), driven counter-clockwise
  seen from above (right-hand traffic);
- ``polyline``: a C2 cubic spline through ``points_m`` (chord-length parameter, natural
  ends; two points are a straight line), sampled every ``POLY_STEP_M`` and measured
  along those samples: a road has no kinks at its survey points.

Lanes: ``[drive] lanes`` lanes of ``lane_width_m``, lane 0 the leftmost, centred on the
centre line (lane i at d = (i - (lanes - 1) / 2) w); with ``two_way`` the drive's lanes
lie right of it (d = (i + 1/2) w) and as many oncoming lanes mirror them on its left
(d = -(j + 1/2) w, lane j of the oncoming carriageway nearest the line first).

Lamps (``lamp_layout``): rows at a lateral offset d, a lamp every ``spacing_m`` of the
centre line's arc length from ``first_s_m``, ids row by row from 1 (as ``LampMap.rows``).
Each face is a square in the plane of the road's tangent and its lateral, turned by
``tilt_deg`` about the tangent so that it faces the centre line (``StreetLamps``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from positioning.lamps import LampMap

SHAPES = ("straight", "curve", "roundabout", "polyline")
LAYOUTS = ("both_sides", "one_side", "staggered", "median", "map")
POLY_STEP_M = 1.0  # sampling of a polyline road's spline [m]
DEFAULT_SETBACK_M = 5.0  # rows at +-5 m: Table 1's rows 10 m apart


class Centreline:
    """The road's centre line: ``point(s)`` (K, 2) world X, Y [m], ``heading(s)`` (K,)
    [rad] (0 = +Y, counter-clockwise), for arc lengths s (K,) [m]; ``length_m`` (None:
    unbounded), ``closed`` (a ring: s is taken modulo its length)."""

    length_m: float | None = None
    closed: bool = False

    def point(self, s) -> np.ndarray:
        raise NotImplementedError

    def heading(self, s) -> np.ndarray:
        raise NotImplementedError

    def curvature(self, s) -> np.ndarray:
        """Signed curvature dh/ds (K,) [1/m] (> 0 bends left)."""
        raise NotImplementedError

    def offset(self, s, d) -> np.ndarray:
        """World X, Y (K, 2) [m] of the points at lateral offset d (to the right) of s."""
        s = np.atleast_1d(np.asarray(s, float))
        h = self.heading(s)
        return self.point(s) + np.asarray(d, float)[..., None] * np.stack([np.cos(h), np.sin(h)], axis=-1)


@dataclass(frozen=True)
class Straight(Centreline):
    length_m: float | None = None

    def point(self, s):
        s = np.atleast_1d(np.asarray(s, float))
        return np.stack([np.zeros_like(s), s], axis=-1)

    def heading(self, s):
        return np.zeros(np.shape(np.atleast_1d(s)))

    def curvature(self, s):
        return np.zeros(np.shape(np.atleast_1d(s)))


@dataclass(frozen=True)
class Arc(Centreline):
    """A circular centre line of signed radius ``radius_m`` (> 0 bends left) from the
    origin heading +Y; ``closed``: the whole ring."""

    radius_m: float = 100.0
    length_m: float | None = None
    closed: bool = False

    @property
    def centre_m(self) -> np.ndarray:
        return np.array([-self.radius_m, 0.0])

    def point(self, s):
        phi = np.atleast_1d(np.asarray(s, float)) / self.radius_m
        return self.centre_m + self.radius_m * np.stack([np.cos(phi), np.sin(phi)], axis=-1)

    def heading(self, s):
        return np.atleast_1d(np.asarray(s, float)) / self.radius_m

    def curvature(self, s):
        return np.full(np.shape(np.atleast_1d(s)), 1.0 / self.radius_m)


class Spline(Centreline):
    """A C2 cubic spline through ``points_m`` (N, 2) (chord-length parameter, natural
    ends), measured along samples every ``POLY_STEP_M``: s maps to the spline parameter
    through that table (a 1 m chord of a 30 m radius is 0.005 % shorter than its arc)."""

    def __init__(self, points_m):
        from scipy.interpolate import CubicSpline

        p = np.asarray(points_m, float)
        u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        self._xy = CubicSpline(u, p, axis=0, bc_type="natural") if len(p) > 2 else None
        self._p = p
        n = max(2, int(math.ceil(u[-1] / POLY_STEP_M)) + 1)
        self._u = np.linspace(0.0, u[-1], n)
        xy = self._eval(self._u)
        self._s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        self.length_m = float(self._s[-1])
        self.closed = False

    def _eval(self, u, nu=0):
        if self._xy is not None:
            return self._xy(u, nu)
        d = self._p[1] - self._p[0]
        L = np.linalg.norm(d)
        if nu == 0:
            return self._p[0] + np.asarray(u)[..., None] * d / L
        return np.broadcast_to(d / L if nu == 1 else 0.0 * d, np.shape(u) + (2,))

    def _extrapolated(self, s):
        # linear beyond the ends (along the end tangents, |du/ds| = 1 there within 1e-5)
        u = np.interp(s, self._s, self._u)
        return u + np.where(s < 0, s, 0.0) + np.where(s > self._s[-1], s - self._s[-1], 0.0)

    def point(self, s):
        s = np.atleast_1d(np.asarray(s, float))
        u = self._extrapolated(s)
        uc = np.clip(u, 0.0, self._u[-1])
        xy = self._eval(uc)
        t = self._eval(uc, 1)
        t = t / np.linalg.norm(t, axis=-1, keepdims=True)
        return xy + (u - uc)[..., None] * t

    def heading(self, s):
        u = np.clip(self._extrapolated(np.atleast_1d(np.asarray(s, float))), 0.0, self._u[-1])
        t = self._eval(u, 1)
        return np.arctan2(-t[..., 0], t[..., 1])

    def curvature(self, s):
        u = np.clip(self._extrapolated(np.atleast_1d(np.asarray(s, float))), 0.0, self._u[-1])
        d1, d2 = self._eval(u, 1), self._eval(u, 2)
        return (d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]) / np.linalg.norm(d1, axis=-1) ** 3


def centreline(road) -> Centreline:
    """The centre line of a scenario's ``[road]`` (``scenario.RoadConfig``)."""
    if road.shape == "straight":
        return Straight(road.length_m)
    if road.shape == "curve":
        return Arc(road.radius_m, road.length_m)
    if road.shape == "roundabout":
        return Arc(road.radius_m, 2.0 * math.pi * road.radius_m, closed=True)
    return Spline(road.points_m)


def lane_offsets_m(lanes: int, lane_width_m: float, two_way: bool) -> tuple[np.ndarray, np.ndarray]:
    """Lateral offsets d [m] of the drive's lane centres (lane 0 leftmost) and of the
    oncoming lanes (empty unless ``two_way``; lane 0 nearest the centre line)."""
    i = np.arange(lanes, dtype=float)
    if two_way:
        return (i + 0.5) * lane_width_m, -(i + 0.5) * lane_width_m
    return (i - 0.5 * (lanes - 1)) * lane_width_m, np.zeros(0)


# --- lamps -----------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class StreetLamps(LampMap):
    """A lamp map whose faces are not all horizontal and aligned with world X, Y.

    face_axes : array (N, 2, 3), unit vectors: each face's first axis (across the road,
        tilted) and second (along the road's tangent); the face is the square of side
        ``size_m`` spanned by them. None: horizontal faces along X, Y (``LampMap``).
    """

    face_axes: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.face_axes is not None:
            axes = np.array(self.face_axes, dtype=float).reshape(len(self.ids), 2, 3)
            if not np.allclose(np.linalg.norm(axes, axis=2), 1.0) or not np.allclose(np.sum(axes[:, 0] * axes[:, 1], axis=1), 0.0):
                raise ValueError("face_axes must be two orthogonal unit vectors per lamp")
            axes.setflags(write=False)
            object.__setattr__(self, "face_axes", axes)

    def corners_m(self) -> np.ndarray:
        """Corners of every face (N, 4, 3) [m], in the order (-a,-b), (+a,-b), (+a,+b),
        (-a,+b) of its axes a, b (``LampMap.corners_m``'s order when a = X, b = Y)."""
        if self.face_axes is None:
            return super().corners_m()
        h = self.size_m[:, None, None] / 2.0
        a, b = self.face_axes[:, None, 0, :], self.face_axes[:, None, 1, :]
        sa = np.array([-1.0, 1.0, 1.0, -1.0])[None, :, None]
        sb = np.array([-1.0, -1.0, 1.0, 1.0])[None, :, None]
        return self.positions_m[:, None, :] + h * (sa * a + sb * b)

    def normals(self) -> np.ndarray:
        """Unit normal (N, 3) of each face, pointing where it shines (down: (0, 0, -1))."""
        if self.face_axes is None:
            return np.tile([0.0, 0.0, -1.0], (len(self.ids), 1))
        return np.cross(self.face_axes[:, 1], self.face_axes[:, 0])


def lamp_rows(lights, centre: Centreline) -> list[tuple[float, float]]:
    """The rows of a layout: (lateral offset d [m], arc length of its first lamp [m])."""
    first = lights.first_s
    setback = DEFAULT_SETBACK_M if lights.setback_m is None else lights.setback_m
    if lights.layout == "both_sides":
        offsets = lights.rows_x_m if lights.setback_m is None else (-setback, setback)
        return [(float(d), first) for d in offsets]
    if lights.layout == "one_side":
        return [(setback, first)]
    if lights.layout == "staggered":  # the left row half a spacing on
        return [(-setback, first + 0.5 * lights.spacing_m), (setback, first)]
    if lights.layout == "median":
        return [(0.0, first)]
    raise ValueError(f"layout {lights.layout!r} has no rows")


def row_arc_lengths(lights, centre: Centreline, first_s: float) -> np.ndarray:
    """Arc lengths (n,) of a row's lamps: ``count_per_row`` of them ``spacing_m`` apart,
    fewer where the road ends (``length_m``) or the ring closes (one lap: the last gap,
    to the first lamp, is between half and one and a half spacings)."""
    s = first_s + lights.spacing_m * np.arange(lights.count_per_row)
    if centre.closed:  # one lap, no lamp closer than half a spacing behind the first
        s = s[s <= first_s + centre.length_m - 0.5 * lights.spacing_m + 1e-9]
    elif centre.length_m is not None:
        s = s[s <= centre.length_m + 1e-9]
    return s


def face_axes(centre: Centreline, s: np.ndarray, d: np.ndarray, tilt_deg: float) -> np.ndarray:
    """Axes (N, 2, 3) of faces at (s, d): across the road (the lateral, turned about the
    tangent by ``tilt_deg`` so that the face looks toward the centre line: the edge
    nearer the road rises) and along it (the tangent). On the centre line: horizontal."""
    h = centre.heading(s)
    right = np.stack([np.cos(h), np.sin(h), np.zeros_like(h)], axis=-1)
    along = np.stack([-np.sin(h), np.cos(h), np.zeros_like(h)], axis=-1)
    theta = math.radians(tilt_deg)
    sigma = -np.sign(d)  # toward the centre line
    across = math.cos(theta) * right + (sigma * math.sin(theta))[:, None] * np.array([0.0, 0.0, 1.0])
    across = np.where((d == 0)[:, None], right, across)
    return np.stack([across, along], axis=1)


def lamp_layout(lights, centre: Centreline) -> StreetLamps:
    """The lamps of ``[lights]`` (a layout with rows) along ``centre``: ids row by row
    from 1, faces along the road and tilted toward it."""
    s_all, d_all = [], []
    for d, first in lamp_rows(lights, centre):
        s = row_arc_lengths(lights, centre, first)
        s_all.append(s)
        d_all.append(np.full(len(s), d))
    s, d = np.concatenate(s_all), np.concatenate(d_all)
    xy = centre.offset(s, d) if len(s) else np.zeros((0, 2))
    pos = np.column_stack([xy, np.full(len(s), lights.height_m)])
    return StreetLamps(1 + np.arange(len(s)), pos, lights.size_m, lights.luminance_cd_m2,
                       face_axes=face_axes(centre, s, d, lights.tilt_deg) if len(s) else None)


# --- traffic spacing (highway-env's ``create_random``) ----------------------------------

TRAFFIC_SPEED_GAIN = (0.05, 0.25)  # other vehicles drive (1 + U(lo, hi)) x the ego speed


def traffic_gap_m(speed_mps: float, lanes: int) -> float:
    """highway-env's spacing of vehicles spawned one after the other on ``lanes`` lanes
    (``Vehicle.create_random``: (12 m + 1 s x speed) exp(-5 lanes / 40)) [m]."""
    return (12.0 + speed_mps) * math.exp(-5.0 / 40.0 * lanes)


def ring_capacity(circumference_m: float, speed_mps: float, lanes: int) -> int:
    """How many vehicles besides the ego highway-env's spacing puts on a ring without
    the last one closing up on the ego from behind (every gap at its widest, 1.1 x)."""
    gap = 1.1 * traffic_gap_m(speed_mps * (1.0 + TRAFFIC_SPEED_GAIN[1]), lanes)
    return max(0, int((circumference_m - gap) // gap))
