"""Camera and rig files: one camera in the ROS ``camera_info`` YAML layout, and a rig.

Camera file (``read_camera`` / ``write_camera``): the ROS ``camera_info`` keys

    image_width, image_height               [px]
    camera_name                             (optional)
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}   [px]
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}    (OpenCV's)
    rectification_matrix, projection_matrix (optional; read as numbers, not used: a
                                             single camera is not rectified)

plus this project's rolling-shutter and photometric keys

    row_time_s     time between the exposure starts of successive lines along the scan axis [s]
    scan           rows | cols: the image axis along which the shutter advances
                   (rows: line v is row v, top to bottom; cols: line u is column u,
                   left to right -- a portrait photo stored turned)
    exposure_s     exposure of each line [s]
    iso, f_number, gamma   (optional; 100, 4, 2.2) what the simulator's exposure model uses

Pixels are (u, v) = (column, row), (0, 0) the centre of the top-left pixel
(``positioning.camera``). ``cx, cy`` are taken as written (ROS tools write them in the
same convention; some put the centre of a W-wide image at W / 2, not (W - 1) / 2).

Rig file (``read_rig`` / ``write_rig``), ``rig.yaml``::

    cameras:
      - camera_name: cam1          # the camera's name in the rig (required here)
        image_width: 3600
        ...                        # every key of a camera file
        vehicle_from_camera:       # the mounting
          translation_m: [0.5, 1.0, 1.3]
          rotation: {rows: 3, cols: 3, data: [...]}

Mounting convention: ``vehicle_from_camera`` maps camera-frame points into the vehicle
frame, X_vehicle = rotation @ X_camera + translation_m. Vehicle frame: x right, y
forward, z up [m], origin on the ground under the rear axle. Camera frame: OpenCV, x
right, y down, z forward (the optical axis) [m]. So ``translation_m`` is the camera's
centre in the vehicle frame and the rotation's columns are the camera's axes in it (a
level camera looking forward: columns (1, 0, 0), (0, 0, -1), (0, 1, 0)). The writer
puts this in a comment at the top of the file. A rig camera's shutter advances along
its rows (the rig solver times line v at v * row_time_s): ``scan: cols`` is refused.

Numbers are written as Python's ``repr`` of each float (with ``.0`` added where YAML
1.1 needs a dot), so ``Rig -> rig.yaml -> Rig`` is exact. A number YAML 1.1 reads as
text (``1e-5``, without a dot) is taken as the number it spells.

Bad input (an unreadable file, not YAML, a missing, unknown or non-numeric field, a
matrix of the wrong size, NaN) raises ``CalibrationError``, a ValueError whose message
is one line naming the file and the field: ``cam.yaml: camera_matrix.data: needs 9
numbers, got 8``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from positioning.camera import CameraIntrinsics, Rig, RigCamera
from positioning.textfile import write_text_atomic

SCANS = ("rows", "cols")
DISTORTION_MODEL = "plumb_bob"
# The keys of one camera (ROS camera_info and this project's); a rig entry adds the mounting.
_REQUIRED = ("image_width", "image_height", "camera_matrix", "distortion_model", "distortion_coefficients",
             "row_time_s", "scan", "exposure_s")
_OPTIONAL = ("camera_name", "rectification_matrix", "projection_matrix", "iso", "f_number", "gamma")
_MOUNT = "vehicle_from_camera"

MOUNT_COMMENT = """\
# vehicle_from_camera maps camera-frame points into the vehicle frame:
#   X_vehicle = rotation @ X_camera + translation_m
# vehicle frame: x right, y forward, z up [m], origin on the ground under the rear axle;
# camera frame: OpenCV, x right, y down, z forward (optical axis) [m]. translation_m is
# the camera centre in the vehicle frame; the rotation's columns are the camera's axes.
"""


class CalibrationError(ValueError):
    """A camera or rig file that cannot be used: one line, ``<file>: <field>: <what>``."""


@dataclass(frozen=True)
class CameraCalibration:
    """One camera as a camera file describes it.

    name : the file's ``camera_name`` ("" when not given)
    intrinsics : pinhole intrinsics, distortion and shutter timing; ``row_time_s`` is
        the time between successive lines along ``scan``
    scan : "rows" (the shutter advances down the rows) or "cols" (along the columns)
    """

    name: str
    intrinsics: CameraIntrinsics
    scan: str = "rows"

    def __post_init__(self) -> None:
        if self.scan not in SCANS:
            raise ValueError(f"scan must be 'rows' or 'cols', got {self.scan!r}")


# --- reading ---------------------------------------------------------------------------

def _fail(where: str, field: str, what: str):
    raise CalibrationError(f"{where}: {field}: {what}")


def _number(value, where: str, field: str) -> float:
    """A finite number: int or float (not bool), or text that spells one (YAML 1.1
    reads ``1e-5`` as text)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        _fail(where, field, f"needs a number, got {value!r}")
    try:
        x = float(value)
    except ValueError:
        _fail(where, field, f"needs a number, got {value!r}")
    if not math.isfinite(x):
        _fail(where, field, f"needs a finite number, got {value!r}")
    return x


def _integer(value, where: str, field: str) -> int:
    x = _number(value, where, field)
    if not x.is_integer():
        _fail(where, field, f"needs a whole number, got {value!r}")
    return int(x)


def _matrix(node, where: str, field: str, shape: tuple[int, int]) -> np.ndarray:
    """A ROS matrix {rows, cols, data} of the given shape, as floats."""
    if not isinstance(node, dict):
        _fail(where, field, f"needs a mapping {{rows, cols, data}}, got {node!r}")
    for key in node:
        if key not in ("rows", "cols", "data"):
            _fail(where, f"{field}.{key}", "unknown key (have rows, cols, data)")
    for key, n in zip(("rows", "cols"), shape):
        if key not in node:
            _fail(where, f"{field}.{key}", "missing")
        if _integer(node[key], where, f"{field}.{key}") != n:
            _fail(where, f"{field}.{key}", f"needs {n}, got {node[key]!r}")
    data = node.get("data")
    if data is None:
        _fail(where, f"{field}.data", "missing")
    if not isinstance(data, list):
        _fail(where, f"{field}.data", f"needs a list of {shape[0] * shape[1]} numbers, got {data!r}")
    if len(data) != shape[0] * shape[1]:
        _fail(where, f"{field}.data", f"needs {shape[0] * shape[1]} numbers, got {len(data)}")
    values = [_number(x, where, f"{field}.data[{k}]") for k, x in enumerate(data)]
    return np.array(values, dtype=float).reshape(shape)


def _load(path) -> dict:
    """The file's top-level mapping; CalibrationError when unreadable or not YAML."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        _fail(str(path), "file", "not a text file")
    except OSError as exc:
        _fail(str(path), "file", f"cannot read: {exc.strerror or exc}")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        _fail(str(path), "file", f"not YAML: {problem}{at}")
    if not isinstance(doc, dict):
        _fail(str(path), "file", f"needs a YAML mapping of keys, got {type(doc).__name__}")
    return doc


def camera_from_dict(node: dict, where: str, prefix: str = "", extra: tuple[str, ...] = (),
                     overrides: dict | None = None) -> CameraCalibration:
    """A camera from a parsed camera-file mapping (``where``: the file, for messages;
    ``prefix``: the field path of ``node`` in it, e.g. ``cameras[0].``; ``extra``: keys
    the caller reads itself; ``overrides``: keys whose given value replaces the file's,
    which may then lack them)."""
    if not isinstance(node, dict):
        _fail(where, prefix.rstrip(".") or "file", f"needs a mapping of camera keys, got {node!r}")
    for key in node:
        if key not in _REQUIRED + _OPTIONAL + extra:
            _fail(where, f"{prefix}{key}", "unknown key")
    node = {**node, **{k: v for k, v in (overrides or {}).items() if v is not None}}
    for key in _REQUIRED:
        if key not in node:
            _fail(where, f"{prefix}{key}", "missing")
    w = _integer(node["image_width"], where, f"{prefix}image_width")
    h = _integer(node["image_height"], where, f"{prefix}image_height")
    for key, v in (("image_width", w), ("image_height", h)):
        if v <= 0:
            _fail(where, f"{prefix}{key}", f"must be > 0, got {v}")
    K = _matrix(node["camera_matrix"], where, f"{prefix}camera_matrix", (3, 3))
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        _fail(where, f"{prefix}camera_matrix.data", f"needs [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew), "
                                                    f"got {K.ravel().tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        _fail(where, f"{prefix}camera_matrix.data", f"fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
    model = node["distortion_model"]
    if model != DISTORTION_MODEL:
        _fail(where, f"{prefix}distortion_model", f"needs {DISTORTION_MODEL!r} (OpenCV's k1, k2, p1, p2, k3), got {model!r}")
    dist = _matrix(node["distortion_coefficients"], where, f"{prefix}distortion_coefficients", (1, 5)).ravel()
    for key, shape in (("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))):
        if key in node:
            _matrix(node[key], where, f"{prefix}{key}", shape)
    row_time = _number(node["row_time_s"], where, f"{prefix}row_time_s")
    if row_time < 0:
        _fail(where, f"{prefix}row_time_s", f"must be >= 0 [s], got {row_time}")
    exposure = _number(node["exposure_s"], where, f"{prefix}exposure_s")
    if exposure <= 0:
        _fail(where, f"{prefix}exposure_s", f"must be > 0 [s], got {exposure}")
    scan = node["scan"]
    if scan not in SCANS:
        _fail(where, f"{prefix}scan", f"needs 'rows' or 'cols', got {scan!r}")
    photometric = {}
    for key, default in (("iso", 100.0), ("f_number", 4.0), ("gamma", 2.2)):
        photometric[key] = _number(node.get(key, default), where, f"{prefix}{key}")
        if photometric[key] <= 0:
            _fail(where, f"{prefix}{key}", f"must be > 0, got {photometric[key]}")
    name = node.get("camera_name", "")
    if not isinstance(name, str):
        _fail(where, f"{prefix}camera_name", f"needs text, got {name!r}")
    intr = CameraIntrinsics(focal_length_px=(float(K[0, 0]), float(K[1, 1])),
                            principal_point_px=(float(K[0, 2]), float(K[1, 2])), resolution_px=(w, h),
                            row_time_s=row_time, exposure_s=exposure, distortion=tuple(float(k) for k in dist),
                            **photometric)
    return CameraCalibration(name, intr, scan)


def read_camera(path, scan: str | None = None, row_time_s: float | None = None) -> CameraCalibration:
    """One camera file (module docstring); CalibrationError (one line) on bad input.

    scan, row_time_s : when given, replace the file's keys (which it may then lack):
        a command line's overrides, checked as the file's values are
    """
    return camera_from_dict(_load(path), str(path), overrides={"scan": scan, "row_time_s": row_time_s})


def _mounting(node, where: str, field: str) -> np.ndarray:
    """``vehicle_from_camera`` (4, 4) from {translation_m: [3], rotation: {3 x 3}}."""
    if not isinstance(node, dict):
        _fail(where, field, f"needs a mapping {{translation_m, rotation}}, got {node!r}")
    for key in node:
        if key not in ("translation_m", "rotation"):
            _fail(where, f"{field}.{key}", "unknown key (have translation_m, rotation)")
    for key in ("translation_m", "rotation"):
        if key not in node:
            _fail(where, f"{field}.{key}", "missing")
    t = node["translation_m"]
    if not isinstance(t, list) or len(t) != 3:
        _fail(where, f"{field}.translation_m", f"needs 3 numbers [m], got {t!r}")
    T = np.eye(4)
    T[:3, 3] = [_number(x, where, f"{field}.translation_m[{k}]") for k, x in enumerate(t)]
    R = _matrix(node["rotation"], where, f"{field}.rotation", (3, 3))
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        _fail(where, f"{field}.rotation", "is not a rotation (needs R R^T = I to 1e-6 and det R = +1)")
    T[:3, :3] = R
    return T


def read_rig(path) -> Rig:
    """A rig file (module docstring): the rig's cameras with their mountings, in file
    order; CalibrationError (one line) on bad input."""
    where = str(path)
    doc = _load(path)
    for key in doc:
        if key != "cameras":
            _fail(where, key, "unknown key (a rig file has one key, cameras)")
    cams = doc.get("cameras")
    if not isinstance(cams, list) or not cams:
        _fail(where, "cameras", f"needs a list of one or more cameras, got {cams!r}")
    out, names = [], set()
    for k, node in enumerate(cams):
        prefix = f"cameras[{k}]."
        cal = camera_from_dict(node, where, prefix, extra=(_MOUNT,))
        if not cal.name:
            _fail(where, f"{prefix}camera_name", "missing (each rig camera needs its name)")
        if cal.name in names:
            _fail(where, f"{prefix}camera_name", f"{cal.name!r} is given twice")
        names.add(cal.name)
        if cal.scan != "rows":
            _fail(where, f"{prefix}scan", "needs 'rows' (the rig solver times line v at v * row_time_s)")
        if _MOUNT not in node:
            _fail(where, f"{prefix}{_MOUNT}", "missing")
        out.append(RigCamera(cal.name, cal.intrinsics, _mounting(node[_MOUNT], where, f"{prefix}{_MOUNT}")))
    return Rig(tuple(out))


# --- writing ---------------------------------------------------------------------------

def _num(x: float) -> str:
    """A float as YAML 1.1 reads back to the same double: repr, with a dot before an
    exponent that has none (1e-05 -> 1.0e-05)."""
    text = repr(float(x))
    if "e" in text and "." not in text:
        text = text.replace("e", ".0e", 1)
    return text


def _list(values) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _camera_lines(cal: CameraCalibration, indent: str = "") -> list[str]:
    intr = cal.intrinsics
    lines = [f"camera_name: {yaml.safe_dump(cal.name, default_style=chr(34), width=1 << 30).strip()}"] if cal.name else []
    lines += [
        f"image_width: {intr.width}",
        f"image_height: {intr.height}",
        "camera_matrix:",
        "  rows: 3",
        "  cols: 3",
        f"  data: {_list(intr.K.ravel())}",
        f"distortion_model: {DISTORTION_MODEL}",
        "distortion_coefficients:   # OpenCV's k1, k2, p1, p2, k3",
        "  rows: 1",
        "  cols: 5",
        f"  data: {_list(intr.distortion)}",
        f"row_time_s: {_num(intr.row_time_s)}   # between successive lines along the scan axis [s]",
        f"scan: {cal.scan}   # the image axis along which the shutter advances (rows | cols)",
        f"exposure_s: {_num(intr.exposure_s)}   # of each line [s]",
        f"iso: {_num(intr.iso)}",
        f"f_number: {_num(intr.f_number)}",
        f"gamma: {_num(intr.gamma)}",
    ]
    return [indent + line for line in lines]


def camera_yaml(cal: CameraCalibration) -> str:
    """The camera file's text (``write_camera``)."""
    head = "# One camera: ROS camera_info layout; row_time_s, scan and exposure_s are the rolling shutter's.\n"
    return head + "\n".join(_camera_lines(cal)) + "\n"


def write_camera(path, cal: CameraCalibration) -> None:
    """Write one camera file (atomically: the old file or the new one, never half)."""
    write_text_atomic(path, camera_yaml(cal))


def rig_yaml(rig: Rig) -> str:
    """The rig file's text (``write_rig``): the mounting convention as a comment, then
    every camera with its name and ``vehicle_from_camera``."""
    lines = ["# A camera rig: each camera in the ROS camera_info layout plus its name and mounting.",
             *MOUNT_COMMENT.rstrip("\n").split("\n"), "cameras:"]
    for cam in rig:
        body = _camera_lines(CameraCalibration(cam.name, cam.intrinsics, "rows"), "    ")
        body[0] = "  - " + body[0][4:]
        T = cam.vehicle_from_camera
        body += ["    vehicle_from_camera:",
                 f"      translation_m: {_list(T[:3, 3])}   # camera centre in the vehicle frame [m]",
                 "      rotation:   # columns: the camera's x, y, z axes in the vehicle frame",
                 "        rows: 3",
                 "        cols: 3",
                 f"        data: {_list(T[:3, :3].ravel())}"]
        lines += body
    return "\n".join(lines) + "\n"


def write_rig(path, rig: Rig) -> None:
    """Write a rig file (atomically)."""
    write_text_atomic(path, rig_yaml(rig))
