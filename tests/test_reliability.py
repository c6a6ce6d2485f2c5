"""Reliability (issue 11): bad input refused cleanly, faults survived, same answer twice.

Sections:
1. Bad input gets one clear line (exit 2), and nothing else happens
2. Property tests: mutated scenario and OBS.json files run or fail in exactly that way
3. Faults survived (the scenario's [faults] table)
4. Same answer twice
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
from drive_sim import scenario as sc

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


# A valid, small, fast scenario: 240x160 px, 6 lamps a row, 3 frames of a straight drive.
BASE = {
    "name": "mut",
    "seed": 3,
    "drive": {"source": "straight", "speed_kmh": 100.0, "frames": 3, "frame_rate_hz": 10.0},
    "lights": {"count_per_row": 6, "first_y_m": 10.0},
    "camera": {"resolution_px": [240, 160], "exposure_s": 0.0005},
    "positioning": {"solvers": ["paper_dlt", "rig"], "velocity": "tracker"},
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
    "30 Hz with a 50 ms readout": ({"drive": {"frame_rate_hz": 30.0}}, ["frame_rate_hz", "no rolling-shutter sensor", "19.8 Hz"]),
    "exposure longer than the frame period": ({"camera": {"exposure_s": 0.2}}, ["frame_rate_hz", "exposure 200 ms"]),
    "lamps behind every camera": ({"lights": {"first_y_m": -2000.0}}, ["lights", "behind every camera"]),
    "sensor too big for memory": ({"camera": {"resolution_px": [20000, 20000]}, "drive": {"frames": 3}}, ["GiB of memory", "limit"]),
    "unknown solver": ({"positioning": {"solvers": ["rig", "magic"]}}, ["positioning.solvers", "unknown solver 'magic'"]),
    "tracker speed without a tracker": ({"tracking": {"enabled": False}}, ["positioning.velocity", "tracking"]),
}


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
                 ["bench", "--scenario", path, "--stages", "solve", "--repeats", "1"]):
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
    from drive_sim.synthetic import observe
    from drive_sim.trajectory import ConstantTurn
    from positioning import obsfile

    s = sc.Scenario()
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
