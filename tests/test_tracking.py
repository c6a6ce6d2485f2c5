"""Kalman tracking: synthetic fixes = truth + Gaussian noise with the stated covariance,
on a ConstantTurn drive (25 m/s, 0.02 rad/s, 10 Hz)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from drive_sim.world.trajectory import ConstantTurn
from positioning import geometry
from positioning.records import Fix
from positioning.tracking import Tracker, TrackerParams, ctrv_predict, nees

DT_S = 0.1
TRAJ = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=25.0, yaw_rate_rps=0.02)
# Fix covariance over [position (3) m, rotation vector (3) rad]: 5 cm across/along, 30 cm
# vertical (the paper's vertical errors are the large ones), 10 mrad heading.
FIX_COV = np.diag([0.05**2, 0.05**2, 0.30**2, 1e-4, 1e-4, 0.01**2])
# Filter matched to the truth (no acceleration, flat road), for the consistency test
MATCHED = TrackerParams(accel_std_mps2=0.01, yaw_accel_std_rps2=0.001, vertical_std_mps=0.0)


def _fix(state, noise, cov=FIX_COV):
    heading = state.heading_rad + noise[5]
    return Fix("rig", state.position_m + noise[:3], geometry.rotation_z(heading), heading, 0.3, covariance=cov)


def drive(seed, params=TrackerParams(), n=200, bias=0.10, gyro=True, missing=(), outliers=(), traj=TRAJ, cov=FIX_COV):
    """Run the tracker over n frames; returns per-frame (truth, raw fix, TrackState) lists."""
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(cov)
    tracker = Tracker(params)
    out = []
    for k in range(n):
        t = k * DT_S
        truth = traj.state(t)
        noise = L @ rng.standard_normal(6)
        if k in outliers:
            noise[:3] += (5.0, 0.0, 0.0)  # 5 m off across the road
        fix = None if k in missing else _fix(truth, noise, cov)
        speed = truth.speed_mps * (1.0 + bias) * (1.0 + 0.005 * rng.standard_normal())
        yaw_rate = truth.yaw_rate_rps + 0.002 * rng.standard_normal() if gyro else None
        out.append((truth, fix, tracker.step(t, fix, speed, yaw_rate)))
    return out


def _errors(run, start=20):
    filt = [np.linalg.norm(s.position_m - tr.position_m) for tr, _, s in run[start:]]
    raw = [np.linalg.norm(f.position_m - tr.position_m) for tr, f, _ in run[start:] if f is not None]
    return np.array(filt), np.array(raw)


@pytest.fixture(scope="module")
def default_run():
    return drive(0)


def test_not_initialised_before_the_first_fix():
    tr = Tracker()
    s = tr.step(0.0, None, 25.0, 0.0)
    assert not s.initialised and s.reason == "waiting for a first fix"
    assert np.isnan(nees(s, np.zeros(3)))
    fix = _fix(TRAJ.state(0.1), np.zeros(6))
    s = tr.step(0.1, fix, 25.0, 0.02)
    assert s.initialised and s.reason == "initialised"
    h = TRAJ.state(0.1).heading_rad  # 2 mrad: forward is (-sin h, cos h), nearly +Y
    np.testing.assert_allclose(s.velocity_mps, [-25.0 * np.sin(h), 25.0 * np.cos(h), 0.0], atol=1e-9)
    assert "TrackState(t=0.100 s" in repr(s)


def test_filtered_p95_well_below_the_raw_fixes(default_run):
    filt, raw = _errors(default_run)
    ratio = np.percentile(filt, 95) / np.percentile(raw, 95)
    # raw p95 ~0.52 m is mostly the 30 cm vertical noise; the CTRV model + speedometer +
    # gyro average ~20 fixes in Z and more in X/Y: measured ratio ~0.20
    assert 0.1 < ratio < 0.35, ratio


def test_nees_is_chi2_3dof_when_the_model_matches():
    # 30 independent runs, NEES at the last frame of each: the sum is chi^2(90) for a
    # consistent filter, so the mean lies in chi2.ppf([0.005, 0.995], 90) / 30 = [1.97, 4.28]
    # (99 % band). Truth here has no acceleration and no vertical motion, as MATCHED assumes.
    last = [nees(drive(100 + s, MATCHED, n=100)[-1][2], TRAJ.state(9.9).position_m) for s in range(30)]
    lo, hi = stats.chi2.ppf([0.005, 0.995], 90) / 30
    assert lo < np.mean(last) < hi, np.mean(last)


def test_default_tuning_is_nearly_matched_here(default_run):
    # The default process noise (continuous white: 0.1 m/s^2, 0.1 rad/s^2, 5 mm/s sideways,
    # 1 mm/s vertical over 1 s) is tiny beside these 5 cm / 30 cm fixes, so against this
    # no-acceleration truth the filter is nearly matched: NEES mean near 3 (measured 3.09).
    # The 180 frames are correlated (one run), so the band is wide: below 1.5 would be a
    # grossly pessimistic filter, above 4.5 an overconfident one.
    ne = [nees(s, tr.position_m) for tr, _, s in default_run[20:]]
    assert 1.5 < np.mean(ne) < 4.5, np.mean(ne)


def test_outlier_5m_off_is_gated():
    run = drive(1, n=80, outliers=(50,))
    truth, fix, s = run[50]
    assert not s.fix_accepted and s.reason.startswith("gated") and s.gate_distance > 1000
    assert np.linalg.norm(s.position_m - truth.position_m) < 0.2  # not pulled towards it
    # the other 78 fixes pass the p = 0.999 gate but for a chance one (expected 0.08;
    # this seed has one at d2 = 18.8)
    assert sum(not s.fix_accepted for _, _, s in run[1:]) <= 2


def test_innovations_are_chi2_3dof_as_the_gate_assumes(default_run):
    # 180 gate distances of a consistent filter: mean 3, std of the mean sqrt(6 / 180) = 0.18;
    # a +-3.5 sigma band. (Over 2,800 frames the measured mean is 2.93, 0.07 % gated.)
    d2 = np.array([s.gate_distance for _, _, s in default_run[20:]])
    assert 2.35 < d2.mean() < 3.65, d2.mean()


def test_coasting_through_5_missing_fixes():
    run = drive(2, n=80, missing=range(40, 45))
    traces = [np.trace(s.position_covariance) for _, _, s in run[39:45]]
    assert np.all(np.diff(traces) > 0)  # predict only: the covariance grows every frame
    for truth, _, s in run[40:45]:
        assert s.reason == "no fix" and not s.fix_accepted
        # 0.5 s of dead reckoning on speedometer (bias already learnt) and gyro: cm-level
        assert np.linalg.norm(s.position_m[:2] - truth.position_m[:2]) < 0.1
    assert run[45][2].fix_accepted


def test_speedometer_bias_of_10_percent_is_estimated(default_run):
    # 20 s of fixes 2.5 m apart at 5 cm noise: speed known to ~0.1 %, so b ~ 0.10 +- 0.005
    s = default_run[-1][2]
    assert abs(s.speed_bias - 0.10) < 0.01, s.speed_bias
    assert abs(s.speed_mps - 25.0) < 0.1


def test_gyro_helps_heading():
    def heading_rms(gyro):
        run = drive(3, n=150, gyro=gyro)
        return np.sqrt(np.mean([(s.heading_rad - tr.heading_rad) ** 2 for tr, _, s in run[20:]]))

    with_gyro, without = heading_rms(True), heading_rms(False)
    # measured 1.5 mrad with the 2 mrad/s gyro vs 5.5 mrad from 10 mrad fixes alone (ratio
    # 0.27; it was 0.6 vs 7 mrad with the old discrete process noise, whose heading noise
    # was all explained by the measured yaw rate; the continuous one leaves q dt^3 / 12 of
    # heading per step that no gyro sees, so the bound is 0.4)
    assert with_gyro < 0.4 * without, (with_gyro, without)


def test_heading_wraps_through_pi():
    traj = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=20.0, heading0_rad=np.pi - 0.1, yaw_rate_rps=0.1)
    run = drive(4, n=60, traj=traj)  # heading crosses +pi at t = 1 s
    err = [np.angle(np.exp(1j * (s.heading_rad - tr.heading_rad))) for tr, _, s in run[10:]]
    assert np.max(np.abs(err)) < 0.01
    # no fix gated but for a chance one (p = 0.999 each, 59 fixes: 6 %; this seed has one
    # at d2 = 16.8 against the 16.27 gate, with the continuous process noise)
    assert sum(not s.fix_accepted for _, _, s in run[1:]) <= 1


def test_lost_track_reinitialises():
    p = TrackerParams(max_gated_fixes=3)
    run = drive(5, p, n=40, outliers=range(20, 40))  # the solver goes 5 m off for good
    reasons = [s.reason for _, _, s in run[20:25]]
    assert [r.split(":")[0] for r in reasons[:3]] == ["gated"] * 3
    assert reasons[3] == "reinitialised after 3 gated fixes"
    assert run[-1][2].fix_accepted  # tracking the (wrong) solver again, as it must


def test_fix_without_covariance_uses_the_defaults():
    tr = Tracker(TrackerParams(fix_std_m=(0.2, 0.2, 0.5)))
    f = Fix("paper_dlt", np.zeros(3), np.eye(3), 0.0, 1.0, covariance=None)
    s = tr.step(0.0, f, 10.0, 0.0)
    np.testing.assert_allclose(np.diag(s.position_covariance), [0.04, 0.04, 0.25])


def test_ctrv_jacobian_matches_finite_differences():
    for w in (0.3, 1e-9, 0.0):  # turning, and both sides of the small-omega branch
        x = np.array([1.0, 2.0, 0.1, 20.0, 0.7, w, 0.05])
        _, F = ctrv_predict(x, 0.1)
        Fn = np.empty((7, 7))
        for j in range(7):
            d = np.zeros(7)
            d[j] = 1e-6
            Fn[:, j] = (ctrv_predict(x + d, 0.1)[0] - ctrv_predict(x - d, 0.1)[0]) / 2e-6
        np.testing.assert_allclose(F, Fn, atol=1e-7)


def test_ctrv_prediction_follows_the_constant_turn():
    s0, s1 = TRAJ.state(3.0), TRAJ.state(4.0)
    x = np.array([*s0.position_m, s0.speed_mps, s0.heading_rad, s0.yaw_rate_rps, 0.0])
    x1, _ = ctrv_predict(x, 1.0)
    np.testing.assert_allclose(x1[:3], s1.position_m, atol=1e-9)
    assert abs(x1[4] - s1.heading_rad) < 1e-12


def test_predict_state_is_the_prior_and_changes_nothing(default_run):
    tr = Tracker()
    for k in range(30):
        truth = TRAJ.state(k * DT_S)
        tr.step(k * DT_S, _fix(truth, np.zeros(6)), truth.speed_mps, truth.yaw_rate_rps)
    before = tr.ekf.x.copy()
    pred = tr.predict_state(3.0)
    assert pred.reason == "predicted" and np.array_equal(tr.ekf.x, before)
    coast = tr.step(3.0, None, None, None)  # predict only: the same prior
    np.testing.assert_allclose(pred.position_m, coast.position_m, atol=1e-12)
    np.testing.assert_allclose(pred.covariance, coast.covariance, atol=1e-12)
    # the velocity prior for the rolling-shutter compensation: world frame, 25 m/s along the heading
    truth = TRAJ.state(3.0)
    np.testing.assert_allclose(pred.velocity_mps, truth.velocity_mps, atol=0.05)
    assert not Tracker().predict_state(0.0).initialised


def test_tracks_a_highway_env_lane_change_without_gating():
    # Two lane changes (peak 0.12 rad/s, 0.6 rad/s^2) against the default yaw-acceleration
    # noise of 0.5 rad/s^2: the manoeuvres stay inside the model, so no fix is gated
    # (but for a chance one at p = 0.999) and the filter still beats the raw fixes.
    from drive_sim.world import highway, scenario as scenario_mod

    sc = scenario_mod.from_dict({"seed": 2, "drive": {
        "source": "highway-env", "speed_kmh": 100.0, "frames": 121, "vehicles": 0,
        "lane_changes": [{"at_s": 2.0, "lane": 2}, {"at_s": 7.0, "lane": 1}]}, "positioning": {"ids": "truth"}})
    run = drive(6, n=121, traj=highway.simulate(sc).trajectory)
    assert sum(not s.fix_accepted for _, _, s in run[1:]) <= 1
    filt, raw = _errors(run)
    assert np.percentile(filt, 95) < 0.5 * np.percentile(raw, 95)


def test_timestamp_spec_adds_v_squared_sigma_squared_along_the_heading():
    # hand-computed: heading 0 drives along +Y, v = 27.8 m/s, omega = 0.1 rad/s, sigma_t = 1 ms:
    # R_t = sigma_t^2 d d' with d = (0, 27.8, 0, 0.1): 7.7e-4 m^2 along Y (2.78 cm std), nothing across
    from positioning.tracking import IPSI, IV, IW, SensorSpecs

    tr = Tracker(TrackerParams(), SensorSpecs(timestamp_std_s=1e-3))
    x = np.zeros(7)
    x[IV], x[IPSI], x[IW] = 27.8, 0.0, 0.1
    R = tr._timestamp_R(x)
    assert R[1, 1] == pytest.approx(27.8**2 * 1e-6) and R[3, 3] == pytest.approx(0.01 * 1e-6)
    assert R[1, 3] == pytest.approx(27.8 * 0.1 * 1e-6)
    assert abs(R[0, 0]) < 1e-20 and R[2, 2] == 0.0
    assert not Tracker(TrackerParams(), SensorSpecs())._timestamp_R(x).any()  # no spec: nothing added


def test_the_speedometers_slope_holds_the_manoeuvre_level():
    """``Tracker.speed_slope_sigmas``: the slope of the last 0.5 s of readings over its
    std for the speedometer's 0.5 % white noise. At a steady 25 m/s it stays under the 4
    sigma alarm (a normal's |z| > 4: 6e-5 of steps); braking at 3 m/s^2 is 0.3 m/s a frame
    against 0.125 m/s of noise: 6.8 sigma of slope over 0.5 s, so the alarm holds while the
    braking lasts, whatever the NIS says."""
    from positioning import tracking

    rng = np.random.default_rng(4)
    straight = ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=25.0)
    tr = Tracker()
    alarms = 0
    for k in range(600):  # 60 s at a steady speed, a fix every frame
        truth = straight.state(k * DT_S)
        tr.step(k * DT_S, _fix(truth, np.zeros(6)), 25.0 * 1.1 * (1 + 0.005 * rng.standard_normal()), 0.0)
        alarms += tr.speed_slope_sigmas > tracking.MANOEUVRE_SLOPE_SIGMAS
    assert alarms <= 1
    braking = []
    for j in range(1, 15):  # 1.4 s at -3 m/s^2
        v = (25.0 - 3.0 * j * DT_S) * 1.1 * (1 + 0.005 * rng.standard_normal())
        tr.step((600 + j) * DT_S, None, v, 0.0)
        braking.append(tr.manoeuvring)
    assert all(braking[4:])  # on from the fifth reading of the braking (4 are needed for a slope) on
