"""Scoring a receiver against truth: each solver's and the tracker's errors over a
drive, frame by frame into arrays, then the metrics' summary (``Scores.summary``: a
``ScoreSummary`` of ``SolverScore`` and ``ErrorStats`` records). The drive loop scores a
simulated drive with it, and ``drive-sim replay`` a logged one that has a truth file: one
scorer, so both give the same figures for the same answers. ``to_json()`` is what the
metrics file holds (strict JSON: None where there is no figure).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from positioning.records import Fix
from positioning.tracking import nees

STAGES = ("render", "detect", "identify", "solve", "track", "record", "step")  # "identify": decoding, blob tracking, association
POSITION_DOF = 3  # the NEES and the NIS are of the 3D position: a consistent filter's means are near 3


@dataclass(frozen=True)
class ErrorStats:
    """The errors of a set of fixes against truth [m]: mean, 95th percentile and max of
    the 3D error, mean |x|, |y|, |z| (world axes); all None without a fix."""

    mean: float | None = None
    p95: float | None = None
    max: float | None = None
    mean_abs_x: float | None = None
    mean_abs_y: float | None = None
    mean_abs_z: float | None = None

    @classmethod
    def of(cls, errors) -> ErrorStats:
        """The statistics of ``errors``, shape (N, 3): fix - truth [m]."""
        e = np.asarray(errors, dtype=float).reshape(-1, 3)
        if len(e) == 0:
            return cls()
        n = np.linalg.norm(e, axis=1)
        return cls(float(n.mean()), float(np.percentile(n, 95)), float(n.max()), float(np.abs(e[:, 0]).mean()),
                   float(np.abs(e[:, 1]).mean()), float(np.abs(e[:, 2]).mean()))


@dataclass(frozen=True)
class SolverScore:
    """One solver's figures over a drive (or the tracker's: "kalman").

    fix_rate : frames with a fix / frames it ran on [-] (0 when it never ran)
    fixes : frames with a fix
    error_m : the fixes' errors against truth [m]
    failures : failure kind (``positioning.records.FAILURE_KINDS``; the tracker's
        "not_initialised") -> frames
    """

    fix_rate: float
    fixes: int
    error_m: ErrorStats
    failures: dict[str, int]


# The tracker's events, counted per frame from its state's ``reason`` (metrics "tracking")
TRACK_EVENTS = {
    "reinitialised": lambda reason: reason.startswith("reinitialised"),
    "fixes_gated": lambda reason: reason.startswith("gated"),
    "fixes_taken_at_manoeuvre_level": lambda reason: "at the manoeuvre level" in reason,
}


@dataclass(frozen=True)
class TrackingScore:
    """The tracker's figures over a drive.

    error_m : its position errors against truth at the stamps [m] (``SolverScore`` "kalman"'s)
    nees_mean : mean NEES of its position against truth (``POSITION_DOF`` dof; None: no track)
    nis_mean : mean NIS of the fixes it was given, gated ones too (``POSITION_DOF`` dof; None: no fix)
    events : what the filter did with its fixes (``TRACK_EVENTS``): re-initialised (after
        fixes gated in a row), fixes gated, fixes gated at the cruise level and taken at
        the manoeuvre level (``positioning.tracking.Tracker.step``)
    """

    error_m: ErrorStats
    nees_mean: float | None
    nis_mean: float | None
    events: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"error_m": asdict(self.error_m), "nees_mean": self.nees_mean, "nees_dof": POSITION_DOF,
                "nis_mean": self.nis_mean, "nis_dof": POSITION_DOF, **self.events}


@dataclass(frozen=True)
class ScoreSummary:
    """What ``Scores`` makes of a drive.

    frames : frames the receiver ran on
    solvers : name -> its figures, the configured solvers' in order, then "kalman" with a tracker
    timing_ms : stage (``STAGES``) -> its median time per frame [ms] (None: not run)
    tracking : the tracker's figures (None: no tracker)
    """

    frames: int
    solvers: dict[str, SolverScore]
    timing_ms: dict[str, float | None]
    tracking: TrackingScore | None = None

    def to_json(self) -> dict:
        """The metrics' "frames", "solvers", "timing_ms" and (with a tracker) "tracking"."""
        out = {"frames": self.frames, "solvers": {name: asdict(s) for name, s in self.solvers.items()},
               "timing_ms": dict(self.timing_ms)}
        if self.tracking is not None:
            out["tracking"] = self.tracking.to_json()
        return out


class Scores:
    """Per-solver error and fix bookkeeping for the metrics, in arrays allocated once per
    drive (one row per frame, NaN where nothing was recorded): a long drive keeps a few
    dozen bytes per frame, not a Python object per value."""

    def __init__(self, n_frames: int):
        self.n = int(n_frames)
        self.errors: dict[str, np.ndarray] = {}  # name -> (n, 3) fix - truth [m], NaN rows: no fix
        self.fixes: dict[str, int] = {}  # name -> frames with a fix (scored or not)
        self.attempts: dict[str, int] = {}
        self.failures: dict[str, dict[str, int]] = {}
        self.rejected: dict[str, int] = {}  # outlier observations each solver rejected
        self.nees = np.full(self.n, np.nan)
        self.nis = np.full(self.n, np.nan)  # the fix's NIS (3 dof), gated fixes too; NaN: no fix
        self.track_events = dict.fromkeys(TRACK_EVENTS, 0)
        self.faulty = np.zeros(self.n, dtype=bool)  # frames with a transient fault active
        self.timing: dict[str, np.ndarray] = {s: np.full(self.n, np.nan, dtype=np.float32) for s in STAGES}

    def add(self, name: str, k: int, error: np.ndarray | None, failure_kind: str | None = None) -> None:
        """Frame ``k`` of ``name``: a fix with its error (3,) [m] (NaN: nothing to score
        it against), or no fix (``error`` None) with the failure's kind."""
        self.attempts[name] = self.attempts.get(name, 0) + 1
        rows = self.errors.get(name)
        if rows is None:
            rows = self.errors[name] = np.full((self.n, 3), np.nan)
        if error is not None:
            rows[k] = error
            self.fixes[name] = self.fixes.get(name, 0) + 1
        elif failure_kind is not None:
            kinds = self.failures.setdefault(name, {})
            kinds[failure_kind] = kinds.get(failure_kind, 0) + 1

    def errors_of(self, name: str, frames: np.ndarray | None = None) -> np.ndarray:
        """The (m, 3) errors [m] of ``name``'s fixes (on ``frames``, a boolean mask, if given)."""
        rows = self.errors.get(name, np.zeros((0, 3)))
        ok = np.isfinite(rows[:, 0])
        return rows[ok if frames is None else ok & frames[: len(rows)]]

    def score(self, k: int, out, truth_m: np.ndarray | None, stamp_truth_m: np.ndarray | None = None
              ) -> tuple[dict, float | None]:
        """Score frame ``k``'s answer (``positioning.receiver.ReceiverOutput``): each fix
        against ``truth_m`` (the vehicle at the frame's true instant [m]), the track
        against ``stamp_truth_m`` (at the stamp the receiver was given [m]; default
        ``truth_m``). Returns the errors (name -> fix - truth (3,) [m]) and the track's
        NEES (None: no track yet). Without truth (None) only the fixes are counted."""
        if truth_m is None:
            truth_m = stamp_truth_m = np.full(3, np.nan)
        stamp_truth_m = truth_m if stamp_truth_m is None else stamp_truth_m
        errors, nees_k = {}, None
        for name, result in out.fixes.items():
            if isinstance(result, Fix):
                errors[name] = np.asarray(result.position_m) - truth_m
                self.add(name, k, errors[name])
                self.rejected[name] = self.rejected.get(name, 0) + result.n_rejected
            else:
                self.add(name, k, None, result.kind)
        track = out.track
        if track is not None:
            if track.initialised:
                errors["kalman"] = np.asarray(track.position_m) - stamp_truth_m
                self.add("kalman", k, errors["kalman"])
                nees_k = self.nees[k] = float(nees(track, stamp_truth_m))
                nees_k = nees_k if np.isfinite(nees_k) else None
                if track.nis is not None:
                    self.nis[k] = float(track.nis)
                for event, said in TRACK_EVENTS.items():
                    self.track_events[event] += said(track.reason)
            else:
                self.add("kalman", k, None, "not_initialised")
        return errors, nees_k

    def summary(self, solvers, tracking: bool) -> ScoreSummary:
        """The figures of ``solvers`` (names) and, with ``tracking``, of the tracker."""
        names = list(solvers) + (["kalman"] if tracking else [])
        scores = {}
        for name in names:
            n, fixes = self.attempts.get(name, 0), self.fixes.get(name, 0)
            scores[name] = SolverScore((fixes / n) if n else 0.0, fixes, ErrorStats.of(self.errors_of(name)),
                                       self.failures.get(name, {}))
        timing = {s: (float(np.nanmedian(v)) if np.isfinite(v).any() else None) for s, v in self.timing.items()}
        track = None
        if tracking:
            track = TrackingScore(scores["kalman"].error_m,
                                  float(np.nanmean(self.nees)) if np.isfinite(self.nees).any() else None,
                                  float(np.nanmean(self.nis)) if np.isfinite(self.nis).any() else None,
                                  dict(self.track_events))
        return ScoreSummary(int(max(self.attempts.values(), default=0)), scores, timing, track)
