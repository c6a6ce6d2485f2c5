"""Library errors name scenario keys, files and parameters; the command layer names its
own flags (``drive_sim.errors.ArgumentError``, each command's ``arguments``)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from drive_sim import cli
from drive_sim.errors import ArgumentError

ROOT = Path(__file__).resolve().parents[1]
FLAG = re.compile(r"(^|[\s(:'\"`])--[a-z]")


def test_an_argument_error_names_parameters_or_the_options_given_for_them():
    exc = ArgumentError("serve_web", "port 9090 is in use; choose another with {web_port} PORT")
    assert str(exc) == "serve_web: port 9090 is in use; choose another with web_port PORT"
    assert exc.naming({"serve_web": "--serve-web", "web_port": "--web-viewer-port"}) == \
        "--serve-web: port 9090 is in use; choose another with --web-viewer-port PORT"
    assert isinstance(exc, ValueError)  # an InputError: exit code 2 in the command layer


def _raised_strings(path: Path):
    """Every string literal of ``path`` that can end up in an error: inside a ``raise``,
    or anywhere in a function that raises (a hint built first), its docstring aside."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            scope = node.exc
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and any(
                isinstance(n, ast.Raise) for n in ast.walk(node)):
            scope = node
        else:
            continue
        doc = ast.get_docstring(scope, clean=False) if not isinstance(scope, ast.expr) else None
        for sub in ast.walk(scope):
            if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and sub.value != doc:
                yield sub.lineno, sub.value


def test_library_errors_name_no_command_line_flag():
    found = []
    for package in ("drive_sim", "positioning"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path == ROOT / "drive_sim" / "cli.py":  # the command layer owns its flags
                continue
            found += [f"{path.relative_to(ROOT)}:{line}: {text}" for line, text in _raised_strings(path)
                      if FLAG.search(text)]
    assert not found, "\n".join(found)


def test_a_time_after_the_drive_names_the_parameter_in_the_library_and_the_flag_in_the_command(tmp_path, capsys):
    from drive_sim.camera import render
    from drive_sim.world.scenario import load

    scenario = ROOT / "scenarios" / "default.toml"
    with pytest.raises(ArgumentError, match=r"^at_s: 100 s is after the drive's last frame start \(12 s, "):
        render.write_frames(load(scenario), 100.0, tmp_path / "frames")
    assert cli.main(["render", str(scenario), "--at-s", "100", "--out", str(tmp_path / "frames")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drive-sim: error: --at-s: 100 s is after the drive's last frame start (12 s, "), err
    assert not (tmp_path / "frames").exists()


def test_a_bad_scheduler_names_the_parameter_in_the_library():
    from drive_sim.studies import sweep

    with pytest.raises(ArgumentError, match=r"^scheduler: expected tcp://HOST:PORT, got 'http://x:1'$"):
        sweep.check_scheduler("http://x:1")


def test_library_output_checks_say_what_the_file_is(tmp_path):
    from drive_sim.errors import InputError
    from drive_sim.output.outputs import check_export_dir

    (tmp_path / "log").mkdir()
    (tmp_path / "log" / "x").write_text("")
    with pytest.raises(InputError, match=r"^export folder .*log: exists and is not an empty folder"):
        check_export_dir(tmp_path / "log")
    with pytest.raises(InputError, match=r"^--export .*log: exists and is not an empty folder"):
        check_export_dir(tmp_path / "log", "--export")  # the command layer passes its option
