"""A logged drive: what a car's receiver records of a drive, as files a user can bring
(``drive-sim run --export DIR`` writes one, ``drive-sim replay DIR`` runs the receiver
alone on it).

The folder::

    DIR/
      rig.yaml        the cameras: ROS camera_info layout, rolling-shutter keys and the
                      mounting (``positioning.calibration``)
      lamps.csv       id,x_m,y_m,z_m plus code (Manchester) or frequency_hz (a tone)
                      (``positioning.lamps``); a right-handed world frame, z up [m]
      receiver.toml   the receiver's configuration (``positioning.config``; optional:
                      without it the defaults of ``positioning.config.ReceiverSetup``)
      frames.csv      frame,camera,t_s,file[,exposure_s]: one line per camera frame; t_s
                      is the receiver's frame time, the middle of row 0's exposure [s] on
                      the car's clock; file is relative to DIR; the cameras of one frame
                      index share one t_s (a synchronised rig); exposure_s (optional, an
                      empty cell the same): the exposure the camera reported for the
                      frame [s] (else its rig.yaml exposure_s)
      CAM/NNNNNN.png  each camera's frames, lossless 8-bit grey PNG (``cv2.imread`` reads
                      them back bit for bit; a lossy format would move the centroids)
      sensors.csv     frame,t_s,speed_mps,yaw_rate_rps,gnss_x_m,gnss_y_m,gnss_heading_rad,
                      gnss_position_std_m,gnss_heading_std_rad: per frame the
                      speedometer [m/s], the gyro [rad/s] and a GNSS fix (world x, y [m],
                      course [rad], 0 = +Y counter-clockwise, and their stds); an empty
                      cell is a missing reading (no GNSS, a speedometer dropout)
      truth.csv       (optional: a simulated drive's) frame,t_s,x_m,y_m,z_m,heading_rad,
                      speed_mps,yaw_rate_rps: the vehicle at the frame's true instant (what
                      a fix is scored against), and stamp_x_m,stamp_y_m,stamp_z_m: its
                      position at the stamp the receiver was given (what the tracker is
                      scored against; the same without clock error)

Every number is written as Python's ``repr`` of the float, so a log round-trips exactly.
Reading checks everything before any frame is positioned (``DriveLogError``: one line,
the file and the field): a missing file or column, a number that is not one, a frame
listed without its file or a file that cannot be read, a camera not in the rig, frames
whose cameras disagree on t_s, times that go back.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from positioning.calibration import CalibrationError, read_rig
from positioning.camera import Rig
from positioning.config import ConfigError, ReceiverSetup, read_receiver_config
from positioning.lamps import LampFileError, LampMap, read_lamps_csv
from positioning.records import CoarsePose
from positioning.textfile import csv_number, read_csv

FRAMES_COLUMNS = ("frame", "camera", "t_s", "file")
EXPOSURE_COLUMN = "exposure_s"  # frames.csv's optional column
SENSORS_COLUMNS = ("frame", "t_s", "speed_mps", "yaw_rate_rps", "gnss_x_m", "gnss_y_m", "gnss_heading_rad",
                   "gnss_position_std_m", "gnss_heading_std_rad")
TRUTH_COLUMNS = ("frame", "t_s", "x_m", "y_m", "z_m", "heading_rad", "speed_mps", "yaw_rate_rps",
                 "stamp_x_m", "stamp_y_m", "stamp_z_m")
GNSS_COLUMNS = SENSORS_COLUMNS[4:]


class DriveLogError(ValueError):
    """A logged drive that cannot be used: one line naming the file and the field."""


@dataclass(frozen=True)
class LoggedFrame:
    """One frame of the rig as the car logged it.

    index : the frame number; t_s : the receiver's frame time [s]
    files : camera name -> image path
    speed_mps, yaw_rate_rps : the speedometer [m/s] and gyro [rad/s] readings (None: none)
    gnss : the GNSS fix (None: none)
    exposures_s : camera name -> the exposure it reported for the frame [s] (cameras
        not listed: their calibration's)
    """

    index: int
    t_s: float
    files: dict[str, Path]
    speed_mps: float | None = None
    yaw_rate_rps: float | None = None
    gnss: CoarsePose | None = None
    exposures_s: dict[str, float] | None = None

    def images(self) -> dict[str, np.ndarray]:
        """Camera name -> the uint8 grey frame (H, W); DriveLogError if one cannot be read."""
        out = {}
        for name, path in self.files.items():
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise DriveLogError(f"{path}: cannot read the image (frame {self.index}, camera {name})")
            if image.ndim != 2 or image.dtype != np.uint8:
                raise DriveLogError(f"{path}: need an 8-bit grey image, got shape {image.shape} {image.dtype}")
            out[name] = image
        return out


@dataclass(frozen=True)
class TruthRow:
    """A simulated drive's truth of one frame: the vehicle at the frame's true instant
    ``t_s`` (position [m], heading [rad], speed [m/s], yaw rate [rad/s]) and its position
    at the stamp the receiver was given [m]."""

    t_s: float
    position_m: np.ndarray
    heading_rad: float
    speed_mps: float
    yaw_rate_rps: float
    stamp_position_m: np.ndarray


@dataclass(frozen=True)
class DriveLog:
    """A logged drive read from its folder (``read``)."""

    folder: Path
    rig: Rig
    lamps: LampMap
    setup: ReceiverSetup
    frames: list[LoggedFrame]
    truth: dict[int, TruthRow] | None = None


# --- writing -----------------------------------------------------------------------

def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    if isinstance(value, str):
        return value
    return repr(float(value))


class LogWriter:
    """Writes a logged drive frame by frame into ``folder`` (created; it must be empty
    or new). ``close`` writes the CSV files; each is written whole."""

    def __init__(self, folder: str | Path, rig: Rig, lamps: LampMap, setup: ReceiverSetup):
        from positioning.calibration import write_rig
        from positioning.config import receiver_config_text
        from positioning.lamps import write_lamps_csv
        from positioning.textfile import write_text_atomic

        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rig = rig
        for cam in rig:
            (self.folder / cam.name).mkdir(exist_ok=True)
        write_rig(self.folder / "rig.yaml", rig)
        write_lamps_csv(self.folder / "lamps.csv", lamps)
        write_text_atomic(self.folder / "receiver.toml", receiver_config_text(setup))
        self._write_text = write_text_atomic
        self._frames: list[tuple] = []
        self._sensors: list[tuple] = []
        self._truth: list[tuple] = []

    def frame(self, index: int, t_s: float, images: dict[str, np.ndarray], speed_mps: float | None,
              yaw_rate_rps: float | None, gnss: CoarsePose | None = None,
              exposures_s: dict[str, float] | None = None) -> None:
        """Log one rig frame: every camera's image (with the exposure it reported, if
        given) and the sensors at ``t_s``."""
        for cam in self.rig:
            rel = f"{cam.name}/{index:06d}.png"
            if not cv2.imwrite(str(self.folder / rel), images[cam.name]):
                raise OSError(f"{self.folder / rel}: cannot write the image")
            self._frames.append((index, cam.name, t_s, rel, (exposures_s or {}).get(cam.name)))
        g = (None,) * 5 if gnss is None else (*gnss.position_m, gnss.heading_rad, gnss.position_std_m,
                                               gnss.heading_std_rad)
        self._sensors.append((index, t_s, speed_mps, yaw_rate_rps, *g))

    def truth(self, index: int, row: TruthRow) -> None:
        """A simulated drive's truth of frame ``index`` (``TRUTH_COLUMNS``)."""
        self._truth.append((index, row.t_s, *map(float, row.position_m), row.heading_rad, row.speed_mps,
                            row.yaw_rate_rps, *map(float, row.stamp_position_m)))

    def close(self) -> None:
        for name, columns, rows in (("frames.csv", FRAMES_COLUMNS + (EXPOSURE_COLUMN,), self._frames),
                                    ("sensors.csv", SENSORS_COLUMNS, self._sensors),
                                    ("truth.csv", TRUTH_COLUMNS, self._truth)):
            if rows or name != "truth.csv":
                text = ",".join(columns) + "\n" + "".join(",".join(map(_cell, r)) + "\n" for r in rows)
                self._write_text(self.folder / name, text)


# --- reading -----------------------------------------------------------------------

def _table(path: Path, columns: tuple[str, ...], required: bool = True) -> list[tuple[int, dict]] | None:
    """(line number, row) of a CSV file with ``columns`` (others allowed); None for a
    missing file that is not ``required``."""
    if not path.is_file():
        if required:
            raise DriveLogError(f"{path}: missing")
        return None
    return read_csv(path, columns, None, DriveLogError)


def _number(row: dict, column: str, where: str, optional: bool = False) -> float | None:
    return csv_number(row[column], where, column, DriveLogError, empty_ok=optional)


def _integer(row: dict, column: str, where: str) -> int:
    x = csv_number(row[column], where, column, DriveLogError, whole=True)
    if x < 0:
        raise DriveLogError(f"{where}: {column}: needs an integer >= 0, got {row[column]!r}")
    return x


def read(folder: str | Path, origin: tuple[float, float, float] | None = None) -> DriveLog:
    """Read and check a logged drive (module docstring); DriveLogError (one line) on any
    problem, before anything is positioned. ``origin`` (lat_deg, lon_deg, alt_m): the
    east-north-up origin of lamps.csv's geodetic lamps (``positioning.lamps.read_lamps_csv``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DriveLogError(f"{folder}: not a folder")
    try:
        rig = read_rig(folder / "rig.yaml")
        lamps = read_lamps_csv(folder / "lamps.csv", origin=origin)
        setup = read_receiver_config(folder / "receiver.toml") if (folder / "receiver.toml").is_file() else ReceiverSetup()
    except (CalibrationError, LampFileError, ConfigError) as exc:
        raise DriveLogError(str(exc)) from None
    path = folder / "frames.csv"
    files: dict[int, dict[str, Path]] = {}
    times: dict[int, float] = {}
    exposures: dict[int, dict[str, float]] = {}
    for line, row in _table(path, FRAMES_COLUMNS):
        where = f"{path}: line {line}"
        index = _integer(row, "frame", where)
        cam = row["camera"]
        if cam not in rig.names:
            raise DriveLogError(f"{where}: camera: {cam!r} is not in rig.yaml (have {', '.join(rig.names)})")
        t_s = _number(row, "t_s", where)
        if index in times and times[index] != t_s:
            raise DriveLogError(f"{where}: t_s: frame {index}'s cameras disagree ({times[index]!r} and {t_s!r} s)")
        times[index] = t_s
        image = folder / row["file"]
        if not image.is_file():
            raise DriveLogError(f"{where}: file: {row['file']} is missing")
        if cam in files.setdefault(index, {}):
            raise DriveLogError(f"{where}: frame {index} of camera {cam!r} is listed twice")
        files[index][cam] = image
        exposure = _number(row, EXPOSURE_COLUMN, where, optional=True) if EXPOSURE_COLUMN in row else None
        if exposure is not None:
            if not 0 < exposure <= 1:
                raise DriveLogError(f"{where}: {EXPOSURE_COLUMN}: must be in (0, 1] s, got {row[EXPOSURE_COLUMN]!r}")
            exposures.setdefault(index, {})[cam] = exposure
    order = sorted(times)
    for index in order:
        lacking = [c for c in rig.names if c not in files[index]]
        if lacking:
            raise DriveLogError(f"{path}: frame {index}: no frame of camera {lacking[0]!r}")
    for a, b in zip(order, order[1:]):
        if times[b] < times[a]:
            raise DriveLogError(f"{path}: frame {b}: t_s {times[b]!r} s is before frame {a}'s {times[a]!r} s")
    sensors = {}
    path = folder / "sensors.csv"
    for line, row in _table(path, SENSORS_COLUMNS):
        where = f"{path}: line {line}"
        index = _integer(row, "frame", where)
        g = [_number(row, c, where, optional=True) for c in GNSS_COLUMNS]
        if any(x is None for x in g) and not all(x is None for x in g):
            raise DriveLogError(f"{where}: {GNSS_COLUMNS[[x is None for x in g].index(True)]}: a GNSS fix needs every "
                                "gnss_ column (or none)")
        try:
            gnss = None if g[0] is None else CoarsePose((g[0], g[1]), g[2], g[3], g[4])
        except ValueError as exc:
            raise DriveLogError(f"{where}: gnss: {exc}") from None
        sensors[index] = (_number(row, "speed_mps", where, True), _number(row, "yaw_rate_rps", where, True), gnss)
    frames = [LoggedFrame(i, times[i], files[i], *sensors.get(i, (None, None, None)), exposures.get(i)) for i in order]
    truth = None
    path = folder / "truth.csv"
    rows = _table(path, TRUTH_COLUMNS, required=False)
    if rows is not None:
        truth = {}
        for line, row in rows:
            where = f"{path}: line {line}"
            v = {c: _number(row, c, where) for c in TRUTH_COLUMNS[1:]}
            truth[_integer(row, "frame", where)] = TruthRow(
                v["t_s"], np.array([v["x_m"], v["y_m"], v["z_m"]]), v["heading_rad"], v["speed_mps"], v["yaw_rate_rps"],
                np.array([v["stamp_x_m"], v["stamp_y_m"], v["stamp_z_m"]]))
    return DriveLog(folder, rig, lamps, setup, frames, truth)
