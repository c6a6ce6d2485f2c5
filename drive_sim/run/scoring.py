"""Scoring a receiver against truth: each solver's and the tracker's errors over a
drive, frame by frame into arrays, then the metrics' summary (``Scores``). The drive
loop scores a simulated drive with it, and ``drive-sim replay`` a logged one that has a
truth file: one scorer, so both give the same figures for the same answers.
"""

from __future__ import annotations

import numpy as np

from positioning.records import Fix
from positioning.tracking import nees

STAGES = ("render", "detect", "identify", "solve", "track", "record", "step")  # "identify": decoding, blob tracking, association


def error_stats(errors) -> dict:
    """mean / p95 / max of the 3D error and mean |x|, |y|, |z| [m] (None when no fix:
    the metrics file is strict JSON)."""
    e = np.asarray(errors, dtype=float).reshape(-1, 3)
    if len(e) == 0:
        return dict.fromkeys(("mean", "p95", "max", "mean_abs_x", "mean_abs_y", "mean_abs_z"))
    n = np.linalg.norm(e, axis=1)
    return {
        "mean": float(n.mean()),
        "p95": float(np.percentile(n, 95)),
        "max": float(n.max()),
        "mean_abs_x": float(np.abs(e[:, 0]).mean()),
        "mean_abs_y": float(np.abs(e[:, 1]).mean()),
        "mean_abs_z": float(np.abs(e[:, 2]).mean()),
    }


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
            else:
                self.add("kalman", k, None, "not_initialised")
        return errors, nees_k

    def metrics(self, solvers, tracking: bool) -> dict:
        """The metrics' "frames", "solvers", "timing_ms" and (with a tracker) "tracking"."""
        names = list(solvers) + (["kalman"] if tracking else [])
        out_solvers = {}
        for name in names:
            n, fixes = self.attempts.get(name, 0), self.fixes.get(name, 0)
            errors = self.errors_of(name)
            out_solvers[name] = {
                "fix_rate": (fixes / n) if n else 0.0,
                "fixes": fixes,
                "error_m": error_stats(errors),
                "failures": self.failures.get(name, {}),
            }
        out = {
            "frames": int(max(self.attempts.values(), default=0)),
            "solvers": out_solvers,
            "timing_ms": {s: (float(np.nanmedian(v)) if np.isfinite(v).any() else None)  # None: not run
                          for s, v in self.timing.items()},
        }
        if tracking:
            out["tracking"] = {
                "error_m": out_solvers["kalman"]["error_m"],
                "nees_mean": float(np.nanmean(self.nees)) if np.isfinite(self.nees).any() else None,
                "nees_dof": 3,
                "nis_mean": float(np.nanmean(self.nis)) if np.isfinite(self.nis).any() else None,  # fix innovations
                "nis_dof": 3,
            }
        return out
