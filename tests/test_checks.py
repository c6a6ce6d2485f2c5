"""Error bounds as exit codes (``[[check]]``, ``drive-sim run --check``), the
scenario list, help texts, progress in a log, the PNG beside the recording."""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drive_sim import cli
from drive_sim.run import checks, loop
from drive_sim.world import scenario as sc
from drive_sim.output.progress import LineProgress, progress

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "scenarios" / "default.toml"


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "drive_sim.cli", *args], capture_output=True, text=True, cwd=cwd)


def _with_checks(tmp_path, *tables: str) -> Path:
    """A copy of the default scenario whose [[check]] tables are replaced by ``tables``."""
    text = DEFAULT.read_text()
    text = text[:text.index("[[check]]")] + "\n".join(tables)
    path = tmp_path / "default_copy.toml"
    path.write_text(text)
    return path


def test_default_drive_meets_its_bounds(tmp_path):
    """Acceptance: the whole default drive (121 frames, ~12 s) with --check exits 0."""
    proc = _cli("run", str(DEFAULT), "--check", "--out", str(tmp_path / "d.rrd"))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lines = [line for line in proc.stdout.splitlines() if line.startswith("check ")]
    assert len(lines) == 7 and all(line.endswith(": pass") for line in lines), lines
    assert "check solvers.rig.error_m.p95 = " in proc.stdout
    assert (tmp_path / "d.rrd").exists() and (tmp_path / "d.png").exists()


def test_unmeetable_bound_exits_1_naming_the_metric(tmp_path, capsys):
    path = _with_checks(tmp_path,
                        '[[check]]\nmetric = "solvers.rig.error_m.p95"\nmax = 0.00001\n',  # 10 um: no solver gets there
                        '[[check]]\nmetric = "solvers.rig.fix_rate"\nmin = 0.5\nmax = 1.0\n')
    code = cli.main(["run", str(path), "--frames", "5", "--check", "--no-record", "--quiet",
                     "--metrics", str(tmp_path / "m.json")])
    out = capsys.readouterr().out
    assert code == 1
    failed = [line for line in out.splitlines() if line.endswith("FAIL")]
    assert len(failed) == 1 and failed[0].startswith("check solvers.rig.error_m.p95 = ") and "<= 1e-05" in failed[0]
    assert sum(line.endswith(": pass") for line in out.splitlines()) == 2  # fix rate: min and max
    # the value printed is the metrics file's value
    metrics = json.loads((tmp_path / "m.json").read_text())
    assert f"= {metrics['solvers']['rig']['error_m']['p95']:.4g} " in failed[0]


def test_unknown_metric_is_bad_input_before_the_drive(tmp_path):
    path = _with_checks(tmp_path, '[[check]]\nmetric = "solvers.rig.error_m.p59"\nmax = 0.03\n')
    out = tmp_path / "rec" / "d.rrd"
    proc = _cli("run", str(path), "--frames", "5", "--check", "--out", str(out), "--metrics", str(tmp_path / "m.json"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "check[0].metric: unknown metric 'solvers.rig.error_m.p59'" in lines[0]
    assert "solvers.rig.error_m.p95" in lines[0]  # the close match is offered
    assert not out.exists() and not out.with_name("d.partial.rrd").exists() and not (tmp_path / "m.json").exists()
    assert "frames" not in proc.stdout  # no drive ran


def test_check_without_bounds_is_bad_input(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text('name = "plain"\n[drive]\nframes = 1\nsource = "straight"\n[positioning]\nids = "truth"\n')
    proc = _cli("run", str(path), "--check", "--no-record")
    assert proc.returncode == 2 and "has no [[check]] entries" in proc.stderr


@pytest.mark.parametrize("table, message", [
    ({"metric": "solvers.rig.error_m.p95"}, "check[0]: give max, min, max_metric or several"),
    ({"metric": "solvers.rig.error_m.p95", "max_metric": "solvers..p95"}, "check[0].max_metric: must be a dotted path"),
    ({"metric": "solvers..p95", "max": 1.0}, "check[0].metric: must be a dotted path"),
    ({"metric": "solvers.rig.fix_rate", "min": 0.9, "max": 0.5}, "check[0]: min 0.9 is above max 0.5"),
    ({"metric": "solvers.rig.fix_rate", "maximum": 0.5}, "check[0].maximum: unknown key"),
    ({"metric": "solvers.rig.fix_rate", "max": "low"}, "check[0].max: must be a number"),
])
def test_bad_check_tables_fail_in_one_line(table, message):
    with pytest.raises(sc.ScenarioError) as info:
        sc.from_dict({"drive": {"frames": 1}, "positioning": {"ids": "truth"}, "check": [table]}, "bad.toml")
    text = str(info.value)
    assert text.startswith("bad.toml") and message in text and "\n" not in text


def test_paths_are_the_metrics_structure(tmp_path):
    """The skeleton checked before the drive has exactly the numeric leaves of a real run."""
    s = sc.load(ROOT / "scenarios" / "equal_heights.toml")
    skeleton = loop.Drive(s).metrics()
    metrics = loop.run_scenario(s, frames=2, record=False, progress=False)
    assert checks.metric_paths(skeleton) == checks.metric_paths(metrics)
    assert "solvers.rig.error_m.p95" in checks.metric_paths(skeleton)
    # failure counts: the real count where it happened, 0 where it did not
    assert checks.value_of(metrics, "solvers.paper_dlt.failures.degenerate") == 2.0
    assert checks.value_of(metrics, "solvers.rig.failures.degenerate") == 0.0


def test_a_bound_by_another_metric_of_the_drive():
    metrics = {"solvers": {"rig": {"error_m": {"p95": 0.0135}}, "kalman": {"error_m": {"p95": 0.0064}},
                           "dlt": {"error_m": {"p95": None}}}}
    below = checks.Check("solvers.kalman.error_m.p95", max_metric="solvers.rig.error_m.p95")
    (outcome,) = checks.evaluate([below], metrics)
    assert outcome.passed and outcome.line() == ("check solvers.kalman.error_m.p95 = 0.0064 <= 0.0135 "
                                                 "(max: solvers.rig.error_m.p95): pass")
    above = checks.Check("solvers.rig.error_m.p95", max=0.03, max_metric="solvers.kalman.error_m.p95")
    assert [o.passed for o in checks.evaluate([above], metrics)] == [True, False]
    (none,) = checks.evaluate([checks.Check("solvers.rig.error_m.p95", max_metric="solvers.dlt.error_m.p95")], metrics)
    assert not none.passed and none.line().endswith("<= none (max: solvers.dlt.error_m.p95): FAIL")
    assert checks.describe([below]) == "kalman.error_m.p95 <= rig.error_m.p95"
    with pytest.raises(checks.InputError, match=r"x.toml: check\[0\].max_metric: unknown metric 'solvers.rig.error_m.p59'"):
        checks.validate_paths([checks.Check("solvers.kalman.error_m.p95", max_metric="solvers.rig.error_m.p59")],
                              metrics, "x.toml")


def test_no_value_fails_its_bound():
    metrics = {"solvers": {"dlt": {"error_m": {"p95": None}, "fix_rate": 0.0, "failures": {}}}}
    (outcome,) = checks.evaluate([checks.Check("solvers.dlt.error_m.p95", max=1.0)], metrics)
    assert not outcome.passed and outcome.line() == "check solvers.dlt.error_m.p95 = none <= 1 (max): FAIL"


def test_scenarios_lists_every_shipped_file(capsys):
    assert cli.main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    shipped = sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))
    assert [line.split()[0] for line in lines] == shipped
    default = next(line for line in lines if line.startswith("default "))
    assert "highway-env" in default and "121 frames" in default and "rig.error_m.p95 <= 0.03" in default
    for line in lines:  # every shipped scenario carries bounds
        assert "checks: " in line and "no checks" not in line


def test_every_option_shows_its_default_and_help_states_exit_codes():
    parser = cli.build_parser()
    assert "130 SIGINT (Ctrl-C), 143 SIGTERM, 129 SIGHUP" in parser.format_help()
    assert "1 a --check bound failed" in parser.format_help()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for name, p in sub.choices.items():
        text = p.format_help()
        assert "2 bad input" in text, name
        for action in p._actions:
            if action.option_strings and action.dest != "help":
                shown = p.formatter_class("x")._get_help_string(action)  # the help as --help prints it
                assert "default" in shown or "required" in shown, (name, action.option_strings, shown)


def test_progress_in_a_log_is_a_line_every_few_percent():
    log = io.StringIO()  # not a terminal
    bar = progress(121, "default", stream=log)
    assert isinstance(bar, LineProgress)
    for k in range(121):
        bar.update(1)
        bar.set_postfix_str("rig 0.4 cm")
    bar.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert 15 <= len(lines) <= 21  # every 5 %: 20 lines, not 121
    assert lines[-1].startswith("default: 100% (121/121 frames,") and lines[-1].endswith("rig 0.4 cm")
    assert lines[0].startswith("default: 5% (7/121 frames")
    silent = io.StringIO()
    progress(10, "x", enabled=False, stream=silent).update(10)
    assert silent.getvalue() == ""


def test_a_progress_line_is_written_whole():
    """Each line goes out in one write with its newline: a signal between two writes
    (the interruption raises in its handler) cannot leave the next message on the line."""
    class Writes(io.StringIO):
        def __init__(self):
            super().__init__()
            self.calls = []

        def write(self, text):
            self.calls.append(text)
            return super().write(text)

    log = Writes()
    bar = progress(40, "d", stream=log)
    for _ in range(40):
        bar.update(1)
    assert len(log.calls) == 20 and all(c.startswith("d: ") and c.endswith("\n") for c in log.calls)


def test_png_beside_the_recording(tmp_path):
    import cv2

    s = sc.load(ROOT / "scenarios" / "equal_heights.toml")
    m = loop.run_scenario(s, out_rrd=tmp_path / "eq.rrd", frames=3, progress=False)
    assert m["plot"] == str(tmp_path / "eq.png")
    image = cv2.imread(m["plot"])
    assert image.shape == (600, 800, 3)
    assert image.std() > 10  # drawn, not blank
    assert not list(tmp_path.glob("*.partial.*"))
    assert np.all(image[0, 0] == 255)  # white figure background (Agg default)
