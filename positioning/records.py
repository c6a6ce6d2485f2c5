"""Records that cross module boundaries: observations in, fixes or failures out.

An observation is one lamp seen by one camera at one pixel. Its time comes from its
row: a detection at row v was seen at ``t_s + v * row_time_s`` (rolling shutter; v is
the image row, ``Detection.row``, also where the lens distortion moves the pixel).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One lamp image seen by one camera, with the lamp it is believed to be.

    camera : name of the rig camera
    lamp_id : id of the lamp (decoded by VLC, or given by the drive loop's stand-in)
    pixel : (u, v) centroid [px], ideal (pinhole): undistorted where the lens distorts
    row_px : the image row the centroid was read at [px], which gives its time (None:
        ``pixel[1]``, the same without lens distortion; with it, undistortion moves the
        pixel and not the instant the row was exposed)
    noise_px : the std of this centroid's error [px] (the receiver's measured centroid
        noise of its camera at the frame's exposure, ``[positioning] centroid_noise``); the
        rig solver weighs each detection by it (None: the solver's ``pixel_noise_px``)
    """

    camera: str
    lamp_id: int
    pixel: tuple[float, float]
    row_px: float | None = None
    noise_px: float | None = None

    @property
    def row(self) -> float:
        """The row whose exposure time is the detection's [px]."""
        return self.pixel[1] if self.row_px is None else self.row_px


@dataclass(frozen=True)
class CoarsePose:
    """A coarse pose from outside the cameras (a GNSS receiver's fix and course), with
    the accuracy it reports: used only to tell apart lamps that broadcast the same code
    before the cameras have a fix (``positioning.vlc.identify``).

    position_m : (x, y) of the vehicle origin in the world [m]
    heading_rad : heading [rad], 0 = along +Y, CCW
    position_std_m : std of each of x and y [m]; heading_std_rad : std of the heading [rad]
    """

    position_m: tuple[float, float]
    heading_rad: float
    position_std_m: float
    heading_std_rad: float

    def __post_init__(self) -> None:
        values = (*self.position_m, self.heading_rad, self.position_std_m, self.heading_std_rad)
        if len(self.position_m) != 2 or not all(np.isfinite(values)):
            raise ValueError(f"CoarsePose: position_m must be (x, y) and every value finite, got {values}")
        if not (self.position_std_m > 0 and self.heading_std_rad > 0):
            raise ValueError(f"CoarsePose: the stds must be > 0, got {self.position_std_m}, {self.heading_std_rad}")


@dataclass(frozen=True)
class ObservationFrame:
    """Everything the car has for one synchronised frame of the rig.

    t_s : the instant row 0 sees the scene [s]: for blob centroids the middle of row
        0's exposure (the drive loop passes frame start + exposure / 2); a detection
        at row v was seen at t_s + v * row_time_s
    speed_mps : speedometer reading [m/s] (None if the car has none)
    heading_rad : prior heading (tracker or previous fix) [rad], 0 = along +Y, CCW
    yaw_rate_rps : gyro reading [rad/s], same sign as heading
    detections : tuple of Detection
    """

    t_s: float
    detections: tuple[Detection, ...]
    speed_mps: float | None = None
    heading_rad: float | None = None
    yaw_rate_rps: float | None = None
    position_prior_m: tuple[float, float, float] | None = None
    velocity_mps: tuple[float, float, float] | None = None


@dataclass(frozen=True, eq=False)
class Fix:
    """A solver's answer for one frame.

    position_m : vehicle-frame origin in the world at the frame's ``t_s`` [m], (3,)
    rotation : world_from_vehicle rotation at ``t_s``, (3, 3)
    heading_rad : heading of ``rotation`` [rad]
    reprojection_rms_px : RMS of the pixel residuals of the inliers [px]
    covariance : covariance of [position (3) [m], rotation vector (3) [rad]] (6, 6),
        or None where the solver does not estimate one
    velocity_mps : velocity used or estimated in the solve, world frame [m/s], (3,)
    lamps_used : ids of the lamps that the solve kept (inliers)
    n_observations : observations the solve kept (inliers)
    n_rejected : observations of known lamps it rejected as outliers (wrong IDs, a
        wrong map entry, a reflection)
    speed_mps : the forward speed the rolling-shutter compensation was given [m/s]
        (None where the solver solved or did not use one)
    speed_sensitivity : d[position, rotation vector]/d speed_mps (6,) [m/(m/s), rad/(m/s)]:
        how the fix moves with that speed (a tracker that knows the speed better models it)
    speed_consider_std_mps : the speed std already added to ``covariance`` as a "consider"
        term, speed_consider_std^2 g g' with g = speed_sensitivity [m/s] (0: none)
    map_sensitivity : lamp id -> d[position, rotation vector]/d (the lamp's map position)
        (6, 3) [m/m, rad/m], A_L = (J'J)^-1 J_L' J_L,p: how the fix moves with each used
        lamp's survey error (None: the map was taken as exact). A lamp's survey error
        stays for the whole drive, so it moves every fix that uses it the same way; a
        tracker that knows this models it (``positioning.tracking``)
    map_consider_std_m : the survey std per axis already added to ``covariance`` as a
        "consider" term, map_consider_std^2 sum_L A_L A_L' [m] (0: none)
    """

    solver: str
    position_m: np.ndarray
    rotation: np.ndarray = field(repr=False)
    heading_rad: float
    reprojection_rms_px: float
    covariance: np.ndarray | None = field(default=None, repr=False)
    velocity_mps: np.ndarray | None = field(default=None, repr=False)
    yaw_rate_rps: float | None = None
    lamps_used: tuple[int, ...] = ()
    n_observations: int = 0
    n_rejected: int = 0
    speed_mps: float | None = None
    speed_sensitivity: np.ndarray | None = field(default=None, repr=False)
    speed_consider_std_mps: float = 0.0
    map_sensitivity: dict[int, np.ndarray] | None = field(default=None, repr=False)
    map_consider_std_m: float = 0.0

    @property
    def ok(self) -> bool:
        return True

    def to_json(self) -> dict:
        out = {
            "position_m": [float(x) for x in self.position_m],
            "heading_rad": float(self.heading_rad),
            "reprojection_rms_px": float(self.reprojection_rms_px),
            "lamps_used": [int(i) for i in self.lamps_used],
            "n_rejected": int(self.n_rejected),
        }
        if self.velocity_mps is not None:
            out["velocity_mps"] = [float(x) for x in self.velocity_mps]
        if self.yaw_rate_rps is not None:
            out["yaw_rate_rps"] = float(self.yaw_rate_rps)
        if self.covariance is not None:
            out["position_std_m"] = [float(x) for x in np.sqrt(np.diag(self.covariance)[:3])]
        return out


# The kinds of failure a solver may report (``SolveFailure.kind``).
FAILURE_KINDS = (
    "too_few_lamps",  # not enough observations / distinct lamps for the method
    "degenerate",  # geometry does not determine the pose (coplanar/collinear points)
    "no_prior",  # the method needs an input the caller did not give (e.g. heading)
    "no_convergence",  # the iterative solve did not converge
    "high_residual",  # solved, but the reprojection RMS is above the threshold
    "no_consensus",  # RANSAC found no hypothesis with enough inliers
    "unsupported",  # the inputs are outside what the method handles (e.g. rig layout)
)


@dataclass(frozen=True)
class SolveFailure:
    """A solver that cannot solve says why (never a garbage position)."""

    solver: str
    kind: str
    reason: str

    def __post_init__(self) -> None:
        if self.kind not in FAILURE_KINDS:
            raise ValueError(f"unknown failure kind {self.kind!r}")

    @property
    def ok(self) -> bool:
        return False

    def to_json(self) -> dict:
        return {"error": f"{self.kind}: {self.reason}"}

    def __str__(self) -> str:
        return f"{self.solver}: {self.kind}: {self.reason}"
