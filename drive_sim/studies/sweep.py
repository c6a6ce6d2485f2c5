"""The paper's evaluation (§4.3, §5) and a few sweeps beyond it, as independent tasks.

A sweep is a list of points (a parameter value, in a variant such as "speedometer
+10 %"), each a full scenario. Each point's drive is cut into tasks: chunks of
``chunk_frames`` frames of one seeded drive (the paper's independent snapshots), or one
whole drive per repeat (tracked drives, whose Kalman stage needs every frame). A task
is a pure function of its fields: seeded per point and repeat (the renderer's noise is
seeded per frame index, so a chunk of frames is the same as those frames in a whole
drive), so the rows are identical whether a process pool or a Dask cluster runs them,
and they are written in task order, never in completion order. Each task's result is
kept when it finishes (``TaskStore``, ``OUT/tasks.partial/``): a sweep interrupted and
run again runs only the tasks not done, and gives the same files as one run through.

Every frame also yields what the physical limit needs: the centroid error of every
detection against its rolling-shutter truth projection (``render.visible_truth``, the
noise MEASURED on the rendered frames) and the rig geometry's CRLB per unit noise
(``positioning.crlb``). A point's bound is its measured noise times the frames' RMS
unit bound; ``RMSE / CRLB`` is in ``summary.csv``. The bound is for one frame: the
Kalman stage, which fuses many frames, may go below it.

Scenes: ``scenarios/paper_table1.toml`` (Table 1, the paper's drive) for the §4.3
sweeps; the same road driven at 10 Hz with the Kalman stage for the sweeps beyond the
paper (``map_error``, ``calibration``); §5's room (``indoor_scenario``, and with the
second camera 0.3 m higher, ``raised_indoor_scenario``); and the default drive, whose
lamps broadcast their IDs, for ``ids``.

A finished sweep publishes its summary (``summary.csv``, ``meta.json`` with the code's
commit and the date, the plot, and ``paired.csv`` where two variants drive the same
seeds) into ``docs/sweeps/NAME/``, committed: ``docs/REPORT.md`` is computed from those
files alone (``drive_sim.studies.sweep_report``, ``drive_sim.studies.claims``).

``quick=True``: fewer points, a position every 4 m instead of 0.1 m and a sensor of
900 x 600 px on the same 36 x 24 mm (pixels 4x larger, so errors ~4x larger) -- the
trends, not the paper's numbers; fit for the test suite.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import re
import shutil
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from drive_sim.errors import ArgumentError, InputError
from drive_sim.output.outputs import check_output_dirs, replacing
from drive_sim.run.faults import believed_rig
from drive_sim.world.catalog import SCENARIOS_DIR
from drive_sim.world.scenario import Scenario, load
from positioning import crlb as crlb_mod
from positioning import solvers as solvers_mod
from positioning.camera import Rig
from positioning.records import Detection, ObservationFrame, SolveFailure
from positioning.textfile import write_text_atomic

PAPER_SCENARIO = SCENARIOS_DIR / "paper_table1.toml"
DEFAULT_SCENARIO = PAPER_SCENARIO.parent / "default.toml"  # the ``ids`` sweep's drive
DEFAULT_OUT = Path("recordings") / "sweeps"
# where a sweep's summary is published (summary.csv, meta.json, NAME.png, paired.csv):
# the repository's docs/sweeps/NAME/, committed; docs/REPORT.md is computed from them
DOCS_SWEEPS = PAPER_SCENARIO.parent.parent / "docs" / "sweeps"
QUICK_RESOLUTION_PX = (900, 600)  # quick sensor: Table 1's 36 x 24 mm at a quarter of the pixels per side
QUICK_SAMPLE_EVERY_M = 4.0  # quick pace along the road (paper: 0.1 m) [m]
# what a quick sweep is, for its reports
QUICK_NOTE = (f"--quick: a {QUICK_RESOLUTION_PX[0]} x {QUICK_RESOLUTION_PX[1]} px sensor on Table 1's 36 x 24 mm "
              f"(4x larger pixels), a position every {QUICK_SAMPLE_EVERY_M:g} m, few points; trends, not the paper's numbers")
BASE_SEED = 20170101  # every task's seed derives from it, the point and the repeat
SAMPLE_COLUMNS = ("sweep", "variant", "value", "repeat", "frame", "position_y_m", "solver", "compensated",
                  "failure", "error_x_m", "error_y_m", "error_z_m", "error_m", "crlb_m")
SUMMARY_COLUMNS = ("sweep", "variant", "value", "solver", "compensated", "frames", "fixes", "fix_rate",
                   "mean_m", "max_m", "rmse_m", "mean_abs_x_m", "mean_abs_y_m", "mean_abs_z_m",
                   "max_horizontal_m", "max_abs_z_m", "centroid_noise_px", "detections", "crlb_m", "rmse_over_crlb",
                   "failures")


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: ``value`` of the swept parameter in ``variant``, its scene."""

    variant: str
    value: float
    scenario: Scenario
    calibration: tuple[str, float] | None = None  # (kind, size): the receiver's rig is off by this
    seed_point: int | None = None  # drive the seeds of this point of the sweep (a paired run); None: its own


@dataclass(frozen=True)
class Task:
    """Frames [frame_start, frame_stop) of one seeded drive of point ``point``."""

    sweep: str
    point: int
    repeat: int
    frame_start: int
    frame_stop: int
    sweep_point: SweepPoint

    @property
    def frames(self) -> int:
        return self.frame_stop - self.frame_start


@dataclass(frozen=True)
class _SolverFrame:
    """What a row of ``samples.csv`` says of one solver on one frame (SAMPLE_COLUMNS but
    the bound): errors NaN and ``failure`` set where the solver gave no fix."""

    sweep: str
    variant: str
    value: float  # the swept parameter (its unit: the sweep's ``parameter``)
    repeat: int
    frame: int
    position_y_m: float  # the true position along the road [m]
    solver: str
    compensated: str  # "yes" or "no"
    failure: str  # the SolveFailure's kind, "not_initialised", or "" for a fix
    error_x_m: float  # fix minus truth [m]
    error_y_m: float
    error_z_m: float
    error_m: float  # its norm [m]


@dataclass(frozen=True)
class FrameSample(_SolverFrame):
    """A task's row: the frame's CRLB per px of centroid noise, the noise being known
    only once every task of the point has measured it."""

    crlb_per_px_m: float  # the rig geometry's position bound at 1 px of centroid noise [m/px]

    def at_noise(self, noise_px: float) -> "Sample":
        """The row of ``samples.csv``: the bound at the point's measured noise."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(_SolverFrame)}
        return Sample(**fields, crlb_m=noise_px * self.crlb_per_px_m)


@dataclass(frozen=True)
class Sample(_SolverFrame):
    """A row of ``samples.csv`` (SAMPLE_COLUMNS, in that order)."""

    crlb_m: float  # the frame's CRLB at the point's measured centroid noise [m]


assert tuple(f.name for f in dataclasses.fields(Sample)) == SAMPLE_COLUMNS


@dataclass
class TaskResult:
    """Rows of one task: per (frame, solver) samples, and the per-frame limit inputs."""

    rows: list[FrameSample] = field(default_factory=list)
    centroid_errors_px: list[tuple[float, float]] = field(default_factory=list)  # (du, dv) per detection


@dataclass(frozen=True)
class SweepSpec:
    """A named sweep.

    parameter : the swept quantity with its unit (axis label)
    figure : the paper's figure(s); claim : what the paper says of it
    points : quick -> the sweep's points
    chunk_frames : frames per task for snapshot drives; None: one whole drive per task
    repeats : quick -> drives per point (tracked drives: other seeds)
    log_x : plot the parameter on a log axis
    pair : (variant a, variant b) whose points of one value drive the same seeds:
        ``paired.csv`` compares them on the frames both fixed
    """

    name: str
    parameter: str
    figure: str
    claim: str
    points: Callable[[bool], list[SweepPoint]] = field(repr=False)
    chunk_frames: int | None = 50
    repeats: Callable[[bool], int] = field(default=lambda quick: 1, repr=False)
    log_x: bool = False
    pair: tuple[str, str] | None = None


# --- scenes --------------------------------------------------------------------------

def paper_scenario(quick: bool) -> Scenario:
    """Table 1's drive (``scenarios/paper_table1.toml``); quick: smaller sensor, 2 m pace."""
    sc = load(PAPER_SCENARIO)
    if quick:
        sc = sc.replace(camera__resolution_px=QUICK_RESOLUTION_PX, drive__sample_every_m=QUICK_SAMPLE_EVERY_M)
    return sc


def tracked_scenario(quick: bool) -> Scenario:
    """The paper's road driven as a video stream (10 Hz, 100 km/h) with the Kalman stage,
    compensation from the tracker's speed: 0-300 m (quick: 0-100 m and the small sensor)."""
    sc = paper_scenario(quick)
    drive = dataclasses.replace(sc.drive, sample_every_m=None, frame_rate_hz=10.0, distance_m=100.0 if quick else 300.0)
    positioning = dataclasses.replace(sc.positioning, solvers=("paper_dlt", "rig"), velocity="tracker")
    tracking = dataclasses.replace(sc.tracking, enabled=True)
    speedometer = dataclasses.replace(sc.speedometer, noise_fraction=0.005)
    return sc.replace(drive=drive, positioning=positioning, tracking=tracking, speedometer=speedometer)


# §5: 14 round LEDs (5 cm) in two lines 0.6 m apart, 0.6 m along each line, on a 2.5 m
# ceiling. The renderer's faces are squares: a 4.43 cm side has a 5 cm disc's area.
INDOOR_LED_SIDE_M = 0.05 * math.sqrt(math.pi) / 2.0
INDOOR_CEILING_M = 2.5
# "placed at the height of 2.1 m under the ceiling": 2.1 m below it (0.4 m above the
# floor); 0.4 m below it the 72 x 52 deg view of a 9 mm lens on 13.2 x 8.8 mm would
# hold one LED, not the fourteen of Fig. 21.
INDOOR_CAMERA_HEIGHT_M = INDOOR_CEILING_M - 2.1
# 800 lm from a 5 cm Lambertian disc: L = flux / (pi * area) [cd/m^2]
INDOOR_LUMINANCE_CD_M2 = 800.0 / (math.pi * math.pi * 0.025**2)
# Fig. 21: 14 exposures from 1/32000 s, each about double the last, to 1/5 s
INDOOR_EXPOSURES_S = tuple(float(x) for x in np.geomspace(1 / 32000, 1 / 5, 14))


# the room is static (speed 0, constant LEDs): every sub-period of Algorithm 1 sees the
# same scene, so any T = exposure / n gives every pixel the same exposure, to rounding
# (a row's window, one exposure long, holds exactly n sub-periods; the sensor's draws
# from an exposure that differs in its last bits may differ: another realisation of the
# same noise); T of at most 1 ms instead of a row time (14592 sub-periods at 1/5 s:
# 63 s a frame pair at level 13, 20 MP)
INDOOR_MAX_STEP_S = 1e-3


def indoor_time_step_s(exposure_s: float) -> float:
    """The room's sub-period for ``exposure_s`` [s]: exposure / ceil(exposure / 1 ms)."""
    return exposure_s / math.ceil(exposure_s / INDOOR_MAX_STEP_S - 1e-9)


def indoor_scenario(quick: bool) -> Scenario:
    """§5's room: two Sony RX100 V (13.2 x 8.8 mm, 5472 x 3648 px, 9 mm) 0.3 m apart at
    one height, looking straight up (pitch 90 deg, roll 90 deg), static (speed 0, several frames:
    the renderer's noise differs per frame); quick: a quarter of the pixels per side."""
    lamps = [{"id": 1 + row * 7 + k, "position_m": [x, -1.8 + 0.6 * k, INDOOR_CEILING_M]}
             for row, x in enumerate((-0.3, 0.3)) for k in range(7)]
    table = {
        "name": "indoor",
        # 3 frames per level: at 20 MP the blooming of level 13 costs ~90 s a frame
        "drive": {"source": "straight", "speed_kmh": 0.0, "frames": 3, "frame_rate_hz": 2.0},
        "speedometer": {"error_fraction": 0.0, "noise_fraction": 0.0},
        "gyro": {"noise_rps": 0.0, "bias_rps": 0.0},
        "lights": {"size_m": INDOOR_LED_SIDE_M, "luminance_cd_m2": INDOOR_LUMINANCE_CD_M2, "lamp": lamps},
        "camera": {"sensor_mm": [13.2, 8.8], "resolution_px": [1368, 912] if quick else [5472, 3648],
                   "focal_length_mm": 9.0, "readout_time_s": 0.05, "exposure_s": INDOOR_EXPOSURES_S[0], "iso": 100.0,
                   # straight up (pitch 90), rolled 90 deg so the long side of the image runs along
                   # the lamp lines: 10 of the 14 LEDs in each view (6 unrolled)
                   "f_number": 2.8, "pose_deg": [90.0, 0.0, 90.0]},
        "rig": [{"name": "cam1", "offset_m": [0.15, 0.0, INDOOR_CAMERA_HEIGHT_M]},
                {"name": "cam2", "offset_m": [-0.15, 0.0, INDOOR_CAMERA_HEIGHT_M]}],
        # `dlt` is "without the proposed algorithm" (one camera); the DLTs get no gate;
        # the paper's own assumption that every LED is identified (the labelled oracle)
        "positioning": {"solvers": ["dlt", "paper_dlt", "rig"], "velocity": "speedometer",
                        "dlt": {"max_rms_px": math.inf}, "ids": "truth"},
        "tracking": {"enabled": False},
        "vlc": {"scheme": "none"},  # constant LEDs, as the paper's
        "render": {"time_step_s": indoor_time_step_s(INDOOR_EXPOSURES_S[0])},
    }
    from drive_sim.world.scenario import from_dict

    return from_dict(table, "<indoor>")


# --- the sweeps ----------------------------------------------------------------------

def _points(base: Scenario, variants: dict[str, dict], values, key: str | Callable) -> list[SweepPoint]:
    """Points for every (variant, value): ``base`` with the variant's changes and ``key``
    (a ``section__key`` name, or a callable value -> changes) set to the value."""
    out = []
    for variant, changes in variants.items():
        for value in values:
            set_value = key(value) if callable(key) else {key: value}
            out.append(SweepPoint(variant, float(value), base.replace(**changes, **set_value)))
    return out


def _speed_points(quick: bool) -> list[SweepPoint]:
    # 0 km/h cannot sample positions along the road: 1 km/h stands for it
    speeds = (1.0, 50.0, 100.0) if quick else (1.0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
    return _points(paper_scenario(quick), {"speedometer exact (Fig. 9)": {"speedometer__bias_fraction": 0.0},
                                           "speedometer +10 % (Fig. 11)": {}}, speeds, "drive__speed_kmh")


def _distance_points(quick: bool) -> list[SweepPoint]:
    sc = paper_scenario(quick).replace(drive__sample_every_m=1.0 if quick else 0.05)
    return [SweepPoint("100 km/h, speedometer +10 % (Fig. 12)", 100.0, sc)]


def _resolution_points(quick: bool) -> list[SweepPoint]:
    def size(mp):  # Table 1's 3:2 sensor at ``mp`` megapixels, even sides
        w = 2 * round(math.sqrt(mp * 1e6 * 1.5) / 2)
        return {"camera__resolution_px": (w, 2 * round(w / 3))}

    base = paper_scenario(False).replace(drive__sample_every_m=10.0 if quick else 0.1)
    return _points(base, {"speedometer +10 % (Fig. 13)": {}}, (1.0, 4.0, 8.0) if quick else range(1, 9), size)


def _exposure_points(quick: bool) -> list[SweepPoint]:
    exposures = (1 / 2000, 1 / 125, 1 / 15) if quick else (1 / 2000, 1 / 1000, 1 / 500, 1 / 250, 1 / 125, 1 / 60, 1 / 30, 1 / 15)
    return _points(paper_scenario(quick), {"speedometer +10 % (Fig. 15)": {}}, exposures, "camera__exposure_s")


def _focal_points(quick: bool) -> list[SweepPoint]:
    focals = (20.0, 50.0, 100.0) if quick else tuple(range(20, 105, 5))
    return _points(paper_scenario(quick), {"speedometer +10 % (Fig. 17)": {}}, focals, "camera__focal_length_mm")


def _blooming_points(quick: bool) -> list[SweepPoint]:
    levels = (0.0, 3.0, 6.0) if quick else tuple(float(k) for k in range(0, 9))
    return _points(paper_scenario(quick), {"speedometer +10 % (Fig. 19)": {}}, levels, "effects__blooming_level")


INDOOR_RAISED_M = 0.3  # the raised room: the second camera this much higher [m]


def raised_indoor_scenario(quick: bool) -> Scenario:
    """§5's room with the second camera ``INDOOR_RAISED_M`` higher: the effective points
    of the fused DLT (Eq. 18) are no longer coplanar, one camera's still are -- the scene
    on which "one camera fails where two succeed" can be tested (claim 14)."""
    sc = indoor_scenario(quick)
    cam1, cam2 = sc.rig
    x, y, z = cam2.offset_m
    return sc.replace(rig=(cam1, dataclasses.replace(cam2, offset_m=(x, y, z + INDOOR_RAISED_M))))


def _indoor_points(quick: bool) -> list[SweepPoint]:
    # Fig. 21-23: blooming level k at the k-th exposure (one stop each); the renderer's
    # halo spans k x the LED size (level <= 1: none), our reading of "level k"
    levels = (0, 1, 2, 8, 10, 12) if quick else range(14)
    # the raised room at the levels of "proper settings of the camera exposure" (k <= 3)
    raised_levels = (0, 2) if quick else range(4)
    rooms = (("static, 14 LEDs (Figs. 21-23)", indoor_scenario(quick), levels),
             (f"cam2 {INDOOR_RAISED_M:g} m higher (§5.2's one camera against two)", raised_indoor_scenario(quick),
              raised_levels))
    return [SweepPoint(name, float(k), base.replace(camera__exposure_s=INDOOR_EXPOSURES_S[k], effects__blooming_level=float(k),
                                                    render__time_step_s=indoor_time_step_s(INDOOR_EXPOSURES_S[k])))
            for name, base, ks in rooms for k in ks]


def _map_error_points(quick: bool) -> list[SweepPoint]:
    base = tracked_scenario(quick)
    sigmas_cm = (0.0, 5.0, 10.0) if quick else (0.0, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0)
    # the map surveyed with a std of s ([faults] survey_std_m, drawn from each task's seed),
    # the receiver told the survey's std ([positioning.rig] map_std_m) or taking the map as exact
    return [SweepPoint(variant, s, base.replace(faults__survey_std_m=s / 100.0,
                                                positioning__rig__map_std_m=s / 100.0 if known else 0.0))
            for variant, known in (("survey std known to the receiver", True), ("map taken as exact", False))
            for s in sigmas_cm]


def _calibration_points(quick: bool) -> list[SweepPoint]:
    base = tracked_scenario(quick)
    kinds = {"mount angle [deg]": (0.0, 0.5, 1.0) if quick else (0.0, 0.1, 0.2, 0.5, 1.0),
             "mount offset [cm]": (0.0, 1.0, 2.0) if quick else (0.0, 0.5, 1.0, 2.0),
             "focal length [%]": (0.0, 0.5, 1.0) if quick else (0.0, 0.1, 0.2, 0.5, 1.0)}
    points = [SweepPoint(kind, v, base, (kind, v)) for kind, values in kinds.items() for v in values]
    # the same errors with their std known to the receiver (the rig solver's consider terms;
    # a mount error of size v in a random direction is v / sqrt(3) per axis)
    known = {"mount angle [deg]": lambda v: {"positioning__rig__mount_std_deg": v / math.sqrt(3)},
             "focal length [%]": lambda v: {"positioning__rig__focal_std_fraction": v / 100.0}}
    points += [SweepPoint(f"{kind} (std known)", v, base.replace(**std(v)), (kind, v))
               for kind, std in known.items() for v in kinds[kind]]
    return points


IDS_PAIR = ("decoded IDs", "truth IDs (oracle)")  # the ids sweep's two runs of one drive


def _ids_points(quick: bool) -> list[SweepPoint]:
    # the default drive (lamps broadcast Manchester packets, one-row exposure, tracked):
    # decoded IDs against the truth oracle on the same drive, over the speed, which sets
    # how many frames a lamp stays tall enough to decode (quick: 2 s at one speed)
    base = load(DEFAULT_SCENARIO)
    if quick:
        base = base.replace(drive__duration_s=2.0, drive__lane_changes=())
    speeds = (100.0,) if quick else (60.0, 80.0, 100.0, 120.0)
    points = _points(base, {IDS_PAIR[0]: {"positioning__ids": "decode"}, IDS_PAIR[1]: {"positioning__ids": "truth"}},
                     speeds, "drive__speed_kmh")
    # the truth run of a speed drives the decoded run's seeds: the same drive, the same frames
    return points[:len(speeds)] + [dataclasses.replace(p, seed_point=k) for k, p in enumerate(points[len(speeds):])]


SWEEPS: dict[str, SweepSpec] = {s.name: s for s in (
    SweepSpec("speed", "speed [km/h]", "Figs. 9 and 11",
              "Without compensation the mean and maximum error grow with speed; with compensation and an exact "
              "speedometer they fall as speed grows (Fig. 9); with a 10 % speedometer error they stay stable (Fig. 11).",
              _speed_points),
    SweepSpec("distance", "position along the road [m]", "Fig. 12",
              "X errors are very small next to Y errors and almost the same with and without compensation; "
              "compensation makes the big difference in Y; the errors repeat with the lamp spacing, with jumps where "
              "the nearest lamp leaves the view.", _distance_points, chunk_frames=100),
    SweepSpec("resolution", "sensor resolution [MP]", "Fig. 13",
              "4-6 MP give decent accuracy; little improvement beyond 6 MP; the error without compensation grows "
              "noticeably as the resolution falls, with compensation only slightly.", _resolution_points),
    SweepSpec("exposure", "exposure [s]", "Fig. 15",
              "The exposure time has a small effect: without compensation the error rises slightly with the exposure, "
              "with compensation it stays the same.", _exposure_points, log_x=True),
    SweepSpec("focal", "focal length [mm]", "Fig. 17",
              "The error falls from 20 to 50 mm and rises beyond 55 mm: the best focal length is 50-55 mm.", _focal_points),
    SweepSpec("blooming", "blooming level k [-]", "Fig. 19",
              "The error grows with the blooming level, but the impact is not high.", _blooming_points),
    SweepSpec("indoor", "blooming level k [-] (exposure 1/32000 s x 2^k)", "§5, Figs. 21-23",
              "Below 0.5 m at low blooming levels (1/32000-1/2500 s); the error grows with blooming, drastically above "
              "level 8; no position at levels 12-13; without the two-camera algorithm the error is tens of room sizes.",
              _indoor_points, chunk_frames=None),
    SweepSpec("map_error", "lamp survey error sigma [cm]", "beyond the paper",
              "(not in the paper) The lamp map is surveyed with an error of sigma per axis; the receiver knows the "
              "survey's std ([positioning.rig] map_std_m, the rig solver's consider term) or takes the map as exact.",
              _map_error_points, chunk_frames=None, repeats=lambda quick: 1 if quick else 2),
    SweepSpec("calibration", "calibration error (per variant)", "beyond the paper",
              "(not in the paper) The receiver's rig calibration is off: mounting angle, mounting offset or focal length; "
              "for angle and focal length also with the error's std known to the receiver ([positioning] "
              "mount_std_deg, focal_std_fraction: consider terms).",
              _calibration_points, chunk_frames=None, repeats=lambda quick: 1 if quick else 2),
    SweepSpec("ids", "speed [km/h]", "beyond the paper",
              "(not in the paper, which assumes the IDs known) The lamps broadcast their IDs and the receiver decodes "
              "them from the rolling-shutter stripes (scenarios/default.toml): decoded against truth IDs on the same "
              "seeded drive.", _ids_points, chunk_frames=None, pair=IDS_PAIR),
)}


def spec(name: str) -> SweepSpec:
    """The sweep ``name``; InputError (one line) for an unknown one."""
    if name not in SWEEPS:
        raise InputError(f"sweep: unknown sweep {name!r} (have {', '.join(SWEEPS)}, report)")
    return SWEEPS[name]


# --- tasks ---------------------------------------------------------------------------

def task_seed(point: int, repeat: int) -> int:
    """The seed of point ``point``'s drive number ``repeat``: independent noise per point."""
    return int(np.random.SeedSequence([BASE_SEED, point, repeat]).generate_state(1)[0])


def build_tasks(sweep: SweepSpec, quick: bool) -> list[Task]:
    """Every task of the sweep, in output order."""
    tasks = []
    for i, p in enumerate(sweep.points(quick)):
        for r in range(sweep.repeats(quick)):
            seed = task_seed(i if p.seed_point is None else p.seed_point, r)
            sc = p.scenario.replace(seed=seed)
            pt = dataclasses.replace(p, scenario=sc)
            n = sc.drive.n_frames
            step = n if sweep.chunk_frames is None else sweep.chunk_frames
            tasks += [Task(sweep.name, i, r, k, min(n, k + step), pt) for k in range(0, n, step)]
    return tasks


def miscalibrated_rig(sc: Scenario, kind: str, size: float, seed: int) -> Rig:
    """The rig the receiver believes in: each camera's mounting angles (``size`` deg) or
    offset (``size`` cm) off in a random direction, or its focal length off by ``size``
    % with a random sign (seeded); applied by ``drive_sim.run.faults.believed_rig``, as
    [faults] mount_error_deg and focal_error_fraction are."""
    rng = np.random.default_rng([seed, 11])
    errors: dict[str, dict] = {"mount_deg": {}, "offset_m": {}, "focal_fraction": {}}
    for entry in sc.rig:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        if kind.startswith("mount angle"):
            errors["mount_deg"][entry.name] = size * direction
        elif kind.startswith("mount offset"):
            errors["offset_m"][entry.name] = size / 100.0 * direction
        else:
            errors["focal_fraction"][entry.name] = np.sign(direction[0]) * size / 100.0
    return believed_rig(sc, **errors)


def run_task(task: Task) -> TaskResult:
    """Drive frames [frame_start, frame_stop) of the task's scenario; one row per frame
    and solver (errors NaN and ``failure`` set where a solver gave no fix)."""
    from drive_sim.run.loop import Drive

    sc = task.sweep_point.scenario
    calibration = task.sweep_point.calibration
    drive = Drive(sc, receiver_rig=None if calibration is None else miscalibrated_rig(sc, *calibration, sc.seed))
    names = list(sc.positioning.solvers) + (["kalman"] if sc.tracking.enabled else [])
    compensated = {n: ("yes" if n == "kalman" or solvers_mod.spec(n).compensated else "no") for n in names}
    out = TaskResult()
    p = task.sweep_point
    for k in range(task.frame_start, task.frame_stop):
        step = drive.step(k)
        truth_dets = []
        for det in step.detections:
            t = step.truth_pixels.get(det.camera, {}).get(det.lamp_id)
            if t is not None:
                out.centroid_errors_px.append((det.pixel[0] - t[0], det.pixel[1] - t[1]))
                truth_dets.append(Detection(det.camera, det.lamp_id, t))
        truth = step.truth
        bound = crlb_mod.position_crlb(ObservationFrame(step.t_s, tuple(truth_dets)), drive.rig, drive.lamps,
                                       truth.world_from_vehicle, truth.speed_mps, truth.yaw_rate_rps)
        for name in names:
            e = step.errors_m.get(name)
            result = step.fixes.get(name)
            failure = result.kind if isinstance(result, SolveFailure) else ("not_initialised" if e is None else "")
            ex, ey, ez = (float("nan"),) * 3 if e is None else (float(e[0]), float(e[1]), float(e[2]))
            total = float("nan") if e is None else float(np.linalg.norm(e))
            out.rows.append(FrameSample(
                sweep=task.sweep, variant=p.variant, value=p.value, repeat=task.repeat, frame=k,
                position_y_m=float(truth.position_m[1]), solver=name, compensated=compensated[name], failure=failure,
                error_x_m=ex, error_y_m=ey, error_z_m=ez, error_m=total, crlb_per_px_m=bound))
    return out


# --- executors -----------------------------------------------------------------------

_SCHEDULER_RE = re.compile(r"^tcp://[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


def check_scheduler(address: str) -> None:
    """A Dask scheduler address must look like tcp://HOST:PORT; ArgumentError naming
    ``scheduler`` otherwise."""
    if not _SCHEDULER_RE.match(address):
        raise ArgumentError("scheduler", f"expected tcp://HOST:PORT, got {address!r}")


class TaskStore:
    """The finished tasks of a sweep, one JSON file each in ``folder``, written (whole or
    not at all) as each task finishes: a sweep interrupted and run again runs only the
    tasks without a file. A file is named by a hash of its task's fields, the point's
    whole scenario included, so a task that changed runs again; a change of the code
    between the two runs is not seen (remove the folder to start afresh). A row is a JSON
    object by field name (a file of another form is a task not done); floats keep every
    bit through JSON (``repr``; NaN and Infinity as Python writes them)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def _path(self, task: Task) -> Path:
        return self.folder / f"{hashlib.sha256(repr(task).encode()).hexdigest()[:24]}.json"

    def load(self, task: Task) -> TaskResult | None:
        """The task's result if it finished in an earlier run, else None."""
        try:
            data = json.loads(self._path(task).read_text(encoding="utf-8"))
            return TaskResult([FrameSample(**r) for r in data["rows"]], [tuple(c) for c in data["centroid_errors_px"]])
        except (FileNotFoundError, ValueError, TypeError, KeyError):
            return None

    def save(self, task: Task, result: TaskResult) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        where = f"{task.sweep} point {task.point} repeat {task.repeat} frames {task.frame_start}-{task.frame_stop}"
        write_text_atomic(self._path(task), json.dumps(
            {"task": where, "rows": [dataclasses.asdict(r) for r in result.rows],
             "centroid_errors_px": result.centroid_errors_px}) + "\n")

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def run_tasks(tasks: list[Task], workers: int = 1, scheduler: str | None = None, progress: bool = True,
              store: TaskStore | None = None) -> list[TaskResult]:
    """Run every task; results in task order whichever executor ran them.

    workers : local processes (1: in this process); ignored with ``scheduler``
    scheduler : a Dask distributed scheduler address (tcp://HOST:PORT)
    store : where finished tasks are kept: the tasks it holds are not run again

    Interrupted (a KeyboardInterrupt, any signal of ``drive_sim.run.interrupt``) or a task
    failing, the local worker processes are killed, not waited for; the store keeps
    every task that finished.
    """
    from tqdm import tqdm

    results: list[TaskResult | None] = [None if store is None else store.load(t) for t in tasks]
    todo = [i for i, r in enumerate(results) if r is None]
    bar = tqdm(total=sum(t.frames for t in tasks), initial=sum(t.frames for t, r in zip(tasks, results) if r is not None),
               desc=tasks[0].sweep if tasks else "sweep", unit="frame", disable=not progress, file=sys.stderr)

    def finished(i: int, result: TaskResult) -> None:
        results[i] = result
        if store is not None:
            store.save(tasks[i], result)
        bar.update(tasks[i].frames)

    try:
        if scheduler is not None:
            check_scheduler(scheduler)
            from distributed import Client, as_completed

            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise ArgumentError("scheduler", f"cannot reach {scheduler}: {exc}") from None
            with client:  # closing the client releases (cancels) what it has not collected
                futures = client.map(run_task, [tasks[i] for i in todo], pure=False)
                index = {f.key: i for i, f in zip(todo, futures)}
                for f in as_completed(futures):
                    finished(index[f.key], f.result())
        elif workers <= 1:
            for i in todo:
                finished(i, run_task(tasks[i]))
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed as done

            from drive_sim.run.interrupt import ignore_signals

            with ProcessPoolExecutor(max_workers=workers, initializer=ignore_signals) as pool:
                try:
                    futures = {pool.submit(run_task, tasks[i]): i for i in todo}
                    for f in done(futures):
                        finished(futures[f], f.result())
                except BaseException:  # the `with` would wait for the running tasks
                    _kill_workers(pool)
                    raise
    finally:
        bar.close()
    return results


def _kill_workers(pool) -> None:
    """Kill a ProcessPoolExecutor's worker processes now (SIGKILL: they ignore the
    signals) and cancel what has not started (Python 3.14 has ``pool.kill_workers()``)."""
    processes = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.kill()
    for p in processes:
        p.join()


# --- outputs -------------------------------------------------------------------------

def _fmt(x) -> str:
    return repr(float(x)) if isinstance(x, (float, np.floating)) else str(x)


def summarise(sweep: SweepSpec, results: list[TaskResult], tasks: list[Task]) -> tuple[list[Sample], list[dict]]:
    """The sample rows with each frame's CRLB in metres (the point's measured centroid
    noise times the frame's bound per px) and one summary row per (point, solver)."""
    by_point: dict[int, dict] = {}
    for t, res in zip(tasks, results):
        agg = by_point.setdefault(t.point, {"rows": [], "cen": []})
        agg["rows"] += res.rows
        agg["cen"] += res.centroid_errors_px
    samples, summary = [], []
    for i in sorted(by_point):
        rows, cen = by_point[i]["rows"], np.asarray(by_point[i]["cen"], dtype=float).reshape(-1, 2)
        # per-axis RMS centroid error on the rendered frames [px]
        noise_px = float(np.sqrt(np.mean(cen**2))) if len(cen) else float("nan")
        per_px = np.array([r.crlb_per_px_m for r in rows], dtype=float)
        samples += [r.at_noise(noise_px) for r in rows]
        solvers = list(dict.fromkeys(r.solver for r in rows))
        for name in solvers:
            sel = [j for j, r in enumerate(rows) if r.solver == name]
            e = np.array([(rows[j].error_x_m, rows[j].error_y_m, rows[j].error_z_m) for j in sel], dtype=float)
            ok = np.all(np.isfinite(e), axis=1)
            e = e[ok]
            n3 = np.linalg.norm(e, axis=1)
            bound = per_px[sel][ok]
            bound = bound[np.isfinite(bound)]
            crlb_m = noise_px * float(np.sqrt(np.mean(bound**2))) if len(bound) else float("nan")
            rmse = float(np.sqrt(np.mean(n3**2))) if len(n3) else float("nan")
            nan = float("nan")
            first = rows[sel[0]]
            summary.append({
                "sweep": sweep.name, "variant": first.variant, "value": first.value, "solver": name,
                "compensated": first.compensated,
                "frames": len(sel), "fixes": int(ok.sum()), "fix_rate": ok.mean() if len(sel) else nan,
                "mean_m": n3.mean() if len(n3) else nan, "max_m": n3.max() if len(n3) else nan, "rmse_m": rmse,
                "mean_abs_x_m": np.abs(e[:, 0]).mean() if len(e) else nan,
                "mean_abs_y_m": np.abs(e[:, 1]).mean() if len(e) else nan,
                "mean_abs_z_m": np.abs(e[:, 2]).mean() if len(e) else nan,
                "max_horizontal_m": np.hypot(e[:, 0], e[:, 1]).max() if len(e) else nan,
                "max_abs_z_m": np.abs(e[:, 2]).max() if len(e) else nan,
                "centroid_noise_px": noise_px, "detections": len(cen), "crlb_m": crlb_m,
                "rmse_over_crlb": rmse / crlb_m if crlb_m > 0 else nan,
                "failures": " ".join(f"{kind}:{n}" for kind, n in Counter(rows[j].failure for j in sel if rows[j].failure).most_common()),
            })
    return samples, summary


PAIRED_COLUMNS = ("sweep", "variant_a", "variant_b", "value", "solver", "frames", "both_fixed",
                  "rmse_a_m", "rmse_b_m", "mean_a_m", "mean_b_m", "max_a_m", "max_b_m")


def paired_summary(sweep: SweepSpec, samples: list[Sample]) -> list[dict]:
    """``sweep.pair``'s two variants compared per value and solver on the frames (repeat,
    frame) both fixed: one row each (empty for a sweep without a pair)."""
    if sweep.pair is None:
        return []
    a, b = sweep.pair
    errors: dict[tuple, dict] = {}  # (variant, value, solver) -> {(repeat, frame): error [m]}
    for r in samples:
        if r.variant in (a, b):
            errors.setdefault((r.variant, r.value, r.solver), {})[(r.repeat, r.frame)] = r.error_m
    out = []
    for (variant, value, solver), ea in errors.items():
        eb = errors.get((b, value, solver))
        if variant != a or eb is None:
            continue
        frames = sorted(set(ea) & set(eb))
        both = [k for k in frames if np.isfinite(ea[k]) and np.isfinite(eb[k])]
        xa, xb = np.array([ea[k] for k in both]), np.array([eb[k] for k in both])
        nan = float("nan")
        out.append({"sweep": sweep.name, "variant_a": a, "variant_b": b, "value": value, "solver": solver,
                    "frames": len(frames), "both_fixed": len(both),
                    "rmse_a_m": float(np.sqrt(np.mean(xa**2))) if len(both) else nan,
                    "rmse_b_m": float(np.sqrt(np.mean(xb**2))) if len(both) else nan,
                    "mean_a_m": float(xa.mean()) if len(both) else nan, "mean_b_m": float(xb.mean()) if len(both) else nan,
                    "max_a_m": float(xa.max()) if len(both) else nan, "max_b_m": float(xb.max()) if len(both) else nan})
    return out


def code_version() -> dict | None:
    """The code a sweep ran: the repository's commit and whether ``drive_sim/``,
    ``positioning/`` or ``scenarios/`` had uncommitted changes (None outside a git
    checkout)."""
    import subprocess

    root = PAPER_SCENARIO.parent.parent
    try:
        def git(*args):
            return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30,
                                  check=True).stdout.strip()

        return {"commit": git("rev-parse", "--short=12", "HEAD"),
                "dirty": git("status", "--porcelain", "--", "drive_sim", "positioning", "scenarios") != ""}
    except (OSError, subprocess.SubprocessError):
        return None


def publish(out: Path, folder: Path, name: str, meta: dict) -> Path:
    """A finished sweep's summary into ``folder/NAME/``: ``summary.csv``, ``NAME.png``,
    ``paired.csv`` (where the sweep has one) copied from ``out``, and ``meta.json``
    without ``out``'s paths -- the few kB ``docs/REPORT.md`` is computed from, each file
    whole or not at all; a file an older run left and this one did not write is removed."""
    dest = Path(folder) / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("summary.csv", "paired.csv", f"{name}.png"):
        if (out / f).exists():
            with replacing(dest / f) as tmp:
                shutil.copyfile(out / f, tmp)
        else:
            (dest / f).unlink(missing_ok=True)
    kept = {k: v for k, v in meta.items() if k not in ("samples", "summary", "plot", "report", "published")}
    write_text_atomic(dest / "meta.json", json.dumps(kept, indent=2) + "\n")
    return dest


def write_csv(path: Path, columns, rows) -> None:
    """The rows (records with a field per column, or dicts by column) under a header,
    written whole or not at all."""
    text = io.StringIO()
    w = csv.writer(text)
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r[c] if isinstance(r, dict) else getattr(r, c)) for c in columns])
    write_text_atomic(path, text.getvalue())


def run_sweep(name: str, quick: bool = False, workers: int | None = None, scheduler: str | None = None,
              out_dir: str | Path | None = None, progress: bool = True,
              publish_dir: str | Path | None | bool = None) -> dict:
    """Run the sweep ``name`` and write to ``out_dir`` (default recordings/sweeps/NAME/):
    ``samples.csv`` (every frame x solver), ``summary.csv`` (per point and solver, with
    the CRLB and RMSE / CRLB), ``paired.csv`` (a sweep with a ``pair``), ``NAME.png``
    (the paper's axes), ``report.md`` and ``meta.json``, each whole or not at all; then
    publish the summary (``publish``) into ``publish_dir/NAME/``: by default
    ``DOCS_SWEEPS`` for a full sweep and nowhere for a quick one; False: nowhere.
    Returns the meta dict (paths, wall time, executor, tasks resumed, code, date).

    Each task's result is kept in ``OUT/tasks.partial/`` when it finishes (removed once
    the outputs are written): interrupted, the same call again resumes from them. The
    interruption (a KeyboardInterrupt) propagates, noting how many tasks are kept."""
    sweep = spec(name)
    if scheduler is not None:
        check_scheduler(scheduler)
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / name
    if publish_dir is None:
        publish_dir = False if quick else DOCS_SWEEPS
    publish_to = None if publish_dir is False else Path(publish_dir)
    check_output_dirs([("sweep folder", out)] + ([("publish folder", publish_to)] if publish_to is not None else []))
    out.mkdir(parents=True, exist_ok=True)
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    tic = time.perf_counter()
    load_start = os.getloadavg()[0]  # other work on the machine slows the wall time
    tasks = build_tasks(sweep, quick)
    store = TaskStore(out / "tasks.partial")
    resumed = sum(store.load(t) is not None for t in tasks)
    if resumed and progress:
        print(f"sweep {name}: resuming, {resumed} of {len(tasks)} tasks done in {store.folder}", file=sys.stderr)
    try:
        results = run_tasks(tasks, workers, scheduler, progress, store)
    except KeyboardInterrupt as exc:
        kept = sum(store.load(t) is not None for t in tasks)
        exc.add_note(f"{kept} of {len(tasks)} tasks done in {store.folder} (the same command resumes from them)")
        raise
    samples, summary = summarise(sweep, results, tasks)
    paired = paired_summary(sweep, samples)
    wall_s = time.perf_counter() - tic
    write_csv(out / "samples.csv", SAMPLE_COLUMNS, samples)
    write_csv(out / "summary.csv", SUMMARY_COLUMNS, summary)
    if paired:
        write_csv(out / "paired.csv", PAIRED_COLUMNS, paired)
    else:
        (out / "paired.csv").unlink(missing_ok=True)
    meta = {"sweep": name, "quick": bool(quick), "quick_note": QUICK_NOTE if quick else "", "tasks": len(tasks), "frames": sum(t.frames for t in tasks),
            "tasks_resumed": resumed,
            "wall_s": round(wall_s, 1), "executor": scheduler or f"process pool, {workers} workers",
            "machine": {"cpus": os.cpu_count(), "load_start": round(load_start, 1), "load_end": round(os.getloadavg()[0], 1)},
            "code": code_version(), "date_utc": time.strftime("%Y-%m-%d", time.gmtime()),
            "samples": str(out / "samples.csv"), "summary": str(out / "summary.csv"),
            "plot": str(out / f"{name}.png"), "report": str(out / "report.md")}
    from drive_sim.studies import sweep_report

    with replacing(out / f"{name}.png") as png:
        sweep_report.plot(sweep, summary, samples, png)
    # the report reads the summary as published: numbers back from their CSV text
    write_text_atomic(out / "report.md", sweep_report.sweep_markdown(
        sweep, sweep_report.read_summary(out / "summary.csv"), meta, f"{name}.png",
        sweep_report.read_summary(out / "paired.csv") if paired else None))
    write_text_atomic(out / "meta.json", json.dumps(meta, indent=2) + "\n")
    if publish_to is not None:
        meta["published"] = str(publish(out, publish_to, name, meta))
    store.remove()
    return meta
