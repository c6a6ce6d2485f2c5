"""Camera intrinsics, rolling-shutter timing, the two-camera rig, and projection.

Pixel (u, v): u is the column, v the row; (0, 0) is the centre of the top-left pixel.
Rows are read top to bottom: row v starts exposing at ``t_frame + v * row_time_s``
and stays exposed for ``exposure_s``. A point seen at row v was seen at
``t_frame + v * row_time_s`` (plus half the exposure for a blur centroid, Fig. 16:
``frame_time_s``).

Lens distortion (``CameraIntrinsics.distortion``, OpenCV's plumb_bob / Brown-Conrady
model, coefficients (k1, k2, p1, p2, k3)): ``project`` and ``rays`` are the ideal
pinhole camera, in which the solvers work; ``distort`` maps ideal pixels to where the
lens puts them in the image (what a renderer draws and a detector measures) and
``undistort`` maps image pixels back. With the default zeros both are the identity.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from positioning import geometry

# undistort: OpenCV's fixed-point iteration run to convergence (its default of exactly
# 5 iterations left 0.002 px at the corners of a 2000 x 1500 px, f = 1500 px lens with
# k1 = -0.12, k2 = 0.05; these criteria leave 1e-9 px, tests/test_calibration.py); the
# EPS is in pixels.
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)


def pinhole(xy, z, focal_length_px, principal_point_px):
    """Pinhole projection, the one every projection of the project uses:
    u = fx x / z + cx, v = fy y / z + cy [px].

    xy : array, camera-frame x and y [m] (OpenCV axes), on the last axis (..., 2) or the
        first (2, ...), or one of them alone; or normalised image coordinates
        (x / z, y / z) with z = 1
    z : array, depth along the optical axis [m], broadcasting against ``xy``
    focal_length_px, principal_point_px : (fx, fy), (cx, cy) [px] (or arrays of them,
        one per point), broadcasting against ``xy``

    Plain arithmetic on whole arrays: what a point at z <= 0 gives is the caller's to
    mask (``CameraIntrinsics.project`` gives NaN).

    >>> pinhole(np.array([[1.0, -0.5]]), np.array([[10.0]]), (1000.0, 1000.0), (500.0, 400.0)).tolist()
    [[600.0, 350.0]]
    """
    return focal_length_px * xy / z + principal_point_px


def frame_time_s(t_frame_s, exposure_s):
    """A frame's time t_s [s]: the middle of row 0's exposure, t_frame + exposure / 2.

    t_frame_s : the frame start, when row 0 starts exposing [s] (a number or an array)
    exposure_s : the exposure of every row [s]

    A blob centroid is the mean of the light over the exposure, so a centroid at row v
    was seen at t_s + v * row_time_s: the receiver's frame time (``ObservationFrame.t_s``),
    which the drive loop hands it and the truth projection starts from.

    >>> frame_time_s(0.1, 1 / 2000)
    0.10025
    """
    return t_frame_s + exposure_s / 2


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics and rolling-shutter timing of one camera.

    focal_length_px : (fx, fy) [px]
    principal_point_px : (cx, cy) [px], pixel-centre convention
    resolution_px : (width, height) [px]
    row_time_s : delay between the exposure starts of two consecutive rows [s]
        (Table 1: readout 0.05 s for the whole frame, so row_time = 0.05 / rows)
    exposure_s : exposure time of every row [s]
    iso : ISO speed S; f_number : lens aperture N; gamma : gamma encoding of the grey
        level (Table 1: 100, 4, 2.2). The solvers do not need them; the exposure model
        that turns luminance into grey levels does (``drive_sim.camera.exposure``), and so would
        a real car's exposure control.
    distortion : (k1, k2, p1, p2, k3), OpenCV's plumb_bob coefficients [-] (default
        zeros: a pinhole lens). On normalised ideal coordinates (x, y), r^2 = x^2 + y^2:
        x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2),
        y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y.
    """

    focal_length_px: tuple[float, float]
    principal_point_px: tuple[float, float]
    resolution_px: tuple[int, int]
    row_time_s: float
    exposure_s: float = 1.0 / 2000.0
    iso: float = 100.0
    f_number: float = 4.0
    gamma: float = 2.2
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        d = tuple(float(k) for k in np.asarray(self.distortion, dtype=float).reshape(-1))
        if len(d) != 5 or not all(np.isfinite(d)):
            raise ValueError(f"distortion must be 5 finite numbers (k1, k2, p1, p2, k3), got {self.distortion}")
        object.__setattr__(self, "distortion", d)
        w, h = self.resolution_px
        if w <= 0 or h <= 0:
            raise ValueError(f"resolution_px must be positive, got {self.resolution_px}")
        if min(self.focal_length_px) <= 0:
            raise ValueError(f"focal_length_px must be positive, got {self.focal_length_px}")
        if self.row_time_s < 0 or self.exposure_s <= 0:
            raise ValueError(
                f"row_time_s must be >= 0 and exposure_s > 0, got {self.row_time_s}, {self.exposure_s}"
            )
        if not (self.iso > 0 and self.f_number > 0 and self.gamma > 0):
            raise ValueError(f"iso, f_number and gamma must be > 0, got {self.iso}, {self.f_number}, {self.gamma}")

    @classmethod
    def from_sensor(
        cls,
        sensor_mm: tuple[float, float],
        resolution_px: tuple[int, int],
        focal_length_mm: float,
        readout_time_s: float,
        exposure_s: float,
        iso: float = 100.0,
        f_number: float = 4.0,
        gamma: float = 2.2,
        distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> "CameraIntrinsics":
        """Intrinsics from the physical sensor (Table 1 style).

        sensor_mm : (width, height) of the sensor [mm]
        resolution_px : (width, height) [px]
        focal_length_mm : lens focal length [mm]
        readout_time_s : time from row 0's exposure start to the last row's [s]
        distortion : (k1, k2, p1, p2, k3) of the lens (class docstring)

        >>> cam = CameraIntrinsics.from_sensor((36, 24), (3600, 2400), 35, 0.05, 1/2000)
        >>> cam.focal_length_px, cam.principal_point_px, round(cam.row_time_s * 1e6, 4)  # row time [us]
        ((3500.0, 3500.0), (1799.5, 1199.5), 20.8333)
        """
        w, h = int(resolution_px[0]), int(resolution_px[1])
        fx = focal_length_mm * w / sensor_mm[0]
        fy = focal_length_mm * h / sensor_mm[1]
        return cls(
            focal_length_px=(float(fx), float(fy)),
            principal_point_px=((w - 1) / 2.0, (h - 1) / 2.0),
            resolution_px=(w, h),
            row_time_s=readout_time_s / h,
            exposure_s=float(exposure_s),
            iso=float(iso),
            f_number=float(f_number),
            gamma=float(gamma),
            distortion=tuple(distortion),
        )

    @property
    def width(self) -> int:
        return int(self.resolution_px[0])

    @property
    def height(self) -> int:
        return int(self.resolution_px[1])

    @property
    def K(self) -> np.ndarray:
        """Calibration matrix, shape (3, 3)."""
        (fx, fy), (cx, cy) = self.focal_length_px, self.principal_point_px
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def readout_time_s(self) -> float:
        """Time from the first row's exposure start to the last row's [s]."""
        return self.row_time_s * self.height

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Pinhole projection.

        points_camera : array, shape (N, 3)
            Points in the camera frame [m].

        Returns array, shape (N, 2): pixels (u, v) [px]; points on or behind the
        image plane (z <= 0) give NaN.
        """
        p = geometry.check_points(points_camera, "points_camera")
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = pinhole(p[:, :2], p[:, 2:], self.focal_length_px, self.principal_point_px)
        uv[p[:, 2] <= 0] = np.nan
        return uv

    @property
    def has_distortion(self) -> bool:
        """True unless every distortion coefficient is 0 (a pinhole lens)."""
        return any(k != 0.0 for k in self.distortion)

    @functools.cached_property
    def max_radius_sq(self) -> float:
        """Largest r^2 (normalised ideal radius squared) the radial model maps one to
        one: r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6) grows with r while
        1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 > 0 (s = r^2); beyond the first root the lens
        model folds back (barrel distortion would put points far outside the field
        of view back into the image). inf when it never folds."""
        k1, k2, _, _, k3 = self.distortion
        roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]) if (k1 or k2 or k3) else []
        real = [r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and r.real > 0]
        return float(min(real)) if real else float("inf")

    def distort(self, pixels: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels -> where the lens puts them in the image.

        pixels : array, shape (N, 2)
            Ideal (undistorted) pixels (u, v) [px], as ``project`` gives them.

        Returns array, shape (N, 2): image pixels [px] (the same as OpenCV's
        ``projectPoints`` with this K and distortion). NaN stays NaN; points beyond
        the radius where the lens model folds back (``max_radius_sq``) give NaN.
        Exactly the input without distortion.
        """
        uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if not self.has_distortion:
            return uv.copy()
        k1, k2, p1, p2, k3 = self.distortion
        (fx, fy), (cx, cy) = self.focal_length_px, self.principal_point_px
        x, y = (uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        out = np.stack([fx * xd + cx, fy * yd + cy], axis=1)
        with np.errstate(invalid="ignore"):
            out[~(r2 <= self.max_radius_sq)] = np.nan
        return out

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Image pixels -> ideal pinhole pixels (the inverse of ``distort``).

        pixels : array, shape (N, 2)
            Pixels (u, v) measured in the image [px].

        Returns array, shape (N, 2): ideal pixels [px], by ``cv2.undistortPoints``
        with P = K, iterated to convergence (``UNDISTORT_CRITERIA``). Exactly the
        input without distortion; NaN rows stay NaN.
        """
        uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if not self.has_distortion or len(uv) == 0:
            return uv.copy()
        out = np.full(uv.shape, np.nan)
        ok = np.isfinite(uv).all(axis=1)
        if ok.any():
            K = self.K
            out[ok] = cv2.undistortPoints(uv[ok].reshape(-1, 1, 2), K, np.array(self.distortion), None, None, K,
                                          UNDISTORT_CRITERIA).reshape(-1, 2)
        return out

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Camera-frame bearing vectors (N, 3) with z = 1 for ideal (undistorted)
        pixels (N, 2) [px]."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        (fx, fy), (cx, cy) = self.focal_length_px, self.principal_point_px
        return np.stack([(px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy, np.ones(len(px))], axis=1)

    def in_image(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Boolean mask (N,): pixel centres inside the image (NaN -> False)."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return (
                (uv[:, 0] >= -0.5 + margin_px)
                & (uv[:, 0] <= self.width - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px)
                & (uv[:, 1] <= self.height - 0.5 - margin_px)
            )


@dataclass(frozen=True, eq=False)
class RigCamera:
    """One camera of the rig: its intrinsics and its mounting on the vehicle.

    vehicle_from_camera : array, shape (4, 4)
        Maps camera-frame points into the vehicle frame (x right, y forward, z up) [m].
    """

    name: str
    intrinsics: CameraIntrinsics
    vehicle_from_camera: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        T = np.asarray(self.vehicle_from_camera, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"vehicle_from_camera of {self.name} must be 4x4, got {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError(f"vehicle_from_camera of {self.name} is not a rotation")
        object.__setattr__(self, "vehicle_from_camera", T)

    @classmethod
    def mounted(
        cls,
        name: str,
        intrinsics: CameraIntrinsics,
        offset_m: tuple[float, float, float],
        pose_deg: tuple[float, float, float] = (5.0, 0.0, 0.0),
    ) -> "RigCamera":
        """A camera at ``offset_m`` in the vehicle frame [m], pose (pitch, yaw, roll) [deg]."""
        R = geometry.mount_rotation(*pose_deg)
        return cls(name, intrinsics, geometry.transform(R, np.asarray(offset_m, dtype=float)))

    @property
    def camera_from_vehicle(self) -> np.ndarray:
        return geometry.invert(self.vehicle_from_camera)

    def project_world(self, world_from_vehicle: np.ndarray, points_world: np.ndarray) -> np.ndarray:
        """Project world points (N, 3) [m] with the vehicle at ``world_from_vehicle`` (4x4).

        Returns pixels (N, 2) [px]; points behind the camera give NaN. Global-shutter
        projection: for a moving vehicle, evaluate ``world_from_vehicle`` at each
        point's row time (see ``drive_sim`` renderers, ``positioning.rig``).
        """
        camera_from_world = geometry.invert(world_from_vehicle @ self.vehicle_from_camera)
        return self.intrinsics.project(geometry.apply(camera_from_world, points_world))


def face_offset_px(camera: "RigCamera", world_from_vehicle: np.ndarray, corners_world: np.ndarray) -> np.ndarray:
    """Where a uniformly lit face's blob centroid sits against the image of its centre:
    the area centroid of each face's projected quad minus the projection of the face's
    centre (pinhole, the vehicle at ``world_from_vehicle``), (N, 2) [px]; NaN where a
    corner is behind the camera.

    corners_world : (N, 4, 3) the faces' corners in order around each face [m]
        (``positioning.lamps.LampMap.corners_m``)

    A face seen obliquely is a trapezoid whose near edge is the longer: its area
    centroid lies toward that edge, not at the image of its centre (about 0.08 px
    toward the top of the image for the near lamps of a 1/2000 s frame on Table 1, which
    the fix leans on most). Shoelace centroid of the four projected corners.
    """
    c = np.asarray(corners_world, float)
    n = len(c)
    q = camera.project_world(world_from_vehicle, c.reshape(-1, 3)).reshape(n, 4, 2)
    centre = camera.project_world(world_from_vehicle, c.mean(axis=1))
    x, y = q[..., 0], q[..., 1]
    x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * y1 - x1 * y
    area = cross.sum(axis=1) / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        cx = ((x + x1) * cross).sum(axis=1) / (6 * area)
        cy = ((y + y1) * cross).sum(axis=1) / (6 * area)
    return np.stack([cx, cy], axis=1) - centre


class RigArrays(NamedTuple):
    """A rig's C cameras stacked, for the solvers' vectorised projections (``Rig.arrays``)."""

    R_cv: np.ndarray  # (C, 3, 3) camera_from_vehicle rotations
    t_cv: np.ndarray  # (C, 3) camera_from_vehicle translations [m]
    t_vc: np.ndarray  # (C, 3) camera centres in the vehicle frame (vehicle_from_camera translations) [m]
    f: np.ndarray  # (C, 2) focal lengths (fx, fy) [px]
    c: np.ndarray  # (C, 2) principal points (cx, cy) [px]
    row_time_s: np.ndarray  # (C,) row times [s]


@dataclass(frozen=True, eq=False)
class Rig:
    """The car's cameras (two in the paper, Fig. 8(b)); synchronised frame starts."""

    cameras: tuple[RigCamera, ...]

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"rig camera names must be unique, got {names}")

    def __getitem__(self, name: str) -> RigCamera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera named {name!r} in the rig (have {[c.name for c in self.cameras]})")

    def __iter__(self):
        return iter(self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @functools.cached_property
    def arrays(self) -> RigArrays:
        """The cameras' mountings and intrinsics as stacked arrays, computed once per rig
        (a rig is immutable)."""
        T = np.stack([c.camera_from_vehicle for c in self.cameras])
        return RigArrays(T[:, :3, :3], T[:, :3, 3], np.stack([c.vehicle_from_camera[:3, 3] for c in self.cameras]),
                         np.array([c.intrinsics.focal_length_px for c in self.cameras], dtype=float),
                         np.array([c.intrinsics.principal_point_px for c in self.cameras], dtype=float),
                         np.array([c.intrinsics.row_time_s for c in self.cameras], dtype=float))
