"""Error bounds as exit codes: a scenario's ``[[check]]`` entries.

Each entry names a number of the metrics JSON by its dotted path and bounds it::

    [[check]]
    metric = "solvers.rig.error_m.p95"   # [m], like the metric
    max = 0.03

A bound may be another metric of the same drive (``max_metric``: the value must not
exceed that one's)::

    [[check]]
    metric = "solvers.kalman.error_m.p95"
    max_metric = "solvers.rig.error_m.p95"   # the filter no worse than its fixes

``drive-sim run SCENARIO --check`` evaluates every bound after the drive, prints one
line per bound and exits 1 if any fails, so a CI job gates on accuracy without Python.
A path is checked against the metrics' own structure (``Drive.metrics()`` of the
scenario before the first frame) before the drive starts: a misspelt metric is bad
input (exit 2), not a check that silently never fails.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from drive_sim.errors import InputError
from positioning.records import FAILURE_KINDS


@dataclass(frozen=True)
class Check:
    metric: str = ""  # dotted path into the metrics JSON, e.g. "solvers.rig.error_m.p95"
    max: float | None = None  # the value must be <= max (the metric's unit)
    min: float | None = None  # the value must be >= min (the metric's unit)
    max_metric: str | None = None  # the value must be <= this other metric's value (dotted path)

    def validate(self, where: str) -> None:
        """Raise ValueError (one line, starting with ``where``); the scenario loader
        turns it into its ScenarioError."""
        if not self.metric or any(not part for part in self.metric.split(".")):
            raise ValueError(f"{where}.metric: must be a dotted path such as 'solvers.rig.error_m.p95', got {self.metric!r}")
        if self.max is None and self.min is None and self.max_metric is None:
            raise ValueError(f"{where}: give max, min, max_metric or several")
        if self.max_metric is not None and (not self.max_metric or any(not p for p in self.max_metric.split("."))):
            raise ValueError(f"{where}.max_metric: must be a dotted path such as 'solvers.rig.error_m.p95', "
                             f"got {self.max_metric!r}")
        if self.max is not None and self.min is not None and self.min > self.max:
            raise ValueError(f"{where}: min {self.min} is above max {self.max}")


@dataclass(frozen=True)
class Outcome:
    """One bound of one check, evaluated."""

    metric: str
    bound: str  # "max" or "min"
    limit: float | None  # None: the bounding metric has no value
    value: float | None  # None: the metric has no value (e.g. a solver that never fixed)
    limit_metric: str | None = None  # the metric the limit is the value of (max_metric), or None

    @property
    def passed(self) -> bool:
        if self.value is None or self.limit is None:
            return False
        return self.value <= self.limit if self.bound == "max" else self.value >= self.limit

    def line(self) -> str:
        """``check solvers.rig.error_m.p95 = 0.0133 <= 0.03 (max): pass``"""
        value = "none" if self.value is None else f"{self.value:.4g}"
        op = "<=" if self.bound == "max" else ">="
        limit = "none" if self.limit is None else f"{self.limit:g}" if self.limit_metric is None else f"{self.limit:.4g}"
        bound = self.bound if self.limit_metric is None else f"{self.bound}: {self.limit_metric}"
        return f"check {self.metric} = {value} {op} {limit} ({bound}): {'pass' if self.passed else 'FAIL'}"


def _leaves(tree: dict, prefix: str = "") -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_leaves(value, f"{path}."))
        elif value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)):
            out[path] = value
    return out


def _failure_paths(metrics: dict) -> set[str]:
    """Failure counts exist in the metrics only once they happened; zero until then."""
    return {f"solvers.{name}.failures.{kind}" for name in metrics.get("solvers", {}) for kind in FAILURE_KINDS}


def metric_paths(metrics: dict) -> set[str]:
    """Every path a check may name: the numeric leaves of ``metrics`` (a metrics dict,
    or the skeleton of one from before the first frame) and the failure counts."""
    return set(_leaves(metrics)) | _failure_paths(metrics)


def validate_paths(checks, metrics_skeleton: dict, where: str) -> None:
    """Raise InputError (one line: ``where``, the check, the metric, close matches) for
    the first check whose metric does not exist."""
    known = metric_paths(metrics_skeleton)
    for k, check in enumerate(checks):
        for key, path in (("metric", check.metric), ("max_metric", check.max_metric)):
            if path is not None and path not in known:
                near = difflib.get_close_matches(path, sorted(known), n=3)
                hint = f" (did you mean {', '.join(near)}?)" if near else " (the metric paths are the keys of the metrics JSON a drive writes)"
                raise InputError(f"{where}: check[{k}].{key}: unknown metric {path!r}{hint}")


def value_of(metrics: dict, path: str) -> float | None:
    """The number at ``path`` (a failure count that never happened is 0)."""
    leaves = _leaves(metrics)
    if path in leaves:
        return None if leaves[path] is None else float(leaves[path])
    if path in _failure_paths(metrics):
        return 0.0
    raise KeyError(path)


def evaluate(checks, metrics: dict) -> list[Outcome]:
    """One Outcome per bound, in the order of the checks (max, min, max_metric)."""
    out = []
    for check in checks:
        value = value_of(metrics, check.metric)
        for bound in ("max", "min"):
            limit = getattr(check, bound)
            if limit is not None:
                out.append(Outcome(check.metric, bound, float(limit), value))
        if check.max_metric is not None:
            out.append(Outcome(check.metric, "max", value_of(metrics, check.max_metric), value, check.max_metric))
    return out


def describe(checks) -> str:
    """The bounds in one short line, e.g. ``rig.error_m.p95 <= 0.03, rig.fix_rate >= 0.99``."""
    parts = []
    for check in checks:
        name = check.metric.removeprefix("solvers.")
        if check.max is not None:
            parts.append(f"{name} <= {check.max:g}")
        if check.min is not None:
            parts.append(f"{name} >= {check.min:g}")
        if check.max_metric is not None:
            parts.append(f"{name} <= {check.max_metric.removeprefix('solvers.')}")
    return ", ".join(parts) if parts else "no checks"
