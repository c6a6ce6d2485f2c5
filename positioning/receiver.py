"""The receiver's frame-by-frame loop: labelled detections and sensor readings in,
fixes from every configured solver and the tracked state out.

What it composes (each piece is its own module):
- priors from the tracker's prediction: heading (the paper DLT's Delta-C is in world
  coordinates, so it needs one), position (the rig solver's initial guess) and
  velocity (rolling-shutter compensation with ``velocity = "tracker"``);
- the solvers (``positioning.solvers``), the rig family first, so that before the
  tracker starts the paper DLT can take its heading from this frame's rig fix;
- the tracker (``positioning.tracking``), fed with the rig fix, the speedometer and
  the gyro.

The speed uncertainty behind the rolling-shutter compensation is added to each rig
fix's covariance (a "consider" term): the speedometer's spec bound, or the tracker's own
speed std. Without it a 10 % speedometer error shifts fixes by centimetres that their
pixel-only covariance does not admit, and the tracker gates good fixes.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from positioning import solvers as solvers_mod
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Detection, Fix, ObservationFrame, SolveFailure
from positioning.tracking import IV, Tracker, TrackerParams, TrackState

RIG_FAMILY = ("rig", "rig_uncompensated")
TRACKED_SOLVER = "rig"  # whose fixes feed the tracker
VELOCITY_SOURCES = ("speedometer", "tracker", "estimated")


@dataclass(frozen=True)
class ReceiverConfig:
    """What the car runs and what it knows of its sensors.

    solvers : names from ``positioning.solvers.NAMES``
    compensation : False turns the rolling-shutter compensation off in every solver
    velocity : compensation velocity of the rig solver: "speedometer", "tracker" (the
        tracker's bias-corrected speed along the solved heading; the speedometer until
        the tracker starts) or "estimated" (solved with the pose)
    speedometer_error_fraction : the speedometer's spec bound (paper: 10 %) [-]
    max_reprojection_rms_px : rig fixes with a larger RMS are rejected [px]
    dlt_max_reprojection_rms_px : DLT-family fixes with a larger RMS are rejected [px];
        None = no gate (the paper reports every solve)
    tracker : tracker tuning, or None for no tracking; it is fed by the ``rig`` solver
        (never by ``rig_uncompensated``, whose fixes are tens of cm off at speed while
        their covariance does not say so)
    """

    solvers: tuple[str, ...] = ("paper_dlt", "rig")
    compensation: bool = True
    velocity: str = "speedometer"
    speedometer_error_fraction: float = 0.10
    max_reprojection_rms_px: float = 2.0
    dlt_max_reprojection_rms_px: float | None = 10.0
    tracker: TrackerParams | None = field(default_factory=TrackerParams)

    def __post_init__(self) -> None:
        unknown = [s for s in self.solvers if s not in solvers_mod.NAMES]
        if unknown:
            raise ValueError(f"unknown solvers {unknown} (have {', '.join(solvers_mod.NAMES)})")
        if self.velocity not in VELOCITY_SOURCES:
            raise ValueError(f"velocity must be one of {VELOCITY_SOURCES}, got {self.velocity!r}")
        if self.velocity == "tracker" and self.tracker is None:
            raise ValueError("velocity = 'tracker' needs a tracker")
        if self.tracker is not None and TRACKED_SOLVER not in self.solvers:
            raise ValueError(f"the tracker is fed by {TRACKED_SOLVER!r}: add it to the solvers or drop the tracker")


@dataclass(eq=False)
class ReceiverOutput:
    """One frame's answer: the frame with the priors from before this frame's solves
    (what an OBS.json export holds), each solver's fix or failure, the fix that fed the
    tracker (None if it failed), the tracked state (None without a tracker), timings [ms]."""

    frame: ObservationFrame
    fixes: dict[str, Fix | SolveFailure]
    tracked_fix: Fix | None
    track: TrackState | None
    timing_ms: dict[str, float]


class Receiver:
    """The car's positioning loop over frames (times must not decrease)."""

    def __init__(self, rig: Rig, lamps: LampMap, config: ReceiverConfig = ReceiverConfig()):
        self.rig, self.lamps, self.config = rig, lamps, config
        self.tracker = Tracker(config.tracker) if config.tracker is not None else None
        self._last_fix: Fix | None = None

    def __repr__(self) -> str:
        return f"Receiver(cameras={self.rig.names}, lamps={len(self.lamps)}, {self.config})"

    def _rig_inputs(self, frame: ObservationFrame, pred: TrackState | None) -> tuple[ObservationFrame, dict]:
        """The rig solver's frame and options: its speed source and the relative speed
        error to consider in the fix covariance (``pred``: the initialised tracker's
        prediction, or None)."""
        c = self.config
        velocity, consider = c.velocity, c.speedometer_error_fraction
        if velocity == "tracker":
            velocity = "speedometer"
            if pred is not None:
                frame = dataclasses.replace(frame, speed_mps=float(pred.speed_mps))
                consider = float(np.sqrt(pred.covariance[IV, IV])) / max(float(pred.speed_mps), 1e-3)
        options = {
            "velocity": velocity,
            "max_rms_px": c.max_reprojection_rms_px,
            "speed_consider_fraction": consider if velocity == "speedometer" else 0.0,
        }
        if self._last_fix is not None and pred is None:  # no tracker: start from the last fix
            options["initial"] = self._last_fix
        return frame, options

    def process(
        self,
        t_s: float,
        detections: tuple[Detection, ...],
        speed_mps: float | None = None,
        yaw_rate_rps: float | None = None,
    ) -> ReceiverOutput:
        """Position one frame.

        t_s : the frame's time: a detection at row v was seen at t_s + v * row_time [s]
        detections : lamp images with their lamp IDs
        speed_mps : speedometer reading [m/s]; yaw_rate_rps : gyro reading [rad/s]
        """
        c = self.config
        timing: dict[str, float] = {}
        pred = self.tracker.predict_state(t_s) if self.tracker is not None else None
        if pred is not None and not pred.initialised:
            pred = None
        heading = pred.heading_rad if pred is not None else (self._last_fix.heading_rad if self._last_fix else None)
        frame = ObservationFrame(
            t_s=float(t_s),
            detections=tuple(detections),
            speed_mps=speed_mps,
            heading_rad=None if heading is None else float(heading),
            yaw_rate_rps=yaw_rate_rps,
            position_prior_m=None if pred is None else tuple(float(x) for x in pred.position_m),
            velocity_mps=None if pred is None or c.velocity != "tracker" else tuple(float(x) for x in pred.velocity_mps),
        )
        rig_frame, rig_options = self._rig_inputs(frame, pred)
        extra = {} if c.compensation else {"compensation": False}

        tic = time.perf_counter()
        fixes = solve_all(c.solvers, frame, self.rig, self.lamps, rig_frame=rig_frame,
                          rig_options={**rig_options, **extra},
                          dlt_options={"max_rms_px": c.dlt_max_reprojection_rms_px, **extra})
        timing["solve"] = (time.perf_counter() - tic) * 1e3

        tracked = fixes.get(TRACKED_SOLVER)
        tracked = tracked if isinstance(tracked, Fix) else None
        if tracked is not None:
            self._last_fix = tracked
        track = None
        if self.tracker is not None:
            tic = time.perf_counter()
            track = self.tracker.step(t_s, tracked, speed_mps, yaw_rate_rps)
            timing["track"] = (time.perf_counter() - tic) * 1e3
        return ReceiverOutput(frame, fixes, tracked, track, timing)


def solve_all(
    solvers: tuple[str, ...],
    frame: ObservationFrame,
    rig: Rig,
    lamps: LampMap,
    rig_frame: ObservationFrame | None = None,
    rig_options: dict | None = None,
    dlt_options: dict | None = None,
) -> dict[str, Fix | SolveFailure]:
    """Every solver on one frame, in the configured order (a dict keyed like ``solvers``).

    The rig family runs first (on ``rig_frame`` if given: e.g. the tracker's speed in
    place of the speedometer's), so that a DLT without a heading prior can take this
    frame's rig heading (the fused DLT's Delta-C is in world coordinates)."""
    fixes: dict[str, Fix | SolveFailure] = {}
    dlt_frame = frame
    for name in sorted(solvers, key=lambda n: n not in RIG_FAMILY):
        if name in RIG_FAMILY:
            fixes[name] = solvers_mod.solve(name, rig_frame or frame, rig, lamps, **(rig_options or {}))
            continue
        rig_fix = next((fixes[n] for n in RIG_FAMILY if isinstance(fixes.get(n), Fix)), None)
        if dlt_frame.heading_rad is None and rig_fix is not None:
            dlt_frame = dataclasses.replace(dlt_frame, heading_rad=rig_fix.heading_rad)
        fixes[name] = solvers_mod.solve(name, dlt_frame, rig, lamps, **(dlt_options or {}))
    return {n: fixes[n] for n in solvers}
