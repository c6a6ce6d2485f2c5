"""``drive-sim bench``: the command runs on a shipped scenario and its JSON is complete.
(Smoke test only: speed targets live in the benchmark's output, never in tests.)"""

from __future__ import annotations

import json
from pathlib import Path

from drive_sim import cli
from drive_sim.studies.bench import STAGE_KEYS

ROOT = Path(__file__).resolve().parents[1]


def test_bench_quick_json_is_complete(tmp_path, capsys):
    """--quick on the default scenario (highway-env traffic and lane changes): every
    stage the issue names, each a positive median (PoseLib's only where it is installed)."""
    import importlib.util

    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--quick", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert {"machine", "stages_ms", "receiver_ms", "step_hz", "step_hz_recording", "drive_s", "drive_s_recording",
            "peak_rss_mb"} <= set(res)
    assert set(res["stages_ms"]) == set(STAGE_KEYS)
    for stage, ms in res["stages_ms"].items():
        if stage == "solve_poselib" and importlib.util.find_spec("poselib") is None:
            continue
        assert ms is not None and ms > 0, stage
    assert res["receiver_ms"] > res["stages_ms"]["detect"] > 0  # both cameras' detection is inside the receiver
    assert res["step_hz"] > 0 and res["step_hz_recording"] > 0 and res["peak_rss_mb"] > 100
    assert {"cores", "load_average", "numpy", "opencv", "rerun"} <= set(res["machine"])
    assert "receiver" in capsys.readouterr().out


def test_bench_rejects_unknown_stage(capsys):
    assert cli.main(["bench", "--quick", "--stages", "reference,paint"]) == 2
    assert "unknown stage" in capsys.readouterr().err
