"""drive-sim sweep: the paper's trends on --quick sweeps, the same CSVs from a process
pool and a Dask cluster, the CRLB against Monte Carlo, and one-line refusals.

Quick sweeps use a 900 x 600 px sensor on Table 1's 36 x 24 mm (pixels 4x larger than
the paper's), so the bands below are in quick-sweep centimetres; each bound says why.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from drive_sim.studies import sweep, sweep_report
from drive_sim.cli import main
from drive_sim.world.trajectory import ConstantTurn
from drive_sim.studies.synthetic import observe
from positioning import crlb, solvers


def _at(summary, variant_prefix, solver, value, key="mean_m"):
    rows = [r for r in summary if r["variant"].startswith(variant_prefix) and r["solver"] == solver
            and float(r["value"]) == value]
    assert len(rows) == 1, (variant_prefix, solver, value)
    return float(rows[0][key])


@pytest.fixture(scope="module")
def speed_pool(tmp_path_factory):
    """The quick speed sweep on a local process pool of two workers."""
    out = tmp_path_factory.mktemp("speed_pool")
    meta = sweep.run_sweep("speed", quick=True, workers=2, out_dir=out, progress=False)
    return out, meta, sweep_report.read_summary(out / "summary.csv")


def test_speed_quick_trends(speed_pool):
    out, meta, summary = speed_pool
    exact, biased = "speedometer exact", "speedometer +10"
    # without compensation: the lamps are read 14-30 ms after row 0, i.e. 0.4-0.8 m of
    # travel at 100 km/h and under 1 cm at 1 km/h, so the error grows with speed ...
    lo, hi = _at(summary, exact, "rig_uncompensated", 1.0), _at(summary, exact, "rig_uncompensated", 100.0)
    assert hi > 5 * lo
    # ... but the displacement during the whole 0.05 s readout is at most 1.4 m
    assert 0.15 < hi < 1.0
    for speed in (1.0, 50.0, 100.0):
        rig = _at(summary, exact, "rig", speed)
        # with compensation and an exact speedometer: noise only, 0.2 px of centroid noise
        # on 4x Table 1 pixels is ~2 cm (the CRLB), whatever the speed
        assert 0.01 < rig < 0.05
        # the rig solver is efficient: its RMSE is within a factor two of the bound at the
        # measured noise (below 0.8 the bound or the noise measurement would be wrong)
        assert 0.8 < _at(summary, exact, "rig", speed, "rmse_over_crlb") < 2.0
        # the paper's fused DLT is poorly conditioned on lamps at one height (DESIGN.md):
        # at least 5x the rig solver's error on the same frames
        assert _at(summary, exact, "paper_dlt", speed) > 5 * rig
    # with the speedometer 10 % high the compensated error stays in a band: at 100 km/h
    # 2.8 m/s of speed error moves the fix by 4-8 cm, on top of the noise, never near
    # the uncompensated error
    band = [_at(summary, biased, "rig", s) for s in (1.0, 50.0, 100.0)]
    assert 0.01 < min(band) and max(band) < 0.08
    assert max(band) < 0.3 * _at(summary, biased, "rig_uncompensated", 100.0)
    assert (out / "speed.png").stat().st_size > 10_000  # a real figure, not an empty canvas
    assert "QUICK" in (out / "report.md").read_text()


def test_report_judges_the_claims_of_the_sweeps_run(speed_pool, tmp_path):
    out, meta, _ = speed_pool
    data = tmp_path / "sweeps"
    dest = sweep.publish(out, data, "speed", meta)
    assert sorted(p.name for p in dest.iterdir()) == ["meta.json", "speed.png", "summary.csv"]
    report = sweep_report.build_report(sweep.SWEEPS, data)
    assert "QUICK DATA" in report
    rows = [line for line in report.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == len(sweep_report.claims.CLAIMS)
    # the speed sweep judges Fig. 9 (two claims), Fig. 11, §6's compensation, the
    # horizontal and vertical errors and the CRLB; every other claim waits for its sweep
    judged = [r for r in rows if "(quick)" in r]
    assert len(judged) == 7, judged
    assert sum("not run yet" in r for r in rows) == len(sweep_report.claims.CLAIMS) - 7
    assert "![speed](sweeps/speed/speed.png)" in report


def test_exposure_quick_trends(tmp_path):
    sweep.run_sweep("exposure", quick=True, workers=2, out_dir=tmp_path, progress=False)
    summary = sweep_report.read_summary(tmp_path / "summary.csv")
    v = "speedometer +10"
    comp = [_at(summary, v, "rig", e) for e in (1 / 2000, 1 / 125, 1 / 15)]
    # Fig. 16: a blurred blob's centroid is the lamp seen at the middle of its exposure,
    # which is when the compensation takes it: the compensated error stays within 50 %
    assert 0.01 < min(comp) and max(comp) < 1.5 * min(comp)
    # without compensation the blur adds half the exposure's travel (1/15 s at 100 km/h:
    # 0.9 m of centroid shift in time): the error rises at the longest exposure
    unc = [_at(summary, v, "rig_uncompensated", e) for e in (1 / 2000, 1 / 15)]
    assert unc[1] > 1.05 * unc[0]
    # the blur widens the measured centroid scatter (0.2 px at 1/2000 s)
    assert _at(summary, v, "rig", 1 / 15, "centroid_noise_px") > _at(summary, v, "rig", 1 / 2000, "centroid_noise_px")


def test_ids_quick_decoded_against_truth(tmp_path):
    # the default drive for 2 s (21 full-resolution frames) with decoded and with truth IDs,
    # both on the same seeded drive
    sweep.run_sweep("ids", quick=True, workers=2, out_dir=tmp_path, progress=False)
    summary = sweep_report.read_summary(tmp_path / "summary.csv")
    rows = {r["variant"]: r for r in summary if r["solver"] == "rig"}
    dec, tru = rows["decoded IDs"], rows["truth IDs (oracle)"]
    # decoding needs a frame or two of stripes before the first fix (measured 2 of 21)
    assert 0.8 <= dec["fix_rate"] < 1.0 and tru["fix_rate"] == 1.0
    paired = {r["solver"]: r for r in sweep_report.read_summary(tmp_path / "paired.csv")}
    rig = paired["rig"]
    assert rig["frames"] == 21 and rig["both_fixed"] == dec["fixes"]  # truth fixed every frame
    # on the same frames decoded IDs position within 2x of the truth run (measured 0.78
    # against 0.55 cm: the first fixes use the few lamps decoded by then)
    assert 0.7 * rig["rmse_b_m"] < rig["rmse_a_m"] < 2.0 * rig["rmse_b_m"]


def test_paired_runs_drive_the_same_seeds():
    tasks = sweep.build_tasks(sweep.spec("ids"), quick=False)
    seeds = {}
    for t in tasks:
        seeds.setdefault(t.sweep_point.value, set()).add(t.sweep_point.scenario.seed)
    assert len(seeds) == 4 and all(len(s) == 1 for s in seeds.values())  # decoded and truth: one seed per speed
    assert len({next(iter(s)) for s in seeds.values()}) == 4  # and a different one for each speed


def test_pool_and_dask_give_identical_csvs(speed_pool, tmp_path):
    distributed = pytest.importorskip("distributed")
    pool_out, _, _ = speed_pool
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        meta = sweep.run_sweep("speed", quick=True, scheduler=cluster.scheduler_address, out_dir=tmp_path, progress=False)
    assert meta["executor"].startswith("tcp://")
    for name in ("samples.csv", "summary.csv"):
        assert (tmp_path / name).read_bytes() == (pool_out / name).read_bytes(), name


def test_task_store_keeps_the_records_bit_for_bit(tmp_path):
    task = sweep.build_tasks(sweep.spec("speed"), quick=True)[0]
    row = sweep.FrameSample(sweep="speed", variant="v", value=50.0, repeat=1, frame=3, position_y_m=0.1 + 0.2,
                            solver="rig", compensated="yes", failure="", error_x_m=float("nan"), error_y_m=1e-17,
                            error_z_m=-0.0, error_m=float("inf"), crlb_per_px_m=1 / 3)
    store = sweep.TaskStore(tmp_path)
    store.save(task, sweep.TaskResult([row], [(0.5, -0.25)]))
    back = store.load(task)
    assert repr(back.rows) == repr([row]) and back.centroid_errors_px == [(0.5, -0.25)]  # (NaN != NaN: by repr)
    # the row of samples.csv: the same fields, the bound at the point's noise
    sample = row.at_noise(0.3)
    same = [c for c in sweep.SAMPLE_COLUMNS if c != "crlb_m"]
    assert repr([getattr(sample, c) for c in same]) == repr([getattr(row, c) for c in same])
    assert sample.crlb_m == 0.3 * (1 / 3) and sample.frame == 3 and sample.solver == "rig"
    # a file of the older form (rows as lists, by position) is a task not done
    path = next(tmp_path.glob("*.json"))
    path.write_text(json.dumps({"task": "", "rows": [[1, 2]], "centroid_errors_px": []}))
    assert store.load(task) is None


def test_samples_csv_columns_are_the_records_fields(tmp_path):
    row = sweep.FrameSample(sweep="speed", variant="v", value=1.0, repeat=0, frame=7, position_y_m=2.5, solver="dlt",
                            compensated="no", failure="degenerate", error_x_m=float("nan"), error_y_m=float("nan"),
                            error_z_m=float("nan"), error_m=float("nan"), crlb_per_px_m=0.5).at_noise(0.2)
    sweep.write_csv(tmp_path / "s.csv", sweep.SAMPLE_COLUMNS, [row])
    header, line = (tmp_path / "s.csv").read_text().splitlines()
    assert header.split(",") == list(sweep.SAMPLE_COLUMNS)
    assert line == "speed,v,1.0,0,7,2.5,dlt,no,degenerate,nan,nan,nan,nan,0.1"


def test_crlb_matches_monte_carlo_of_the_rig_solver():
    # An efficient estimator at small noise reaches the bound: the rig solver (maximum
    # likelihood under Gaussian centroid noise) on one Table 1 frame, 0.3 px noise, exact
    # speedometer, 200 noisy draws: its RMS position error over 0.3 x the unit bound must
    # be 1 within the Monte Carlo scatter (~5 % at 200 draws) plus linearisation
    sc = sweep.paper_scenario(quick=False)
    rig, lamps = sc.rig_model(), sc.lamp_map()
    traj = ConstantTurn(start_m=(0.0, 10.0, 0.0), speed_mps=100 / 3.6)
    frame0, truth = observe(rig, lamps, traj, 0.0, np.random.default_rng(0), noise_px=0.0)
    unit = crlb.position_crlb(frame0, rig, lamps, truth.world_from_vehicle, truth.speed_mps)
    assert 0.005 < unit < 0.2  # [m/px]: cm-level per px at 13-90 m range with f = 3500 px
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(200):
        frame, _ = observe(rig, lamps, traj, 0.0, rng, noise_px=0.3)
        fix = solvers.solve("rig", frame, rig, lamps)
        errors.append(np.asarray(fix.position_m) - truth.position_m)
    rmse = float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))
    assert 0.8 < rmse / (0.3 * unit) < 1.25


def test_crlb_is_infinite_without_three_lamps():
    sc = sweep.paper_scenario(quick=False)
    rig, lamps = sc.rig_model(), sc.lamp_map()
    traj = ConstantTurn(start_m=(0.0, 10.0, 0.0), speed_mps=0.0)
    frame, truth = observe(rig, lamps, traj, 0.0, np.random.default_rng(0), noise_px=0.0)
    two = [d for d in frame.detections if d.lamp_id in sorted({d.lamp_id for d in frame.detections})[:2]]
    frame = type(frame)(frame.t_s, tuple(two))
    assert crlb.position_crlb(frame, rig, lamps, truth.world_from_vehicle, 0.0) == float("inf")


def test_tasks_are_seeded_per_point_and_cover_every_frame():
    tasks = sweep.build_tasks(sweep.spec("speed"), quick=True)
    points = sweep.spec("speed").points(True)
    # every frame of every point exactly once, in order
    for i, p in enumerate(points):
        frames = [k for t in tasks if t.point == i for k in range(t.frame_start, t.frame_stop)]
        assert frames == list(range(p.scenario.drive.n_frames))
    seeds = {t.point: t.sweep_point.scenario.seed for t in tasks}
    assert len(set(seeds.values())) == len(points)  # independent noise per point
    assert sweep.build_tasks(sweep.spec("speed"), quick=True)[0].sweep_point.scenario.seed == seeds[0]  # reproducible


def test_indoor_scene_is_the_papers_room():
    sc = sweep.indoor_scenario(quick=False)
    lamps = sc.lamp_map()
    assert len(lamps) == 14 and np.allclose(lamps.positions_m[:, 2], 2.5)
    xs = sorted(set(np.round(lamps.positions_m[:, 0], 6)))
    assert np.allclose(np.diff(xs), 0.6)  # two lines 0.6 m apart
    assert np.allclose(np.diff(np.sort(lamps.positions_m[lamps.positions_m[:, 0] > 0, 1])), 0.6)
    offsets = [np.array(r.offset_m) for r in sc.rig]
    assert np.isclose(np.linalg.norm(offsets[0] - offsets[1]), 0.3)  # cameras 0.3 m apart
    assert sc.camera.resolution_px == (5472, 3648) and sc.camera.sensor_mm == (13.2, 8.8)
    assert sc.drive.speed_kmh == 0.0
    assert np.isclose(sweep.INDOOR_EXPOSURES_S[0], 1 / 32000) and np.isclose(sweep.INDOOR_EXPOSURES_S[-1], 1 / 5)


@pytest.mark.parametrize("argv, expected", [
    (["sweep", "nope"], "unknown sweep 'nope'"),
    (["sweep", "speed", "--quick", "--scheduler", "http://localhost:8786"], "expected tcp://HOST:PORT"),
])
def test_bad_sweep_arguments_give_one_line_and_exit_2(argv, expected, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and len(err.splitlines()) == 1, err


def test_the_static_rooms_coarse_sub_periods_render_its_row_time_frames():
    """The indoor room is static, so its sub-period of at most 1 ms (a whole fraction of
    the exposure) lights the same pixels with the same exposure as one row time (to
    rounding): the shortcut that makes its long exposures affordable is exact."""
    from drive_sim.camera import render
    from drive_sim.world.road import build_world

    point = [p for p in sweep._indoor_points(True) if p.value == 8.0][0]
    sc = point.scenario
    e, T = sc.camera.exposure_s, sc.render.time_step_s
    assert T <= sweep.INDOOR_MAX_STEP_S and abs(e / T - round(e / T)) < 1e-9 and round(e / T) > 1
    world = build_world(sc)
    cam = sc.rig_model().cameras[0]
    (fa, ha), (fb, hb) = (render.CameraRenderer.for_scenario(s, cam).led_exposure(world.trajectory, 0.0)
                          for s in (sc, sc.replace(render__time_step_s=0.0)))
    assert len(fa) > 1000 and np.array_equal(fa, fb)
    assert np.abs(ha - hb).max() <= 1e-9 * hb.max()
