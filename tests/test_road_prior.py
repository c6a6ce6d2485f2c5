"""The rig solver's road prior (``RigOptions.road_prior_std``) on a freeway's median row.

Projected points (``drive_sim.studies.synthetic.observe``): the Table 1 cameras and rig,
one row of lamps on the centre line (14 m high, 70 m apart: a spacing-to-height ratio of
5, scenarios/freeway.toml's lamps), the car 6 m right of it at 100 km/h, 0.3 px of
centroid noise. The lamps are collinear: without the prior the rotation about their line
is free and the solver refuses the frame as degenerate; with it (5 cm, 0.3 deg, 0.3 deg)
x, y and heading come from the lamps and the fixes' error is what the CRLB with the same
prior says.

Measured (seed 0, 40 frames over one 70 m lamp period, 3-4 lamps in view): RMSE 10.1 cm,
the CRLB (rms over the frames) 17.6 cm, the error the prior's exact mean predicts
(sigma^2 A J'J A below) 11.4 cm: RMSE / CRLB 0.57, RMSE / predicted 0.89.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drive_sim.studies.synthetic import observe
from drive_sim.world.trajectory import ConstantTurn
from positioning import crlb
from positioning import rig as rig_mod
from positioning.config import ConfigError, setup_from_table
from positioning.lamps import LampMap
from positioning.rig import RigOptions, solve_rig

PRIOR = (0.05, 0.3, 0.3)  # z [m], roll [deg], pitch [deg]: scenarios/freeway.toml's
NOISE_PX = 0.3
SPACING_M, HEIGHT_M = 70.0, 14.0
N_FRAMES = 40
SPEED_MPS = 100 / 3.6


@pytest.fixture
def median_row():
    ys = np.arange(-SPACING_M, 1500.0, SPACING_M)
    n = len(ys)
    return LampMap(ids=np.arange(1, n + 1), positions_m=np.stack([np.zeros(n), ys, np.full(n, HEIGHT_M)], axis=1),
                   size_m=np.full(n, 0.3), luminance_cd_m2=np.full(n, 4096.0))


def _frames(table1, lamps):
    """N_FRAMES frames over one lamp period: (noisy frame without a pose prior, noise-free frame, truth)."""
    _, rig, _ = table1
    trajectory = ConstantTurn(start_m=(6.0, 0.0, 0.0), speed_mps=SPEED_MPS)
    rng = np.random.default_rng(0)
    out = []
    for k in range(N_FRAMES):
        t = k * SPACING_M / SPEED_MPS / N_FRAMES
        frame, truth = observe(rig, lamps, trajectory, t, rng, noise_px=NOISE_PX, max_range_m=300.0)
        exact, _ = observe(rig, lamps, trajectory, t, np.random.default_rng(1), noise_px=0.0, max_range_m=300.0)
        # observe projects a lamp behind the cameras (depth < 0) too: only those ahead
        ahead = lambda f: tuple(d for d in f.detections if lamps.position_of([d.lamp_id])[0][1] > truth.position_m[1] + 3.0)  # noqa: E731
        out.append((dataclasses.replace(frame, heading_rad=None, detections=ahead(frame)),
                    dataclasses.replace(exact, detections=ahead(exact)), truth))
    return rig, out


def _exact_prior_error(exact, rig, lamps, truth) -> float:
    """The position error's rms the solver should show here: the prior's mean is the truth
    (a flat simulated road), so the fix's covariance is sigma^2 A J'J A with
    A = (J'J + W'W)^-1 (J: the pixels', W: the prior's rows), below the CRLB sigma^2 A."""
    d, _ = rig_mod._gather(exact, rig, lamps, compensate=True, pixel_noise_px=NOISE_PX)
    weights = RigOptions(pixel_noise_px=NOISE_PX, road_prior_std=PRIOR).road_prior_weights()
    model = rig_mod._Model("forward_speed", "gyro", truth.speed_mps, None, 0.0, road_prior=weights)
    T = truth.world_from_vehicle
    _, _, J = model.evaluate(model.pack(T[:3, 3], truth.speed_mps, 0.0), T[:3, :3], d, jac=True)
    Jp = J[: 2 * len(d.dt)]
    A = np.linalg.inv(J.T @ J)
    return NOISE_PX * math.sqrt(np.trace((A @ Jp.T @ Jp @ A)[:3, :3]))


def test_median_row_fixes_within_its_crlb(table1, median_row):
    rig, frames = _frames(table1, median_row)
    errors, bounds, expected, lamps_seen = [], [], [], []
    for frame, exact, truth in frames:
        fix = solve_rig(frame, rig, median_row, RigOptions(road_prior_std=PRIOR, pixel_noise_px=NOISE_PX))
        assert fix.ok, fix
        errors.append(np.linalg.norm(fix.position_m - truth.position_m))
        bounds.append(NOISE_PX * crlb.position_crlb(exact, rig, median_row, truth.world_from_vehicle, truth.speed_mps,
                                                    road_prior_std=PRIOR, noise_px=NOISE_PX))
        expected.append(_exact_prior_error(exact, rig, median_row, truth))
        lamps_seen.append(len({d.lamp_id for d in frame.detections}))
        # the fix's own covariance is the same bound at the solved pose
        assert math.sqrt(np.trace(fix.covariance[:3, :3])) == pytest.approx(bounds[-1], rel=0.05)
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731
    rmse, bound, predicted = rms(errors), rms(bounds), rms(expected)
    assert max(lamps_seen) <= 5  # few lamps in view: the hard case
    assert all(np.isfinite(bounds))
    # upper: an efficient solver at 0.3 px is at its bound, and with the prior's mean exact
    # below it (measured 0.57); at most 0.85: the prediction's 0.65 plus the 40 frames'
    # spread (an RMSE over 40 frames' few independent noise draws: ~+-25 % at 2 sigma)
    assert rmse <= 0.85 * bound
    # lower: the pixels' noise alone leaves the error sigma^2 A J'J A (the prior's exact mean
    # takes off only the prior's share of the information); an unbiased solver cannot do
    # better, and an efficient one is that good: within the spread above of it (measured 0.89)
    assert 0.7 * predicted <= rmse <= 1.3 * predicted
    assert predicted < bound  # and that prediction is below the bound, as it must be


def test_median_row_without_the_prior_is_degenerate(table1, median_row):
    rig, frames = _frames(table1, median_row)
    frame, exact, truth = frames[0]
    out = solve_rig(frame, rig, median_row, RigOptions(pixel_noise_px=NOISE_PX))
    assert not out.ok and out.kind == "degenerate" and "collinear" in out.reason
    # the CRLB says so too: without the prior the lamps do not determine the pose
    assert crlb.position_crlb(exact, rig, median_row, truth.world_from_vehicle, truth.speed_mps) == math.inf
    assert np.isfinite(crlb.position_crlb(exact, rig, median_row, truth.world_from_vehicle, truth.speed_mps,
                                          road_prior_std=PRIOR, noise_px=NOISE_PX))


def test_road_prior_on_two_rows_and_its_option(table1, straight_100kmh):
    """On Table 1's two rows the prior is one more piece of information: every frame fixes,
    no worse than without it; the option is validated and read from [positioning.rig]."""
    _, rig, lamps = table1
    rng = np.random.default_rng(0)
    err, err_prior = [], []
    for k in range(20):
        frame, truth = observe(rig, lamps, straight_100kmh, 0.05 * k, rng)
        a = solve_rig(frame, rig, lamps)
        b = solve_rig(dataclasses.replace(frame, heading_rad=None), rig, lamps, RigOptions(road_prior_std=PRIOR))
        assert a.ok and b.ok
        err.append(np.linalg.norm(a.position_m - truth.position_m))
        err_prior.append(np.linalg.norm(b.position_m - truth.position_m))
        assert np.trace(b.covariance[:3, :3]) <= np.trace(a.covariance[:3, :3])
    assert np.sqrt(np.mean(np.square(err_prior))) <= np.sqrt(np.mean(np.square(err)))
    for bad in ((0.0, 0.3, 0.3), (0.05, -1.0, 0.3), (0.05, 0.3, 10.0)):
        with pytest.raises(ValueError, match="road_prior_std"):
            RigOptions(road_prior_std=bad)
    setup = setup_from_table({"positioning": {"rig": {"road_prior_std": [0.05, 0.3, 0.3]}}}, "t.toml")
    assert setup.positioning.rig.road_prior_std == PRIOR
    assert setup_from_table({}, "t.toml").positioning.rig.road_prior_std is None  # off by default
    with pytest.raises(ConfigError, match="road_prior_std"):
        setup_from_table({"positioning": {"rig": {"road_prior_std": [0.05, 0.3]}}}, "t.toml")
