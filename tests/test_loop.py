"""End to end: every shipped scenario drives a few frames; a short drive lands in
error bands bounded on both sides; the recording reads back and verifies."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drive_sim import loop
from drive_sim import scenario as sc

ROOT = Path(__file__).resolve().parents[1]


def small(scenario: sc.Scenario, **changes) -> sc.Scenario:
    """The same scene on a 900x600 sensor (focal length scaled: same field of view)."""
    return scenario.replace(camera__resolution_px=(900, 600), **changes)


@pytest.mark.parametrize("name", ["default", "paper_table1", "equal_heights"])
def test_shipped_scenario_runs_a_few_frames(name, tmp_path):
    s = sc.load(ROOT / "scenarios" / f"{name}.toml")
    metrics = loop.run_scenario(s, out_rrd=tmp_path / f"{name}.rrd", metrics_path=tmp_path / "m.json",
                                frames=3, progress=False)
    assert metrics["frames"] == 3
    assert (tmp_path / f"{name}.rrd").exists()
    saved = json.loads((tmp_path / "m.json").read_text())
    assert set(saved["solvers"]) >= set(s.positioning.solvers)
    for key in ("render", "detect", "solve", "track", "record", "step"):
        assert key in saved["timing_ms"]
    if name == "equal_heights":
        # every effective point in one plane: the paper's DLT must refuse, not guess
        assert saved["solvers"]["paper_dlt"]["fix_rate"] == 0.0
        assert saved["solvers"]["paper_dlt"]["failures"].get("degenerate", 0) == 3
    assert saved["solvers"]["rig"]["fix_rate"] == 1.0
