"""Frames, rotations and rigid transforms.

Conventions (../shared/DESIGN.md), written once here and used everywhere:

- World frame: X across the road (right), Y along the road (forward), Z up [m].
- Vehicle frame: x right, y forward, z up [m]; origin on the ground under the rear
  axle. Heading 0 = driving along world +Y; positive heading turns counter-clockwise
  seen from above (towards -X), so ``world_from_vehicle`` rotation = Rz(heading).
- Camera frame: OpenCV, x right, y down, z forward (optical axis) [m].
- Transforms are named ``target_from_source``; 4x4 homogeneous matrices or (R, t).
"""

from __future__ import annotations

import math

import numpy as np


def check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """Return ``points`` as a float array of shape (N, 3); raise ValueError otherwise."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {np.shape(points)}")
    return arr


def rotation_x(angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about +x (right-handed), shape (3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_z(angle_rad: float) -> np.ndarray:
    """Rotation by ``angle_rad`` about +z (right-handed), shape (3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform: ``a_from_b`` -> ``b_from_a``."""
    R, t = T[:3, :3], T[:3, 3]
    return transform(R.T, -R.T @ t)


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points of shape (N, 3) (or (..., 3))."""
    points = np.asarray(points, dtype=float)
    return points @ T[:3, :3].T + T[:3, 3]


def world_from_vehicle(position_m: np.ndarray, heading_rad: float) -> np.ndarray:
    """Pose of a vehicle on a flat road, 4x4.

    position_m : array, shape (3,)
        Vehicle-frame origin in the world frame [m].
    heading_rad : float
        0 = driving along world +Y, counter-clockwise seen from above [rad].
    """
    return transform(rotation_z(heading_rad), np.asarray(position_m, dtype=float))


def forward(heading_rad: float) -> np.ndarray:
    """World-frame unit vector (3,) a vehicle with this heading drives along:
    (-sin h, cos h, 0); heading 0 = +Y, counter-clockwise seen from above.

    >>> forward(0.0).tolist()
    [-0.0, 1.0, 0.0]
    """
    return np.array([-np.sin(heading_rad), np.cos(heading_rad), 0.0])


def heading_of(world_from_vehicle_rotation: np.ndarray) -> float:
    """Heading [rad] of a vehicle rotation: the angle of its forward axis (+y)
    from world +Y, counter-clockwise seen from above."""
    forward = world_from_vehicle_rotation[:, 1]
    return float(np.arctan2(-forward[0], forward[1]))


# Camera looking along vehicle +y with image rows going down (-z): columns are the
# camera axes expressed in the vehicle frame (x_cam -> +x, y_cam -> -z, z_cam -> +y).
VEHICLE_FROM_CAMERA_LEVEL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def mount_rotation(pitch_deg: float, yaw_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """``vehicle_from_camera`` rotation of a forward-looking camera, shape (3, 3).

    The paper's Table 1 "camera pose (5,0,0) degree" is read as pitch up 5 deg,
    yaw 0, roll 0: ``mount_rotation(5.0, 0.0, 0.0)``.

    pitch_deg : optical axis tilted up (towards vehicle +z) [deg]
    yaw_deg : optical axis turned left (counter-clockwise seen from above) [deg]
    roll_deg : image rotated about the optical axis (clockwise as seen by the camera) [deg]
    """
    return (
        rotation_z(np.radians(yaw_deg))
        @ rotation_x(np.radians(pitch_deg))
        @ VEHICLE_FROM_CAMERA_LEVEL
        @ rotation_z(np.radians(roll_deg))
    )


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix [w]x, shape (3, 3)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_from_vector(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix (3, 3) from an axis-angle vector (3,) [rad],
    R = cos t I + sin t [k]x + (1 - cos t) k k' (t = |rotvec|, k = rotvec / t; below
    1e-12 rad, I + [rotvec]x). In scalars: the solvers call it once per iteration.

    >>> np.allclose(rotation_from_vector([0.0, 0.0, np.pi / 2]) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    True
    """
    x, y, z = np.asarray(rotvec, dtype=float).reshape(3).tolist()
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-12:
        return np.array([[1.0, -z, y], [z, 1.0, -x], [-y, x, 1.0]])
    x, y, z = x / theta, y / theta, z / theta
    c, s = math.cos(theta), math.sin(theta)
    C = 1.0 - c
    return np.array([[c + C * x * x, C * x * y - s * z, C * x * z + s * y],
                     [C * x * y + s * z, c + C * y * y, C * y * z - s * x],
                     [C * x * z - s * y, C * y * z + s * x, c + C * z * z]])


def vector_from_rotation(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) [rad] of a rotation matrix (3, 3)."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(R, dtype=float))
    return rvec.ravel()
