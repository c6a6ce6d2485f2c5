"""End to end: every shipped scenario drives a few frames; a short drive lands in
error bands bounded on both sides; the recording reads back and verifies."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drive_sim.run import loop
from drive_sim.world import scenario as sc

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
    if saved["ids"]["mode"] == "decode":
        # the receiver decodes the IDs first: its first fix comes from the first lamps it
        # decoded (the default drive: after 2 frames, 0.2 s), then every frame is fixed
        assert saved["ids"]["time_to_first_fix_s"] <= 0.2 + 1e-9
        assert saved["ids"]["fix_rate_after_first_fix"] == 1.0
    else:
        assert saved["solvers"]["rig"]["fix_rate"] == 1.0


def test_short_default_drive_lands_in_its_error_bands():
    """30 frames (3 s) of the default drive at full resolution, speedometer 10 % high."""
    s = sc.load(ROOT / "scenarios" / "default.toml")
    m = loop.run_scenario(s, frames=30, record=False, progress=False)
    rig, kal, dlt = (m["solvers"][n] for n in ("rig", "kalman", "paper_dlt"))
    # decoded IDs: the first two frames have none yet (the first lamps decode at frame 2);
    # from the first fix on every frame is fixed
    assert m["ids"]["time_to_first_fix_s"] <= 0.2 + 1e-9 and m["ids"]["fix_rate_after_first_fix"] == 1.0
    assert rig["fixes"] == kal["fixes"] == 28
    # rendered, detected centroids at 16-250 m with the tracker's bias-corrected speed:
    # ~0.5 cm mean; the first frames use the raw, 10 %-high speedometer (~3-4 cm).
    # Below 1 mm would mean the receiver was handed truth.
    assert 0.001 < rig["error_m"]["mean"] < 0.02
    assert 0.002 < rig["error_m"]["p95"] < 0.05
    assert rig["error_m"]["max"] < 0.10
    # the filter does not make it worse
    assert 0.001 < kal["error_m"]["p95"] < rig["error_m"]["p95"] * 1.5
    # lateral and vertical errors are far smaller than along-road (paper Fig. 12)
    assert rig["error_m"]["mean_abs_x"] < rig["error_m"]["mean_abs_y"]
    # the paper's DLT is poorly conditioned on these frames (DESIGN.md): its 10 px gate
    # turns many solves into typed failures. With the physical camera (area coverage,
    # far lamps detected to ~350 m, centroids ~0.1 px) it passed the gate in half of
    # the 30 frames at 1/2000 s; with the one-row exposure that shows the stripes (24x less
    # light: fewer far lamps, noisier centroids) in none of them (3 % over the whole drive)
    assert dlt["fix_rate"] < 0.2
    assert set(dlt["failures"]) <= {"high_residual", "degenerate", "no_prior"} and dlt["failures"].get("high_residual", 0) >= 6
    assert dlt["error_m"]["max"] is None or dlt["error_m"]["max"] < 0.5  # what it does return is not metres off
    # consistency: a NEES mean far above 3 is an overconfident filter
    assert 0.3 < m["tracking"]["nees_mean"] < 10.0


def test_recording_reads_back(tmp_path):
    from drive_sim.output.record import entity_paths, read_scalars

    s = sc.load(ROOT / "scenarios" / "equal_heights.toml")
    path = tmp_path / "eq.rrd"
    m = loop.run_scenario(s, out_rrd=path, frames=6, progress=False)
    paths = entity_paths(str(path))
    for entity in ("world/lamps", "world/vehicle", "world/vehicle/cam1/image", "world/vehicle/cam2/image",
                   "metrics/error/total/rig", "log"):
        assert entity in paths, entity
    t, v = read_scalars(str(path), "metrics/error/total/rig")
    assert len(t) == 6  # one row per frame: the rig solver fixed every frame
    assert abs(float(v[-1]) - 0.0) < 0.1
    # the paper DLT never fixed (degenerate): its error series has no rows
    assert "metrics/error/total/paper_dlt" not in paths or len(read_scalars(str(path), "metrics/error/total/paper_dlt")[0]) == 0
    assert m["solvers"]["paper_dlt"]["failures"] == {"degenerate": 6}


def test_observations_export_and_solve_again(tmp_path):
    """`run --obs` writes what the receiver saw; `solve` positions it again offline."""
    from drive_sim import cli

    obs, fixes = tmp_path / "obs.json", tmp_path / "fixes.json"
    s = sc.load(ROOT / "scenarios" / "equal_heights.toml")
    m = loop.run_scenario(s, frames=3, record=False, progress=False, obs_path=obs)
    assert m["solvers"]["rig"]["fix_rate"] == 1.0
    assert cli.main(["solve", str(obs), "--out", str(fixes), "--solvers", "rig,paper_dlt"]) == 0
    out = json.loads(fixes.read_text())
    assert len(out["frames"]) == 3
    drive = loop.Drive(s)
    for k, frame in enumerate(out["frames"]):
        online = drive.step(k).fixes["rig"]
        assert frame["t_s"] == pytest.approx(drive.times[k] + s.camera.exposure_s / 2)  # mid row-0 exposure
        assert frame["fixes"]["paper_dlt"]["error"].startswith("degenerate")
        # offline (no tracker: speedometer, no priors) the rig fix stays within a few cm
        # of the online one (tracker speed from frame 2 on); it is not the same number
        gap = np.linalg.norm(np.array(frame["fixes"]["rig"]["position_m"]) - online.position_m)
        assert gap < 0.03, (k, gap)


def test_poselib_is_a_scenario_solver(tmp_path):
    """A registered solver is selectable in a scenario: PoseLib rides along the drive,
    recorded and in the metrics like the others."""
    pytest.importorskip("poselib")
    # IDs from the oracle: this is about the solver registry, not about when IDs arrive
    s = sc.load(ROOT / "scenarios" / "default.toml").replace(positioning__solvers=("rig", "poselib"),
                                                            positioning__ids="truth")
    m = loop.run_scenario(s, out_rrd=tmp_path / "p.rrd", frames=4, progress=False)
    assert m["solvers"]["poselib"]["fix_rate"] == 1.0
    # same speed source (the tracker's, the speedometer's before it starts) and Lemma 1:
    # centimetres like the rig solver, never metres
    assert 0.0005 < m["solvers"]["poselib"]["error_m"]["max"] < 0.10


def test_solvers_command_lists_the_registry(capsys):
    from drive_sim import cli
    from positioning import solvers

    assert cli.main(["solvers"]) == 0
    out = capsys.readouterr().out
    for name in solvers.NAMES:
        assert f"\n{name} " in out
    assert "heading" in out and "poselib" in out


def test_the_pipelined_drive_is_the_stepped_drive():
    """run_scenario renders frame k + 1 on another thread while the receiver works on
    frame k: the metrics are those of stepping the drive frame by frame (a camera blind
    for a while, so the frames' faults are in play)."""
    s = sc.load(ROOT / "scenarios" / "faults" / "both_blind.toml").replace(
        camera__resolution_px=(900, 600), positioning__ids="truth")
    piped = loop.run_scenario(s, frames=25, record=False, progress=False)
    d = loop.Drive(s)
    for k in range(25):
        d.step(k)
    stepped = d.metrics()
    for m in (piped, stepped):
        m.pop("timing_ms")
    assert piped == stepped
    assert piped["solvers"]["rig"]["fixes"] > 10  # the case is real: it positions
