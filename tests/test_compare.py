"""drive_sim.studies.compare: a small run gives both solvers' figures (PoseLib optional)."""

from __future__ import annotations

import json

import pytest

from drive_sim import cli
from drive_sim.studies import compare


def test_small_compare_run(tmp_path, capsys):
    pytest.importorskip("poselib")
    out = tmp_path / "cmp.json"
    assert cli.main(["compare", "--frames", "8", "--seed", "0", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert set(result["cases"]) == {"clean", "wrong_ids_20pct", "yaw_rate_0.2", "exact_speed"}
    for name, case in result["cases"].items():
        for solver in ("rig", "poselib"):
            s = case[solver]
            assert s["failures"] == 0, (name, solver)
            # 10 % speedometer error at 100 km/h: a few cm for both (bias x readout lag),
            # ~1 cm with the exact speed;
            # PoseLib ~10 cm in the turn (below); never metres, never suspiciously exact
            assert 0.001 < s["p50_m"] < 0.15, (name, solver, s)
            assert s["ms_per_solve"] > 0
        if name != "yaw_rate_0.2":
            # on a straight road both solve the same model from the same points: on a par
            assert 0.8 < case["ratio_p95"] < 1.25, (name, case["ratio_p95"])
    # PoseLib gets the rotation during readout through compensation (the gyro, Lemma 1
    # with the turn): both keep the straight-road figure at 0.2 rad/s
    yaw = result["cases"]["yaw_rate_0.2"]
    assert 0.7 < yaw["ratio_p95"] < 1.4, yaw
    assert "rig/poselib p95" in table and "poselib" in table


def test_compare_without_poselib(no_poselib):
    result = compare.compare(frames=2, seed=0)
    assert result["solvers"] == ["rig"] and "compare" in result["unavailable"]["poselib"]
    assert all("poselib" not in case for case in result["cases"].values())
    assert "poselib left out" in cli.compare_table(result)
