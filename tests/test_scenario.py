"""The scenario loader: every shipped file loads; bad files fail in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from drive_sim.world import scenario as sc
from drive_sim.run.sensors import Sensors

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))


def test_scenarios_are_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"default", "paper_table1", "equal_heights"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenario_loads(path):
    s = sc.load(path)
    assert s.name == path.stem
    assert s.drive.n_frames >= 1
    assert len(s.rig_model()) == 2
    assert len(s.lamp_map()) >= 2


def test_frame_count_from_distance_and_pace():
    # 0..100 m every 0.1 m is 1001 positions (both ends included)
    s = sc.from_dict({"drive": {"speed_kmh": 100.0, "distance_m": 100.0, "sample_every_m": 0.1}, "positioning": {"ids": "truth"}})
    assert s.drive.n_frames == 1001
    assert s.drive.frame_interval_s == pytest.approx(0.1 / (100 / 3.6))
    # 2 s at 10 Hz: frames at 0.0, 0.1, ..., 2.0
    s = sc.from_dict({"drive": {"duration_s": 2.0, "frame_rate_hz": 10.0}, "positioning": {"ids": "truth"}})
    assert s.drive.n_frames == 21


def test_static_vehicle_takes_frames():
    s = sc.from_dict({"drive": {"speed_kmh": 0.0, "frames": 4}, "positioning": {"ids": "truth"}})
    assert s.drive.n_frames == 4


def test_table1_intrinsics():
    # 35 mm on a 36 mm / 3600 px sensor: 10 um pixels, f = 3500 px; readout 0.05 s / 2400 rows
    intr = sc.Scenario.paper().camera.intrinsics()
    assert intr.focal_length_px == (3500.0, 3500.0)
    assert intr.row_time_s == pytest.approx(0.05 / 2400)
    assert (intr.exposure_s, intr.iso, intr.f_number, intr.gamma) == (1 / 2000, 100.0, 4.0, 2.2)
    # the optics reach the camera type the renderer's exposure model reads
    custom = sc.Scenario.paper().replace(camera__iso=400.0, camera__f_number=2.8)
    assert (custom.rig_model().cameras[0].intrinsics.iso, custom.rig_model().cameras[0].intrinsics.f_number) == (400.0, 2.8)


@pytest.mark.parametrize(
    "table, message",
    [
        ({"drive": {"frames": 2, "speeed_kmh": 1.0}}, "drive.speeed_kmh: unknown key"),
        ({"drive": {"frames": 2, "speed_kmh": float("nan")}}, "drive.speed_kmh: must be finite"),
        ({"drive": {"frames": 2, "speed_kmh": -1.0}}, "drive.speed_kmh: must be in [0, 300]"),
        ({"drive": {"frames": 2, "source": "carla"}}, "drive.source"),
        ({"drive": {}}, "give one of frames, duration_s or distance_m"),
        ({"drive": {"frames": 2}, "camera": {"resolution_px": [100]}}, "camera.resolution_px: must have 2 elements"),
        ({"drive": {"frames": 2}, "positioning": {"solvers": ["magic"]}}, "unknown solver 'magic'"),
        ({"drive": {"frames": 2}, "nonsense": 1}, "nonsense: unknown key"),
        ({"drive": {"frames": 2}, "rig": [{"name": "a"}, {"name": "a"}]}, "camera names must be unique"),
        ({"drive": {"frames": 2, "source": "straight", "lane_changes": [{"at_s": 1.0, "lane": 0}]}}, "lane changes need source"),
        ({"drive": {"frames": 2}, "positioning": {"solvers": ["paper_dlt"]}}, "the tracker is fed by the 'rig' solver"),
        ({"drive": {"frames": 2}, "positioning": {"velocity": "tracker"}, "tracking": {"enabled": False}}, "'tracker' needs [tracking] enabled"),
        ({"drive": {"frames": 2}, "effects": {"coverage": "square"}}, "effects.coverage: must be 'area' or 'centre'"),
        ({"drive": {"frames": 2}, "effects": {"coverage": "centre"}}, "effects.psf_sigma_px: a lens blur needs coverage = 'area'"),
        ({"drive": {"frames": 2}, "effects": {"noise": "pink"}}, "effects.noise: must be 'sensor' or 'paper'"),
        ({"drive": {"frames": 2}, "effects": {"full_well_e": 0.0}}, "effects.full_well_e: must be in [1, 1e8]"),
        ({"drive": {"frames": 2}, "rig": [{"name": "a", "camera": {"readout_time_s": 0.03}}]}, "rig[0].camera.readout_time_s: unknown key"),
        # exposure schedules: an entry out of range, an exposure longer than the frame
        # period, no exposure that shows the stripes, the frame scheme between long frames
        ({"drive": {"frames": 2}, "camera": {"exposure_schedule": [{"exposure_s": 0.0}]}},
         "camera.exposure_schedule[0].exposure_s: must be in [1e-6, 1] s"),
        ({"drive": {"frames": 2}, "camera": {"exposure_schedule": [{"exposure_s": 2e-5}, {"exposure_s": 0.2}]}},
         "drive.frame_rate_hz: a frame every 100 ms is shorter than cam1's exposure (exposure_schedule[1]) 200 ms"),
        ({"drive": {"frames": 2}, "positioning": {"ids": "decode"},
          "rig": [{"name": "a", "camera": {"exposure_schedule": [{"exposure_s": 5e-4}, {"exposure_s": 1e-3}]}}]},
         "positioning.ids: 'decode' needs stripes: the shortest exposure: an exposure of 500 us averages chips"),
        ({"drive": {"frames": 2}, "vlc": {"scheme": "frame"}, "positioning": {"ids": "decode"},
          "camera": {"exposure_schedule": [{"exposure_s": 2e-5}, {"exposure_s": 0.002}]}},
         "positioning.ids: 'decode' of the frame scheme reads every frame, and the frame scheme needs an exposure of at most 0.35"),
        ({"drive": {"frames": 2}, "positioning": {"centroid_noise": [{"exposure_s": 5e-4, "px": 0.1, "camera": "cam9"}]}},
         "positioning.centroid_noise[0].camera: no camera 'cam9' (have cam1, cam2)"),
        ({"drive": {"frames": 2}, "positioning": {"centroid_noise": [{"exposure_s": 5e-4, "px": 0.0}]}},
         "positioning.centroid_noise[0].px: must be in (0, 100) px"),
        ({"drive": {"frames": 2}, "rig": [{"name": "a", "camera": {"iso": -100.0}}]}, "rig[0].camera: iso, f_number and gamma must be > 0"),
        ({"drive": {"frames": 2, "speed_changes": [{"at_s": -1.0, "speed_kmh": 60.0}]}}, "drive.speed_changes[0].at_s: must be >= 0"),
        ({"drive": {"frames": 2, "speed_changes": [{"at_s": 1.0, "speed_kmh": 400.0}]}}, "drive.speed_changes[0].speed_kmh: must be in [0, 300]"),
        ({"drive": {"frames": 2, "speed_changes": [{"at_s": 1.0, "speed": 60.0}]}}, "drive.speed_changes[0].speed: unknown key"),
        ({"drive": {"frames": 2, "source": "straight", "speed_changes": [{"at_s": 1.0, "speed_kmh": 60.0}]}},
         "drive.speed_changes: speed changes need source = 'highway-env'"),
        ({"drive": {"frames": 2}, "faults": {"survey_std_m": -0.01}}, "faults.survey_std_m: must be in [0, 1] m"),
        ({"drive": {"frames": 2}, "faults": {"survey_std_m": "3 cm"}}, "faults.survey_std_m: must be a number"),
        ({"drive": {"frames": 2}, "faults": {"mount_error_deg": [{"camera": "cam1", "deg": [20.0, 0.0, 0.0]}]}},
         "faults.mount_error_deg[0].deg: each angle must be within +-10 deg"),
        ({"drive": {"frames": 2}, "faults": {"mount_error_deg": [{"camera": "cam1", "deg": [0.1, 0.0]}]}},
         "faults.mount_error_deg[0].deg: must have 3 elements"),
        ({"drive": {"frames": 2}, "faults": {"mount_error_deg": [{"camera": "cam9", "deg": [0.1, 0.0, 0.0]}]}},
         "faults.mount_error_deg[0].camera: no camera 'cam9' (have cam1, cam2)"),
        ({"drive": {"frames": 2}, "faults": {"focal_error_fraction": [{"camera": "cam2", "fraction": 0.7}]}},
         "faults.focal_error_fraction[0].fraction: must be in (-0.5, 0.5)"),
        ({"drive": {"frames": 2}, "faults": {"focal_error_fraction": [{"camera": "cam2", "fraction": 0.01},
                                                                      {"camera": "cam2", "fraction": 0.02}]}},
         "faults.focal_error_fraction: one entry per camera"),
    ],
)
def test_bad_scenarios_fail_in_one_line(table, message):
    # constant lamps: the truth-ID oracle, so that each table fails for its own reason
    table = {**table, "positioning": {"ids": "truth", **table.get("positioning", {})}}
    with pytest.raises(sc.ScenarioError) as info:
        sc.from_dict(table, "bad.toml")
    text = str(info.value)
    assert message in text and text.startswith("bad.toml") and "\n" not in text


def test_replace_keeps_validation():
    s = sc.Scenario.paper()
    assert s.replace(camera__exposure_s=1 / 15).camera.exposure_s == pytest.approx(1 / 15)
    with pytest.raises(sc.ScenarioError):
        s.replace(camera__exposure_s=-1.0)


def test_sensors_are_seeded_and_bounded():
    s = sc.from_dict({"seed": 7, "drive": {"frames": 1}, "speedometer": {"error_fraction": 0.1, "noise_fraction": 0.0}, "positioning": {"ids": "truth"}})
    a, b = Sensors(s), Sensors(s)
    assert a.speed_bias_fraction == b.speed_bias_fraction
    assert abs(a.speed_bias_fraction) <= 0.1
    # no noise: the reading is the true speed scaled by exactly (1 + bias)
    speed, _ = a.read(20.0, 0.0)
    assert speed == pytest.approx(20.0 * (1 + a.speed_bias_fraction))
    other = Sensors(sc.from_dict({"seed": 8, "drive": {"frames": 1}, "positioning": {"ids": "truth"}}))
    assert other.speed_bias_fraction != a.speed_bias_fraction


def _cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "drive_sim.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_bad_scenario_exits_2_in_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[drive]\nframes = 1\nspeed_kmh = "fast"\n')
    out = tmp_path / "out"
    for args in (["run", str(bad), "--no-record"], ["render", str(bad), "--out", str(out)]):
        proc = _cli(*args)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "drive.speed_kmh: must be a number" in lines[0]
    assert not out.exists()  # nothing half-written


def test_cli_missing_file_exits_2(tmp_path):
    proc = _cli("run", str(tmp_path / "nope.toml"), "--no-record")
    assert proc.returncode == 2
    assert "cannot read" in proc.stderr


def test_every_key_is_documented():
    import dataclasses

    import typing

    text = (ROOT / "scenarios" / "README.md").read_text()
    # every dataclass reachable from Scenario's fields (tables, arrays of tables)
    sections, todo = [], [sc.Scenario]
    while todo:
        cls = todo.pop()
        if cls in sections:
            continue
        sections.append(cls)
        for tp in typing.get_type_hints(cls).values():
            todo += [a for a in (tp, *typing.get_args(tp)) if dataclasses.is_dataclass(a)]
    assert len(sections) >= 12
    missing = [
        f"{cls.__name__}.{f.name}"
        for cls in sections
        for f in dataclasses.fields(cls)
        if f.name != "source" and f"`{f.name}`" not in text and f"[{f.name}]" not in text and f"[[{f.name}]]" not in text
    ]
    assert not missing, f"undocumented scenario keys: {missing}"


def test_fixed_speedometer_bias():
    s = sc.from_dict({"drive": {"frames": 1}, "speedometer": {"bias_fraction": 0.1, "noise_fraction": 0.0}, "positioning": {"ids": "truth"}})
    speed, _ = Sensors(s).read(25.0, 0.0)
    assert speed == pytest.approx(27.5)  # reads exactly 10 % high


def test_base_scenario_is_extended(tmp_path):
    (tmp_path / "a.toml").write_text('name = "a"\nseed = 5\n[drive]\nframes = 3\nsource = "straight"\n[camera]\nfocal_length_mm = 50.0\n[positioning]\nids = "truth"\n')
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.toml").write_text('base = "../a.toml"\nname = "b"\n[camera]\niso = 200.0\n')
    s = sc.load(tmp_path / "sub" / "b.toml")
    # tables merge key by key: b keeps a's drive and focal length, and sets its own name and ISO
    assert (s.name, s.seed, s.drive.frames, s.camera.focal_length_mm, s.camera.iso) == ("b", 5, 3, 50.0, 200.0)
    (tmp_path / "loop.toml").write_text('base = "loop.toml"\n')
    with pytest.raises(sc.ScenarioError, match="extends itself"):
        sc.load(tmp_path / "loop.toml")
    (tmp_path / "missing.toml").write_text('base = "nope.toml"\n')
    with pytest.raises(sc.ScenarioError, match="missing.toml: base: cannot read"):
        sc.load(tmp_path / "missing.toml")


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios" / "faults").glob("*.toml")), ids=lambda p: p.stem)
def test_fault_scenarios_load(path):
    s = sc.load(path)
    assert s.name == f"fault_{path.stem}" and s.faults.any
    assert s.drive.n_frames == sc.load(ROOT / "scenarios" / "default.toml").drive.n_frames  # the default drive


def test_calibration_survey_and_speed_keys_round_trip_through_a_file(tmp_path):
    path = tmp_path / "keys.toml"
    path.write_text("""name = "keys"
[drive]
frames = 2
speed_changes = [{ at_s = 3.0, speed_kmh = 60.0 }, { at_s = 6.0, speed_kmh = 90.0 }]
[faults]
survey_std_m = 0.03
mount_error_deg = [{ camera = "cam1", deg = [0.1, 0.0, 0.05] }]
focal_error_fraction = [{ camera = "cam2", fraction = 0.005 }]
[positioning]
ids = "truth"
[positioning.rig]
map_std_m = 0.03
mount_std_deg = 0.1
focal_std_fraction = 0.005
""")
    s = sc.load(path)
    assert s.drive.speed_changes == (sc.SpeedChange(3.0, 60.0), sc.SpeedChange(6.0, 90.0))
    assert s.faults.survey_std_m == 0.03 and s.faults.any
    assert s.faults.mount_error_deg == (sc.MountError("cam1", (0.1, 0.0, 0.05)),)
    assert s.faults.focal_error_fraction == (sc.FocalError("cam2", 0.005),)
    rig = s.positioning.rig
    assert (rig.map_std_m, rig.mount_std_deg, rig.focal_std_fraction) == (0.03, 0.1, 0.005)
    # the drive may go faster than speed_kmh: the road it needs is counted at the fastest
    assert s.drive.max_speed_mps == pytest.approx(100.0 / 3.6)
    assert s.replace(drive__speed_changes=(sc.SpeedChange(1.0, 150.0),)).drive_distance_m() == \
        pytest.approx(1.5 * s.drive_distance_m())


@pytest.mark.parametrize("detect, message", [
    ({"min_pixel": 3}, "positioning.detect.min_pixel: unknown key (did you mean 'min_pixels'?"),
    ({"min_pixels": "three"}, "positioning.detect.min_pixels: must be an integer, got 'three'"),
    ({"min_pixels": True}, "positioning.detect.min_pixels: must be an integer, got True"),  # cattrs takes it as 1
    ({"min_pixels": 3.7}, "positioning.detect.min_pixels: must be an integer, got 3.7"),  # cattrs truncates to 3
    ({"min_contrast": float("nan")}, "positioning.detect.min_contrast: must be finite, got nan"),
])
def test_the_converter_refuses_what_cattrs_would_take_or_blur(detect, message):
    """The cases of docs/design.md's converter table, on our side of it."""
    from positioning.config import ConfigError, build
    from positioning.receiver import ReceiverConfig

    with pytest.raises(ConfigError) as err:
        build(ReceiverConfig, {"detect": detect}, "positioning")
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


def test_a_moved_receiver_key_names_its_new_place():
    from positioning.config import ConfigError, build
    from positioning.receiver import ReceiverConfig

    with pytest.raises(ConfigError, match=r"positioning.min_blob_pixels: moved: set \[positioning.detect\] min_pixels"):
        build(ReceiverConfig, {"min_blob_pixels": 3}, "positioning")


def test_the_defaults_are_a_drive_that_runs(tmp_path):
    """A file with a name and a duration alone is a drive with decoded IDs (the defaults:
    a one-row exposure, Manchester packets); the paper's camera is the preset."""
    from drive_sim.run.loop import run_scenario

    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\n[drive]\nduration_s = 0.3\n[camera]\nresolution_px = [1800, 1200]\n')
    s = sc.load(path)
    assert s.positioning.ids == "decode" and s.vlc.scheme == "manchester"
    assert s.camera.exposure_s == pytest.approx(0.05 / 2400) and s.camera.exposure_s <= s.vlc.chip_s
    assert run_scenario(s, record=False, progress=False)["frames"] == 4
    paper = sc.Scenario.paper()
    assert (paper.camera.exposure_s, paper.camera.iso, paper.vlc.scheme, paper.positioning.ids) == (0.0005, 100.0, "none", "truth")


def test_a_base_scenarios_lamp_file_is_found_from_a_file_elsewhere(tmp_path):
    """[lights] map is relative to the file that names it: extending
    scenarios/surveyed_map.toml from another folder reads the same survey."""
    base = Path(__file__).resolve().parents[1] / "scenarios" / "surveyed_map.toml"
    mine = tmp_path / "mine.toml"
    mine.write_text(f'base = "{base}"\nname = "mine"\n[traffic]\nlights = true\n')
    ours, theirs = sc.load(mine).lamp_map(), sc.load(base).lamp_map()
    assert len(ours) == len(theirs) > 0 and (ours.positions_m == theirs.positions_m).all()
