"""drive-sim locate: one photo -> POSE.json; bad input is one line, exit 2, nothing written."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from drive_sim.camera import still
from drive_sim.cli import main
from positioning import calibration, geometry
from positioning.camera import CameraIntrinsics
from positioning.lamps import LampMap, write_lamps_csv

# a small phone: 1000 x 750 px, 4.3 mm on 5.6 x 4.2 mm (768 px), 30 us a row, a little barrel
CAM = CameraIntrinsics.from_sensor((5.6, 4.2), (1000, 750), 4.3, 0.0225, 1 / 20000, 100.0, 2.0, 2.2,
                                   distortion=(-0.08, 0.02, 0.0, 0.0, 0.0))
TONES = (2512.0, 2985.0, 3548.0, 4217.0, 5012.0, 5957.0, 7080.0, 8414.0, 10000.0)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A photo 1.2 m under a 0.35 m lamp grid, its camera file and lamp file."""
    d = tmp_path_factory.mktemp("locate")
    pos = np.array([(x, y, 1.5) for x in np.arange(-2, 3) * 0.35 for y in np.arange(-2, 3) * 0.35])
    lum = (200 / 118) ** 2.2 * 12.5 * 4.0 / 100.0 / CAM.exposure_s
    lamps = LampMap(np.arange(len(pos)), pos, 0.1, lum, frequencies_hz=np.array(TONES * 3)[:len(pos)])
    T = geometry.transform(geometry.rotation_x(np.radians(5.0)), (0.05, -0.02, 0.3))
    shot = still.render_still(CAM, T, lamps, "tones", seed=4, off_level=0.2)
    cv2.imwrite(str(d / "photo.png"), shot.image)
    cv2.imwrite(str(d / "dark.png"), np.full((750, 1000), 3, np.uint8))
    calibration.write_camera(d / "cam.yaml", calibration.CameraCalibration("phone", CAM, "rows"))
    write_lamps_csv(d / "lamps.csv", lamps)
    return d, T


def test_locate_writes_the_pose(files, capsys):
    d, T = files
    out = d / "out" / "pose.json"
    assert main(["locate", str(d / "photo.png"), "--camera", str(d / "cam.yaml"), "--lamps", str(d / "lamps.csv"),
                 "--out", str(out)]) == 0
    pose = json.loads(out.read_text())
    assert pose == json.loads(capsys.readouterr().out)
    assert pose["status"] == "ok", pose["reason"]
    # 1.2 m under lamps of ~60 px: measured a few mm
    assert np.linalg.norm(np.array(pose["position_m"]) - T[:3, 3]) < 0.01
    assert len(pose["lamps_used"]) >= 4 and {"id", "pixel", "residual_px"} <= set(pose["lamps_used"][0])
    assert np.array(pose["rotation"]).shape == (3, 3) and np.array(pose["covariance_m2"]).shape == (3, 3)
    assert "world_from_camera" in pose["conventions"]


def test_a_photo_without_lamps_is_too_few_lamps_not_an_error(files, capsys):
    d, _ = files
    assert main(["locate", str(d / "dark.png"), "--camera", str(d / "cam.yaml"), "--lamps", str(d / "lamps.csv")]) == 0
    pose = json.loads(capsys.readouterr().out)
    assert pose["status"] == "too_few_lamps" and pose["position_m"] is None


def _bad(files, capsys, tmp_path, camera=None, lamps=None, image=None, extra=()):
    d, _ = files
    out = tmp_path / "pose.json"
    argv = ["locate", str(image or d / "photo.png"), "--camera", str(camera or d / "cam.yaml"),
            "--lamps", str(lamps or d / "lamps.csv"), "--out", str(out), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("drive-sim: error: ")
    assert not out.exists() and not list(tmp_path.glob(".pose.json*"))  # nothing written, half or whole
    return err.strip()


def test_bad_camera_file(files, capsys, tmp_path):
    d, _ = files
    text = (d / "cam.yaml").read_text()
    cam = tmp_path / "cam.yaml"
    cam.write_text(text.replace("image_height: 750\n", ""))
    assert _bad(files, capsys, tmp_path, camera=cam) == f"drive-sim: error: {cam}: image_height: missing"
    cam.write_text(text.replace("image_height: 750", "image_height: tall"))
    assert _bad(files, capsys, tmp_path, camera=cam) == (
        f"drive-sim: error: {cam}: image_height: needs a number, got 'tall'")


@pytest.mark.parametrize("csv, field", [
    ("id,x_m,y_m,z_m,frequency_hz\n1,0,0,1.5,2512\n1,0.35,0,1.5,2985\n", "line 3: id: 1 is given twice"),
    ("id,x_m,y_m,z_m,frequency_hz\n1,0,nan,1.5,2512\n", "line 2: y_m: needs a finite number"),
    ("id,x_m,z_m,frequency_hz\n1,0,1.5,2512\n", "line 1: y_m: missing column"),
    ("id,x_m,y_m,z_m\n1,0,0,1.5\n", "frequency_hz: missing column (scheme 'tones'"),
])
def test_bad_lamp_file(files, capsys, tmp_path, csv, field):
    lamps = tmp_path / "lamps.csv"
    lamps.write_text(csv)
    assert _bad(files, capsys, tmp_path, lamps=lamps).startswith(f"drive-sim: error: {lamps}: {field}")


def test_unreadable_image_and_bad_options(files, capsys, tmp_path):
    img = tmp_path / "photo.jpg"
    img.write_bytes(b"not a jpeg")
    assert _bad(files, capsys, tmp_path, image=img).startswith(f"drive-sim: error: {img}: image: not a readable image")
    missing = tmp_path / "none.png"
    assert _bad(files, capsys, tmp_path, image=missing).startswith(f"drive-sim: error: {missing}: image: cannot read")
    assert "--row-time-s" in _bad(files, capsys, tmp_path, extra=("--row-time-s", "nan"))
    assert "--velocity-mps" in _bad(files, capsys, tmp_path, extra=("--velocity-mps", "1,2"))


def test_scan_and_row_time_options_override_the_camera_file(files, capsys):
    d, _ = files
    # the photo read along its columns with a doubled line time: the lamps' tones are
    # not the listed ones any more, and nothing is named
    assert main(["locate", str(d / "photo.png"), "--camera", str(d / "cam.yaml"), "--lamps", str(d / "lamps.csv"),
                 "--scan", "cols", "--row-time-s", "6e-5"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] in ("too_few_lamps", "ambiguous")


def test_a_geodetic_lamp_file_with_its_origin_gives_the_same_pose(files, capsys, tmp_path, geodetic_lamp_file):
    """The lamp file in latitude, longitude and height, and --origin its east-north-up
    origin: the same pose as the x, y, z file (the frames agree to well under a
    millimetre over these metres: pymap3d's round trip). Without --origin the first lamp
    at 0 m is the origin, and the pose is that far off, not refused."""
    d, T = files
    origin = (37.5665, 126.978, 40.0)
    geo = geodetic_lamp_file(d / "lamps.csv", tmp_path / "lamps_geo.csv", origin)
    args = ["locate", str(d / "photo.png"), "--camera", str(d / "cam.yaml"), "--lamps"]
    assert main(args + [str(d / "lamps.csv")]) == 0
    xyz = json.loads(capsys.readouterr().out)
    assert main(args + [str(geo), "--origin", ",".join(map(str, origin))]) == 0
    enu = json.loads(capsys.readouterr().out)
    assert enu["status"] == "ok"
    assert np.linalg.norm(np.subtract(enu["position_m"], xyz["position_m"])) < 1e-4
    assert main(args + [str(geo)]) == 0
    first = json.loads(capsys.readouterr().out)
    # the first lamp's own east-north at 0 m: 40 m up and ~1 m across from the origin
    assert first["status"] == "ok" and np.linalg.norm(np.subtract(first["position_m"], xyz["position_m"])) > 30


@pytest.mark.parametrize("origin", ["37.5,127", "91,0,0", "0,181,0", "0,0,nan", "a,b,c"])
def test_a_bad_origin_is_one_line(files, capsys, tmp_path, origin):
    assert "--origin" in _bad(files, capsys, tmp_path, extra=("--origin", origin))
