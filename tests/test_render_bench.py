"""``drive-sim bench``: the command runs, reports each stage, and rejects bad stages.
(Smoke test only: speed targets live in the benchmark output, not in tests.)"""

from __future__ import annotations

import argparse
import json

import pytest

from drive_sim import bench
from drive_sim.cli import InputError


def test_bench_render_and_solve_smoke(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = argparse.Namespace(scenario=None, repeats=1, stages="render,solve", out=str(out))
    res = bench.bench_command(args)
    assert res["render"]["resolution_px"] == [3600, 2400] and res["render"]["n"] == 2  # both cameras
    assert set(res["solve"]) == {"rig", "paper_dlt"}
    assert json.loads(out.read_text())["render"]["n"] == 2
    assert "render 3600x2400" in capsys.readouterr().out


def test_bench_rejects_unknown_stage():
    with pytest.raises(InputError, match="unknown stage"):
        bench.bench_command(argparse.Namespace(scenario=None, repeats=1, stages="render,paint", out=None))
