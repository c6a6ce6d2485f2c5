"""The receiver's frame pipeline: a rig frame's images and sensor readings in, fixes
from every configured solver and the tracked state out (``Receiver.step``); or, one
stage later, labelled detections in (``Receiver.process``: OBS.json files).

What it composes (each piece is its own module):
- detection (``positioning.detect``) and, where the lamps broadcast, centroids
  demodulated from the stripes (``positioning.vlc.stripes.demodulate_blobs``);
- the blobs' lamp IDs (``positioning.vlc.identify``: decoded by the scheme the receiver
  listens for, ``[positioning.vlc]``, and associated through the map; or an oracle with
  the same interface handed in, ``ids = "truth"``);
- priors from the tracker's prediction (or, without a tracker, the previous fix):
  heading (the paper DLT's Delta-C is in world coordinates, so it needs one), position
  (the rig solver's initial guess) and velocity (rolling-shutter compensation with
  ``velocity = "tracker"``);
- the solvers (``positioning.solvers``), the rig family first, so that a solver that
  needs a heading and has no prior takes this frame's rig heading;
- the tracker (``positioning.tracking``), fed with the rig fix, the speedometer and
  the gyro.

The speed uncertainty behind the rolling-shutter compensation is added to each rig
fix's covariance (a "consider" term: the speedometer's spec bound, or the tracker's own
speed std), so that a consumer of the fix sees a covariance that admits a 10 %
speedometer error. The tracker takes that term back out and models the fix's speed
dependence itself (``Fix.speed_sensitivity``, ``positioning.tracking``). The
speedometer reading is checked against the fixes' own speed before it is used.

Configuration: ``ReceiverConfig`` is the scenario's ``[positioning]`` table (with one
option record per stage: detect, vlc, rig, dlt, poselib), ``TrackerParams`` its
``[tracking]`` table and ``SensorSpecs`` what the car knows of its sensors (from
``[speedometer]``, ``[gyro]`` and the camera clock); every default lives once, in the
record's own module.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from positioning import solvers as solvers_mod
from positioning import geometry
from positioning.camera import Rig, RigCamera, face_offset_px
from positioning.detect import DetectOptions, detect, detect_tracked
from positioning.dlt import DltOptions
from positioning.poselib_solver import PoseLibOptions
from positioning.lamps import LampMap
from positioning.records import CoarsePose, Detection, Fix, ObservationFrame, SolveFailure
from positioning.rig import RigOptions
from positioning.tracking import IB, IV, SensorSpecs, Tracker, TrackerParams, TrackState
from positioning.vlc.identify import PREDICT_RANGE_M, BlobId, Identifier, project_rolling
from positioning.vlc.scheme import IdScheme
from positioning.vlc.stripes import demodulate_blobs

TRACKED_SOLVER = "rig"  # whose fixes feed the tracker
TRACK_MARGIN_PX = 24  # the tracked mode searches this far around each lamp's predicted face [px]
DEFAULT_SCHEME = IdScheme("manchester")  # what a receiver listens for when its config names no scheme
VELOCITY_SOURCES = ("speedometer", "tracker", "estimated")  # where compensation takes its speed
ID_SOURCES = ("decode", "truth")  # where blobs get their lamp IDs ("decode": positioning.vlc; "truth": the drive loop's oracle)
# The speedometer is checked against the fixes: over the last SPEED_CHECK_FRAMES frames,
# the mean bias-corrected reading must match the speed of the rig fixes' displacement
# within SPEED_GATE_SIGMAS of their combined std plus SPEED_GATE_FLOOR_MPS (what a chord
# and a trapezoid average miss). Otherwise the reading is not used -- a stuck or failing
# sensor -- and compensation takes the tracker's speed. (The tracker itself cannot tell:
# it weighs a 0.5 % speedometer far above the speed it reads from fixes.) A stuck reading
# at an unchanged speed agrees, and does no harm. 5 sigma: a good reading is refused
# about once in two million checks.
SPEED_CHECK_FRAMES = 5
SPEED_GATE_SIGMAS, SPEED_GATE_FLOOR_MPS = 5.0, 0.2
# The tracker's speed stands in for a missing speedometer only when its std is below
# this (a just re-initialised tracker's is 30 m/s); otherwise the rig solver estimates
# the speed with the pose (speedometer-free: ~1.6 m/s rms, cm-level fixes).
TRACKER_SPEED_MAX_STD_MPS = 1.0
# Before that (the first frames, or a re-initialised tracker) a speedometer reading is
# known only to its spec's bound (``SensorSpecs.speedometer_error_fraction``): the rig
# solver takes it as a prior of that std and solves for the speed too, where it took it
# as exact and only widened its covariance (docs/design.md: a speed prior is the better
# choice with a biased speedometer, the worse with a good one). Only with velocity =
# "tracker" (the tracker's speed is what it bridges to) and an exact map (below).
SPEED_PRIOR_UNTIL_TRACKED = True


# Options the receiver sets per frame from its own [positioning] keys (compensation,
# velocity) and the speed's uncertainty: a solver family's table may not set them.
_PER_FRAME = {"rig": ("compensation", "velocity", "speed_consider_fraction"), "dlt": ("compensation",),
              "poselib": ("compensation",)}


@dataclass(frozen=True)
class CentroidNoise:
    """A measured centroid noise: the std of a camera's blob-centroid error per axis [px]
    at one exposure [s] (``camera`` empty: every camera's). Short exposures collect less
    light than long ones and their far lamps' centroids are noisier, so a receiver whose
    cameras change exposure weighs each detection by the noise of its frame's exposure
    (``Detection.noise_px``)."""

    exposure_s: float
    px: float
    camera: str = ""

    def __post_init__(self) -> None:
        if not (0 < self.exposure_s <= 1):
            raise ValueError(f"exposure_s: must be in (0, 1] s, got {self.exposure_s}")
        if not (0 < self.px < 100):
            raise ValueError(f"px: must be in (0, 100) px, got {self.px}")


@dataclass(frozen=True)
class ReceiverConfig:
    """What the car runs (the scenario's ``[positioning]`` table; its sub-tables are the
    option records of each stage, with the stage's own defaults).

    solvers : names from ``positioning.solvers.NAMES``, run every frame
    compensation : False turns the rolling-shutter compensation off in every solver
    velocity : where compensation takes the speed: "speedometer"; "tracker" (the
        tracker's bias-corrected speed, the speedometer until the tracker starts; the
        rig solver applies it along its own solved heading); "estimated" (the rig
        solver solves the speed with the pose)
    ids : lamp-ID source of the blobs: "decode" (``positioning.vlc.identify``: decoded from
        the lamps' broadcast by ``vlc``, associated through the map) or "truth" (a labelled
        oracle handed to the receiver: the drive loop's ``drive_sim.run.ids.TruthIds``)
    vlc : ``[positioning.vlc]``, the ID scheme the receiver listens for
        (``positioning.vlc.scheme.IdScheme``); None: a scenario's receiver listens for
        what its lamps broadcast (``drive_sim.world.scenario.Scenario.receiver_config``), a
        receiver on its own for ``DEFAULT_SCHEME``
    detect : ``[positioning.detect]``, the detector (``positioning.detect.DetectOptions``)
    rig : ``[positioning.rig]``, the rig solvers' options (``positioning.rig.RigOptions``):
        its ``max_rms_px`` gate, ``pixel_noise_px`` (the centroid noise the fix covariance
        assumes: the Kalman stage weighs the fixes by it, so it should be the camera's
        measured centroid error), ``map_std_m``, ``mount_std_deg``, ``focal_std_fraction``
        (the map's and the calibration's errors the covariance allows for; 0: exact)
    dlt : ``[positioning.dlt]``, the DLT solvers' (``positioning.dlt.DltOptions``;
        ``max_rms_px = inf`` there: no gate, as the paper reports every solve)
    poselib : ``[positioning.poselib]``, PoseLib's (``positioning.poselib_solver.PoseLibOptions``)
    face_centroid : move the detections whose centroid is the light's own (not
        demodulated: constant lamps, or a frame too long to show stripes) by their face's
        perspective offset at the predicted pose (``positioning.camera.face_offset_px``),
        so that each is the image of its lamp's centre, as the solvers model it
    centroid_noise : measured centroid noises (``CentroidNoise``) by camera and exposure;
        each detection carries the one of its camera nearest its frame's exposure (in
        log exposure; an entry for the camera before one for every camera), and the rig
        solver weighs it by that (empty: every detection at ``rig.pixel_noise_px``)

    ``compensation``, ``velocity`` and the speed's consider term are the receiver's per
    frame: a family's table that sets them is refused.
    """

    solvers: tuple[str, ...] = solvers_mod.DEFAULT_SOLVERS
    compensation: bool = True
    velocity: str = "speedometer"
    ids: str = "decode"
    vlc: IdScheme | None = None
    detect: DetectOptions = DetectOptions()
    rig: RigOptions = RigOptions()
    dlt: DltOptions = DltOptions()
    poselib: PoseLibOptions = PoseLibOptions()
    centroid_noise: tuple[CentroidNoise, ...] = ()
    face_centroid: bool = False

    def noise_px(self, camera: str, exposure_s: float) -> float | None:
        """The centroid noise [px] of ``camera`` at ``exposure_s`` [s] (``centroid_noise``;
        None: no entry for it)."""
        rows = [n for n in self.centroid_noise if n.camera == camera] or [n for n in self.centroid_noise if not n.camera]
        if not rows:
            return None
        return min(rows, key=lambda n: abs(math.log(n.exposure_s / exposure_s))).px

    def __post_init__(self) -> None:
        try:
            solvers_mod.check_names(self.solvers)
        except ValueError as exc:
            raise ValueError(f"solvers: {exc}") from None
        if self.velocity not in VELOCITY_SOURCES:
            raise ValueError(f"velocity: must be one of {', '.join(VELOCITY_SOURCES)}, got {self.velocity!r}")
        if self.ids not in ID_SOURCES:
            raise ValueError(f"ids: must be one of {', '.join(ID_SOURCES)}, got {self.ids!r}")
        for family, keys in _PER_FRAME.items():
            options = getattr(self, family)
            default = type(options)()
            for key in keys:
                if getattr(options, key) != getattr(default, key):
                    raise ValueError(f"{family}.{key}: the receiver sets it per frame (from positioning.compensation "
                                     "and positioning.velocity): set those instead")


def check_tracking(config: ReceiverConfig, tracking: TrackerParams) -> None:
    """The constraints between [positioning] and [tracking]; ValueError (one line)."""
    if tracking.enabled and TRACKED_SOLVER not in config.solvers:
        raise ValueError(f"tracking.enabled: the tracker is fed by the {TRACKED_SOLVER!r} solver: "
                         "add it to positioning.solvers, or disable tracking")
    if config.velocity == "tracker" and not tracking.enabled:
        raise ValueError("positioning.velocity: 'tracker' needs [tracking] enabled = true")


class BlobIdentifier(Protocol):
    """What names the blobs of a frame (``positioning.vlc.identify.Identifier``, or an
    oracle with the same interface); ``counts`` holds its tallies (at least "ambiguous")."""

    counts: dict

    def identify(self, t_s: float, images: dict, blobs: dict, pred: TrackState | None = None,
                 speed_mps: float | None = None, yaw_rate_rps: float | None = None,
                 coarse: CoarsePose | None = None, readable: set | None = None
                 ) -> tuple[list[Detection], list[BlobId]]: ...


def make_identifier(rig: Rig, lamps: LampMap, scheme: IdScheme, sensors: SensorSpecs = SensorSpecs()) -> Identifier:
    """The receiver's decoder of the lamps' IDs for the scheme it listens for;
    ValueError (one line) for a scheme that broadcasts nothing."""
    if not scheme.decodes:
        raise ValueError("vlc.scheme: 'none' broadcasts no ID: listen for 'manchester' or 'frame', or use ids = 'truth'")
    return Identifier(rig, lamps, scheme.packet, scheme.frame_scheme(), sensors.timestamp_std_s)


@dataclass(eq=False)
class ReceiverOutput:
    """One frame's answer: the frame with the priors from before this frame's solves
    (what an OBS.json export holds; its ``speed_mps`` is the reading the receiver used,
    None when missing or stuck), each solver's fix or failure, the fix that fed the
    tracker (None if it failed), the tracked state (None without a tracker), timings [ms];
    from ``Receiver.step`` also the blobs of every camera and the ID each got."""

    frame: ObservationFrame
    fixes: dict[str, Fix | SolveFailure]
    tracked_fix: Fix | None
    track: TrackState | None
    timing_ms: dict[str, float]
    notes: list[str] = field(default_factory=list)  # what the receiver noticed (a sensor it did not use)
    blobs: dict[str, list] = field(default_factory=dict)  # ``step``: camera -> its blobs (``positioning.detect.Blob``)
    blob_ids: list[BlobId] = field(default_factory=list)  # ``step``: what became of every blob


@dataclass(frozen=True)
class _Recent:
    """One frame of the speedometer check's window (``Receiver._speed_reading``).

    t_s : the frame's time [s]
    speed_mps : the raw speedometer reading [m/s] (None: none, or not finite)
    position_m : the tracked rig fix's position (3,) [m], and position_std_m its
        horizontal std [m] (both None: no fix with a covariance)
    """

    t_s: float
    speed_mps: float | None
    position_m: np.ndarray | None
    position_std_m: float | None


class Receiver:
    """The car's positioning loop over frames (times must not decrease).

    rig, lamps : the car's cameras and lamp map
    config, tracking, sensors : ``[positioning]``, ``[tracking]`` and what the car knows
        of its sensors (``SensorSpecs``)
    identifier : what names the blobs (an object with ``identify``, as
        ``positioning.vlc.identify.Identifier``); None: the receiver's own decoder for
        ``ids = "decode"``; ``ids = "truth"`` needs one handed in (the oracle) for
        ``step``, and without it positions only labelled detections (``process``)
    """

    def __init__(self, rig: Rig, lamps: LampMap, config: ReceiverConfig = ReceiverConfig(),
                 tracking: TrackerParams = TrackerParams(), sensors: SensorSpecs = SensorSpecs(),
                 identifier: BlobIdentifier | None = None):
        check_tracking(config, tracking)
        unknown = sorted({n.camera for n in config.centroid_noise if n.camera} - set(rig.names))
        if unknown:
            raise ValueError(f"centroid_noise: no camera {unknown[0]!r} in the rig (have {', '.join(rig.names)})")
        self.rig, self.lamps, self.config, self.sensors = rig, lamps, config, sensors
        self.tracker = Tracker(tracking, sensors) if tracking.enabled else None
        self.scheme = config.vlc or DEFAULT_SCHEME
        if identifier is None and config.ids == "decode":
            identifier = make_identifier(rig, lamps, self.scheme, sensors)
        self.identifier = identifier  # None: ids = "truth" and no oracle; ``process`` only
        self._last_fix: Fix | None = None
        self._recent: deque[_Recent] = deque(maxlen=SPEED_CHECK_FRAMES)
        # the speedometer bias (b, var b) the tracker had learned while the readings were
        # trusted: a refused speedometer is judged by it (a re-initialised tracker knows none)
        self._trusted_bias: tuple[float, float] | None = None
        self._speed_suspect = False
        # the tracked mode's state per camera: its last whole-frame detection, frames since
        self._last_full: dict = {}
        self._since_full: dict[str, int] = {cam.name: 0 for cam in rig}

    def __repr__(self) -> str:
        return f"Receiver(cameras={self.rig.names}, lamps={len(self.lamps)}, {self.config})"

    def _options(self, speed_consider_fraction: float, speed_known: bool = True, speed_prior_fraction: float = 0.0) -> dict:
        """Each configured solver's options: its family's record of this receiver's
        config with the per-frame choices applied (compensation, velocity source and
        the speed's consider term; ``speed_known`` False: neither the speedometer nor
        the tracker knows the speed, so the rig solver estimates it; ``speed_prior_fraction``
        > 0: the reading is a prior of that relative std, the speed one more unknown)."""
        c = self.config
        out = {}
        for name in c.solvers:
            spec = solvers_mod.spec(name)
            changes = {"compensation": spec.compensated and c.compensation}
            if spec.family == "rig":
                velocity = "estimated" if (c.velocity == "estimated" or not speed_known) else "forward_speed"
                changes.update(velocity=velocity,
                               speed_consider_fraction=speed_consider_fraction if velocity == "forward_speed" else 0.0)
                if velocity == "forward_speed" and speed_prior_fraction > 0 and c.rig.speed_std_fraction == 0:
                    changes.update(speed_std_fraction=speed_prior_fraction, speed_consider_fraction=0.0)
            out[name] = dataclasses.replace(getattr(c, spec.family), **changes)
        return out

    def _speed_reading(self, speed_mps: float | None, pred: TrackState | None) -> tuple[float | None, str | None]:
        """The speedometer reading to use, or None with the reason: missing, not finite,
        or inconsistent with the speed of the recent fixes (``SPEED_CHECK_FRAMES``)."""
        if speed_mps is None:
            return None, "speedometer: no reading"
        if not math.isfinite(speed_mps):
            return None, f"speedometer: reading {speed_mps} is not finite: not used"
        rows = [r for r in self._recent if r.speed_mps is not None and r.position_m is not None]
        if len(rows) < 3:
            return float(speed_mps), None
        T = rows[-1].t_s - rows[0].t_s
        if T <= 0:
            return float(speed_mps), None
        v_fix = float(np.linalg.norm(rows[-1].position_m[:2] - rows[0].position_m[:2])) / T  # mean speed of the fixes
        reads = np.array([r.speed_mps for r in rows])
        dts = np.diff([r.t_s for r in rows])
        mean_read = float(np.sum(0.5 * (reads[1:] + reads[:-1]) * dts) / T)  # trapezoid mean over the window
        if self._speed_suspect and self._trusted_bias is not None:
            b, var_b = self._trusted_bias
        elif pred is not None:
            b, var_b = float(pred.speed_bias), float(pred.covariance[IB, IB])
        else:  # no tracker: the bias is only known to within the spec bound
            b, var_b = 0.0, self.sensors.speedometer_error_fraction**2
        v_read = mean_read / (1.0 + b)  # s = v (1 + b)
        sd_fix = math.hypot(rows[0].position_std_m, rows[-1].position_std_m) / T
        sd = math.sqrt(sd_fix**2 + v_read**2 * var_b + (self.sensors.speedometer_noise_fraction * v_read) ** 2 / len(rows))
        self._speed_suspect = abs(v_read - v_fix) > SPEED_GATE_SIGMAS * sd + SPEED_GATE_FLOOR_MPS
        if self._speed_suspect:
            return None, (f"speedometer: reads {v_read:.2f} m/s (bias-corrected) over the last {T:.2f} s, the fixes "
                          f"moved at {v_fix:.2f} +- {sd:.2f}: not used (stuck or failing?)")
        if pred is not None:
            self._trusted_bias = (float(pred.speed_bias), float(pred.covariance[IB, IB]))
        return float(speed_mps), None

    def step(self, t_s: float, images: dict, speed_mps: float | None = None, yaw_rate_rps: float | None = None,
             gnss: CoarsePose | None = None, exposures_s: dict | None = None) -> ReceiverOutput:
        """Position one frame of the rig from its images: detect, demodulate, identify,
        solve with every configured solver, track.

        t_s : the frame's time: the middle of row 0's exposure [s] in every camera (a
            rig whose cameras expose differently is triggered so that their row 0s'
            exposures share a middle; a blob centroid at row v was seen at
            t_s + v * row_time)
        images : camera name -> uint8 frame (H, W) as the camera delivered it
        speed_mps : speedometer reading [m/s]; yaw_rate_rps : gyro reading [rad/s] (None: none)
        gnss : a coarse pose at ``t_s`` (a GNSS fix), or None: before a first fix it tells
            apart lamps that share a code
        exposures_s : camera name -> the exposure of its frame [s], as the camera reports
            it (a camera not named: its calibration's ``exposure_s``). A frame whose
            exposure cannot show the IDs (``IdScheme.unreadable``: longer than a chip) is
            neither demodulated nor decoded: its blobs get their IDs by association
            through the map; each detection carries the centroid noise of its camera at
            its exposure (``ReceiverConfig.centroid_noise``)

        Detection and demodulation work in the image as it is; where a lens distorts,
        the centroids are undistorted (``CameraIntrinsics.undistort``) before the
        identifier and the solvers see them, each detection keeping the image row that
        times it (``Detection.row_px``). The output's ``timing_ms`` has every stage
        ("detect", "identify", "solve", "track"); its ``blobs`` (as found in the image)
        and ``blob_ids`` say what was found and what became of it.
        ValueError (one line) for a missing camera, a frame of the wrong size or an
        exposure out of (0, 1] s.
        """
        c = self.config
        if self.identifier is None:
            raise ValueError("ids: 'truth' and no oracle was handed to this receiver: it can position labelled "
                             "detections only (process)")
        pred = self.tracker.predict_state(t_s) if self.tracker is not None else None
        if pred is not None and not pred.initialised:
            pred = None
        timing = {"detect": 0.0, "demodulate": 0.0}
        blobs = {}
        exposures = {cam.name: float((exposures_s or {}).get(cam.name, cam.intrinsics.exposure_s)) for cam in self.rig}
        bad = [(name, e) for name, e in exposures.items() if not (math.isfinite(e) and 0 < e <= 1)]
        if bad:
            raise ValueError(f"exposures_s[{bad[0][0]!r}]: must be in (0, 1] s, got {bad[0][1]}")
        readable = {name for name, e in exposures.items() if self.scheme.decodes and self.scheme.unreadable(e) is None}
        for cam in self.rig:
            image = images.get(cam.name)
            if image is None:
                raise ValueError(f"images: no frame of camera {cam.name!r} (have {', '.join(images) or 'none'})")
            w, h = cam.intrinsics.resolution_px
            if np.shape(image) != (h, w):
                raise ValueError(f"images[{cam.name!r}]: a {w} x {h} camera, got a frame of shape {np.shape(image)}")
            tic = time.perf_counter()
            found = self._detect(cam, image, pred).blobs
            timing["detect"] += (time.perf_counter() - tic) * 1e3
            if cam.name in readable:  # centroids weighted by the lamp's coverage, not by its modulated light
                tic = time.perf_counter()
                found = demodulate_blobs(image, found, cam.intrinsics.gamma)
                timing["demodulate"] += (time.perf_counter() - tic) * 1e3
            blobs[cam.name] = list(found)
        tic = time.perf_counter()
        ideal, rows = self._undistorted(blobs)
        speed = speed_mps if speed_mps is not None and math.isfinite(speed_mps) else None
        detections, blob_ids = self.identifier.identify(t_s, images, ideal, pred, speed, yaw_rate_rps, gnss,
                                                        readable=readable)
        if rows:  # the image row each undistorted centroid was read at: its time
            detections = [dataclasses.replace(d, row_px=rows[d.camera][d.pixel]) if d.camera in rows else d
                          for d in detections]
        if c.face_centroid:
            detections = self._face_centred(detections, set(self.rig.names) - readable, pred)
        if c.centroid_noise:  # each detection's centroid noise at its frame's exposure
            noise = {name: c.noise_px(name, e) for name, e in exposures.items()}
            detections = [dataclasses.replace(d, noise_px=noise.get(d.camera)) for d in detections]
        timing["identify"] = (time.perf_counter() - tic) * 1e3
        out = self.process(t_s, tuple(detections), speed_mps, yaw_rate_rps)
        out.timing_ms = {**timing, **out.timing_ms}
        out.blobs, out.blob_ids = blobs, blob_ids
        return out

    def _face_centred(self, detections: list, cameras: set, pred: TrackState | None) -> list:
        """``detections`` of ``cameras`` moved by their faces' perspective offsets at the
        predicted pose (the tracker's, else the last fix; none: unchanged)."""
        pose = pred if pred is not None else self._last_fix
        if pose is None or not cameras:
            return detections
        T = geometry.world_from_vehicle(np.asarray(pose.position_m, float), float(pose.heading_rad))
        out = list(detections)
        for cam in self.rig:
            idx = [i for i, d in enumerate(out) if d.camera == cam.name and cam.name in cameras]
            if not idx:
                continue
            off = face_offset_px(cam, T, self.lamps.corners_m()[self.lamps.index_of([out[i].lamp_id for i in idx])])
            for i, o in zip(idx, off):
                if np.isfinite(o).all():
                    d = out[i]
                    out[i] = dataclasses.replace(d, pixel=(d.pixel[0] - float(o[0]), d.pixel[1] - float(o[1])),
                                                 row_px=d.row)  # the row keeps timing it
        return out

    def _detect(self, cam: RigCamera, image: np.ndarray, pred: TrackState | None):
        """One camera's blobs: the whole frame (``positioning.detect.detect``), or, in the
        tracked mode (``[positioning.detect] full_every`` > 1, a tracker running), only
        around the lamps the tracker predicts in this frame between whole frames
        (``detect_tracked``; a lamp not where predicted: the whole frame)."""
        o = self.config.detect
        last = self._last_full.get(cam.name)
        if o.full_every > 1 and pred is not None and last is not None and self._since_full[cam.name] < o.full_every - 1:
            result = detect_tracked(image, self._predicted_regions(cam, pred), last, o, cam.intrinsics.gamma)
            if result is not None:
                self._since_full[cam.name] += 1
                return result
        result = detect(image, o, cam.intrinsics.gamma)
        if result.threshold is not None and o.full_every > 1:
            self._last_full[cam.name], self._since_full[cam.name] = result, 0
        return result

    def _predicted_regions(self, cam: RigCamera, pred: TrackState) -> list:
        """Where the lamps should be in this frame of ``cam`` (image pixels, the lens's
        distortion applied): per lamp in view a box of its predicted face
        (``project_rolling`` of its centre, its size at its range) grown by
        ``TRACK_MARGIN_PX`` (the prediction's error, the blur and the glow)."""
        p = np.asarray(pred.position_m, float)
        near = np.hypot(*(self.lamps.positions_m[:, :2] - p[:2]).T) < PREDICT_RANGE_M  # as the identifier predicts
        X = self.lamps.positions_m[near]
        uv = project_rolling(cam, p, pred.heading_rad, np.asarray(pred.velocity_mps, float), float(pred.yaw_rate_rps), X)
        uv = cam.intrinsics.distort(uv)
        intr = cam.intrinsics
        size = max(intr.focal_length_px) * self.lamps.size_m[near] / np.maximum(np.linalg.norm(X - p, axis=1), 1e-3)
        half = 0.5 * size + TRACK_MARGIN_PX
        ok = np.isfinite(uv).all(axis=1) & intr.in_image(uv, margin_px=-half.max())
        return [(v - g, v + g + 1, u - g, u + g + 1) for (u, v), g in zip(uv[ok], np.ceil(half[ok]))]

    def _undistorted(self, blobs: dict) -> tuple[dict, dict]:
        """The blobs with ideal (pinhole) centroids for the identifier and the solvers,
        where a camera's lens distorts (their boxes stay the image's: the stripes are read
        there), and per such camera {ideal centroid: the image row it was read at}."""
        ideal, rows = dict(blobs), {}
        for cam in self.rig:
            intr, found = cam.intrinsics, blobs[cam.name]
            if not intr.has_distortion or not found:
                continue
            image_px = np.array([(*b.centroid_px, *b.centroid_weighted_px) for b in found], float).reshape(-1, 2)
            pin = intr.undistort(image_px).reshape(-1, 4)
            ideal[cam.name] = [dataclasses.replace(b, centroid_px=(float(p[0]), float(p[1])),
                                                   centroid_weighted_px=(float(p[2]), float(p[3])))
                               for b, p in zip(found, pin)]
            rows[cam.name] = {b.pixel: float(src.pixel[1]) for b, src in zip(ideal[cam.name], found)}
        return ideal, rows

    def process(
        self,
        t_s: float,
        detections: tuple[Detection, ...],
        speed_mps: float | None = None,
        yaw_rate_rps: float | None = None,
        prior: ObservationFrame | None = None,
    ) -> ReceiverOutput:
        """Position one frame.

        t_s : the frame's time: a detection at row v was seen at t_s + v * row_time [s]
        detections : lamp images with their lamp IDs
        speed_mps : speedometer reading [m/s]; yaw_rate_rps : gyro reading [rad/s]
        prior : priors from outside (an OBS.json frame's heading, position, velocity),
            used only where the receiver has none of its own (no tracker prediction, no
            previous fix)
        """
        c = self.config
        timing: dict[str, float] = {}
        notes: list[str] = []
        pred = self.tracker.predict_state(t_s) if self.tracker is not None else None
        if pred is not None and not pred.initialised:
            pred = None
        raw_speed = speed_mps
        speed_mps, why = self._speed_reading(speed_mps, pred)
        if why:
            notes.append(why)
        last = self._last_fix if self.tracker is None else None  # without a tracker: the previous fix
        if pred is not None:
            heading, position = pred.heading_rad, pred.position_m
            velocity = pred.velocity_mps if c.velocity == "tracker" else None
        elif last is not None:
            heading, position = last.heading_rad, last.position_m
            velocity = last.velocity_mps if c.velocity == "estimated" else None
        elif prior is not None:
            heading, position, velocity = prior.heading_rad, prior.position_prior_m, prior.velocity_mps
        else:
            heading = position = velocity = None
        frame = ObservationFrame(
            t_s=float(t_s),
            detections=tuple(detections),
            speed_mps=speed_mps,
            heading_rad=None if heading is None else float(heading),
            yaw_rate_rps=yaw_rate_rps,
            position_prior_m=None if position is None else tuple(float(x) for x in position),
            velocity_mps=None if velocity is None else tuple(float(x) for x in velocity),
        )
        # compensation speed of the rig and PoseLib solvers: the tracker's bias-corrected
        # speed (velocity = "tracker", once it runs; or when the speedometer is missing or
        # stuck), considered with its own std
        motion_frame, consider = frame, self.sensors.speedometer_error_fraction
        tracker_speed_ok = pred is not None and float(np.sqrt(pred.covariance[IV, IV])) <= TRACKER_SPEED_MAX_STD_MPS
        if tracker_speed_ok and (c.velocity == "tracker" or speed_mps is None):
            motion_frame = dataclasses.replace(frame, speed_mps=float(pred.speed_mps))
            consider = float(np.sqrt(pred.covariance[IV, IV])) / max(float(pred.speed_mps), 1e-3)
        speed_known = motion_frame.speed_mps is not None
        # until the tracker has learned the speedometer's bias, the reading is known only to
        # the spec's bound: a prior, and the rig solves for the speed within it
        # (velocity = "tracker" only: a receiver told to take the speedometer takes it; and
        # on an exact map only: a survey's errors bias the speed read from the rolling
        # shutter -- surveyed_3cm.toml, NEES 3.13 -> 3.66 and Kalman p95 7.8 -> 10.4 cm with it)
        bridging = (SPEED_PRIOR_UNTIL_TRACKED and c.velocity == "tracker" and not tracker_speed_ok
                    and c.rig.map_std_m == 0)
        speed_prior = consider if bridging else 0.0

        tic = time.perf_counter()
        fixes = solve_all(c.solvers, frame, self.rig, self.lamps, self._options(consider, speed_known, speed_prior),
                          motion_frame, timing)
        timing["solve"] = (time.perf_counter() - tic) * 1e3

        tracked = fixes.get(TRACKED_SOLVER)
        tracked = tracked if isinstance(tracked, Fix) else None
        if tracked is not None:
            self._last_fix = tracked
        pos_sd = None if tracked is None or tracked.covariance is None else float(np.sqrt(np.trace(tracked.covariance[:2, :2])))
        self._recent.append(_Recent(float(t_s), raw_speed if raw_speed is not None and math.isfinite(raw_speed) else None,
                                    None if pos_sd is None else np.asarray(tracked.position_m, float), pos_sd))
        track = None
        if self.tracker is not None:
            tic = time.perf_counter()
            track = self.tracker.step(t_s, tracked, speed_mps, yaw_rate_rps)
            timing["track"] = (time.perf_counter() - tic) * 1e3
        return ReceiverOutput(frame, fixes, tracked, track, timing, notes)


def solve_all(
    names: tuple[str, ...],
    frame: ObservationFrame,
    rig: Rig,
    lamps: LampMap,
    options: dict | None = None,
    motion_frame: ObservationFrame | None = None,
    timing_ms: dict | None = None,
) -> dict[str, Fix | SolveFailure]:
    """Every solver on one frame, in the configured order (a dict keyed like ``names``).

    options : solver name -> options (default: each solver's own)
    motion_frame : the frame the rig and PoseLib families solve (e.g. the tracker's speed
        in place of the speedometer's); default ``frame``
    timing_ms : if given, each solver's wall time [ms] goes in as ``"solve_NAME"``

    The rig family runs first, so that a solver that needs a heading (the fused DLT's
    Delta-C is in world coordinates; the DLTs and PoseLib apply the speed along it) and
    has no prior takes this frame's rig heading."""
    options = options or {}
    motion_frame = motion_frame or frame
    fixes: dict[str, Fix | SolveFailure] = {}
    specs = [solvers_mod.spec(n) for n in names]
    for s in sorted(specs, key=lambda s: s.family != "rig"):
        fr = motion_frame if s.family in ("rig", "poselib") else frame
        if "heading" in s.needs and fr.heading_rad is None:
            rig_fix = next((fixes[n] for n in fixes if isinstance(fixes[n], Fix)
                            and solvers_mod.spec(n).family == "rig"), None)
            if rig_fix is not None:
                fr = dataclasses.replace(fr, heading_rad=rig_fix.heading_rad)
        tic = time.perf_counter()
        fixes[s.name] = solvers_mod.solve(s.name, fr, rig, lamps, options.get(s.name))
        if timing_ms is not None:
            timing_ms[f"solve_{s.name}"] = (time.perf_counter() - tic) * 1e3
    return {n: fixes[n] for n in names}

