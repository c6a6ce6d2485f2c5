"""Scenario files (``scenarios/*.toml``): the one loader and the one typed config.

Every key is documented in ``scenarios/README.md``. Validation is strict (the
receiver's own converter, ``positioning.config.build``): an unknown key, a wrong type,
NaN/inf or a value out of range raises ``ScenarioError`` with one line naming the file
and the key.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drive_sim.run.checks import Check
from drive_sim.world import streets
from positioning.camera import CameraIntrinsics, Rig, RigCamera
from positioning.config import ConfigError, ReceiverSetup, build
from positioning.lamps import LampMap
from positioning.receiver import ReceiverConfig, check_tracking
from positioning.tracking import SensorSpecs, TrackerParams
from positioning.vlc.scheme import IdScheme


class ScenarioError(ConfigError):
    """A scenario file that cannot be used; the message is one line: where and what."""


# --- limits that protect the machine, checked before any work starts ------------------
SEED_MAX = 2**32 - 1  # numpy's seeding takes 32-bit words
MAX_FRAMES = 1_000_000  # ~28 h at 10 Hz; a one-hour drive is 36,000
MEMORY_BUDGET_BYTES = 12 * 2**30  # half of the project's 24 GiB machine
# Working set of the renderer and the detector per pixel of one camera frame: the seeded
# noise texture (float64, 8 B), the frame and its background (uint8), the detector's
# opening / top-hat / threshold images (float32 and uint8), with room for a copy [B/px].
BYTES_PER_PIXEL = 32
# What a drive keeps per frame: highway-env samples of the ego (8 float64 per sub-step),
# the traffic (4 float64 per vehicle) and the metrics' per-solver errors (~200 B each) [B].
BYTES_PER_SUBSTEP, BYTES_PER_VEHICLE_FRAME, BYTES_PER_SOLVER_FRAME = 64, 32, 200


def _check(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise ScenarioError(f"{where}: {msg}")


@dataclass(frozen=True)
class LaneChange:
    at_s: float = 0.0  # time of the lane-change command [s]
    lane: int = 0  # target lane index (highway-env: 0 = leftmost)

    def validate(self, where: str) -> None:
        _check(self.at_s >= 0, f"{where}.at_s", "must be >= 0")
        _check(self.lane >= 0, f"{where}.lane", "must be >= 0")


@dataclass(frozen=True)
class SpeedChange:
    at_s: float = 0.0  # time of the command [s]
    speed_kmh: float = 100.0  # the ego's new target speed [km/h] (highway-env brakes or accelerates to it)
    # how fast the cruise target moves to speed_kmh [m/s^2]; 0: at once (highway-env's speed
    # loop then brakes or accelerates at up to its 6 m/s^2 cap)
    rate_mps2: float = 0.0

    def validate(self, where: str) -> None:
        _check(self.at_s >= 0, f"{where}.at_s", f"must be >= 0, got {self.at_s}")
        _check(0 <= self.speed_kmh <= 300, f"{where}.speed_kmh", f"must be in [0, 300], got {self.speed_kmh}")
        _check(0 <= self.rate_mps2 <= 10, f"{where}.rate_mps2", f"must be in [0, 10] m/s^2 (0: at once), got {self.rate_mps2}")


@dataclass(frozen=True)
class DriveConfig:
    source: str = "highway-env"  # "highway-env" | "straight"
    speed_kmh: float = 100.0  # ego speed [km/h]; 0 with `frames` = static vehicle
    duration_s: float | None = None  # drive length [s] (or distance_m, or frames)
    distance_m: float | None = None  # drive length [m]
    frames: int | None = None  # number of camera frames (overrides duration/distance)
    frame_rate_hz: float = 10.0  # camera frame rate [Hz]
    sample_every_m: float | None = None  # paper's position sampling pace [m] (replaces frame_rate_hz)
    lanes: int = 3  # highway-env lanes
    vehicles: int = 10  # highway-env other vehicles
    lane: int = 1  # starting lane (highway-env: 0 = leftmost)
    lane_changes: tuple[LaneChange, ...] = ()  # highway-env lane-change commands
    speed_changes: tuple[SpeedChange, ...] = ()  # highway-env target-speed commands (braking, accelerating)
    start_x_m: float = 0.0  # straight: world X of the vehicle origin [m]
    start_y_m: float = 0.0  # world Y of the vehicle origin at t = 0 [m]
    lane_width_m: float = 4.0  # highway-env lane width [m]

    def validate(self, where: str) -> None:
        _check(self.source in ("highway-env", "straight"), f"{where}.source", f"must be 'highway-env' or 'straight', got {self.source!r}")
        _check(0 <= self.speed_kmh <= 300, f"{where}.speed_kmh", f"must be in [0, 300], got {self.speed_kmh}")
        _check(0 < self.frame_rate_hz <= 1000, f"{where}.frame_rate_hz", f"must be in (0, 1000], got {self.frame_rate_hz}")
        for key in ("duration_s", "distance_m", "sample_every_m"):
            v = getattr(self, key)
            _check(v is None or v > 0, f"{where}.{key}", f"must be > 0, got {v}")
        _check(self.frames is None or self.frames >= 1, f"{where}.frames", "must be >= 1")
        _check(
            self.frames is not None or self.duration_s is not None or self.distance_m is not None,
            where, "give one of frames, duration_s or distance_m",
        )
        _check(self.sample_every_m is None or self.speed_kmh > 0, f"{where}.sample_every_m", "needs speed_kmh > 0")
        _check(self.distance_m is None or self.speed_kmh > 0 or self.frames is not None, f"{where}.distance_m", "needs speed_kmh > 0 (a static vehicle takes frames)")
        _check(1 <= self.lanes <= 8, f"{where}.lanes", "must be in [1, 8]")
        _check(0 <= self.vehicles <= 100, f"{where}.vehicles", "must be in [0, 100]")
        _check(0 <= self.lane < self.lanes, f"{where}.lane", f"must be in [0, {self.lanes - 1}]")
        _check(self.lane_width_m > 0, f"{where}.lane_width_m", "must be > 0")
        _check(not self.lane_changes or self.source == "highway-env", f"{where}.lane_changes",
               "lane changes need source = 'highway-env' (a straight drive keeps its line)")
        for k, lc in enumerate(self.lane_changes):
            lc.validate(f"{where}.lane_changes[{k}]")
            _check(lc.lane < self.lanes, f"{where}.lane_changes[{k}].lane", f"must be < lanes ({self.lanes})")
        _check(not self.speed_changes or self.source == "highway-env", f"{where}.speed_changes",
               "speed changes need source = 'highway-env' (a straight drive keeps its speed)")
        for k, sc in enumerate(self.speed_changes):
            sc.validate(f"{where}.speed_changes[{k}]")

    @property
    def max_speed_mps(self) -> float:
        """The fastest the ego is told to drive: speed_kmh or a speed change's [m/s]."""
        return max([self.speed_kmh] + [c.speed_kmh for c in self.speed_changes]) / 3.6

    @property
    def speed_mps(self) -> float:
        return self.speed_kmh / 3.6

    @property
    def frame_interval_s(self) -> float:
        """Time between frame starts [s]: 1/frame_rate, or sample_every_m / speed."""
        if self.sample_every_m is not None:
            return self.sample_every_m / self.speed_mps
        return 1.0 / self.frame_rate_hz

    @property
    def n_frames(self) -> int:
        """Number of frames the drive lasts."""
        if self.frames is not None:
            return int(self.frames)
        if self.distance_m is not None:
            duration = self.distance_m / self.speed_mps
        else:
            duration = float(self.duration_s)
        return int(math.floor(duration / self.frame_interval_s + 1e-9)) + 1


@dataclass(frozen=True)
class SpeedometerConfig:
    error_fraction: float = 0.10  # bias bound: per-run scale bias drawn in +-error_fraction (paper: 10 %)
    noise_fraction: float = 0.005  # per-reading noise, std as a fraction of the speed
    bias_fraction: float | None = None  # fixed scale bias (e.g. 0.10 = reads 10 % high) instead of a random draw

    def validate(self, where: str) -> None:
        _check(0 <= self.error_fraction < 1, f"{where}.error_fraction", "must be in [0, 1)")
        _check(self.bias_fraction is None or -1 < self.bias_fraction < 1, f"{where}.bias_fraction", "must be in (-1, 1)")
        _check(0 <= self.noise_fraction < 1, f"{where}.noise_fraction", "must be in [0, 1)")


@dataclass(frozen=True)
class GyroConfig:
    noise_rps: float = 0.002  # yaw-rate noise std [rad/s]
    bias_rps: float = 0.001  # bound of the per-run bias [rad/s]

    def validate(self, where: str) -> None:
        _check(self.noise_rps >= 0, f"{where}.noise_rps", "must be >= 0")
        _check(self.bias_rps >= 0, f"{where}.bias_rps", "must be >= 0")


@dataclass(frozen=True)
class GnssConfig:
    """The scenario's ``[gnss]`` table: a coarse GNSS fix and course every frame, with the
    accuracy it reports (``positioning.records.CoarsePose``); the receiver uses it only to
    tell apart lamps that share a broadcast code before its first fix.

    enabled : false = the car has no GNSS
    position_std_m : std of each horizontal coordinate [m] (2.5: +-5 m at 2 sigma)
    heading_std_deg : std of the course [deg] (2.5: +-5 deg at 2 sigma)
    """

    enabled: bool = False
    position_std_m: float = 2.5
    heading_std_deg: float = 2.5

    def validate(self, where: str) -> None:
        _check(0 < self.position_std_m <= 1000, f"{where}.position_std_m", f"must be in (0, 1000] m, got {self.position_std_m}")
        _check(0 < self.heading_std_deg <= 180, f"{where}.heading_std_deg", f"must be in (0, 180] deg, got {self.heading_std_deg}")


@dataclass(frozen=True)
class LampEntry:
    id: int = 0
    position_m: tuple[float, float, float] = (0.0, 0.0, 7.0)

    def validate(self, where: str) -> None:
        _check(self.id >= 0, f"{where}.id", "must be >= 0")


@dataclass(frozen=True)
class RoadConfig:
    """The scenario's ``[road]``: the centre line's shape (``drive_sim.world.streets``)."""

    shape: str = "straight"  # "straight" | "curve" | "roundabout" | "polyline"
    radius_m: float | None = None  # curve (> 0 bends left, < 0 right), roundabout: radius of the centre line [m]
    length_m: float | None = None  # straight (None: long enough for any drive), curve: length of the centre line [m]
    points_m: tuple[tuple[float, float], ...] = ()  # polyline: the centre line through these world X, Y [m]
    two_way: bool = False  # oncoming traffic on mirrored lanes left of the centre line

    def validate(self, where: str) -> None:
        _check(self.shape in streets.SHAPES, f"{where}.shape", f"must be one of {', '.join(streets.SHAPES)}, got {self.shape!r}")
        r, length = self.radius_m, self.length_m
        if self.shape in ("curve", "roundabout"):
            _check(r is not None, f"{where}.radius_m", f"a {self.shape} needs its radius")
            if self.shape == "roundabout":
                _check(0 < r <= 10000, f"{where}.radius_m", f"must be in (0, 10000] m, got {r}")
            else:
                _check(r != 0 and abs(r) <= 100000, f"{where}.radius_m",
                       f"must be non-zero (> 0 bends left, < 0 right) and at most 100000 m in size, got {r}")
        else:
            _check(r is None, f"{where}.radius_m", f"only for shape = 'curve' or 'roundabout' (shape is {self.shape!r})")
        if self.shape == "curve":
            _check(length is not None, f"{where}.length_m", "a curve needs its length along the centre line")
        if length is not None:
            _check(self.shape in ("straight", "curve"), f"{where}.length_m",
                   f"only for shape = 'straight' or 'curve' (a {self.shape}'s length follows from its "
                   f"{'radius' if self.shape == 'roundabout' else 'points'})")
            _check(0 < length <= 1e6, f"{where}.length_m", f"must be in (0, 1e6] m, got {length}")
        if self.shape == "curve":
            _check(length < 2 * math.pi * abs(r), f"{where}.length_m",
                   f"a curve of radius {abs(r):g} m closes on itself after {2 * math.pi * abs(r):.1f} m, got {length} "
                   "(shape = 'roundabout' is the ring)")
        if self.shape == "polyline":
            p = np.array(self.points_m, dtype=float).reshape(-1, 2)
            _check(len(p) >= 2, f"{where}.points_m", f"a polyline needs at least 2 points, got {len(p)}")
            gaps = np.linalg.norm(np.diff(p, axis=0), axis=1)
            _check(bool(np.all(gaps >= 1.0)), f"{where}.points_m",
                   f"consecutive points must be at least 1 m apart, got {gaps.min():.3g} m (points {int(np.argmin(gaps))} "
                   f"and {int(np.argmin(gaps)) + 1})")
        else:
            _check(not self.points_m, f"{where}.points_m", f"only for shape = 'polyline' (shape is {self.shape!r})")
        _check(not (self.two_way and self.shape == "roundabout"), f"{where}.two_way", "a roundabout is one-way")

    @property
    def legacy(self) -> bool:
        """Today's straight one-way road (``highway._road``: lanes centred on X = 0, the
        ego's start at world Y = start_y_m)."""
        return self.shape == "straight" and not self.two_way


@dataclass(frozen=True)
class TrafficConfig:
    """The scenario's ``[traffic]``: what the other vehicles show the cameras
    (``drive_sim.world.car_lights``)."""

    lights: bool = False  # every other vehicle carries two tail lights (and, on a two-way road, two headlights)
    tail_pwm_hz: tuple[float, float] = (100.0, 500.0)  # each vehicle's LED tail lights pulse at a rate drawn in this range [Hz]
    tail_luminance_cd_m2: float = 1000.0  # a lit tail light's face [cd/m^2]
    head_luminance_cd_m2: float = 100000.0  # a headlight's face, constant [cd/m^2]

    def validate(self, where: str) -> None:
        f = self.tail_pwm_hz
        _check(len(f) == 2, f"{where}.tail_pwm_hz", f"must be [low, high] [Hz], got {list(f)}")
        _check(0 < f[0] <= f[1] <= 1e5, f"{where}.tail_pwm_hz",
               f"must be [low, high] with 0 < low <= high <= 100000 Hz, got {list(f)}")
        for key in ("tail_luminance_cd_m2", "head_luminance_cd_m2"):
            v = getattr(self, key)
            _check(0 < v <= 1e8, f"{where}.{key}", f"must be in (0, 1e8] cd/m^2, got {v}")


@dataclass(frozen=True)
class LightsConfig:
    layout: str = "both_sides"  # "both_sides" | "one_side" | "staggered" | "median" | "map" (drive_sim.world.streets)
    rows_x_m: tuple[float, ...] = (-5.0, 5.0)  # both_sides: lateral offset of each row from the centre line (world X on a straight road) [m]
    setback_m: float | None = None  # distance of each row from the centre line [m] (one_side: right; both_sides: replaces rows_x_m); None: 5 m
    spacing_m: float = 25.0  # distance between lamps along a row (the centre line's arc length) [m]
    height_m: float = 7.0  # height of the emitting faces [m]
    size_m: float = 0.3  # side of the square emitting face [m]
    luminance_cd_m2: float = 4096.0  # face luminance [cd/m^2]
    first_y_m: float = 0.0  # world Y of the first lamp of each row on a straight road [m] (= first_s_m)
    first_s_m: float | None = None  # arc length of the first lamp [m]; given, it replaces first_y_m
    count_per_row: int = 40  # lamps per row (fewer where the road ends or the ring closes)
    tilt_deg: float = 0.0  # faces turned toward the centre line about the road's tangent [deg]
    map: str = ""  # layout = "map": the lamp file (positioning.lamps), relative to the scenario file
    # layout = "map": the east-north-up origin of the file's lat_deg/lon_deg/alt_m lamps, world (0, 0, 0):
    # WGS84 latitude, longitude [deg] and the road's ellipsoidal height there [m] (None: the file's first such lamp at 0 m)
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float | None = None
    lamp: tuple[LampEntry, ...] = ()  # explicit lamps (replace the rows when given)

    def validate(self, where: str) -> None:
        _check(self.layout in streets.LAYOUTS, f"{where}.layout", f"must be one of {', '.join(streets.LAYOUTS)}, got {self.layout!r}")
        _check(len(self.rows_x_m) >= 1, f"{where}.rows_x_m", "needs at least one row")
        _check(self.spacing_m > 0, f"{where}.spacing_m", "must be > 0")
        _check(0 < self.size_m < 10, f"{where}.size_m", "must be in (0, 10)")
        _check(self.luminance_cd_m2 >= 0, f"{where}.luminance_cd_m2", "must be >= 0")
        _check(1 <= self.count_per_row <= 100000, f"{where}.count_per_row", "must be in [1, 100000]")
        _check(self.setback_m is None or 0 < self.setback_m <= 1000, f"{where}.setback_m", f"must be in (0, 1000] m, got {self.setback_m}")
        _check(self.setback_m is None or self.layout in ("both_sides", "one_side", "staggered"), f"{where}.setback_m",
               f"has no meaning for layout = {self.layout!r}" + (" (its row is on the centre line)" if self.layout == "median" else ""))
        _check(0 <= self.tilt_deg <= 60, f"{where}.tilt_deg", f"must be in [0, 60] deg, got {self.tilt_deg}")
        _check((self.layout == "map") == bool(self.map), f"{where}.map",
               "layout = 'map' needs map = the lamp file" if self.layout == "map" else f"only for layout = 'map' (layout is {self.layout!r})")
        origin = (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
        _check(all(v is None for v in origin) or all(v is not None for v in origin), f"{where}.origin_lat_deg",
               "give origin_lat_deg, origin_lon_deg and origin_alt_m together (the map's ENU origin)")
        _check(all(v is None for v in origin) or self.layout == "map", f"{where}.origin_lat_deg",
               f"only for layout = 'map' (layout is {self.layout!r})")
        _check(self.origin_lat_deg is None or abs(self.origin_lat_deg) <= 90, f"{where}.origin_lat_deg",
               f"must be in [-90, 90] deg, got {self.origin_lat_deg}")
        _check(self.origin_lon_deg is None or abs(self.origin_lon_deg) <= 180, f"{where}.origin_lon_deg",
               f"must be in [-180, 180] deg, got {self.origin_lon_deg}")
        _check(self.origin_alt_m is None or abs(self.origin_alt_m) <= 10000, f"{where}.origin_alt_m",
               f"must be in [-10000, 10000] m, got {self.origin_alt_m}")
        _check(not (self.lamp and self.layout != "both_sides"), f"{where}.lamp", f"explicit lamps replace the layout: drop layout = {self.layout!r}")
        _check(self.tilt_deg == 0 or not (self.lamp or self.layout == "map"), f"{where}.tilt_deg",
               "explicit and mapped lamps face down (a survey gives no orientation): set 0")
        ids = [lamp.id for lamp in self.lamp]
        _check(len(set(ids)) == len(ids), f"{where}.lamp", "lamp ids must be unique")
        for k, lamp in enumerate(self.lamp):
            lamp.validate(f"{where}.lamp[{k}]")

    @property
    def first_s(self) -> float:
        """Arc length of the first lamp of each row [m]."""
        return self.first_y_m if self.first_s_m is None else self.first_s_m

    def lamp_map(self, centre: "streets.Centreline | None" = None, base_dir: Path | None = None) -> LampMap:
        """The lamps along ``centre`` (default: today's straight road); a map file is read
        relative to ``base_dir``."""
        centre = streets.Straight() if centre is None else centre
        if self.lamp:
            ids = [lamp.id for lamp in self.lamp]
            pos = [lamp.position_m for lamp in self.lamp]
            return LampMap(np.array(ids), np.array(pos, dtype=float), self.size_m, self.luminance_cd_m2)
        if self.layout == "map":
            return self.read_map(base_dir)
        if (isinstance(centre, streets.Straight) and self.layout == "both_sides" and self.setback_m is None
                and self.tilt_deg == 0):  # today's rows: a plain LampMap, bit for bit
            n = len(streets.row_arc_lengths(self, centre, self.first_s))
            return LampMap.rows(self.rows_x_m, self.spacing_m, self.height_m, self.first_s, n, self.size_m,
                                self.luminance_cd_m2)
        return streets.lamp_layout(self, centre)

    def read_map(self, base_dir: Path | None = None) -> LampMap:
        """layout = "map": the survey, read by ``positioning.lamps.read_lamps_csv`` (the
        receiver's own reader: the simulator's lamps are where the map says); ``size_m``
        and ``luminance_cd_m2`` for a file without those columns; faces horizontal;
        latitude/longitude lamps in the ENU frame of ``origin_*`` (given)."""
        from positioning.lamps import read_lamps_csv

        path = Path(self.map) if base_dir is None or Path(self.map).is_absolute() else Path(base_dir) / self.map
        origin = None if self.origin_lat_deg is None else (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
        return read_lamps_csv(path, size_m=self.size_m, luminance_cd_m2=self.luminance_cd_m2, origin=origin)


@dataclass(frozen=True)
class ExposureSetting:
    """One frame's shutter in an exposure schedule."""

    exposure_s: float = 0.05 / 2400  # exposure of each row [s]
    iso: float = 2400.0  # ISO speed S

    def validate(self, where: str) -> None:
        _check(MIN_EXPOSURE_S <= self.exposure_s <= 1, f"{where}.exposure_s", "must be in [1e-6, 1] s")
        _check(0 < self.iso <= 1e6, f"{where}.iso", "must be in (0, 1e6]")


MAX_SCHEDULE = 64  # entries of an exposure schedule
# the shortest exposure a camera is given [s]: 1 us, below any real shutter (and what the
# renderer's sub-period grid can hold: 1e-300 s, accepted by "> 0", asked for 1e300 of them)
MIN_EXPOSURE_S = 1e-6


@dataclass(frozen=True)
class CameraConfig:
    sensor_mm: tuple[float, float] = (36.0, 24.0)  # physical sensor size (w, h) [mm]
    resolution_px: tuple[int, int] = (3600, 2400)  # (w, h) [px]
    focal_length_mm: float = 35.0  # lens focal length [mm]
    readout_time_s: float = 0.05  # row 0 start to last row start [s]
    # the default drive's shutter: one row (0.05 s / 2400 rows = 1/48000 s), short enough
    # for the lamps' Manchester stripes to show, at 4.6 stops of gain for the 4.6 stops of
    # light it loses against Table 1's 1/2000 s at ISO 100 (``Scenario.paper``)
    exposure_s: float = 0.05 / 2400  # exposure of each row [s]
    iso: float = 2400.0  # ISO speed S
    f_number: float = 4.0  # lens aperture N
    gamma: float = 2.2  # gamma encoding
    pose_deg: tuple[float, float, float] = (5.0, 0.0, 0.0)  # (pitch up, yaw left, roll) [deg]
    # the spec of the frame timestamps, which the receiver knows (SensorSpecs): the std of
    # their error [s]; [faults] timestamp_jitter_s is the error a drive draws
    timestamp_std_s: float = 0.0
    # lens distortion (k1, k2, p1, p2, k3), OpenCV's plumb_bob [-]; zeros = a pinhole lens
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    # frame k is exposed by entry k mod n (exposure_s and iso then unused); empty: every
    # frame at exposure_s and iso
    exposure_schedule: tuple[ExposureSetting, ...] = ()

    @property
    def settings(self) -> tuple[ExposureSetting, ...]:
        """The shutter of frame k is ``settings[k % len(settings)]``."""
        return self.exposure_schedule or (ExposureSetting(self.exposure_s, self.iso),)

    def validate(self, where: str) -> None:
        # (bounds beyond every real camera, 0.1 mm to 1 m, so that the focal length in pixels
        # and the corner's radius stay finite: hypothesis found 1e-300 mm overflowing)
        _check(all(0.1 <= s <= 1000 for s in self.sensor_mm), f"{where}.sensor_mm", "each side must be in [0.1, 1000] mm")
        _check(all(4 <= r <= 20000 for r in self.resolution_px), f"{where}.resolution_px", "must be in [4, 20000]")
        _check(0.1 <= self.focal_length_mm <= 2000, f"{where}.focal_length_mm", "must be in [0.1, 2000] mm")
        _check(0 <= self.readout_time_s <= 1, f"{where}.readout_time_s", "must be in [0, 1]")
        _check(MIN_EXPOSURE_S <= self.exposure_s <= 1, f"{where}.exposure_s", "must be in [1e-6, 1] s")
        _check(self.iso > 0 and self.f_number > 0 and self.gamma > 0, where, "iso, f_number and gamma must be > 0")
        _check(0 <= self.timestamp_std_s <= 0.01, f"{where}.timestamp_std_s", "must be in [0, 0.01] s")
        _check(all(abs(k) <= 10 for k in self.distortion), f"{where}.distortion", "each coefficient must be in [-10, 10]")
        _check(len(self.exposure_schedule) <= MAX_SCHEDULE, f"{where}.exposure_schedule",
               f"at most {MAX_SCHEDULE} entries, got {len(self.exposure_schedule)}")
        for k, e in enumerate(self.exposure_schedule):
            e.validate(f"{where}.exposure_schedule[{k}]")
        intr = self.intrinsics()  # (every other key is valid by now)
        corner_sq = sum(((n - 1) / 2 / f) ** 2 for n, f in zip(intr.resolution_px, intr.focal_length_px))  # r^2 at a corner
        fold_sq = intr.max_radius_sq
        _check(fold_sq > corner_sq, f"{where}.distortion",
               f"the lens model folds back inside the image (at r = {math.sqrt(fold_sq):.3f}, the corner is at "
               f"{math.sqrt(corner_sq):.3f} focal lengths)")

    def intrinsics(self, setting: ExposureSetting | None = None) -> CameraIntrinsics:
        """The camera's calibration; its exposure and ISO those of ``setting`` (default:
        the first of ``settings``)."""
        e = setting or self.settings[0]
        return CameraIntrinsics.from_sensor(
            self.sensor_mm, self.resolution_px, self.focal_length_mm, self.readout_time_s, e.exposure_s,
            e.iso, self.f_number, self.gamma, self.distortion,
        )


# [camera] keys a [[rig]] entry may set for its own camera (``camera = { iso = 400.0 }``).
# Not the readout: the rig's frames are synchronised, every camera's row 0 exposed
# around one instant (its middle: the frame's time; a camera of a shorter exposure is
# triggered later by half the difference), so a frame's rows are timed alike in every
# camera. pose_deg stays the entry's own key.
RIG_CAMERA_KEYS = ("sensor_mm", "resolution_px", "focal_length_mm", "exposure_s", "iso", "f_number", "gamma",
                   "exposure_schedule")

CameraOverrides = dataclasses.make_dataclass(
    "CameraOverrides",
    [(f.name, f.type + " | None", field(default=None)) for f in dataclasses.fields(CameraConfig) if f.name in RIG_CAMERA_KEYS],
    frozen=True,
    namespace={"__module__": __name__, "__doc__": "A [[rig]] entry's own [camera] settings (None: the shared [camera] value).",
               "changes": lambda self: {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                                        if getattr(self, f.name) is not None}},
)


@dataclass(frozen=True)
class RigEntry:
    name: str = "cam"
    offset_m: tuple[float, float, float] = (0.0, 0.0, 1.5)  # vehicle frame (x right, y forward, z up) [m]
    pose_deg: tuple[float, float, float] | None = None  # overrides [camera].pose_deg
    camera: CameraOverrides = field(default_factory=CameraOverrides)  # this camera's own [camera] keys

    def validate(self, where: str) -> None:
        _check(bool(self.name), f"{where}.name", "must not be empty")

    def camera_config(self, shared: CameraConfig, where: str) -> CameraConfig:
        """The shared [camera] with this entry's own keys applied, validated."""
        cfg = dataclasses.replace(shared, **self.camera.changes())
        cfg.validate(f"{where}.camera")
        return cfg


# Default rig (Fig. 8(b): camera 1 one metre right of and one metre behind camera 2).
# Heights differ by 0.3 m: with both cameras at one height and all lamps at one
# height every effective point of the paper's fused DLT lies in one plane and the
# DLT is degenerate (DESIGN.md); `equal_heights.toml` shows that case.
DEFAULT_RIG = (
    RigEntry("cam1", (0.5, 1.0, 1.3)),
    RigEntry("cam2", (-0.5, 2.0, 1.6)),
)


@dataclass(frozen=True)
class EffectsConfig:
    coverage: str = "area"  # "area": each pixel integrates the face over its area; "centre": Algorithm 1's pixel-centre test
    # Lens blur, Gaussian sigma [px] in the linear exposure. A good lens at f/4 with
    # 10 um pixels: diffraction alone is sigma ~ 0.42 lambda N = 0.9 um (550 nm), and the
    # residual aberrations and focus error of a good lens bring the spot to ~3 um RMS.
    psf_sigma_px: float = 0.3
    noise: str = "sensor"  # "sensor": shot (Poisson) + read noise per frame; "paper": the paper's 0-10 % exposure factor
    read_noise_e: float = 3.0  # sensor: read noise std [e-] (modern CMOS at base ISO: 2-5 e-)
    full_well_e: float = 100000.0  # sensor: charge at grey 255 at ISO 100 [e-] (10 um pixel, ~1000 e-/um^2)
    noise_fraction: float = 0.05  # paper: max random perturbation of exposure times (paper: 0-10 %)
    blooming_level: float = 0.0  # halo spans k x the LED size (0 = none)
    background_luminance_cd_m2: float = 1.0  # night-sky / road background [cd/m^2]

    def validate(self, where: str) -> None:
        _check(self.coverage in ("area", "centre"), f"{where}.coverage", f"must be 'area' or 'centre', got {self.coverage!r}")
        _check(0 <= self.psf_sigma_px <= 10, f"{where}.psf_sigma_px", "must be in [0, 10]")
        _check(self.psf_sigma_px == 0 or self.coverage == "area", f"{where}.psf_sigma_px",
               "a lens blur needs coverage = 'area' (pixel-centre coverage has no image to blur): set it to 0")
        _check(self.noise in ("sensor", "paper"), f"{where}.noise", f"must be 'sensor' or 'paper', got {self.noise!r}")
        _check(0 <= self.read_noise_e <= 1000, f"{where}.read_noise_e", "must be in [0, 1000]")
        _check(1 <= self.full_well_e <= 1e8, f"{where}.full_well_e", "must be in [1, 1e8]")
        _check(0 <= self.noise_fraction <= 1, f"{where}.noise_fraction", "must be in [0, 1]")
        _check(0 <= self.blooming_level <= 20, f"{where}.blooming_level", "must be in [0, 20]")
        _check(self.background_luminance_cd_m2 >= 0, f"{where}.background_luminance_cd_m2", "must be >= 0")


@dataclass(frozen=True)
class RenderConfig:
    renderer: str = "fast"  # "fast" | "reference" (literal Algorithm 1, slow)
    time_step_s: float = 0.0  # Algorithm 1's sub-period T_i [s]; 0 = exposure / ceil(exposure / row time) (one row time at Table 1)

    def validate(self, where: str) -> None:
        _check(self.renderer in ("fast", "reference"), f"{where}.renderer", "must be 'fast' or 'reference'")
        _check(self.time_step_s >= 0, f"{where}.time_step_s", "must be >= 0")


# [positioning] is the receiver's own ``positioning.receiver.ReceiverConfig`` and
# [tracking] the tracker's ``positioning.tracking.TrackerParams``: one place for each
# default, validated by their constructors (messages start with the key).


@dataclass(frozen=True)
class BlindInterval:
    camera: str = "all"  # rig camera name, or "all"
    from_s: float = 0.0  # start of the interval [s]
    to_s: float = 0.0  # end of the interval [s] (exclusive)

    def validate(self, where: str) -> None:
        _check(bool(self.camera), f"{where}.camera", "must not be empty")
        _check(0 <= self.from_s < self.to_s, where, f"needs 0 <= from_s < to_s, got {self.from_s}, {self.to_s}")


@dataclass(frozen=True)
class MapError:
    id: int = 0  # lamp id whose map entry is wrong
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # map entry minus the true position [m]

    def validate(self, where: str) -> None:
        _check(all(abs(x) <= 1000 for x in self.offset_m), f"{where}.offset_m", "must be within +-1000 m")


@dataclass(frozen=True)
class MountError:
    camera: str = ""  # rig camera name
    deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the receiver's (pitch, yaw, roll) minus the true ones [deg]

    def validate(self, where: str) -> None:
        _check(all(abs(x) <= 10 for x in self.deg), f"{where}.deg", f"each angle must be within +-10 deg, got {list(self.deg)}")


@dataclass(frozen=True)
class FocalError:
    camera: str = ""  # rig camera name
    fraction: float = 0.0  # the receiver's focal length is the true one x (1 + fraction)

    def validate(self, where: str) -> None:
        _check(-0.5 < self.fraction < 0.5, f"{where}.fraction", f"must be in (-0.5, 0.5), got {self.fraction}")


@dataclass(frozen=True)
class SpeedometerFault:
    mode: str = "dropout"  # "dropout" (no reading) | "stuck" (the reading freezes)
    from_s: float = 0.0  # start [s]
    to_s: float = 0.0  # end [s] (exclusive)

    def validate(self, where: str) -> None:
        _check(self.mode in ("dropout", "stuck"), f"{where}.mode", f"must be 'dropout' or 'stuck', got {self.mode!r}")
        _check(0 <= self.from_s < self.to_s, where, f"needs 0 <= from_s < to_s, got {self.from_s}, {self.to_s}")


@dataclass(frozen=True)
class FaultsConfig:
    blind: tuple[BlindInterval, ...] = ()  # cameras that see nothing (black frames) for an interval
    dead_lamps: tuple[int, ...] = ()  # lamp ids that stay dark the whole drive
    map_errors: tuple[MapError, ...] = ()  # lamp-map entries the receiver has wrong
    survey_std_m: float = 0.0  # every lamp's map entry off by a seeded N(0, std) draw per axis [m]
    mount_error_deg: tuple[MountError, ...] = ()  # the receiver's mounting angles of a camera are off
    focal_error_fraction: tuple[FocalError, ...] = ()  # the receiver's focal length of a camera is off
    wrong_id_fraction: float = 0.0  # fraction of detected blobs handed a wrong lamp id
    speedometer: tuple[SpeedometerFault, ...] = ()  # speedometer dropouts and stuck readings
    dropped_frames: tuple[int, ...] = ()  # frame indices the cameras never deliver
    drop_fraction: float = 0.0  # random fraction of frames never delivered
    timestamp_jitter_s: float = 0.0  # std of the error of the frame time the receiver is given [s]

    def validate(self, where: str) -> None:
        for k, b in enumerate(self.blind):
            b.validate(f"{where}.blind[{k}]")
        for k, m in enumerate(self.map_errors):
            m.validate(f"{where}.map_errors[{k}]")
        for k, f in enumerate(self.speedometer):
            f.validate(f"{where}.speedometer[{k}]")
        _check(0 <= self.survey_std_m <= 1, f"{where}.survey_std_m", f"must be in [0, 1] m, got {self.survey_std_m}")
        for key in ("mount_error_deg", "focal_error_fraction"):
            names = [e.camera for e in getattr(self, key)]
            _check(len(set(names)) == len(names), f"{where}.{key}", f"one entry per camera, got {names}")
            for k, e in enumerate(getattr(self, key)):
                e.validate(f"{where}.{key}[{k}]")
        _check(0 <= self.wrong_id_fraction <= 1, f"{where}.wrong_id_fraction", "must be in [0, 1]")
        _check(0 <= self.drop_fraction < 1, f"{where}.drop_fraction", "must be in [0, 1)")
        _check(all(i >= 0 for i in self.dropped_frames), f"{where}.dropped_frames", "frame indices must be >= 0")
        _check(0 <= self.timestamp_jitter_s <= 0.01, f"{where}.timestamp_jitter_s", "must be in [0, 0.01] s")

    @property
    def any(self) -> bool:
        return self != FaultsConfig()


@dataclass(frozen=True)
class RecordConfig:
    image_scale: float = 0.25  # camera images downscaled by this factor in the .rrd
    jpeg_quality: int = 80  # JPEG quality of recorded images
    every_n_frames: int = 1  # log camera images every n-th frame (scalars every frame)
    timings: bool = False  # log per-stage wall times [ms]; off: two runs give identical recordings

    def validate(self, where: str) -> None:
        _check(0 < self.image_scale <= 1, f"{where}.image_scale", "must be in (0, 1]")
        _check(1 <= self.jpeg_quality <= 100, f"{where}.jpeg_quality", "must be in [1, 100]")
        _check(self.every_n_frames >= 1, f"{where}.every_n_frames", "must be >= 1")


@dataclass(frozen=True, eq=False)
class Built:
    """What ``Scenario.build`` makes of a scenario for one drive.

    rig : the cameras as mounted (each [[rig]] entry over [camera])
    lamps : the true lamp map ([lights])
    receiver : everything the car's receiver is configured with besides its rig and map
        ([positioning] listening for what [vlc] broadcasts, [tracking], the sensors' specs)
    """

    rig: Rig
    lamps: LampMap
    receiver: ReceiverSetup


@dataclass(frozen=True)
class Scenario:
    name: str = "scenario"
    seed: int = 1  # every random draw of a run comes from this seed
    drive: DriveConfig = field(default_factory=lambda: DriveConfig(frames=1))
    speedometer: SpeedometerConfig = field(default_factory=SpeedometerConfig)
    gyro: GyroConfig = field(default_factory=GyroConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)  # a coarse pose for the ID bootstrap (drive_sim.run.sensors)
    road: RoadConfig = field(default_factory=RoadConfig)  # the centre line's shape (drive_sim.world.streets)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)  # the other vehicles' lights (drive_sim.world.car_lights)
    lights: LightsConfig = field(default_factory=LightsConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    rig: tuple[RigEntry, ...] = DEFAULT_RIG
    effects: EffectsConfig = field(default_factory=EffectsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    positioning: ReceiverConfig = field(default_factory=ReceiverConfig)
    tracking: TrackerParams = field(default_factory=TrackerParams)
    record: RecordConfig = field(default_factory=RecordConfig)
    check: tuple[Check, ...] = ()  # [[check]] error bounds for `drive-sim run --check` (drive_sim.run.checks)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    # what the lamps broadcast (drive_sim.world.vlc; the receiver's positioning.vlc listens):
    # Manchester packets, decoded from the stripes of the one-row exposure
    vlc: IdScheme = IdScheme(scheme="manchester")
    source: str = "<defaults>"  # path the scenario was read from

    def validate(self, where: str, receiver: bool = True) -> None:
        """Refuse (``ScenarioError``, one line) a scenario that describes no possible
        drive; with ``receiver`` also one whose receiver cannot run ([positioning] against
        what the lamps broadcast and the cameras show, [tracking]). A command that only
        renders (``drive-sim render``) checks the world and the cameras alone."""
        _check(bool(self.name), f"{where}: name", "must not be empty")
        _check(len(self.rig) >= 1, f"{where}: rig", "needs at least one camera")
        names = [r.name for r in self.rig]
        _check(len(set(names)) == len(names), f"{where}: rig", f"camera names must be unique, got {names}")
        for key in ("drive", "speedometer", "gyro", "gnss", "road", "traffic", "lights", "camera", "effects", "render", "record", "faults"):
            getattr(self, key).validate(f"{where}: {key}")
        for k, r in enumerate(self.rig):
            r.validate(f"{where}: rig[{k}]")
            r.camera_config(self.camera, f"{where}: rig[{k}]")
        for k, c in enumerate(self.check):
            try:
                c.validate(f"check[{k}]")
            except ValueError as exc:
                raise ScenarioError(f"{where}: {exc}") from None
        cams = {r.name for r in self.rig} | {"all"}
        for k, b in enumerate(self.faults.blind):
            _check(b.camera in cams, f"{where}: faults.blind[{k}].camera", f"no camera {b.camera!r} (have {', '.join(sorted(cams))})")
        for key in ("mount_error_deg", "focal_error_fraction"):
            for k, e in enumerate(getattr(self.faults, key)):
                _check(e.camera in names, f"{where}: faults.{key}[{k}].camera",
                       f"no camera {e.camera!r} (have {', '.join(sorted(names))})")
        self._check_road(where)
        if self.traffic.lights:
            _check(self.drive.source == "highway-env" and self.drive.speed_kmh > 0, f"{where}: traffic.lights",
                   "the other vehicles are highway-env's: needs [drive] source = 'highway-env' and speed_kmh > 0 "
                   "(a straight or static drive has no traffic)")
            _check(self.render.renderer == "fast", f"{where}: traffic.lights",
                   "the car lights are drawn by the fast renderer only: set [render] renderer = 'fast'")
        try:
            lamp_ids = self.lamp_map().ids
        except ValueError as exc:  # a lamp file that cannot be used (positioning.lamps.LampFileError: one line)
            raise ScenarioError(f"{where}: lights.map: {exc}") from None
        ids = set(int(i) for i in lamp_ids)
        for key, wanted in (("dead_lamps", self.faults.dead_lamps), ("map_errors", [m.id for m in self.faults.map_errors])):
            unknown = sorted(set(wanted) - ids)
            _check(not unknown, f"{where}: faults.{key}", f"lamp ids not on the road: {unknown}")
        self._check_broadcast(where)
        if receiver:
            self._check_listening(where)
            try:
                check_tracking(self.positioning, self.tracking)
            except ValueError as exc:
                raise ScenarioError(f"{where}: {exc}") from None
        _check(0 <= self.seed <= SEED_MAX, f"{where}: seed", f"must be in [0, 2**32 - 1], got {self.seed}")
        self._check_limits(where)
        self._check_physics(where)

    def _check_road(self, where: str) -> None:
        """[road] against [drive]: a shaped or two-way road is highway-env's; its lanes fit
        inside the curve; the drive stays on the road; the ring holds the traffic."""
        road, d = self.road, self.drive
        if road.legacy:
            if road.length_m is not None and d.source == "highway-env" and d.speed_kmh > 0:
                end = d.start_y_m + self.drive_distance_m()
                _check(end <= road.length_m, f"{where}: road.length_m",
                       f"the drive runs to Y = {end:.0f} m, past the road's end at {road.length_m:g} m")
            return
        _check(d.source == "highway-env", f"{where}: drive.source",
               f"a {'two-way' if road.shape == 'straight' else road.shape} road is driven by highway-env: set "
               "source = 'highway-env' (the 'straight' source drives along +Y)")
        half = d.lanes * d.lane_width_m * (1.0 if road.two_way else 0.5)
        if road.radius_m is not None:
            _check(abs(road.radius_m) >= half + 5.0, f"{where}: road.radius_m",
                   f"must be at least the road's half width + 5 m ({half + 5.0:g} m for {d.lanes} lanes of "
                   f"{d.lane_width_m:g} m{', two-way' if road.two_way else ''}), got {road.radius_m}")
        centre = self.centreline()
        if centre.closed:
            _check(0 <= d.start_y_m < centre.length_m, f"{where}: drive.start_y_m",
                   f"the arc length of the start on the ring must be in [0, {centre.length_m:.1f}) m, got {d.start_y_m}")
            room = streets.ring_capacity(centre.length_m, d.speed_mps, d.lanes)
            _check(d.vehicles <= room, f"{where}: drive.vehicles",
                   f"{d.vehicles} vehicles do not fit on a ring of {centre.length_m:.0f} m at {d.speed_kmh:g} km/h "
                   f"with the ego (at most {room})")
            return
        _check(d.start_y_m >= 0, f"{where}: drive.start_y_m",
               f"the arc length of the start must be >= 0 (the road starts at 0), got {d.start_y_m}")
        if centre.length_m is not None and d.speed_kmh > 0:
            end = d.start_y_m + self.drive_distance_m()
            _check(end <= centre.length_m, f"{where}: road.length_m" if road.shape != "polyline" else f"{where}: road.points_m",
                   f"the drive runs to s = {end:.0f} m along the road, past its end at {centre.length_m:.0f} m")

    def drive_distance_m(self) -> float:
        """How far the ego drives at most: its speed over the drive and the last frame's
        readout [m]."""
        d = self.drive
        return d.max_speed_mps * (d.n_frames * d.frame_interval_s + self.camera.readout_time_s + self.longest_exposure_s)

    def centreline(self) -> streets.Centreline:
        """The road's centre line ([road]; ``drive_sim.world.streets``)."""
        return streets.centreline(self.road)

    def start_pose(self) -> tuple[np.ndarray, float]:
        """The ego's origin (3,) [m] and heading [rad] at t = 0, as the road puts it: on
        a shaped or two-way road the centre of lane ``lane`` at arc length ``start_y_m``."""
        d = self.drive
        if self.road.legacy:
            return np.array([d.start_x_m, d.start_y_m, 0.0]), 0.0
        centre = self.centreline()
        lanes, _ = streets.lane_offsets_m(d.lanes, d.lane_width_m, self.road.two_way)
        xy = centre.offset([d.start_y_m], [lanes[d.lane]])[0]
        return np.array([xy[0], xy[1], 0.0]), float(centre.heading([d.start_y_m])[0])

    def _check_broadcast(self, where: str) -> None:
        """[vlc], what the lamps send: the frame scheme's carrier must be a multiple of
        its frame rate (two frames then sample one level of a bit 0)."""
        self._check_carrier(where, "vlc", self.vlc)

    def _check_carrier(self, where: str, key: str, v: IdScheme) -> None:
        if v.scheme == "frame":
            rate = v.frame_rate_hz or self.drive.frame_rate_hz
            ratio = v.carrier_hz / rate
            _check(abs(ratio - round(ratio)) < 1e-9, f"{where}: {key}.carrier_hz",
                   f"must be a multiple of the frame rate {rate:g} Hz, got {v.carrier_hz:g}")

    def _check_listening(self, where: str) -> None:
        """[positioning.vlc] (what the receiver listens for) against the rest: decoded
        IDs need a scheme that broadcasts them and an exposure that reads it."""
        listen = self.receiver_config().vlc
        if self.positioning.ids == "decode":
            _check(listen.decodes, f"{where}: positioning.ids",
                   f"'decode' (the default) reads the IDs the lamps broadcast, and [vlc] scheme = {listen.scheme!r} "
                   f"broadcasts none: set [vlc] scheme = 'manchester' or 'frame', or ids = 'truth' (the labelled oracle)")
            # IDs are read where the stripes show (IdScheme.unreadable) and carried by
            # association into the other frames and cameras: some exposure must read them
            exposures = sorted({e.exposure_s for ss in self.exposure_settings.values() for e in ss})
            why = listen.unreadable(exposures[0])
            if why is not None:
                need = "stripes" if listen.scheme != "frame" else "a short exposure"
                raise ScenarioError(f"{where}: positioning.ids: 'decode' needs {need}: "
                                    + (why if len(exposures) == 1 else f"the shortest exposure: {why}"))
            # the frame scheme reads one flux sample per frame of every frame: a longer
            # exposure between would break its bits
            if listen.scheme == "frame" and listen.unreadable(exposures[-1]) is not None:
                raise ScenarioError(f"{where}: positioning.ids: 'decode' of the frame scheme reads every frame, and "
                                    f"{listen.unreadable(exposures[-1])} (an exposure schedule needs the Manchester scheme)")
        names = {r.name for r in self.rig}
        for k, n in enumerate(self.positioning.centroid_noise):
            _check(not n.camera or n.camera in names, f"{where}: positioning.centroid_noise[{k}].camera",
                   f"no camera {n.camera!r} (have {', '.join(sorted(names))})")
        self._check_carrier(where, "positioning.vlc", listen)

    def memory_estimate_bytes(self) -> int:
        """Peak memory a drive of this scenario needs, estimated from its sizes [B]
        (the constants above): every camera's frame working set plus what the drive keeps
        per frame."""
        d = self.drive
        cameras = sum(c.intrinsics.width * c.intrinsics.height for c in self.rig_model())
        substeps = max(1, math.ceil(d.frame_interval_s / 0.05))  # highway-env sub-steps per frame (<= 50 ms)
        per_frame = (substeps * BYTES_PER_SUBSTEP + d.vehicles * BYTES_PER_VEHICLE_FRAME
                     + (len(self.positioning.solvers) + 1) * BYTES_PER_SOLVER_FRAME)
        if self.traffic.lights:  # the traffic at every sub-step (<= 20 ms) for its lights
            per_frame += max(1, math.ceil(d.frame_interval_s / 0.02)) * d.vehicles * BYTES_PER_VEHICLE_FRAME
        return int(cameras * BYTES_PER_PIXEL + d.n_frames * per_frame)

    def _check_limits(self, where: str) -> None:
        n = self.drive.n_frames
        _check(n <= MAX_FRAMES, f"{where}: drive", f"{n:,} frames is more than the limit of {MAX_FRAMES:,} "
                                                    f"(~{MAX_FRAMES * self.drive.frame_interval_s / 3600:.0f} h here)")
        need = self.memory_estimate_bytes()
        _check(need <= MEMORY_BUDGET_BYTES, where, f"a drive would need about {need / 2**30:.1f} GiB of memory, more "
                                                   f"than the limit of {MEMORY_BUDGET_BYTES / 2**30:.0f} GiB "
                                                   "(fewer frames or smaller sensors)")

    def _check_physics(self, where: str) -> None:
        """Files that parse but describe no possible drive: a camera that cannot deliver
        the frame rate, lamps behind every camera."""
        d = self.drive
        rig = self.rig_model()
        # a video stream; one frame has no period, and sample_every_m drives are the
        # paper's independent snapshots (every 0.1 m at 100 km/h is one per 3.6 ms)
        if d.sample_every_m is None and d.n_frames > 1:
            period = d.frame_interval_s
            for cam in rig:
                readout = cam.intrinsics.readout_time_s
                settings = self.exposure_settings[cam.name]
                for k, e in enumerate(settings):
                    # a rolling shutter reads one row at a time and row r of the next frame
                    # starts exposing once row r is read: the rows' reads must not overlap
                    # (period >= readout, and each row is read at the end of its exposure,
                    # which the trigger centres: a longer exposure followed by a shorter
                    # one reads half their difference earlier) and no row may expose two
                    # frames at once (period >= exposure); readout + exposure is not the limit
                    nxt = settings[(k + 1) % len(settings)].exposure_s
                    read = readout + max(0.0, e.exposure_s - nxt) / 2
                    busy = max(read, e.exposure_s)
                    what = "readout" if read >= e.exposure_s else "exposure"
                    what += "" if len(settings) == 1 else f" (exposure_schedule[{k}])"
                    _check(period >= busy - 1e-12, f"{where}: drive.frame_rate_hz",
                           f"a frame every {period * 1e3:.3g} ms is shorter than {cam.name}'s {what} "
                           f"{busy * 1e3:.3g} ms: no rolling-shutter sensor delivers it (at most {1 / busy:.3g} Hz)")
        lamps = self.lamp_map()
        start, heading = self.start_pose()
        from positioning import geometry

        wv = geometry.world_from_vehicle(start, heading)
        in_front = any(np.any(geometry.apply(geometry.invert(wv @ cam.vehicle_from_camera), lamps.positions_m)[:, 2] > 0)
                       for cam in rig)
        _check(in_front, f"{where}: lights", "every lamp is behind every camera at the start of the drive: "
                                             "nothing to position from")

    # --- the rig's shutter ------------------------------------------------------------
    @functools.cached_property
    def exposure_settings(self) -> dict[str, tuple[ExposureSetting, ...]]:
        """Each camera's exposure schedule: frame k is exposed by entry k mod n
        (``CameraConfig.settings``: one entry without a schedule)."""
        return {r.name: r.camera_config(self.camera, r.name).settings for r in self.rig}

    @functools.cached_property
    def longest_exposure_s(self) -> float:
        """The longest exposure of any camera in any frame [s]."""
        return max(e.exposure_s for settings in self.exposure_settings.values() for e in settings)

    def frame_time_s(self, t_frame_s: float) -> float:
        """The time of the frame that starts at ``t_frame_s`` [s]: the middle of row 0's
        exposure in every camera, t_frame + E_max / 2 (E_max: ``longest_exposure_s``).
        The rig triggers a camera exposing E later by (E_max - E) / 2 (``start_offset_s``),
        so every camera's rows are timed from the one instant; with one exposure this is
        ``positioning.camera.frame_time_s``."""
        return t_frame_s + self.longest_exposure_s / 2

    def exposure_of(self, camera: str, k: int) -> ExposureSetting:
        """The shutter of ``camera``'s frame ``k``."""
        settings = self.exposure_settings[camera]
        return settings[k % len(settings)]

    def start_offset_s(self, camera: str, k: int) -> float:
        """How long after the frame start ``camera`` starts exposing row 0 of frame ``k`` [s]."""
        return (self.longest_exposure_s - self.exposure_of(camera, k).exposure_s) / 2

    def exposures_s(self, k: int) -> dict[str, float]:
        """Every camera's exposure of frame ``k`` [s] (what each camera reports with its frame)."""
        return {name: self.exposure_of(name, k).exposure_s for name in self.exposure_settings}

    # --- the objects the simulator and the receiver share -------------------------
    def build(self) -> Built:
        """The scenario built into the objects a drive needs, once: hand them down
        rather than asking the scenario for pieces on the way."""
        return Built(self.rig_model(), self.lamp_map(), self.receiver_setup())

    def lamp_map(self) -> LampMap:
        """The true lamps: [lights] along the road's centre line (a map file relative
        to the scenario file)."""
        base = None if self.source.startswith("<") else Path(self.source).parent
        return self.lights.lamp_map(self.centreline(), base)

    def receiver_config(self) -> ReceiverConfig:
        """[positioning] as the car runs it: listening for what the lamps broadcast
        unless [positioning.vlc] says otherwise, the frame scheme at the drive's frame
        rate unless its table names one."""
        listen = self.positioning.vlc or self.vlc
        if listen.scheme == "frame" and not listen.frame_rate_hz:
            listen = dataclasses.replace(listen, frame_rate_hz=self.drive.frame_rate_hz)
        return dataclasses.replace(self.positioning, vlc=listen)

    def receiver_setup(self) -> ReceiverSetup:
        """Everything the car's receiver is configured with (besides its rig and map)."""
        return ReceiverSetup(self.receiver_config(), self.tracking, self.sensor_specs())

    def sensor_specs(self) -> SensorSpecs:
        """What the car knows of its sensors: the spec bounds and noise levels of
        [speedometer] and [gyro] and the camera clock's spec, never the errors a run draws."""
        return SensorSpecs(
            speedometer_error_fraction=self.speedometer.error_fraction,
            speedometer_noise_fraction=self.speedometer.noise_fraction,
            gyro_noise_rps=math.hypot(self.gyro.noise_rps, self.gyro.bias_rps),
            timestamp_std_s=self.camera.timestamp_std_s,
        )

    def rig_model(self) -> Rig:
        """The rig: each camera from [camera] with its [[rig]] entry's own keys applied."""
        return Rig(tuple(
            RigCamera.mounted(r.name, r.camera_config(self.camera, r.name).intrinsics(), r.offset_m,
                              r.pose_deg if r.pose_deg is not None else self.camera.pose_deg)
            for r in self.rig
        ))

    @classmethod
    def paper(cls) -> "Scenario":
        """The paper's preset: Table 1's camera at its 1/2000 s and ISO 100, constant lamps,
        and the paper's own assumption that every lamp is identified (``ids = "truth"``,
        the labelled oracle); the road and everything else as the defaults. The defaults
        themselves are the default drive's: a one-row exposure, Manchester packets, decoded
        IDs."""
        return cls(camera=CameraConfig(exposure_s=1.0 / 2000.0, iso=100.0), vlc=IdScheme(),
                   positioning=ReceiverConfig(ids="truth"))

    def replace(self, **sections) -> "Scenario":
        """A copy with whole sections replaced, or ``section__key=value`` (any depth:
        ``positioning__rig__map_std_m=0.03``) for one key."""

        def put(obj, path: list[str], value):
            if len(path) == 1:
                return dataclasses.replace(obj, **{path[0]: value})
            return dataclasses.replace(obj, **{path[0]: put(getattr(obj, path[0]), path[1:], value)})

        out = self
        for key, value in sections.items():
            out = put(out, key.split("__"), value)
        out.validate(out.source)
        return out


def _read_table(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """The TOML table of ``path`` merged over its ``base`` (a scenario file it extends,
    relative to it): tables merge key by key, everything else (arrays included) replaces."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        where = f"{chain[-1]}: base" if chain else str(path)
        raise ScenarioError(f"{where}: cannot read {path}: {exc.strerror}") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    lights = table.get("lights")
    if isinstance(lights, dict) and isinstance(lights.get("map"), str) and lights["map"] \
            and not Path(lights["map"]).is_absolute() and chain:
        # a base scenario's lamp file is relative to the base, wherever the file extending it is
        lights["map"] = str(path.parent / lights["map"])
    base = table.pop("base", None)
    if base is None:
        return table
    _check(isinstance(base, str) and bool(base), f"{path}: base", f"must be a scenario file path, got {base!r}")
    base_path = (path.parent / base).resolve()
    _check(base_path not in chain and base_path != path.resolve(), f"{path}: base", f"{base} extends itself")
    if len(chain) >= 8:
        raise ScenarioError(f"{path}: base: more than 8 levels of base scenarios")
    return _merge(_read_table(base_path, chain + (path.resolve(),)), table)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def load(path: str | Path, receiver: bool = True) -> Scenario:
    """Read and validate a scenario file (and the ``base`` it extends, if any); raise
    ScenarioError (one line) on any problem (``receiver=False``: a use without the
    receiver, which is not checked: ``Scenario.validate``)."""
    path = Path(path)
    return from_dict(_read_table(path), str(path), receiver)


def from_dict(table: dict, source: str = "<dict>", receiver: bool = True) -> Scenario:
    """Build a validated Scenario from a parsed TOML table (``receiver``: as ``load``)."""
    try:
        scenario = build(Scenario, table, "", error=ScenarioError, skip=("source",))
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    scenario = dataclasses.replace(scenario, source=source)
    scenario.validate(source, receiver)
    return scenario
