"""The solver registry: one name per method, one call shape.

Every solver is ``f(frame, rig, lamps, **options) -> Fix | SolveFailure``:

- ``dlt``                     single camera (the rig's first), Eq. (3)-(5)
- ``paper_dlt``               the paper's two-camera fusion with rolling-shutter
                              compensation, Eq. (10), (13)-(16), (18)
- ``paper_dlt_uncompensated`` the same without compensation
- ``rig``                     known intrinsics and mounting, 6-DoF, rolling-shutter aware
- ``rig_uncompensated``       the rig solver with every row treated as seen at t_s
"""

from __future__ import annotations

from functools import partial
from typing import Callable

import numpy as np

from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import Fix, ObservationFrame, SolveFailure

Solver = Callable[..., "Fix | SolveFailure"]


def _registry() -> dict[str, Solver]:
    from positioning import dlt, rig

    return {
        "dlt": dlt.solve_dlt,
        "paper_dlt": partial(dlt.solve_paper_dlt, compensation=True),
        "paper_dlt_uncompensated": partial(dlt.solve_paper_dlt, compensation=False),
        "rig": partial(rig.solve_rig, compensation=True),
        "rig_uncompensated": partial(rig.solve_rig, compensation=False),
    }


NAMES = ("dlt", "paper_dlt", "paper_dlt_uncompensated", "rig", "rig_uncompensated")


def solve(name: str, frame: ObservationFrame, rig: Rig, lamps: LampMap, **options) -> Fix | SolveFailure:
    """Run the solver ``name`` on one frame; unknown names raise ValueError.

    A numerical breakdown inside a solver (an SVD or a factorisation that does not
    converge, e.g. on absurd inputs) is a ``no_convergence`` failure, never an exception
    that takes the whole drive or file down."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown solver {name!r} (have {', '.join(NAMES)})")
    try:
        with np.errstate(all="ignore"):
            result = registry[name](frame, rig, lamps, **options)
    except np.linalg.LinAlgError as exc:
        return SolveFailure(name, "no_convergence", f"linear algebra failed: {exc}")
    if isinstance(result, Fix) and not (np.all(np.isfinite(result.position_m)) and np.isfinite(result.reprojection_rms_px)):
        return SolveFailure(name, "no_convergence", "the solution is not finite")
    return result
