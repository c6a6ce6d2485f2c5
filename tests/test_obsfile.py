"""OBS.json -> FIXES.json: round trip, the CLI's one-line errors, atomic output."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from drive_sim import cli
from drive_sim.studies.synthetic import observe
from positioning import obsfile
from positioning.records import Detection


@pytest.fixture
def obs_frames(table1, straight_100kmh):
    _, rig, lamps = table1
    rng = np.random.default_rng(0)
    pairs = [observe(rig, lamps, straight_100kmh, 0.1 * k, rng) for k in range(3)]
    return rig, lamps, [f for f, _ in pairs], [t for _, t in pairs]


def test_round_trip(tmp_path, obs_frames):
    rig, lamps, frames, truths = obs_frames
    obs = tmp_path / "obs.json"
    obsfile.write_obs(obs, rig, lamps, frames)
    rig2, lamps2, frames2, _ = obsfile.read_obs(obs)
    assert frames2 == frames  # every field survives (floats are written with repr precision)
    assert rig2.names == rig.names
    for a, b in zip(rig, rig2):
        assert np.array_equal(a.vehicle_from_camera, b.vehicle_from_camera)
        assert a.intrinsics == b.intrinsics
    assert np.array_equal(lamps2.positions_m, lamps.positions_m) and np.array_equal(lamps2.ids, lamps.ids)

    out = tmp_path / "fixes.json"
    assert cli.main(["solve", str(obs), "--out", str(out), "--solvers", "paper_dlt,rig"]) == 0
    fixes = json.loads(out.read_text())
    assert fixes["solvers"] == ["paper_dlt", "rig"]
    assert len(fixes["frames"]) == 3
    for entry, truth in zip(fixes["frames"], truths):
        rig_fix = entry["fixes"]["rig"]
        # 0.3 px noise, exact speedometer: ~1 cm (tests/test_rig.py)
        assert np.linalg.norm(np.array(rig_fix["position_m"]) - truth.position_m) < 0.05
        assert rig_fix["reprojection_rms_px"] < 1.0 and rig_fix["n_observations"] > 10
        assert "position_std_m" in rig_fix
        dlt = entry["fixes"]["paper_dlt"]  # a fix or a typed failure, both serialised
        assert ("position_m" in dlt) != ("error" in dlt)
    assert not list(tmp_path.glob(".*tmp"))  # no temporary file left behind


def test_solve_with_poselib_beside_the_paper_and_rig_solvers(tmp_path, obs_frames):
    """drive-sim solve OBS.json --solvers paper_dlt,rig,poselib: a poselib entry per frame,
    in the same schema as the others."""
    pytest.importorskip("poselib")
    rig, lamps, frames, truths = obs_frames
    obs, out = tmp_path / "obs.json", tmp_path / "fixes.json"
    obsfile.write_obs(obs, rig, lamps, frames)
    assert cli.main(["solve", str(obs), "--out", str(out), "--solvers", "paper_dlt,rig,poselib"]) == 0
    fixes = json.loads(out.read_text())
    assert fixes["solvers"] == ["paper_dlt", "rig", "poselib"]
    for entry, truth in zip(fixes["frames"], truths):
        assert list(entry["fixes"]) == ["paper_dlt", "rig", "poselib"]
        pl, rg = entry["fixes"]["poselib"], entry["fixes"]["rig"]
        assert set(rg) - {"position_std_m"} == set(pl)  # the rig's schema, less the covariance PoseLib has not
        # exact speedometer, 0.3 px: both ~1 cm from truth and from each other (same model)
        assert np.linalg.norm(np.array(pl["position_m"]) - truth.position_m) < 0.05
        assert np.linalg.norm(np.array(pl["position_m"]) - np.array(rg["position_m"])) < 0.03
        assert 0.05 < pl["reprojection_rms_px"] < 1.0 and pl["n_observations"] > 10


def test_unknown_lamp_is_skipped_with_a_note(tmp_path, obs_frames):
    rig, lamps, frames, truths = obs_frames
    extra = frames[0].detections + (Detection("cam1", 999, (100.0, 100.0)),)
    frames = [frames[0].__class__(**{**frames[0].__dict__, "detections": extra})]
    obs, out = tmp_path / "obs.json", tmp_path / "fixes.json"
    obsfile.write_obs(obs, rig, lamps, frames)
    content = obsfile.solve_file(obs, out, ("rig",))
    entry = content["frames"][0]
    assert "999" in entry["notes"][0]
    assert np.linalg.norm(np.array(entry["fixes"]["rig"]["position_m"]) - truths[0].position_m) < 0.05


def _bad(doc: dict, edit) -> dict:
    doc = copy.deepcopy(doc)
    edit(doc)
    return doc


BAD_CASES = {  # name: (edit of a good document, text the one-line message must contain)
    "missing_lamps": (lambda d: d.pop("lamps"), "missing key 'lamps'"),
    "focal_shape": (lambda d: d["cameras"][0].update(focal_length_px=[3500.0]), "cameras[0].focal_length_px: must have 2 elements"),
    "nan_pixel": (lambda d: d["frames"][1]["detections"][0].update(pixel=[float("nan"), 3.0]), "frames[1].detections[0].pixel[0]: must be finite"),
    "unknown_camera": (lambda d: d["frames"][2]["detections"][0].update(camera="cam3"), "frames[2].detections[0].camera: unknown camera 'cam3'"),
    "not_rotation": (lambda d: d["cameras"][1]["vehicle_from_camera"].update(rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "cameras[1].vehicle_from_camera.rotation: is not a rotation"),
    "unknown_key": (lambda d: d["frames"][0].update(speed_kmh=100), "frames[0].speed_kmh: unknown key"),
    "string_time": (lambda d: d["frames"][0].update(t_s="0"), "frames[0].t_s: must be a number"),
    "absurd_principal_point": (lambda d: d["cameras"][0].update(principal_point_px=[1e300, 1.0]), "cameras[0].principal_point_px: [1e+300, 1] is far outside"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_files_exit_2_with_one_line(tmp_path, obs_frames, capsys, case):
    rig, lamps, frames, _ = obs_frames
    good = obsfile.obs_to_json(rig, lamps, frames)
    edit, expected = BAD_CASES[case]
    obs = tmp_path / "obs.json"
    obs.write_text(json.dumps(_bad(good, edit)))
    out = tmp_path / "fixes.json"
    out.write_text("previous content")
    assert cli.main(["solve", str(obs), "--out", str(out), "--solvers", "rig"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(obs) in err and expected in err, err
    assert out.read_text() == "previous content"  # nothing written on error
    assert not list(tmp_path.glob(".*tmp"))


def test_not_json_missing_file_unknown_solver(tmp_path, obs_frames, capsys):
    rig, lamps, frames, _ = obs_frames
    out = tmp_path / "fixes.json"
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    good = tmp_path / "good.json"
    obsfile.write_obs(good, rig, lamps, frames)
    for argv, expected in (
        (["solve", str(bad), "--out", str(out)], "not valid JSON"),
        (["solve", str(tmp_path / "none.json"), "--out", str(out)], "cannot read"),
        (["solve", str(good), "--out", str(out), "--solvers", "rig,magic"], "unknown solver 'magic'"),
        (["solve", str(good), "--out", str(bad / "fixes.json")], "cannot create the folder"),  # its folder is a file
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and expected in err, err
    assert not out.exists()
    with pytest.raises(obsfile.ObsFileError):  # a ValueError for library callers
        obsfile.read_obs(bad)


def test_missing_poselib_is_one_clear_line(tmp_path, obs_frames, capsys, no_poselib):
    from drive_sim.world import scenario as scenario_mod

    rig, lamps, frames, _ = obs_frames
    obs, out = tmp_path / "obs.json", tmp_path / "fixes.json"
    obsfile.write_obs(obs, rig, lamps, frames)
    assert cli.main(["solve", str(obs), "--out", str(out), "--solvers", "rig,poselib"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'compare' extra" in err and "--solvers" in err, err
    assert not out.exists()
    with pytest.raises(scenario_mod.ScenarioError, match=r"positioning\.solvers: solver 'poselib'.*compare"):
        scenario_mod.from_dict({"drive": {"frames": 1}, "positioning": {"solvers": ["rig", "poselib"], "ids": "truth"}}, "s.toml")


def test_a_drives_obs_file_solves_to_the_drives_own_fixes_and_track(tmp_path):
    """`drive-sim run --obs` writes the receiver the drive ran (solvers, gates, tracker,
    sensor specs), the receiver's map and the speedometer as read; `drive-sim solve` on
    it rebuilds that receiver and gets every frame's fixes and track exactly. A drive
    with a speedometer dropout, a map error and the receiver's own gates (the paper DLT
    gated at 10 px): what a frames-on-their-own solve would not reproduce."""
    from pathlib import Path

    from drive_sim.run import loop
    from drive_sim.world import scenario as sc

    root = Path(__file__).resolve().parents[1]
    s = sc.load(root / "scenarios" / "default.toml").replace(
        camera__resolution_px=(900, 600), positioning__ids="truth", drive__source="straight", drive__lane_changes=(),
        drive__duration_s=None, drive__frames=14,
        faults=sc.FaultsConfig(speedometer=(sc.SpeedometerFault("dropout", 0.5, 0.9),),
                               map_errors=(sc.MapError(12, (0.3, 0.0, 0.0)),)))
    obs, out = tmp_path / "obs.json", tmp_path / "fixes.json"
    loop.run_scenario(s, record=False, progress=False, obs_path=obs)
    d = loop.Drive(s)  # the same drive again (a run is a pure function of its scenario)
    steps = [d.step(k) for k in range(14)]
    assert cli.main(["solve", str(obs), "--out", str(out)]) == 0
    frames = json.loads(out.read_text())["frames"]
    assert len(frames) == 14
    tracked = 0
    for step, entry in zip(steps, frames):
        assert entry["t_s"] == step.t_s
        for name, fix in step.fixes.items():
            assert entry["fixes"][name] == {**fix.to_json(), **({"n_observations": fix.n_observations} if fix.ok else {})}
        if step.track is not None and step.track.initialised:
            assert entry["track"] == step.track.to_json()
            tracked += 1
    assert tracked >= 10  # the case is real: the tracker ran on most frames
    assert any("speedometer: no reading" in n for e in frames for n in e.get("notes", []))
