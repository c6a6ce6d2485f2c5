"""``drive-sim bench``: the command runs, reports each stage, and rejects bad stages.
(Smoke test only: speed targets live in the benchmark output, not in tests.)"""

from __future__ import annotations

import json

from drive_sim import cli


def test_bench_render_and_solve_smoke(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--repeats", "1", "--stages", "render,solve", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["render"]["resolution_px"] == [3600, 2400] and res["render"]["n"] == 2  # both cameras
    assert {"rig", "rig, 20% wrong IDs", "paper_dlt", "poselib"} <= set(res["solve"])
    assert res["solve"]["rig"]["failures"] == 0 and res["solve"]["rig"]["p95_error_m"] < 0.05
    assert json.loads(out.read_text())["render"]["n"] == 2
    assert "render 3600x2400" in capsys.readouterr().out


def test_bench_rejects_unknown_stage(capsys):
    assert cli.main(["bench", "--repeats", "1", "--stages", "render,paint"]) == 2
    assert "unknown stage" in capsys.readouterr().err
