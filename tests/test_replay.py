"""Logged drives: `drive-sim run --export DIR` writes what the car would have logged,
`drive-sim replay DIR` runs the receiver alone on it and gets the drive's own answers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from drive_sim import cli
from drive_sim.run import loop
from drive_sim.world import scenario as sc

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The default drive (decoded IDs, full resolution) for 10 frames, exported, with its
    OBS.json and metrics."""
    tmp = tmp_path_factory.mktemp("export")
    s = sc.load(ROOT / "scenarios" / "default.toml")
    metrics = loop.run_scenario(s, frames=10, record=False, progress=False, obs_path=tmp / "obs.json",
                                export_dir=tmp / "log")
    return tmp, metrics


def test_replay_of_an_exported_drive_gives_the_drives_fixes_and_track(exported, tmp_path):
    tmp, drive_metrics = exported
    out, metrics, rrd = tmp_path / "fixes.json", tmp_path / "replay.json", tmp_path / "replay.rrd"
    assert cli.main(["replay", str(tmp / "log"), "--out", str(out), "--metrics", str(metrics), "--rrd", str(rrd),
                     "--quiet"]) == 0
    # the drive's own per-frame answers: its OBS.json positioned by its own receiver
    # (tests/test_obsfile.py: exactly the drive's fixes and track)
    assert cli.main(["solve", str(tmp / "obs.json"), "--out", str(tmp_path / "solved.json")]) == 0
    replayed = json.loads(out.read_text())["frames"]
    solved = json.loads((tmp_path / "solved.json").read_text())["frames"]
    assert len(replayed) == len(solved) == 10
    assert replayed == solved  # every fix, failure, track and note, to the last bit
    assert sum("track" in e for e in replayed) >= 7  # the case is real: decoded, fixed, tracked
    m = json.loads(metrics.read_text())
    assert m["scored"] and m["solvers"] == drive_metrics["solvers"]  # scored by the drive's scorer
    assert m["tracking"]["error_m"] == drive_metrics["tracking"]["error_m"]
    # the NEES mean: the same per-frame values, summed over arrays of another length
    assert m["tracking"]["nees_mean"] == pytest.approx(drive_metrics["tracking"]["nees_mean"], rel=1e-12)
    from drive_sim.output.record import entity_paths

    paths = entity_paths(rrd)
    assert {"world/vehicle/cam1/image", "world/trajectory/rig", "world/trajectory/truth"} <= paths


def test_the_log_holds_what_a_car_logs(exported):
    tmp, _ = exported
    log = tmp / "log"
    assert sorted(p.name for p in log.iterdir()) == ["cam1", "cam2", "frames.csv", "lamps.csv", "receiver.toml",
                                                     "rig.yaml", "sensors.csv", "truth.csv"]
    assert len(list((log / "cam1").glob("*.png"))) == 10
    assert (log / "lamps.csv").read_text().splitlines()[0] == "id,x_m,y_m,z_m,code"  # the broadcast codes
    assert not (tmp / "log.partial").exists()


def test_replay_without_truth_positions_only(exported, tmp_path):
    import shutil

    tmp, drive_metrics = exported
    log = tmp_path / "log"
    shutil.copytree(tmp / "log", log)
    (log / "truth.csv").unlink()
    metrics = tmp_path / "m.json"
    assert cli.main(["replay", str(log), "--metrics", str(metrics), "--quiet"]) == 0
    m = json.loads(metrics.read_text())
    assert not m["scored"]
    assert m["solvers"]["rig"]["fix_rate"] == drive_metrics["solvers"]["rig"]["fix_rate"] > 0.5
    assert m["solvers"]["rig"]["error_m"]["p95"] is None  # nothing to score against


@pytest.mark.parametrize("break_it, message", [
    (lambda log: (log / "cam2" / "000004.png").unlink(), "frames.csv: line 11: file: cam2/000004.png is missing"),
    (lambda log: (log / "frames.csv").write_text("frame,camera,file\n"), "frames.csv: line 1: t_s: missing column"),
    (lambda log: (log / "sensors.csv").write_text((log / "sensors.csv").read_text().replace(",0.0006", ",x0.0006", 1)),
     "sensors.csv: line 2: yaw_rate_rps: needs a number"),
    (lambda log: (log / "lamps.csv").write_text((log / "lamps.csv").read_text() + "1,0.0,0.0,7.0,1\n"), "lamps.csv: line"),
    (lambda log: (log / "rig.yaml").write_text((log / "rig.yaml").read_text().replace("image_width: 3600", "image_width: wide", 1)),
     "rig.yaml: cameras[0].image_width"),
    (lambda log: (log / "cam1" / "000003.png").write_bytes(b"not a png"), "000003.png: cannot read the image"),
])
def test_a_broken_log_is_one_line_exit_2_and_nothing_written(exported, tmp_path, capsys, break_it, message):
    import shutil

    tmp, _ = exported
    log = tmp_path / "log"
    shutil.copytree(tmp / "log", log)
    break_it(log)
    out = tmp_path / "fixes.json"
    assert cli.main(["replay", str(log), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("drive-sim: error: ") and message in err[0], err
    assert not out.exists()


def test_export_into_a_folder_in_use_is_refused_before_the_drive(tmp_path, capsys):
    (tmp_path / "log").mkdir()
    (tmp_path / "log" / "old.txt").write_text("x")
    code = cli.main(["run", str(ROOT / "scenarios" / "default.toml"), "--no-record", "--quiet", "--frames", "1",
                     "--export", str(tmp_path / "log")])
    assert code == 2 and "not an empty folder" in capsys.readouterr().err


def test_replay_needs_nothing_of_the_simulator():
    """The receiver alone on a log: the replay imports no renderer, world, trajectory or
    scenario (the command shell's scoring and progress only)."""
    out = subprocess.run([sys.executable, "-c", "import sys, drive_sim.run.replay; "
                          "print(' '.join(sorted(m for m in sys.modules if m.startswith('drive_sim'))))"],
                         capture_output=True, text=True, check=True, cwd=ROOT).stdout.split()
    assert set(out) <= {"drive_sim", "drive_sim.errors", "drive_sim.run", "drive_sim.run.replay", "drive_sim.run.scoring",
                        "drive_sim.output", "drive_sim.output.progress", "drive_sim.output.outputs"}, out


def test_an_interrupted_replay_keeps_its_recording_and_the_metrics_of_the_frames_done(exported, tmp_path, capsys,
                                                                                       monkeypatch, rrd_verify):
    import signal

    from drive_sim.run.interrupt import Interrupted
    from positioning.receiver import Receiver

    tmp, _ = exported
    step = Receiver.step
    calls = []

    def step_until_the_signal(self, *args, **kwargs):  # SIGTERM while the 4th frame is positioned
        calls.append(1)
        if len(calls) == 4:
            raise Interrupted(signal.SIGTERM)
        return step(self, *args, **kwargs)

    monkeypatch.setattr(Receiver, "step", step_until_the_signal)
    out, metrics, rrd = tmp_path / "fixes.json", tmp_path / "replay.json", tmp_path / "replay.rrd"
    assert cli.main(["replay", str(tmp / "log"), "--out", str(out), "--metrics", str(metrics), "--rrd", str(rrd),
                     "--quiet"]) == 143
    partial = tmp_path / "replay.partial.rrd"
    assert capsys.readouterr().err.splitlines() == [
        f"drive-sim: interrupted by SIGTERM; kept the recording so far: {partial}; "
        f'the metrics of the 3 frames done: {metrics} ("partial": true)']
    m = json.loads(metrics.read_text())
    assert m["partial"] is True and m["frames_done"] == 3 and m["frames"] == 3 and m["scored"]
    assert not out.exists() and not rrd.exists()  # nothing that looks complete
    code, text = rrd_verify(partial)
    assert code == 0, text


def test_a_survey_in_latitude_and_longitude_replays_with_its_origin(exported, tmp_path, geodetic_lamp_file):
    """lamps.csv as a survey gives it (lat_deg, lon_deg, alt_m) and --origin the ENU
    origin of the drive's world: the same fixes as the x, y, z map (within 0.1 mm: the
    round trip of the lamps through pymap3d over 700 m is 1e-8 m, and a fix moves by
    what its lamps move)."""
    import shutil

    tmp, _ = exported
    log = tmp_path / "log"
    shutil.copytree(tmp / "log", log)
    origin = (48.137, 11.575, 520.0)
    geodetic_lamp_file(log / "lamps.csv", log / "lamps.csv", origin)
    assert cli.main(["replay", str(tmp / "log"), "--out", str(tmp_path / "xyz.json"), "--quiet"]) == 0
    assert cli.main(["replay", str(log), "--origin", ",".join(map(str, origin)), "--out", str(tmp_path / "geo.json"),
                     "--quiet"]) == 0
    xyz = json.loads((tmp_path / "xyz.json").read_text())["frames"]
    geo = json.loads((tmp_path / "geo.json").read_text())["frames"]
    tracked = [(a["track"], b["track"]) for a, b in zip(xyz, geo) if "track" in a]
    assert len(tracked) >= 7 and all("track" in b for a, b in zip(xyz, geo) if "track" in a)
    for a, b in tracked:
        assert abs(a["position_m"][0] - b["position_m"][0]) < 1e-4 and abs(a["position_m"][1] - b["position_m"][1]) < 1e-4
