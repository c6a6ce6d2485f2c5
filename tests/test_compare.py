"""drive_sim.compare: a small run gives both solvers' figures (PoseLib optional)."""

from __future__ import annotations

import argparse
import json

import pytest

from drive_sim import compare


def test_small_compare_run(tmp_path, capsys):
    pytest.importorskip("poselib")
    out = tmp_path / "cmp.json"
    compare.compare_command(argparse.Namespace(frames=8, seed=0, out=str(out)))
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
            assert 0.8 < case["ratio_p95_rig_over_poselib"] < 1.25, (name, case["ratio_p95_rig_over_poselib"])
    # PoseLib has no rotation during readout: 0.2 rad/s costs it ~10 cm, the rig solver
    # (gyro) keeps its straight-road figure
    yaw = result["cases"]["yaw_rate_0.2"]
    assert yaw["rig"]["p50_m"] < 0.7 * yaw["poselib"]["p50_m"]
    assert "rig/PoseLib" in table and "poselib" in table


def test_compare_without_poselib(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_poselib(name, *args, **kwargs):
        if name == "poselib":
            raise ImportError("no poselib")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_poselib)
    result = compare.compare(frames=2, seed=0)
    assert not result["poselib"]
    assert all("poselib" not in case for case in result["cases"].values())
    assert "rig only" in compare.format_table(result)
