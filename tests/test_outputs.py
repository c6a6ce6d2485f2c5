"""Output paths are checked before the work (issue 24, ``drive_sim.output.outputs``): a path
that cannot be written is one line naming the option and the path, exit code 2, before
any input is read or any frame driven; outputs are written whole or not at all."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from drive_sim import cli
from drive_sim.output.outputs import replacing

ROOT = Path(__file__).resolve().parents[1]
# /proc is a folder that os.access calls writable but that takes no new file
pytestmark = pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs Linux's /proc")
NOWHERE = "no/such/input"  # every input missing: the output check must come first

# every command's output options, each given /proc/x (a file there cannot be created)
COMMANDS = [
    (["run", NOWHERE], "--out", "x.rrd"),
    (["run", NOWHERE], "--metrics", "x.json"),
    (["run", NOWHERE], "--obs", "x.json"),
    (["run", NOWHERE], "--export", "x"),
    (["replay", NOWHERE], "--out", "x.json"),
    (["replay", NOWHERE], "--rrd", "x.rrd"),
    (["replay", NOWHERE], "--metrics", "x.json"),
    (["solve", NOWHERE], "--out", "x.json"),
    (["render", NOWHERE], "--out", "x"),
    (["decode", NOWHERE, "--row-time-s", "2e-5"], "--out", "x.json"),
    (["locate", NOWHERE, "--camera", NOWHERE, "--lamps", NOWHERE], "--out", "x.json"),
    (["bench"], "--json", "x.json"),
    (["compare"], "--out", "x.json"),
    (["sweep", "speed", "--quick"], "--out", "x"),
]


@pytest.mark.parametrize("argv, option, name", COMMANDS, ids=[f"{c[0][0]} {c[1]}" for c in COMMANDS])
def test_an_output_that_cannot_be_written_is_one_line_before_anything(argv, option, name, capsys):
    assert cli.main([*argv, option, f"/proc/{name}"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [f"drive-sim: error: {option} /proc/{name}: cannot write in /proc: "
                                f"{os.strerror(2)}"], err  # ENOENT: /proc takes no new file


def test_a_folder_that_cannot_be_created_or_a_folder_for_a_file(tmp_path, capsys):
    assert cli.main(["run", NOWHERE, "--metrics", "/proc/sub/m.json"]) == 2
    assert capsys.readouterr().err.startswith("drive-sim: error: --metrics /proc/sub/m.json: cannot create the folder "
                                              "/proc/sub: ")
    assert cli.main(["run", NOWHERE, "--metrics", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"drive-sim: error: --metrics {tmp_path}: is a folder, need a file path\n"
    (tmp_path / "file").write_text("")
    assert cli.main(["sweep", "speed", "--out", str(tmp_path / "file")]) == 2
    assert capsys.readouterr().err == f"drive-sim: error: --out {tmp_path / 'file'}: exists and is not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # no probe left behind


def test_the_refusal_comes_before_the_heavy_imports():
    """Measured 0.07 s from the shell on a quiet 2-core machine: the refusal comes before
    the scenario, SciPy, OpenCV and Rerun are imported (1.5 s and more)."""
    code = ("import sys; from drive_sim import cli; rc = cli.main(['run', 'scenarios/default.toml', '--metrics', "
            "'/proc/m.json']); print(rc, sorted(m for m in ('scipy', 'cv2', 'rerun', 'drive_sim.world.scenario') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert out.stdout.strip() == "2 []", out
    assert out.stderr.startswith("drive-sim: error: --metrics /proc/m.json: cannot write in /proc")


def test_replacing_writes_the_file_whole_or_not_at_all(tmp_path):
    target = tmp_path / "plot.png"
    with pytest.raises(RuntimeError):
        with replacing(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".png"  # a writer picking its format by the name
            tmp.write_bytes(b"half a pict")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []  # no half file, no temporary left
    target.write_bytes(b"old")
    with replacing(target) as tmp:
        tmp.write_bytes(b"new")
        assert target.read_bytes() == b"old"  # readers see the old file until the rename
    assert target.read_bytes() == b"new" and list(tmp_path.iterdir()) == [target]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # as a plain open() would make it
