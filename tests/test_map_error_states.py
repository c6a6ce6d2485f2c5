"""Issue 20: a surveyed lamp map's errors are persistent per lamp, and the Kalman stage
keeps them so (``TrackerParams.map_errors``, ``positioning.tracking``).

Synthetic linear-Gaussian drives (no solver, no images: the filter's logic alone, in well
under a second a drive): a ConstantTurn car at 25 m/s, 10 Hz; lamps every 5 m along the
road, each with one survey error e_L ~ N(0, SURVEY_M^2 I) for the whole drive; a lamp is
used by the fixes of the 10 frames before the car passes it, and moves each by A_L e_L,
A_L depending on where the lamp is (as the rig solver's ``Fix.map_sensitivity`` does);
the fix is truth + sum_L A_L e_L + n, n ~ N(0, PIXEL_COV), and its covariance says
PIXEL_COV + SURVEY_M^2 sum_L A_L A_L' (the solver's consider term). The drive loop's
rendered and projected drives: tests/test_reliability_filter.py, docs/reliability.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim.world.trajectory import ConstantTurn
from positioning import geometry
from positioning.records import Fix
from positioning.tracking import DIM_X, LAMP_KEEP_S, Tracker, TrackerParams, nees

DT_S, N_FRAMES, RUNS = 0.1, 80, 20
TRAJ = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=25.0, yaw_rate_rps=0.0)
SURVEY_M = 0.03
PIXEL_COV = np.diag([0.01**2, 0.01**2, 0.02**2, 1e-6, 1e-6, 0.001**2])  # [m^2, rad^2]
LAMP_SPACING_M, AHEAD_M = 5.0, 25.0  # a lamp is used from 25 m ahead until the car passes it
# the filter matched to the drive (straight, constant speed, flat): what is tested is the map's part
PARAMS = TrackerParams(accel_std_mps2=0.01, yaw_accel_std_rps2=0.001, vertical_std_mps=1e-4, lateral_std_mps=1e-3)


def sensitivity(ahead_m: float, n_used: int) -> np.ndarray:
    """A_L (6, 3) of a lamp ``ahead_m`` in front of the car in a fix of ``n_used`` lamps:
    the fix follows its lamps' errors by about 1 / n_used each, the more along the road
    and in height the farther the lamp (a far lamp's error tilts the solution more)."""
    A = np.zeros((6, 3))
    A[:3] = (np.eye(3) + ahead_m / AHEAD_M * np.array([[0.5, 0.0, 0.0], [0.0, 1.5, 0.8], [0.0, 0.6, 1.0]])) / n_used
    A[5] = [0.02 * ahead_m / AHEAD_M, 0.0, 0.0]  # heading [rad/m]
    return A


def drive(seed: int, mode: str, survey_m: float = SURVEY_M):
    """(truth position, fix, TrackState) per frame; map_errors = ``mode``."""
    rng = np.random.default_rng(seed)
    n_lamps = int((TRAJ.speed_mps * DT_S * N_FRAMES + AHEAD_M) / LAMP_SPACING_M) + 2
    errors = rng.normal(0.0, SURVEY_M, (n_lamps, 3)) if survey_m > 0 else np.zeros((n_lamps, 3))
    L = np.linalg.cholesky(PIXEL_COV)
    tracker = Tracker(dataclass_replace(PARAMS, map_errors=mode))
    out = []
    for k in range(N_FRAMES):
        t = k * DT_S
        truth = TRAJ.state(t)
        y = truth.position_m[1]
        used = [i for i in range(n_lamps) if 0.0 < i * LAMP_SPACING_M - y <= AHEAD_M]
        sens = {i: sensitivity(i * LAMP_SPACING_M - y, len(used)) for i in used}
        shift = sum(A @ errors[i] for i, A in sens.items()) if survey_m > 0 else np.zeros(6)
        noise = L @ rng.standard_normal(6) + shift
        cov = PIXEL_COV + survey_m**2 * sum(A @ A.T for A in sens.values())
        heading = truth.heading_rad + noise[5]
        fix = Fix("rig", truth.position_m + noise[:3], geometry.rotation_z(heading), heading, 0.3, covariance=cov,
                  lamps_used=tuple(used), map_sensitivity=sens if survey_m > 0 else None, map_consider_std_m=survey_m)
        speed = truth.speed_mps * 1.05 * (1.0 + 0.005 * rng.standard_normal())
        out.append((truth.position_m, fix, tracker.step(t, fix, speed, 0.002 * rng.standard_normal()), tracker))
    return out


def dataclass_replace(params, **changes):
    import dataclasses

    return dataclasses.replace(params, **changes)


def mc(mode: str):
    """Over RUNS drives: the NEES averaged over runs and frames, the position RMS [m]."""
    ne, err = [], []
    for seed in range(RUNS):
        for truth, _, s, _ in drive(seed, mode)[10:]:  # the first second: the filter settling
            ne.append(nees(s, truth))
            err.append(np.linalg.norm(s.position_m - truth))
    return float(np.mean(ne)), float(np.sqrt(np.mean(np.square(err))))


@pytest.fixture(scope="module")
def runs():
    return {mode: mc(mode) for mode in ("lamp_states", "consider", "white")}


def test_the_lamps_errors_as_states_keep_the_filter_consistent(runs):
    """NEES for 3 dof, 3 expected. Bounds: 20 independent runs, each run's mean over its
    frames varies by about +-1 (its frames share their lamps' errors: a few independent
    samples a run), so the mean of 20 runs lies within +-0.6 of 3 (~2.5 sigma)."""
    nees_states, _ = runs["lamp_states"]
    nees_consider, _ = runs["consider"]
    assert 2.4 < nees_states < 3.6, runs
    assert 2.4 < nees_consider < 3.6, runs
    # the solver's consider term left in R as fresh noise each frame: overconfident, the
    # failure the states fix (measured 12.9; each lamp is in ten fixes). Measured: states 2.91,
    # Schmidt 3.18
    nees_white, _ = runs["white"]
    assert 5.0 < nees_white < 20.0, runs


def test_estimating_the_lamps_errors_is_the_more_accurate(runs):
    """The lamp states are estimated (the motion model ties fixes of different lamps
    together, so each lamp's error is seen as the car passes it); a Schmidt filter only
    considers them. Measured RMS: states 2.23 cm, Schmidt 2.81 cm (0.80x), white noise
    2.74 cm; the bounds: better than both, and not 0 (nothing handed truth)."""
    _, rms_states = runs["lamp_states"]
    _, rms_consider = runs["consider"]
    _, rms_white = runs["white"]
    assert 0.001 < rms_states < 0.9 * rms_consider, runs
    assert rms_states < rms_white, runs


def test_lamp_states_enter_with_their_lamps_and_leave_after_they_are_passed():
    run = drive(0, "lamp_states")
    tracker = Tracker(dataclass_replace(PARAMS, map_errors="lamp_states"))
    seen_at: dict[int, float] = {}
    for k, (_, fix, _, _) in enumerate(run):
        t = k * DT_S
        tracker.step(t, fix, 27.5, 0.0)
        for lamp in fix.lamps_used:
            seen_at[lamp] = t
        expected = sorted(lamp for lamp, ts in seen_at.items() if not ts < t - LAMP_KEEP_S)
        assert sorted(tracker.lamps) == expected, k  # in with the first fix that uses it, out LAMP_KEEP_S after the last
        assert len(tracker.ekf.x) == DIM_X + 3 * len(tracker.lamps) == tracker.ekf.P.shape[0]
        assert tracker.ekf.P.shape == (len(tracker.ekf.x),) * 2
        assert np.all(np.linalg.eigvalsh(tracker.ekf.P) > -1e-12)  # still a covariance


def test_an_exact_map_is_the_seven_state_filter_to_the_bit():
    """Fixes without map sensitivity (map_std_m = 0): every model is the 7-state filter,
    the same numbers bit for bit."""
    states = {mode: [s for *_, s, _ in drive(3, mode, survey_m=0.0)] for mode in ("lamp_states", "consider", "white")}
    for a, b in zip(states["lamp_states"], states["white"]):
        assert np.array_equal(a.covariance, b.covariance) and np.array_equal(a.position_m, b.position_m)
    for a, b in zip(states["consider"], states["white"]):
        assert np.array_equal(a.position_m, b.position_m)
    assert all(s.covariance.shape == (DIM_X, DIM_X) for s in states["lamp_states"])
