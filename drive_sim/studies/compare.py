"""``drive-sim compare``: registered solvers side by side on the same observations.

Projected lamp centres (``drive_sim.studies.synthetic.observe``) on Table 1 geometry with the
default rig, 100 km/h, 0.3 px centroid noise and a speedometer reading 10 % high, in
three cases: clean IDs, 20 % wrong IDs, and a yaw rate of 0.2 rad/s (a lane change);
and a fourth with an exact speedometer (what a tracker's bias-corrected speed gives).
Every solver runs through the registry (``positioning.solvers.solve``) with its default
options on the same frame (speedometer, gyro, the heading prior of ``observe``); the
default pair is the rig solver and PoseLib (``positioning.poselib_solver``: Lemma
1-shifted lamps, no rotation model of its own). A solver that cannot run here (PoseLib
without the ``compare`` extra) is left out with a note.

Frame k starts a fresh drive at (0, k * 2.78 m, 0), heading 0 (so the turn case has
the same lamp geometry at every frame, only the motion during readout differs).
"""

from __future__ import annotations

import time

import numpy as np

from drive_sim.world.scenario import Scenario
from drive_sim.studies.synthetic import observe
from drive_sim.world.trajectory import ConstantTurn
from positioning import solvers as registry

SPEED_MPS = 100 / 3.6
FRAME_SPACING_M = SPEED_MPS * 0.1  # 10 Hz along the road
CASES = {  # name: (wrong_id_fraction, yaw_rate_rps, speedometer scale or None = the run's)
    "clean": (0.0, 0.0, None),
    "wrong_ids_20pct": (0.2, 0.0, None),
    "yaw_rate_0.2": (0.0, 0.2, None),
    "exact_speed": (0.0, 0.0, 1.0),  # what a bias-corrected (tracker) speed gives both
}
DEFAULT_SOLVERS = ("rig", "poselib")


def _stats(errors: list[float], times_s: list[float], failures: int) -> dict:
    e = np.asarray(errors, dtype=float)
    if len(e) == 0:
        return {"p50_m": None, "p95_m": None, "max_m": None, "ms_per_solve": None, "failures": failures}
    return {
        "p50_m": float(np.median(e)),
        "p95_m": float(np.percentile(e, 95)),
        "max_m": float(e.max()),
        "ms_per_solve": float(1e3 * np.median(times_s)),
        "failures": int(failures),
    }


def compare(frames: int = 200, seed: int = 0, speed_scale: float = 1.1, noise_px: float = 0.3,
            solvers: tuple[str, ...] = DEFAULT_SOLVERS) -> dict:
    """Run every solver on the same observations of every case; returns the figures.

    ``result["solvers"]`` are those that ran, ``result["unavailable"]`` the others with why;
    each case holds per-solver stats and, for the first two solvers, the p50 / p95 ratios
    ``ratio_p95`` (first / second)."""
    names = registry.check_names(solvers, require_available=False)
    unavailable = {n: registry.spec(n).unavailable_reason() for n in names if registry.spec(n).unavailable_reason()}
    names = tuple(n for n in names if n not in unavailable)
    sc = Scenario.paper()
    rig, lamps = sc.rig_model(), sc.lamp_map()
    out = {"frames": int(frames), "seed": int(seed), "speed_scale": speed_scale, "noise_px": noise_px,
           "solvers": list(names), "unavailable": unavailable, "cases": {}}
    for case_index, (case_name, (wrong, yaw_rate, scale)) in enumerate(CASES.items()):
        scale = speed_scale if scale is None else scale
        rng = np.random.default_rng([seed, case_index])
        err = {n: [] for n in names}
        times = {n: [] for n in names}
        fails = {n: 0 for n in names}
        for k in range(frames):
            traj = ConstantTurn((0.0, k * FRAME_SPACING_M, 0.0), SPEED_MPS, 0.0, yaw_rate)
            frame, truth = observe(rig, lamps, traj, 0.0, rng, noise_px=noise_px,
                                   speed_scale=scale, wrong_id_fraction=wrong)
            for n in names:
                t = time.perf_counter()
                fix = registry.solve(n, frame, rig, lamps)
                times[n].append(time.perf_counter() - t)
                if fix.ok:
                    err[n].append(float(np.linalg.norm(fix.position_m - truth.position_m)))
                else:
                    fails[n] += 1
        case = {"wrong_id_fraction": wrong, "yaw_rate_rps": yaw_rate, "speed_scale": scale}
        for n in names:
            case[n] = _stats(err[n], times[n], fails[n])
        if len(names) >= 2:
            for q in ("p50", "p95"):
                a, b = case[names[0]][f"{q}_m"], case[names[1]][f"{q}_m"]
                case[f"ratio_{q}"] = (a / b) if a is not None and b else None
        out["cases"][case_name] = case
    return out
