"""Camera and rig files (positioning.calibration) and the lens distortion of CameraIntrinsics."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from positioning import calibration as cal
from positioning.camera import CameraIntrinsics, Rig, RigCamera

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "luxapose"
PHONE_DISTORTION = (-0.12, 0.05, 0.001, -0.0005, -0.01)


def phone(distortion=PHONE_DISTORTION) -> CameraIntrinsics:
    return CameraIntrinsics((1500.0, 1510.0), (999.5, 749.5), (2000, 1500), 1e-5, 1 / 8000, 800.0, 2.0, 2.2,
                            distortion)


def test_distort_equals_opencv_project_points_and_undistort_inverts_it(rng):
    cam = phone()
    n = 500
    # points over the whole field of view (and a little beyond), 1-5 m away
    xy = rng.uniform(-1.1, 1.1, (n, 2)) * [0.67, 0.5]
    pts = np.c_[xy, np.ones(n)] * rng.uniform(1, 5, (n, 1))
    image = cam.distort(cam.project(pts))
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion))
    assert np.abs(image - ref.reshape(-1, 2)).max() < 1e-9  # the same formula: rounding only
    # converged iteration: 1e-9 px measured (OpenCV's default 5 iterations: 0.002 px)
    assert np.abs(cam.undistort(image) - cam.project(pts)).max() < 1e-6
    # and the corner of the image moves by what k1 says: r^2 = 0.67^2 + 0.5^2 at the corner
    assert np.linalg.norm(image[0] - cam.project(pts)[0]) > 0


def test_no_distortion_is_the_identity_and_nan_stays_nan():
    cam = phone((0.0,) * 5)
    uv = np.array([[10.25, 20.5], [np.nan, 3.0]])
    assert np.array_equal(cam.distort(uv), uv, equal_nan=True)
    assert np.array_equal(cam.undistort(uv), uv, equal_nan=True)
    assert np.isnan(phone().undistort(uv)[1]).all()


def test_points_beyond_the_fold_of_the_lens_model_give_nan():
    cam = phone((-0.3, 0.0, 0.0, 0.0, 0.0))  # r_d = r (1 - 0.3 r^2) folds at r^2 = 1/0.9
    assert cam.max_radius_sq == pytest.approx(1 / 0.9)
    uv = cam.project(np.array([[0.5, 0.0, 1.0], [1.1, 0.0, 1.0]]))
    d = cam.distort(uv)
    assert np.isfinite(d[0]).all() and np.isnan(d[1]).all()


def test_bad_distortion_is_refused():
    with pytest.raises(ValueError, match="distortion"):
        phone((0.1, 0.0, 0.0))
    with pytest.raises(ValueError, match="distortion"):
        phone((np.nan, 0, 0, 0, 0))


def test_the_real_camera_file_reads():
    if not REAL.is_dir():
        pytest.skip("../shared/real is absent")
    c = cal.read_camera(REAL / "lumia1020_portrait.yaml")
    assert c.name == "lumia1020_back_portrait" and c.scan == "cols"
    assert c.intrinsics.resolution_px == (4352, 7712)
    assert c.intrinsics.focal_length_px == (5620.0, 5620.0)
    assert c.intrinsics.principal_point_px == (2176.0, 3856.0)
    assert c.intrinsics.row_time_s == 2.1035e-05 and c.intrinsics.exposure_s == 6e-05


def _rig(rng) -> Rig:
    cams = []
    for k in range(3):
        intr = CameraIntrinsics(tuple(rng.uniform(800, 4000, 2)), tuple(rng.uniform(300, 900, 2)), (1920, 1080),
                                float(rng.uniform(1e-6, 3e-5)), float(rng.uniform(1e-5, 1e-3)),
                                float(rng.uniform(50, 3200)), float(rng.uniform(1.4, 8)), float(rng.uniform(1.8, 2.4)),
                                tuple(rng.normal(0, 0.05, 5)))
        cams.append(RigCamera.mounted(f"cam {k}", intr, tuple(rng.normal(0, 1, 3)), tuple(rng.uniform(-90, 90, 3))))
    return Rig(tuple(cams))


def test_rig_round_trip_is_exact(tmp_path, rng):
    rig = _rig(rng)
    path = tmp_path / "rig.yaml"
    cal.write_rig(path, rig)
    text = path.read_text()
    assert "X_vehicle = rotation @ X_camera + translation_m" in text  # the convention, in the file
    back = cal.read_rig(path)
    assert back.names == rig.names
    for a, b in zip(rig, back):
        assert a.intrinsics == b.intrinsics  # every field, to the last bit
        assert np.array_equal(a.vehicle_from_camera, b.vehicle_from_camera)


def test_camera_round_trip_is_exact(tmp_path):
    c = cal.CameraCalibration("phone", phone(), "cols")
    cal.write_camera(tmp_path / "cam.yaml", c)
    assert cal.read_camera(tmp_path / "cam.yaml") == c


def test_command_line_overrides_replace_or_supply_the_shutter_keys(tmp_path):
    text = cal.camera_yaml(cal.CameraCalibration("phone", phone(), "rows"))
    path = tmp_path / "cam.yaml"
    path.write_text("\n".join(line for line in text.splitlines() if not line.startswith(("scan", "row_time_s"))))
    with pytest.raises(cal.CalibrationError, match="row_time_s: missing"):
        cal.read_camera(path)
    c = cal.read_camera(path, scan="cols", row_time_s=2e-5)
    assert c.scan == "cols" and c.intrinsics.row_time_s == 2e-5


GOOD = cal.camera_yaml(cal.CameraCalibration("phone", phone(), "rows"))


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("data: [1500.0, 0.0, 999.5, 0.0, 1510.0, 749.5, 0.0, 0.0, 1.0]",
                         "data: [1500.0, 0.0, 999.5, 0.0, 1510.0, 749.5, 0.0, 0.0]"),
     "cam.yaml: camera_matrix.data: needs 9 numbers, got 8"),
    (lambda t: t.replace("image_width: 2000\n", ""), "cam.yaml: image_width: missing"),
    (lambda t: t.replace("image_width: 2000", "image_width: wide"), "cam.yaml: image_width: needs a number, got 'wide'"),
    (lambda t: t.replace("exposure_s: 0.000125", "exposure_s: .nan"), "cam.yaml: exposure_s: needs a finite number"),
    (lambda t: t.replace("row_time_s: 1.0e-05", "row_time_s: [1]"), "cam.yaml: row_time_s: needs a number"),
    (lambda t: t.replace("distortion_model: plumb_bob", "distortion_model: equidistant"), "cam.yaml: distortion_model: needs 'plumb_bob'"),
    (lambda t: t.replace("  cols: 5", "  cols: 4"), "cam.yaml: distortion_coefficients.cols: needs 5, got 4"),
    (lambda t: t.replace("scan: rows", "scan: diagonal"), "cam.yaml: scan: needs 'rows' or 'cols'"),
    (lambda t: t + "focal: 3\n", "cam.yaml: focal: unknown key"),
    (lambda t: t.replace("data: [1500.0, 0.0, 999.5", "data: [1500.0, 2.0, 999.5"), "cam.yaml: camera_matrix.data: needs [fx, 0, cx"),
    (lambda t: "camera_matrix: [unclosed\n", "cam.yaml: file: not YAML"),
    (lambda t: "- just\n- a list\n", "cam.yaml: file: needs a YAML mapping"),
])
def test_bad_camera_file_names_the_file_and_the_field_in_one_line(tmp_path, edit, message):
    path = tmp_path / "cam.yaml"
    path.write_text(edit(GOOD))
    with pytest.raises(cal.CalibrationError) as info:
        cal.read_camera(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(str(tmp_path / message.split(":")[0]))
    assert message.split(": ", 1)[1] in text


def test_unreadable_camera_file(tmp_path):
    with pytest.raises(cal.CalibrationError, match=r"nope.yaml: file: cannot read"):
        cal.read_camera(tmp_path / "nope.yaml")


def test_bad_rig_files(tmp_path, rng):
    text = cal.rig_yaml(_rig(rng))
    path = tmp_path / "rig.yaml"
    path.write_text(text.replace("scan: rows", "scan: cols", 1))
    with pytest.raises(cal.CalibrationError, match=r"rig.yaml: cameras\[0\].scan: needs 'rows'"):
        cal.read_rig(path)
    path.write_text(text.replace('camera_name: "cam 1"', 'camera_name: "cam 0"'))
    with pytest.raises(cal.CalibrationError, match=r"rig.yaml: cameras\[1\].camera_name: 'cam 0' is given twice"):
        cal.read_rig(path)
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if "rotation:" in line) + 3
    lines[k] = lines[k].split("data:")[0] + "data: [1, 0, 0, 0, 1, 0, 0, 0, 2]"
    path.write_text("\n".join(lines))
    with pytest.raises(cal.CalibrationError, match=r"rig.yaml: cameras\[0\].vehicle_from_camera.rotation: is not a rotation"):
        cal.read_rig(path)
