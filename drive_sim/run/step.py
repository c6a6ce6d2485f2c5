"""What one step of the drive loop produced: the record the loop hands to the
recorder and to the metrics (truth lives here, never in ``positioning``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drive_sim.run.messages import Message
from drive_sim.world.trajectory import VehicleState
from positioning.records import CoarsePose, Detection, Fix, ObservationFrame, SolveFailure
from positioning.tracking import TrackState


@dataclass(eq=False)
class StepResult:
    """One frame of the drive.

    index : frame number (Rerun timeline ``frame``)
    t_s : receiver time of the frame: the middle of row 0's exposure [s]
        (Rerun timeline ``sim_time``); fixes and truth refer to this instant
    truth : truth vehicle state at ``t_s`` (None: a replayed log without truth)
    images : camera name -> uint8 frame (H, W), full resolution
    exposures_s : camera name -> the exposure of its frame [s] ([camera] exposure_schedule)
    blobs : camera name -> detected blobs (positioning.detect.Blob)
    detections : labelled detections handed to the solvers
    blob_ids : ids = "decode": what the receiver made of every blob (positioning.vlc.identify.BlobId)
    blob_truth : ids = "decode": camera name -> the truth lamp of each blob (None: none), for scoring
    observation : the ObservationFrame the receiver's solvers saw (with its priors)
    truth_pixels : camera name -> {lamp_id: (u, v)} rolling-shutter projected centres [px]
    car_light_pixels : camera name -> {light id: (u, v)}: the other cars' lights each camera
        sees ([traffic] lights; ``drive_sim.world.car_lights``), projected the same way [px]
    car_lights_m : (L, 3) those lights' face centres at ``t_s`` [m] (NaN rows: off the road);
        car_light_kinds (L,): 0 tail light, 1 headlight
    fixes : solver name -> Fix or SolveFailure
    track : the Kalman state after this frame (positioning.tracking), or None
    nees : the tracker's position NEES against truth at this frame (None: no track yet)
    speedometer_mps, gyro_rps : what the car's sensors read [m/s], [rad/s] (speed None: no reading)
    gnss : the GNSS fix the identifier was given ([gnss]; positioning.records.CoarsePose), or None
    dropped : the cameras never delivered this frame ([faults]): nothing but truth is set
    errors_m : solver name (and "kalman") -> position error (3,) world [m], fix - truth
    traffic_m : (M, 3) other vehicles' origins (ground under the rear axle) [m] (NaN rows: not on the road)
    traffic_headings_rad : (M,) their headings [rad]
    timing_ms : stage -> wall time [ms]
    messages : what this frame has to say, typed with its level (the text log; drive_sim.run.messages)
    """

    index: int
    t_s: float
    truth: VehicleState | None
    images: dict[str, np.ndarray] = field(default_factory=dict)
    exposures_s: dict[str, float] = field(default_factory=dict)
    blobs: dict[str, list] = field(default_factory=dict)
    detections: tuple[Detection, ...] = ()
    blob_ids: list = field(default_factory=list)
    blob_truth: dict[str, list] = field(default_factory=dict)
    observation: ObservationFrame | None = None
    truth_pixels: dict[str, dict[int, tuple[float, float]]] = field(default_factory=dict)
    car_light_pixels: dict[str, dict[int, tuple[float, float]]] = field(default_factory=dict)
    car_lights_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    car_light_kinds: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    fixes: dict[str, Fix | SolveFailure] = field(default_factory=dict)
    track: TrackState | None = None
    nees: float | None = None
    speedometer_mps: float | None = 0.0
    dropped: bool = False
    gyro_rps: float = 0.0
    gnss: CoarsePose | None = None
    errors_m: dict[str, np.ndarray] = field(default_factory=dict)
    traffic_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    traffic_headings_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    timing_ms: dict[str, float] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
