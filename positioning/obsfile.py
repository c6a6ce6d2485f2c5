"""The file interface: OBS.json (what a car saw) in, FIXES.json (where it was) out.

OBS.json::

    {"cameras": [{"name": "cam1", "focal_length_px": [fx, fy], "principal_point_px": [cx, cy],
                  "resolution_px": [w, h], "row_time_s": t_r, "exposure_s": e (optional),
                  "vehicle_from_camera": {"rotation": [[3x3]], "translation_m": [x, y, z]}}, ...],
     "lamps": [{"id": 7, "position_m": [x, y, z]}, ...],
     "frames": [{"t_s": 0.0, "speed_mps": 27.3, "heading_rad": 0.0, "yaw_rate_rps": 0.0,
                 "detections": [{"camera": "cam1", "lamp_id": 7, "pixel": [u, v]}, ...]}, ...],
     "receiver": {"positioning": {...}, "tracking": {...}, "sensors": {...}} (optional)}

Conventions (the same as everywhere in ``positioning``):

- camera frame OpenCV (x right, y down, z forward); ``rotation`` maps camera-frame
  vectors into the vehicle frame (x right, y forward, z up), ``translation_m`` is the
  camera centre in the vehicle frame [m];
- pixel (0, 0) is the centre of the top-left pixel; u column, v row; a camera's
  intrinsics are pinhole (``pixel`` is undistorted where its lens distorts, and then an
  optional ``row_px`` gives the image row it was read at); an optional ``noise_px`` is
  the std of a detection's centroid error [px] (the rig solver weighs it by that);
- a detection at row v (``row_px``, else the pixel's) was seen at
  ``t_s + v * row_time_s`` (rolling shutter); the cameras are synchronised (one
  ``t_s`` per frame);
- ``speed_mps`` (the speedometer's reading), ``heading_rad`` (0 = +Y, counter-clockwise seen from above),
  ``yaw_rate_rps`` (gyro), ``position_prior_m`` and ``velocity_mps`` (a tracker's prior,
  world frame) are optional per frame; ``null`` is the same as absent.

Detections of lamp ids that are not in ``lamps`` are kept in the frame and skipped by
the solvers, with a note in FIXES.json: a real car can see a lamp its map lacks (a new
or replaced lamp, an out-of-date map), and one such lamp must not make the whole drive
unreadable. Everything else that is wrong (missing keys, unknown keys, wrong shapes,
NaN/inf, a detection from a camera not in ``cameras``, a rotation that is not one, not
JSON) raises ``ObsFileError`` with one line naming the file and the JSON path, e.g.
``obs.json: frames[3].detections[0].camera: unknown camera 'cam3'``.

``receiver`` is the receiver's configuration (``positioning.config.ReceiverSetup``: the
tables and keys of a scenario's ``[positioning]`` and ``[tracking]``, and ``sensors``;
``"inf"`` for an infinite gate): a drive's ``--obs`` writes the one it ran, so that
``drive-sim solve`` positions the file with the same solvers, gates and tracker and gets
the drive's fixes. Without it the frames are solved on their own, each with its priors.

FIXES.json::

    {"source": "obs.json", "solvers": ["paper_dlt", "rig"],
     "frames": [{"t_s": ..., "fixes": {"rig": {"position_m": [x, y, z], "heading_rad": h,
                                              "reprojection_rms_px": e, ...},
                                       "paper_dlt": {"error": "<kind>: <reason>"}},
                 "track": {"position_m": [x, y, z], "position_std_m": [...], ...} (with a tracker),
                 "notes": ["..."] (only when there is something to say)}, ...]}

It is written atomically (a temporary file renamed into place): on any error nothing
is written.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from positioning.camera import CameraIntrinsics, Rig, RigCamera
from positioning.lamps import LampMap
from positioning.records import Detection, ObservationFrame
from positioning.config import ConfigError, ReceiverSetup, setup_from_table, to_table
from positioning.receiver import Receiver
from positioning.solvers import check_names
from positioning.tracking import TrackerParams

_CAMERA_KEYS = {"name", "focal_length_px", "principal_point_px", "resolution_px", "row_time_s",
                "exposure_s", "vehicle_from_camera"}
_FRAME_KEYS = {"t_s", "speed_mps", "heading_rad", "yaw_rate_rps", "position_prior_m", "velocity_mps", "detections"}
_LAMP_SIZE_M, _LAMP_LUMINANCE = 0.3, 4096.0  # not used by the solvers; Table 1 values


class ObsFileError(ValueError):
    """An observation file that cannot be used; the message is one line: file, JSON path, what."""


class _Reader:
    """Typed access to parsed JSON that names the file and the JSON path on any error."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, msg: str):
        raise ObsFileError(f"{self.source}: {where}: {msg}" if where else f"{self.source}: {msg}")

    def table(self, value, where: str, required: set[str], allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            self.fail(where, f"must be an object, got {_kind(value)}")
        for key in sorted(required):
            if key not in value:
                self.fail(where, f"missing key '{key}'")
        for key in value:
            if key not in allowed:
                self.fail(_join(where, key), f"unknown key (known: {', '.join(sorted(allowed))})")
        return value

    def array(self, value, where: str) -> list:
        if not isinstance(value, list):
            self.fail(where, f"must be an array, got {_kind(value)}")
        return value

    def number(self, value, where: str, low: float | None = None, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"must be a number, got {_kind(value)}")
        if not math.isfinite(value):
            self.fail(where, f"must be finite, got {value}")
        if positive and not value > 0:
            self.fail(where, f"must be > 0, got {value}")
        if low is not None and value < low:
            self.fail(where, f"must be >= {low}, got {value}")
        return float(value)

    def optional_number(self, table: dict, key: str, where: str):
        value = table.get(key)
        return None if value is None else self.number(value, _join(where, key))

    def integer(self, value, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(where, f"must be an integer, got {_kind(value)}")
        return int(value)

    def vector(self, value, where: str, n: int, positive: bool = False) -> np.ndarray:
        arr = self.array(value, where)
        if len(arr) != n:
            self.fail(where, f"must have {n} elements, got {len(arr)}")
        return np.array([self.number(v, f"{where}[{k}]", positive=positive) for k, v in enumerate(arr)])

    def string(self, value, where: str) -> str:
        if not isinstance(value, str) or not value:
            self.fail(where, f"must be a non-empty string, got {_kind(value)}")
        return value


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _kind(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, (int, float)):
        return f"number {value}"
    if isinstance(value, str):
        return f"string {value!r}"
    return type(value).__name__.replace("dict", "object").replace("list", "array")


def _read_camera(r: _Reader, value, where: str) -> RigCamera:
    t = r.table(value, where, _CAMERA_KEYS - {"exposure_s"}, _CAMERA_KEYS)
    name = r.string(t["name"], _join(where, "name"))
    f = r.vector(t["focal_length_px"], _join(where, "focal_length_px"), 2, positive=True)
    c = r.vector(t["principal_point_px"], _join(where, "principal_point_px"), 2)
    res_where = _join(where, "resolution_px")
    res = r.array(t["resolution_px"], res_where)
    if len(res) != 2:
        r.fail(res_where, f"must have 2 elements, got {len(res)}")
    w, h = (r.integer(v, f"{res_where}[{k}]") for k, v in enumerate(res))
    if w < 1 or h < 1:
        r.fail(res_where, f"must be positive, got {[w, h]}")
    if not (-w <= c[0] <= 2 * w and -h <= c[1] <= 2 * h):
        r.fail(_join(where, "principal_point_px"), f"[{c[0]:g}, {c[1]:g}] is far outside the {w}x{h} image")
    row_time = r.number(t["row_time_s"], _join(where, "row_time_s"), low=0.0)
    exposure = t.get("exposure_s")
    exposure = 1.0 / 2000.0 if exposure is None else r.number(exposure, _join(where, "exposure_s"), positive=True)
    mw = _join(where, "vehicle_from_camera")
    m = r.table(t["vehicle_from_camera"], mw, {"rotation", "translation_m"}, {"rotation", "translation_m"})
    rw = _join(mw, "rotation")
    rows = r.array(m["rotation"], rw)
    if len(rows) != 3:
        r.fail(rw, f"must be a 3x3 array, got {len(rows)} rows")
    R = np.stack([r.vector(row, f"{rw}[{k}]", 3) for k, row in enumerate(rows)])
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        r.fail(rw, "is not a rotation matrix (orthonormal, det +1, to 1e-6)")
    tr = r.vector(m["translation_m"], _join(mw, "translation_m"), 3)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, tr
    intr = CameraIntrinsics((f[0], f[1]), (c[0], c[1]), (w, h), row_time, exposure)
    return RigCamera(name, intr, T)


def _read_frame(r: _Reader, value, where: str, cameras: set[str]) -> ObservationFrame:
    t = r.table(value, where, {"t_s", "detections"}, _FRAME_KEYS)
    t_s = r.number(t["t_s"], _join(where, "t_s"))
    dets = []
    dw = _join(where, "detections")
    for k, det in enumerate(r.array(t["detections"], dw)):
        w = f"{dw}[{k}]"
        dt = r.table(det, w, {"camera", "lamp_id", "pixel"}, {"camera", "lamp_id", "pixel", "row_px", "noise_px"})
        cam = r.string(dt["camera"], _join(w, "camera"))
        if cam not in cameras:
            r.fail(_join(w, "camera"), f"unknown camera {cam!r} (have {', '.join(sorted(cameras))})")
        lamp_id = r.integer(dt["lamp_id"], _join(w, "lamp_id"))
        u, v = r.vector(dt["pixel"], _join(w, "pixel"), 2)
        noise = r.optional_number(dt, "noise_px", w)
        if noise is not None and not noise > 0:
            r.fail(_join(w, "noise_px"), f"must be > 0 [px], got {noise}")
        dets.append(Detection(cam, lamp_id, (u, v), r.optional_number(dt, "row_px", w), noise))
    vec = {}
    for key in ("position_prior_m", "velocity_mps"):
        vec[key] = None if t.get(key) is None else tuple(float(x) for x in r.vector(t[key], _join(where, key), 3))
    speed = r.optional_number(t, "speed_mps", where)
    if speed is not None and speed < 0:
        r.fail(_join(where, "speed_mps"), f"must be >= 0, got {speed}")
    return ObservationFrame(
        t_s=t_s,
        detections=tuple(dets),
        speed_mps=speed,
        heading_rad=r.optional_number(t, "heading_rad", where),
        yaw_rate_rps=r.optional_number(t, "yaw_rate_rps", where),
        **vec,
    )


class ObsFile(NamedTuple):
    """What an OBS.json holds: the rig, the lamp map, the frames, and the receiver's
    configuration the drive ran (``positioning.config.ReceiverSetup``; None: not given)."""

    rig: Rig
    lamps: LampMap
    frames: list[ObservationFrame]
    setup: ReceiverSetup | None = None


def parse_obs(data, source: str = "<obs>") -> ObsFile:
    """The content of parsed OBS.json; ObsFileError on any problem."""
    r = _Reader(source)
    top = r.table(data, "", {"cameras", "lamps", "frames"}, {"cameras", "lamps", "frames", "receiver"})
    cams_json = r.array(top["cameras"], "cameras")
    if not cams_json:
        r.fail("cameras", "needs at least one camera")
    cams = [_read_camera(r, c, f"cameras[{k}]") for k, c in enumerate(cams_json)]
    names = [c.name for c in cams]
    for k, name in enumerate(names):
        if name in names[:k]:
            r.fail(f"cameras[{k}].name", f"duplicate camera name {name!r}")
    ids, pos = [], []
    for k, lamp in enumerate(r.array(top["lamps"], "lamps")):
        w = f"lamps[{k}]"
        lt = r.table(lamp, w, {"id", "position_m"}, {"id", "position_m"})
        lamp_id = r.integer(lt["id"], _join(w, "id"))
        if lamp_id in ids:
            r.fail(_join(w, "id"), f"duplicate lamp id {lamp_id}")
        ids.append(lamp_id)
        pos.append(r.vector(lt["position_m"], _join(w, "position_m"), 3))
    lamps = LampMap(np.array(ids, dtype=np.int64), np.array(pos, dtype=float).reshape(-1, 3), _LAMP_SIZE_M, _LAMP_LUMINANCE)
    frames = [_read_frame(r, f, f"frames[{k}]", set(names)) for k, f in enumerate(r.array(top["frames"], "frames"))]
    setup = None
    if top.get("receiver") is not None:
        try:
            setup = setup_from_table(r.table(top["receiver"], "receiver", set(), {"positioning", "tracking", "sensors"}),
                                     "receiver")
        except ConfigError as exc:
            r.fail("", str(exc))
    return ObsFile(Rig(tuple(cams)), lamps, frames, setup)


def read_obs(path: str | Path) -> ObsFile:
    """Read and validate OBS.json; raise ObsFileError (one line) on any problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ObsFileError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        # NaN / Infinity parse to floats here so the validation names their JSON path
        data = json.loads(text, parse_constant=float)
    except json.JSONDecodeError as exc:
        raise ObsFileError(f"{path}: not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})") from None
    return parse_obs(data, str(path))


def _json_floats(value):
    """A table with every infinite float as the string "inf" (JSON has none; the reader
    takes it where it means "no gate", ``positioning.config.INF_OK``)."""
    if isinstance(value, dict):
        return {k: _json_floats(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_floats(v) for v in value]
    return "inf" if isinstance(value, float) and math.isinf(value) else value


def obs_to_json(rig: Rig, lamps: LampMap, frames, setup: ReceiverSetup | None = None) -> dict:
    """The OBS.json content (a dict) of a rig, a lamp map, observation frames and (if
    given) the receiver's configuration."""
    cams = []
    for cam in rig:
        intr, T = cam.intrinsics, cam.vehicle_from_camera
        cams.append({
            "name": cam.name,
            "focal_length_px": [float(x) for x in intr.focal_length_px],
            "principal_point_px": [float(x) for x in intr.principal_point_px],
            "resolution_px": [int(x) for x in intr.resolution_px],
            "row_time_s": float(intr.row_time_s),
            "exposure_s": float(intr.exposure_s),
            "vehicle_from_camera": {"rotation": T[:3, :3].tolist(), "translation_m": T[:3, 3].tolist()},
        })
    out_frames = []
    for fr in frames:
        f = {"t_s": float(fr.t_s)}
        for key in ("speed_mps", "heading_rad", "yaw_rate_rps"):
            if getattr(fr, key) is not None:
                f[key] = float(getattr(fr, key))
        for key in ("position_prior_m", "velocity_mps"):
            if getattr(fr, key) is not None:
                f[key] = [float(x) for x in getattr(fr, key)]
        f["detections"] = [
            {"camera": d.camera, "lamp_id": int(d.lamp_id), "pixel": [float(d.pixel[0]), float(d.pixel[1])],
             **({} if d.row_px is None else {"row_px": float(d.row_px)}),
             **({} if d.noise_px is None else {"noise_px": float(d.noise_px)})}
            for d in fr.detections
        ]
        out_frames.append(f)
    out = {
        "cameras": cams,
        "lamps": [{"id": int(i), "position_m": [float(x) for x in p]} for i, p in zip(lamps.ids, lamps.positions_m)],
        "frames": out_frames,
    }
    if setup is not None:
        out["receiver"] = _json_floats(to_table(setup))
    return out


def write_json_atomic(path: str | Path, content: dict) -> None:
    """Write JSON to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ObsFileError(f"{path}: cannot write: folder {str(folder)!r} does not exist")
    text = json.dumps(content, indent=1, allow_nan=False)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_obs(path: str | Path, rig: Rig, lamps: LampMap, frames, setup: ReceiverSetup | None = None) -> None:
    """Write OBS.json (atomically) for a rig, a lamp map, observation frames and the
    receiver's configuration."""
    write_json_atomic(path, obs_to_json(rig, lamps, frames, setup))


def check_solvers(solvers) -> tuple[str, ...]:
    """The solver names, validated against the registry (known, runnable here);
    ObsFileError (one line, naming the receiver's key ``positioning.solvers`` they
    replace) otherwise."""
    try:
        return check_names(solvers)
    except ValueError as exc:
        raise ObsFileError(f"positioning.solvers: {exc}") from None


# Without a receiver configuration the frames are solved on their own, each with its
# own priors (a file written by hand, or by an earlier version).
INDEPENDENT_FRAMES = ReceiverSetup(tracking=TrackerParams(enabled=False))


def solve_frames(rig: Rig, lamps: LampMap, frames, setup: ReceiverSetup = INDEPENDENT_FRAMES) -> list[dict]:
    """The receiver of ``setup`` on every frame (``Receiver.process``: the same solvers,
    gates and tracker as the drive that wrote the file); returns FIXES.json's "frames".

    Each entry: {"t_s", "fixes": {solver: Fix.to_json() + "n_observations", or
    {"error": "<kind>: <reason>"}}, "track": {...} (with a tracker, once it runs),
    "notes": [...] (only if any)}. A frame's own priors (heading, position, velocity)
    are used where the receiver has none of its own.
    """
    rx = Receiver(rig, lamps, setup.positioning, setup.tracking, setup.sensors)
    out = []
    for fr in frames:
        unknown = sorted({d.lamp_id for d in fr.detections if not lamps.has(d.lamp_id)})
        notes = [f"skipped detections of lamps not in the map: {unknown}"] if unknown else []
        out.append(fixes_entry(rx.process(fr.t_s, fr.detections, fr.speed_mps, fr.yaw_rate_rps, prior=fr), notes))
    return out


def fixes_entry(result, notes: list[str] = ()) -> dict:
    """One frame of FIXES.json from the receiver's answer (``ReceiverOutput``)."""
    entry: dict = {"t_s": float(result.frame.t_s), "fixes": {}}
    for name, fix in result.fixes.items():
        js = fix.to_json()
        if fix.ok:
            js["n_observations"] = int(fix.n_observations)
        entry["fixes"][name] = js
    if result.track is not None and result.track.initialised:
        entry["track"] = result.track.to_json()
    notes = [*notes, *result.notes]
    if notes:
        entry["notes"] = notes
    return entry


def solve_file(obs_path: str | Path, out_path: str | Path, solvers=None, setup: ReceiverSetup | None = None) -> dict:
    """OBS.json -> FIXES.json (``drive-sim solve``). Returns the written content.

    setup : the receiver's configuration (default: the one the file carries, else
        ``INDEPENDENT_FRAMES``); solvers : the solvers in place of its own
    Raises ObsFileError (one line) for a bad file or solver name; then nothing is written.
    """
    names = None if solvers is None else check_solvers(solvers)
    obs = read_obs(obs_path)
    setup = setup or obs.setup or INDEPENDENT_FRAMES
    if names is not None:
        try:
            setup = dataclasses.replace(setup, positioning=dataclasses.replace(setup.positioning, solvers=names))
        except ValueError as exc:
            raise ObsFileError(f"positioning.solvers {','.join(names)}: {exc}") from None
    content = {
        "source": str(obs_path),
        "solvers": list(setup.positioning.solvers),
        "frames": solve_frames(obs.rig, obs.lamps, obs.frames, setup),
    }
    write_json_atomic(out_path, content)
    return content
