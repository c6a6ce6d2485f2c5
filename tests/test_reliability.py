"""Reliability (issue 11): bad input refused cleanly, faults survived, same answer twice.

Sections:
1. Bad input gets one clear line (exit 2), and nothing else happens
2. Property tests: mutated scenario and OBS.json files run or fail in exactly that way
3. Faults survived (the scenario's [faults] table)
4. Same answer twice

(A signal during a run: tests/test_interrupt.py.)
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drive_sim import cli
from drive_sim.world import scenario as sc

ROOT = Path(__file__).resolve().parents[1]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def to_toml(table: dict) -> str:
    """A small TOML writer for test files (top-level keys, then one [section] per table)."""
    lines = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    for k, v in table.items():
        if isinstance(v, dict):
            lines.append(f"[{json.dumps(k)}]")
            lines += [f"{json.dumps(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


# A valid, small, fast scenario: 240x160 px, 6 lamps a row, 3 frames of a straight drive
# (constant lamps, so the truth-ID oracle).
BASE = {
    "name": "mut",
    "seed": 3,
    "drive": {"source": "straight", "speed_kmh": 100.0, "frames": 3, "frame_rate_hz": 10.0},
    "lights": {"count_per_row": 6, "first_y_m": 10.0},
    "camera": {"resolution_px": [240, 160], "exposure_s": 0.0005},
    "positioning": {"solvers": ["paper_dlt", "rig"], "velocity": "tracker", "ids": "truth"},
    "tracking": {"enabled": True},
    "record": {"image_scale": 0.5},
}


def run_cli(argv, capsys) -> tuple[int, str]:
    rc = cli.main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def assert_clean_refusal(rc: int, err: str, source: str, outputs=()):
    assert rc == 2, err
    line = err.strip()
    assert "\n" not in line and "Traceback" not in line, err
    assert line.startswith(f"drive-sim: error: {source}"), line
    for path in outputs:
        assert not Path(path).exists(), f"{path} written on bad input"


# --- 1. bad input: one line, exit 2, nothing written -------------------------------------

BAD_SCENARIOS = {  # mutation of BASE -> words the one line must contain
    "negative seed": ({"seed": -2}, ["seed", "2**32"]),
    "astronomical duration": ({"drive": {"frames": None, "duration_s": 1e12}}, ["frames is more than the limit"]),
    "misspelt key": ({"drive": {"framse": 3}}, ["drive.framse", "did you mean 'frames'"]),
    "NaN": ({"camera": {"focal_length_mm": math.nan}}, ["camera.focal_length_mm", "finite"]),
    "30 Hz with a 50 ms readout": ({"drive": {"frame_rate_hz": 30.0}}, ["frame_rate_hz", "readout 50 ms", "no rolling-shutter sensor", "at most 20 Hz"]),
    "exposure longer than the frame period": ({"camera": {"exposure_s": 0.2}}, ["frame_rate_hz", "exposure 200 ms"]),
    "lamps behind every camera": ({"lights": {"first_y_m": -2000.0}}, ["lights", "behind every camera"]),
    "sensor too big for memory": ({"camera": {"resolution_px": [20000, 20000]}, "drive": {"frames": 3}}, ["GiB of memory", "limit"]),
    "unknown solver": ({"positioning": {"solvers": ["rig", "magic"]}}, ["positioning.solvers", "unknown solver 'magic'"]),
    "tracker speed without a tracker": ({"tracking": {"enabled": False}}, ["positioning.velocity", "tracking"]),
}
RECEIVER_ONLY = {"tracker speed without a tracker"}  # `render` makes frames alone: it does not check the receiver


def _mutate(base: dict, change: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in change.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                if vv is None:
                    out[k].pop(kk, None)
                else:
                    out.setdefault(k, {})[kk] = vv
        else:
            out[k] = v
    return out


@pytest.mark.parametrize("case", sorted(BAD_SCENARIOS))
def test_bad_scenario_is_one_line_for_every_command(case, tmp_path, capsys):
    change, words = BAD_SCENARIOS[case]
    path = tmp_path / "bad.toml"
    path.write_text(to_toml(_mutate(BASE, change)))
    metrics, rrd, obs, out_dir = tmp_path / "m.json", tmp_path / "r.rrd", tmp_path / "o.json", tmp_path / "frames"
    for argv in (["run", path, "--metrics", metrics, "--out", rrd, "--obs", obs, "--quiet"],
                 ["render", path, "--out", out_dir],
                 ["bench", "--scenario", path, "--quick"]):
        if argv[0] == "render" and case in RECEIVER_ONLY:
            continue
        rc, err = run_cli(argv, capsys)
        assert_clean_refusal(rc, err, str(path), [metrics, rrd, obs, out_dir, rrd.with_suffix(".partial.rrd")])
        for w in words:
            assert w in err, (argv[0], err)


def test_toml_syntax_error_names_line_and_column(tmp_path, capsys):
    path = tmp_path / "broken.toml"
    path.write_text('name = "x"\n[drive\nframes = 2\n')
    rc, err = run_cli(["run", path, "--no-record"], capsys)
    assert_clean_refusal(rc, err, str(path))
    assert "line 2, column" in err


def test_the_base_scenario_itself_runs(tmp_path, capsys):
    path = tmp_path / "ok.toml"
    path.write_text(to_toml(BASE))
    rc, err = run_cli(["run", path, "--no-record", "--quiet", "--metrics", tmp_path / "m.json"], capsys)
    assert rc == 0, err
    assert json.loads((tmp_path / "m.json").read_text())["frames"] == 3


@pytest.mark.parametrize("rate_hz, exposure_s", [(20.0, 0.0005), (20.0, 0.05), (10.0, 0.1)])
def test_a_sensor_at_its_highest_frame_rate_is_accepted(rate_hz, exposure_s, tmp_path, capsys):
    """period >= max(readout, exposure): a 50 ms readout runs at 20 Hz (its rows' reads
    back to back), and an exposure may last the whole frame period; the old rule
    (readout + exposure) refused 20 Hz at 0.5 ms as no sensor's."""
    path = tmp_path / "fast.toml"
    path.write_text(to_toml(_mutate(BASE, {"drive": {"frame_rate_hz": rate_hz}, "camera": {"exposure_s": exposure_s}})))
    rc, err = run_cli(["run", path, "--no-record", "--quiet", "--metrics", tmp_path / "m.json"], capsys)
    assert rc == 0, err


def test_render_checks_only_what_it_uses(tmp_path, capsys):
    """A receiver-only refusal (decoded IDs from lamps that broadcast nothing) stops
    `run`, not `render`, which makes the frames alone."""
    path = tmp_path / "dark.toml"
    path.write_text(to_toml(_mutate(BASE, {"positioning": {"ids": "decode"}, "vlc": {"scheme": "none"}})))
    rc, err = run_cli(["run", path, "--no-record", "--quiet"], capsys)
    assert_clean_refusal(rc, err, str(path))
    assert "positioning.ids" in err and "broadcasts none" in err
    rc, err = run_cli(["render", path, "--out", tmp_path / "frames"], capsys)
    assert rc == 0, err
    assert sorted(f.name for f in (tmp_path / "frames").iterdir()) == ["cam1.png", "cam2.png", "truth.json"]


# --- 2. property tests ----------------------------------------------------------------

def _paths(table: dict, prefix=()):
    for k, v in table.items():
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))
        else:
            yield prefix + (k,)


_WEIRD = st.one_of(
    st.integers(-(2**40), 2**40), st.sampled_from([0, -1, 1, 2**32, 10**12]),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 1e300, -5.0]),
    st.booleans(), st.text(max_size=8), st.lists(st.integers(-3, 3000), max_size=4),
    st.lists(st.floats(-1e3, 1e3), max_size=4), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)
_SCENARIO_PATHS = list(_paths(BASE)) + [("drive", "duration_s"), ("camera", "focal_length_mm"), ("camera", "pose_deg"),
                                        ("effects", "blooming_level"), ("lights", "spacing_m"), ("lights", "height_m"),
                                        ("speedometer", "bias_fraction"), ("gyro", "noise_rps"), ("drive", "lanes"),
                                        ("unknown_section", "x"), ("drive", "unknown_key")]


@st.composite
def mutated_scenarios(draw):
    table = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(_SCENARIO_PATHS))
        node = table
        for k in path[:-1]:
            node = node.setdefault(k, {}) if isinstance(node.get(k, {}), dict) else {}
        if draw(st.booleans()) and path[-1] in node:
            del node[path[-1]]  # a missing key
        else:
            node[path[-1]] = draw(_WEIRD)
    return table


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(table=mutated_scenarios())
def test_mutated_scenarios_run_or_fail_cleanly(table, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("mut")
    path, metrics = d / "mut.toml", d / "m.json"
    try:
        text = to_toml(table)
    except TypeError:
        return
    path.write_text(text)
    rc, err = run_cli(["run", path, "--no-record", "--quiet", "--metrics", metrics, "--frames", "2"], capsys)
    event(f"exit {rc}")
    if rc == 0:
        m = json.loads(metrics.read_text())  # strict JSON: NaN would not parse back as written
        assert m["frames"] >= 1
    else:
        assert_clean_refusal(rc, err, str(path), [metrics])


@pytest.fixture(scope="module")
def obs_base(tmp_path_factory):
    from drive_sim.studies.synthetic import observe
    from drive_sim.world.trajectory import ConstantTurn
    from positioning import obsfile

    s = sc.Scenario.paper()
    rig, lamps = s.rig_model(), s.lamp_map()
    rng = np.random.default_rng(0)
    frames = [observe(rig, lamps, ConstantTurn(speed_mps=27.0), 0.1 * k, rng)[0] for k in range(2)]
    return obsfile.obs_to_json(rig, lamps, frames)


def _json_paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _json_paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:3]):
            yield prefix + (i,)
            yield from _json_paths(v, prefix + (i,))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_obs_files_solve_or_fail_cleanly(obs_base, data, tmp_path_factory, capsys):
    content = copy.deepcopy(obs_base)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = list(_json_paths(content))
        path = data.draw(st.sampled_from(paths))
        parent = content
        for k in path[:-1]:
            parent = parent[k]
        action = data.draw(st.sampled_from(["replace", "delete", "duplicate", "add_key"]))
        key = path[-1]
        if action == "delete":
            del parent[key]
        elif action == "duplicate" and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[key]))  # e.g. a duplicate lamp id or camera
        elif action == "add_key" and isinstance(parent, dict):
            parent["surplus"] = 1
        else:
            parent[key] = data.draw(_WEIRD)
    d = tmp_path_factory.mktemp("obs")
    obs, out = d / "obs.json", d / "fixes.json"
    obs.write_text(json.dumps(content, allow_nan=True))
    rc, err = run_cli(["solve", obs, "--out", out, "--solvers", "paper_dlt,rig"], capsys)
    event(f"exit {rc}")
    if rc == 0:
        fixes = json.loads(out.read_text())
        for frame in fixes["frames"]:
            for fix in frame["fixes"].values():  # a fix is finite, or it is a typed failure
                assert "error" in fix or all(math.isfinite(x) for x in fix["position_m"])
    else:
        assert_clean_refusal(rc, err, str(obs), [out])


# --- 3. faults survived ---------------------------------------------------------------
# A 30-frame straight drive on the default street at full resolution (3 s at 10 Hz,
# 100 km/h, speedometer 10 % high): clean, the rig solver's p95 is 2.2 cm and the
# filter's 2.2 cm (the first frames, before the tracker knows the speedometer's bias,
# dominate the p95 of so short a drive).

def faulty(**faults):
    base = sc.load(ROOT / "scenarios" / "default.toml")
    # IDs from the oracle ("truth"): these faults test the solvers and the tracker against
    # wrong IDs and map entries as a decoder could hand them; with decoded IDs the map
    # association already keeps most of them out
    s = base.replace(drive__source="straight", drive__frames=30, drive__duration_s=None, drive__lane_changes=(),
                     positioning__solvers=("rig",), positioning__ids="truth")
    return s.replace(faults=sc.FaultsConfig(**faults))


def drive_faulty(s):
    from drive_sim.run import loop

    d = loop.Drive(s)
    steps = [d.step(k) for k in range(s.drive.n_frames)]
    return d, steps, d.metrics()


def test_one_camera_blind_the_rig_solver_goes_on_with_the_other():
    s = faulty(blind=(sc.BlindInterval("cam2", 1.0, 2.5),)).replace(positioning__solvers=("paper_dlt", "rig"))
    d, steps, m = drive_faulty(s)
    blind = [st for st in steps if 1.0 <= st.t_s < 2.5]
    assert m["faults"]["blind_frames"] == {"cam1": 0, "cam2": len(blind)} and len(blind) == 15
    # cam1 alone sees both rows of lamps (not collinear): the rig solver keeps fixing
    assert all(st.fixes["rig"].ok and not any(x.camera == "cam2" for x in st.detections) for st in blind)
    # one camera's lamps are fewer and nearer the edge: a little worse than with two, still cm
    assert 0.002 < m["faults"]["error_m_during_faults"]["rig"]["p95"] < 0.05
    # the paper's fused DLT needs both cameras: a typed failure, never a guess
    assert all(not st.fixes["paper_dlt"].ok for st in blind)
    # the log says when it started and ended
    log = [msg.text for st in steps for msg in st.messages]
    assert any("fault starts: cam2 blind" in x for x in log) and any("fault ends: cam2 blind" in x for x in log)


def test_both_cameras_blind_the_tracker_coasts_and_reacquires():
    d, steps, m = drive_faulty(faulty(blind=(sc.BlindInterval("all", 2.0, 2.5),)))
    blind = [k for k, st in enumerate(steps) if 2.0 <= st.t_s < 2.5]
    assert len(blind) == 5 and all(steps[k].fixes["rig"].kind == "too_few_lamps" for k in blind)
    sd = [float(np.sqrt(np.trace(steps[k].track.position_covariance))) for k in range(blind[0] - 1, blind[-1] + 2)]
    # coasting: the covariance grows every blind frame, and shrinks at the first fix after
    assert all(b > a for a, b in zip(sd[:-2], sd[1:-1])) and sd[-1] < sd[-2]
    after = steps[blind[-1] + 1].track
    assert after.fix_accepted, after  # re-acquired (the grown covariance lets the fix in)
    # 0.5 s of dead reckoning at 100 km/h on a learned speed: centimetres, not metres
    coast = [np.linalg.norm(steps[k].errors_m["kalman"]) for k in blind]
    assert max(coast) < 0.10
    assert m["faults"]["error_m_during_faults"]["kalman"]["p95"] < 0.10


def test_dead_lamps_are_never_detected_and_the_fix_holds():
    dead = (4, 5, 34, 35)  # the nearest lamps of both rows for most of the drive
    d, steps, m = drive_faulty(faulty(dead_lamps=dead))
    assert not any(x.lamp_id in dead for st in steps for x in st.detections)
    assert m["solvers"]["rig"]["fix_rate"] >= 0.9
    # with the nearest lamps dark the next ones, 25 m farther, carry the fix: a few cm
    # (measured 7 cm p95 against 2.2 cm clean)
    assert 0.01 < m["solvers"]["rig"]["error_m"]["p95"] < 0.12


def test_wrong_map_entries_are_rejected_as_outliers():
    d, steps, m = drive_faulty(faulty(map_errors=(sc.MapError(4, (2.0, 0.0, 0.0)), sc.MapError(34, (0.0, 2.0, 0.0)))))
    assert m["faults"]["outliers_rejected"]["rig"] >= 10  # lamp 4 and 34 in view for most frames
    # the receiver's map is the wrong one, the world's the true one
    assert np.allclose(d.receiver.lamps.position_of([4])[0] - d.lamps.position_of([4])[0], [2.0, 0.0, 0.0])
    # rejected, not averaged in: a 2 m error would move an unprotected fix by decimetres
    assert m["solvers"]["rig"]["fix_rate"] >= 0.9
    assert 0.005 < m["solvers"]["rig"]["error_m"]["p95"] < 0.06


def test_wrong_ids_are_rejected_and_counted():
    d, steps, m = drive_faulty(faulty(wrong_id_fraction=0.10))
    f = m["faults"]
    blobs = sum(len(st.detections) for st in steps)  # ~1700 with the physical camera (~500 with the paper's)
    assert 0.07 * blobs < f["wrong_ids_injected"] < 0.13 * blobs  # 10 %; binomial spread ~ +-1 % at 1000+ blobs
    # nearly every wrong id lands many px off and is rejected (one between two far lamps
    # a few px apart can pass as an inlier: harmless)
    assert f["outliers_rejected"]["rig"] >= 0.8 * f["wrong_ids_injected"]
    assert 0.005 < m["solvers"]["rig"]["error_m"]["p95"] < 0.04


def test_speedometer_dropout_compensation_takes_the_tracker_speed():
    d, steps, m = drive_faulty(faulty(speedometer=(sc.SpeedometerFault("dropout", 1.0, 2.0),)))
    out = [st for st in steps if 1.0 <= st.t_s < 2.0]
    assert all(st.speedometer_mps is None and st.fixes["rig"].ok for st in out)
    assert all(any("speedometer: no reading" in msg.text for msg in st.messages) for st in out)
    # the tracker's bias-corrected speed is as good as the reading: the fix stays at its floor
    assert m["faults"]["error_m_during_faults"]["rig"]["p95"] < 0.03


def test_stuck_speedometer_is_refused_while_the_car_brakes(table1):
    """A reading frozen while the car brakes at 3 m/s^2 disagrees with the tracked speed
    within a few frames; the receiver stops using it and compensates with the tracker's."""
    from drive_sim.studies.synthetic import observe
    from drive_sim.world.trajectory import SampledTrajectory
    from positioning.receiver import Receiver, ReceiverConfig

    _, rig, lamps = table1
    t = np.linspace(0.0, 4.0, 401)
    v0, a = 27.0, 3.0
    brake = t >= 2.0
    speed = np.where(brake, v0 - a * (t - 2.0), v0)
    y = np.where(brake, v0 * t - 0.5 * a * (t - 2.0) ** 2, v0 * t)
    traj = SampledTrajectory(t, np.c_[np.zeros_like(t), y, np.zeros_like(t)], np.c_[np.zeros_like(t), speed, np.zeros_like(t)],
                             np.zeros_like(t), np.zeros_like(t))
    rx = Receiver(rig, lamps, ReceiverConfig(solvers=("rig",), velocity="speedometer"))
    rng = np.random.default_rng(4)
    refused, errs = [], []
    stuck_at = None
    for k in range(36):
        frame, truth = observe(rig, lamps, traj, 0.1 * k, rng, speed_scale=1.05)
        reading = frame.speed_mps
        if frame.t_s >= 2.0:  # stuck from the moment the car starts braking
            stuck_at = reading if stuck_at is None else stuck_at
            reading = stuck_at
        out = rx.process(frame.t_s, frame.detections, reading, frame.yaw_rate_rps)
        refused.append(any("not used" in n for n in out.notes))
        errs.append(np.linalg.norm(out.fixes["rig"].position_m - truth.position_m))
    assert not any(refused[:21])  # a good reading is never refused
    # the gap grows by 0.3 m/s a frame and the check averages 0.4 s of fixes: refused
    # within 0.7 s of the first braking frame, and from then on (judged by the bias the
    # tracker had learned, even after the tracker re-initialises)
    first = refused.index(True)
    assert 21 < first <= 28 and all(refused[first:])
    # a stale speed costs dv x ~0.025 s (6 cm at 2.4 m/s off) until the refusal; after it
    # the tracker's speed, or the rig solver's own estimate while the tracker has none
    assert max(errs) < 0.08 and max(errs[first + 1:]) < 0.05


def test_dropped_frames_and_timestamp_jitter():
    d, steps, m = drive_faulty(faulty(dropped_frames=(10, 11, 12), drop_fraction=0.05, timestamp_jitter_s=0.001)
                               .replace(camera__timestamp_std_s=0.001))
    f = m["faults"]
    assert f["dropped_frames"] >= 3 and all(steps[k].dropped for k in (10, 11, 12))
    assert m["frames"] == 30 - f["dropped_frames"]  # only delivered frames are solved
    # the rig fix is of the instant the rows were read, whatever the stamp: unchanged (the
    # first frames, before the tracker knows the speedometer's 10 % bias, are off ~3.9 cm)
    assert m["solvers"]["rig"]["error_m"]["p95"] < 0.04
    # the tracker files each fix at its stamp with the clock's spec in R (1 ms x 27.8 m/s =
    # 2.8 cm along the road) and is scored at the stamp. Against the state at the stamp the
    # fixes themselves are off by ~2.8 cm (measured p95 6.2 cm); the filter averages them
    # (measured 2.5 cm, of which the first frames' speedometer bias is most)
    traj = d.world.trajectory
    delivered = [st for st in steps if not st.dropped]
    rig_at_stamp = [np.linalg.norm(np.asarray(st.fixes["rig"].position_m) - traj.state(st.track.t_s).position_m)
                    for st in delivered if st.fixes["rig"].ok]
    kalman = m["solvers"]["kalman"]["error_m"]["p95"]
    assert 0.002 < kalman < 0.8 * np.percentile(rig_at_stamp, 95)
    # and it believes its covariance: NEES mean near 3 (30 frames: a loose band; measured 1.3
    # at 1/2000 s with 0.15 px centroids, 0.97 with the one-row exposure of issue 9 and its
    # 0.3 px: slightly cautious, never overconfident)
    assert 0.5 < m["tracking"]["nees_mean"] < 6.0


def test_timestamp_jitter_beyond_the_clock_spec_is_seen_in_the_nees():
    # the same jitter with a spec of 0: the filter takes the stamps as exact and its NEES
    # says it is wrong (measured 230): the spec is what makes the jitter survivable
    _, _, m = drive_faulty(faulty(timestamp_jitter_s=0.001))
    assert m["tracking"]["nees_mean"] > 15.0


def _small_faulty(**faults):
    """The default street's scenario as ``faulty`` gives it, at a quarter of its pixels and
    3 frames: enough to build a drive and look at what its receiver is given."""
    return faulty(**faults).replace(camera__resolution_px=(900, 600), drive__frames=3)


def test_survey_draws_are_seeded_and_have_the_std_asked_for():
    from drive_sim.run.faults import Faults

    std = 0.03
    s = _small_faulty(survey_std_m=std)
    lamps = s.lamp_map()
    assert len(lamps) == 60
    offsets = Faults(s, lamps).receiver_lamps(lamps).positions_m - lamps.positions_m
    # the same seed draws the same map; another seed another one
    again = Faults(s, lamps).receiver_lamps(lamps).positions_m - lamps.positions_m
    assert np.array_equal(offsets, again)
    other = Faults(s.replace(seed=2), lamps).receiver_lamps(lamps).positions_m - lamps.positions_m
    assert not np.allclose(other, offsets)
    # 180 draws of N(0, std) (60 lamps x 3 axes, mean known 0): n s^2 / std^2 is chi^2 with
    # n = 180 dof, whose two-sided 99.9 % bounds are 124.0 and 249.0 (scipy.stats.chi2.ppf),
    # so the sample std lies in [0.830, 1.176] x std for all but 1 seed in 1000
    rms = float(np.sqrt(np.mean(offsets ** 2)))
    assert 0.830 * std < rms < 1.176 * std, rms
    # a map entry per lamp, each axis its own draw: no two equal, none shared between axes
    assert len(np.unique(offsets)) == offsets.size
    # survey draws and map_errors add up; the metrics give the draws' RMS
    both = Faults(s.replace(faults__map_errors=(sc.MapError(4, (2.0, 0.0, 0.0)),)), lamps)
    np.testing.assert_allclose(both.receiver_lamps(lamps).position_of([4])[0] - lamps.position_of([4])[0],
                               offsets[lamps.index_of([4])[0]] + [2.0, 0.0, 0.0])
    assert both.counts["survey"]["rms_m"] == pytest.approx(rms)


def _angle_deg(R: np.ndarray) -> float:
    """The rotation angle of a rotation matrix [deg]."""
    return math.degrees(math.acos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def test_mount_and_focal_errors_are_in_the_receivers_rig_only():
    from drive_sim.run import loop
    from positioning.geometry import mount_rotation, rotation_x, rotation_z

    deg, fraction = (0.1, 0.0, 0.05), 0.005
    s = _small_faulty(survey_std_m=0.03, mount_error_deg=(sc.MountError("cam1", deg),),
                      focal_error_fraction=(sc.FocalError("cam2", fraction),))
    d = loop.Drive(s)
    true, believed = d.rig.cameras, d.receiver.rig.cameras
    # the renderer draws the true rig, the receiver solves with the one it believes in
    assert d.renderer.rig is d.rig
    for a, b in zip(d.rig.cameras, s.rig_model().cameras):
        assert np.array_equal(a.vehicle_from_camera, b.vehicle_from_camera) and a.intrinsics == b.intrinsics
    # cam1: its pose (5, 0, 0) deg is believed to be (5.1, 0, 0.05): the pitch error turns
    # the camera about its x axis, the roll error about its optical axis, and the two
    # together are a rotation of 2 acos(cos(0.05) cos(0.025)) = 0.1118 deg; same centre
    rel = true[0].vehicle_from_camera[:3, :3].T @ believed[0].vehicle_from_camera[:3, :3]
    np.testing.assert_allclose(rel, rotation_x(math.radians(0.1)) @ rotation_z(math.radians(0.05)), atol=1e-13)
    assert _angle_deg(rel) == pytest.approx(2 * math.degrees(math.acos(math.cos(math.radians(0.05)) * math.cos(math.radians(0.025)))), abs=1e-7)
    np.testing.assert_allclose(believed[0].vehicle_from_camera[:3, :3], mount_rotation(5.1, 0.0, 0.05), atol=1e-15)
    assert np.array_equal(believed[0].vehicle_from_camera[:3, 3], true[0].vehicle_from_camera[:3, 3])
    assert believed[0].intrinsics == true[0].intrinsics
    # cam2: the same mounting, the focal length x 1.005 (the principal point, the rest kept)
    assert np.array_equal(believed[1].vehicle_from_camera, true[1].vehicle_from_camera)
    assert believed[1].intrinsics.focal_length_px == tuple(f * (1 + fraction) for f in true[1].intrinsics.focal_length_px)
    assert believed[1].intrinsics.principal_point_px == true[1].intrinsics.principal_point_px
    # each angle alone is a rotation of exactly that angle (yaw about the vehicle's z axis)
    for k, axis in enumerate(("pitch", "yaw", "roll")):
        one = [0.0, 0.0, 0.0]
        one[k] = 0.2
        r = loop.Drive(s.replace(faults__mount_error_deg=(sc.MountError("cam2", tuple(one)),))).receiver.rig.cameras[1]
        assert _angle_deg(true[1].vehicle_from_camera[:3, :3].T @ r.vehicle_from_camera[:3, :3]) == pytest.approx(0.2, abs=1e-7), axis
    # the drive runs on that rig and counts the faults
    for k in range(3):
        d.step(k)
    f = d.metrics()["faults"]
    assert f["mount_error_deg"] == {"cam1": list(deg)} and f["focal_error_fraction"] == {"cam2": fraction}
    assert 0.02 < f["survey"]["rms_m"] < 0.04 and f["survey"]["std_m"] == 0.03


# --- 4. same answer twice; long drives, nothing lost --------------------------------------

SMALL_TOML = """
name = "small"
seed = 3
[drive]
source = "straight"
speed_kmh = 100.0
frames = 12
[lights]
count_per_row = 8
first_y_m = 10.0
[camera]
resolution_px = [900, 600]
[positioning]
solvers = ["paper_dlt", "rig"]
velocity = "tracker"
ids = "truth"  # constant lamps: the labelled oracle
"""


def _rerun_cli() -> str:
    import shutil

    cli_path = shutil.which("rerun") or str(ROOT / ".venv" / "bin" / "rerun")
    if not Path(cli_path).exists():
        pytest.skip("the rerun CLI is not installed")
    return cli_path


def _without_timings(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in ("timing_ms", "recording", "plot")}  # output paths differ


def test_same_scenario_and_seed_same_metrics_and_recording(tmp_path, capsys):
    import subprocess

    path = tmp_path / "small.toml"
    path.write_text(SMALL_TOML)
    runs = []
    for name in ("a", "b"):
        assert cli.main(["run", str(path), "--out", str(tmp_path / f"{name}.rrd"), "--metrics",
                         str(tmp_path / f"{name}.json"), "--quiet"]) == 0
        runs.append(json.loads((tmp_path / f"{name}.json").read_text()))
    assert _without_timings(runs[0]) == _without_timings(runs[1])
    out = subprocess.run([_rerun_cli(), "rrd", "compare", "--unordered", str(tmp_path / "a.rrd"), str(tmp_path / "b.rrd")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-1500:]
    # another seed: other noise, other numbers
    path.write_text(SMALL_TOML.replace("seed = 3", "seed = 4"))
    assert cli.main(["run", str(path), "--no-record", "--metrics", str(tmp_path / "c.json"), "--quiet"]) == 0
    other = json.loads((tmp_path / "c.json").read_text())
    assert other["solvers"]["rig"]["error_m"] != runs[0]["solvers"]["rig"]["error_m"]
    capsys.readouterr()


def test_results_do_not_depend_on_the_number_of_threads(tmp_path):
    import os
    import subprocess
    import sys

    path = tmp_path / "small.toml"
    path.write_text(SMALL_TOML)
    metrics = []
    for threads in ("1", "2"):
        env = {**os.environ, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads, "MKL_NUM_THREADS": threads,
               "RERUN_ANALYTICS": "0"}
        out = tmp_path / f"m{threads}.json"
        subprocess.run([sys.executable, "-m", "drive_sim.cli", "run", str(path), "--no-record", "--quiet", "--metrics",
                        str(out)], env=env, check=True, capture_output=True, timeout=300, cwd=ROOT)
        metrics.append(_without_timings(json.loads(out.read_text())))
    assert metrics[0] == metrics[1]
