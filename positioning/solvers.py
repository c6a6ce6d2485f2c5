"""The solver registry: one name per method, one call shape, typed options.

Every solver is ``spec.run(frame, rig, lamps, options, name) -> Fix | SolveFailure``
with ``options`` an instance of the spec's frozen options dataclass. Call them through
``solve(name, frame, rig, lamps, options=None)`` (None: the spec's defaults), which
also turns a numerical breakdown into a typed ``no_convergence`` failure.

===========================  =======  ==========================================================
name                         family   method
===========================  =======  ==========================================================
``dlt``                      dlt      single camera (the rig's first), Eq. (3)-(5), uncompensated
``paper_dlt``                dlt      the paper's two-camera fusion with rolling-shutter
                                      compensation, Eq. (10), (13)-(16), (18)
``paper_dlt_uncompensated``  dlt      the same without compensation
``rig``                      rig      known intrinsics and mounting, 6-DoF, rolling-shutter aware
``rig_uncompensated``        rig      the rig solver with every row treated as seen at t_s
``poselib``                  poselib  PoseLib's generalized absolute pose on Lemma 1-shifted
                                      lamps (optional: the ``compare`` extra)
===========================  =======  ==========================================================

What a solver needs (``SolverSpec.needs``) from the frame: ``speed`` (a speedometer
reading or a velocity, for compensation), ``heading`` (a heading prior: the fused
DLT's Delta-C is in world coordinates, and the speed of the DLTs and PoseLib is
applied along it), ``yaw_rate`` (a gyro reading, used when given). The receiver
(``positioning.receiver.solve_all``) runs the ``rig`` family first, so a solver that
needs a heading and has no prior gets this frame's rig heading.

Add a solver
------------
1. Write ``positioning/NAME.py`` with a frozen options dataclass (validate in
   ``__post_init__``, messages starting with the field name) and
   ``solve_NAME(frame, rig, lamps, options, name) -> Fix | SolveFailure``: take the
   motion during readout from ``positioning.compensation``, return a ``SolveFailure``
   with a kind from ``records.FAILURE_KINDS`` whenever it cannot solve (never a garbage
   position), fill ``Fix.lamps_used`` and ``n_observations``. End the solve with
   ``positioning.reprojection.finish`` (the pose's reprojection through the rig, the
   ``max_rms_px`` gate and the ``Fix``), or its parts ``gate`` and ``pose_fix``.
2. Register it below with ``_register(SolverSpec(...))``: name, family, one-line
   summary, default options, needs, and ``requires`` if it has an optional import.
3. It is now selectable in scenarios (``[positioning] solvers``), ``drive-sim solve
   --solvers``, ``drive-sim compare --solvers`` and listed by ``drive-sim solvers``.
   Add a round-trip test on projected points (``drive_sim.studies.synthetic.observe``) with an
   error band bounded on both sides.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from positioning import dlt, poselib_solver, rig
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Fix, ObservationFrame, SolveFailure

NEEDS = ("speed", "heading", "yaw_rate")
FAMILIES = ("dlt", "rig", "poselib")
DEFAULT_SOLVERS = ("paper_dlt", "rig")  # what a drive and ``drive-sim solve`` run by default


@dataclass(frozen=True)
class SolverSpec:
    """One registered solver.

    name : the registry name (what results carry and scenarios select)
    family : "dlt" | "rig" | "poselib": the options type, and the order solvers run in
    summary : one line for ``drive-sim solvers``
    options : the default options (a frozen dataclass instance)
    run : (frame, rig, lamps, options, name) -> Fix | SolveFailure
    needs : subset of NEEDS the frame must (or, for yaw_rate, may) provide
    unavailable : None, or a callable giving why the solver cannot run here (an
        optional dependency missing), one line
    """

    name: str
    family: str
    summary: str
    options: Any
    run: Callable[..., "Fix | SolveFailure"] = dataclasses.field(repr=False)
    needs: frozenset = frozenset()
    unavailable: Callable[[], "str | None"] | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"family: must be one of {FAMILIES}, got {self.family!r}")
        unknown = set(self.needs) - set(NEEDS)
        if unknown:
            raise ValueError(f"needs: unknown {sorted(unknown)} (have {NEEDS})")
        if not (dataclasses.is_dataclass(self.options) and self.options.__dataclass_params__.frozen):
            raise ValueError(f"options of {self.name!r} must be a frozen dataclass instance")

    @property
    def options_type(self) -> type:
        return type(self.options)

    @property
    def compensated(self) -> bool:
        return bool(getattr(self.options, "compensation", False))

    def unavailable_reason(self) -> str | None:
        """None if the solver can run here, else why not (one line)."""
        return self.unavailable() if self.unavailable is not None else None


REGISTRY: dict[str, SolverSpec] = {}


def _register(spec: SolverSpec) -> None:
    if spec.name in REGISTRY:
        raise ValueError(f"solver {spec.name!r} is registered twice")
    REGISTRY[spec.name] = spec


_register(SolverSpec("dlt", "dlt", "single-camera DLT, Eq. (3)-(5), uncompensated",
                     dlt.DltOptions(compensation=False), dlt.solve_dlt))
_register(SolverSpec("paper_dlt", "dlt", "the paper's fused two-camera DLT with compensation, Eq. (10), (13)-(18)",
                     dlt.DltOptions(), dlt.solve_paper_dlt, frozenset({"speed", "heading"})))
_register(SolverSpec("paper_dlt_uncompensated", "dlt", "the paper's fused two-camera DLT without compensation",
                     dlt.DltOptions(compensation=False), dlt.solve_paper_dlt, frozenset({"heading"})))
_register(SolverSpec("rig", "rig", "known intrinsics and mounting, 6-DoF, rolling-shutter aware, RANSAC",
                     rig.RigOptions(), rig.solve_rig, frozenset({"speed", "yaw_rate"})))
_register(SolverSpec("rig_uncompensated", "rig", "the rig solver with every row seen at t_s",
                     rig.RigOptions(compensation=False), rig.solve_rig))
_register(SolverSpec("poselib", "poselib", "PoseLib generalized absolute pose (gp3p LO-RANSAC) on Lemma 1-shifted lamps",
                     poselib_solver.PoseLibOptions(), poselib_solver.solve_poselib,
                     frozenset({"speed", "heading", "yaw_rate"}), poselib_solver.unavailable_reason))

NAMES = tuple(REGISTRY)


def spec(name: str) -> SolverSpec:
    """The registered solver ``name``; ValueError (one line) for an unknown name."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown solver {name!r} (have {', '.join(NAMES)})") from None


def check_names(names, require_available: bool = True) -> tuple[str, ...]:
    """Validated solver names: known, no duplicates, and (``require_available``) runnable
    here; ValueError (one line) otherwise."""
    names = tuple(names)
    if not names:
        raise ValueError("no solver given")
    for n in names:
        s = spec(n)
        if require_available and s.unavailable_reason():
            raise ValueError(f"solver {n!r}: {s.unavailable_reason()}")
    if len(set(names)) != len(names):
        raise ValueError(f"solvers listed twice: {sorted({n for n in names if names.count(n) > 1})}")
    return names


def options_for(name: str, **changes):
    """The default options of ``name`` with ``changes`` applied (fields of its options type)."""
    return dataclasses.replace(spec(name).options, **changes)


def solve(name: str, frame: ObservationFrame, rig_: Rig, lamps: LampMap, options=None) -> Fix | SolveFailure:
    """Run the solver ``name`` on one frame (``options`` None: its defaults).

    Unknown names and options of the wrong type raise ValueError. A numerical breakdown
    inside a solver (an SVD or a factorisation that does not converge, e.g. on absurd
    inputs) is a ``no_convergence`` failure, never an exception that takes the whole
    drive or file down; so is a non-finite answer."""
    s = spec(name)
    options = s.options if options is None else options
    if not isinstance(options, s.options_type):
        raise ValueError(f"solver {name!r} takes {s.options_type.__name__}, got {type(options).__name__}")
    try:
        with np.errstate(all="ignore"):
            result = s.run(frame, rig_, lamps, options, name)
    except np.linalg.LinAlgError as exc:
        return SolveFailure(name, "no_convergence", f"linear algebra failed: {exc}")
    return finite_or_failure(result)


def finite_or_failure(result: Fix | SolveFailure) -> Fix | SolveFailure:
    """A fix whose numbers are not all finite is not emitted: it becomes a
    ``no_convergence`` failure that says which part was not finite."""
    if not isinstance(result, Fix):
        return result
    parts = {"position": result.position_m, "rotation": result.rotation, "heading": [result.heading_rad],
             "reprojection RMS": [result.reprojection_rms_px], "covariance": result.covariance,
             "velocity": result.velocity_mps, "speed sensitivity": result.speed_sensitivity}
    bad = [k for k, a in parts.items() if a is not None and not np.all(np.isfinite(np.asarray(a, dtype=float)))]
    if bad:
        return SolveFailure(result.solver, "no_convergence", f"the solution is not finite ({', '.join(bad)})")
    return result
