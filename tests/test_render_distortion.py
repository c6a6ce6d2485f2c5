"""Rendering through a distorted lens: blobs where the lens puts the lamps, both renderers alike."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drive_sim.camera import exposure as ex
from drive_sim.camera import still
from drive_sim.camera.reference import reference_frame
from drive_sim.camera.render import CameraRenderer
from positioning import geometry
from positioning.camera import CameraIntrinsics
from positioning.detect import detect_leds_fast
from positioning.lamps import LampMap

# A phone-like lens with strong barrel distortion (about 60 px at the corners of 2000 x 1500)
DISTORTION = (-0.12, 0.05, 0.001, -0.0005, -0.01)


def _phone(resolution_px=(2000, 1500), distortion=DISTORTION) -> CameraIntrinsics:
    # 1/2.3"-like 5.6 x 4.2 mm sensor, 4.3 mm lens: 1536 px at 2000 px wide; 30 ms readout
    return CameraIntrinsics.from_sensor((5.6, 4.2), resolution_px, 4.3, 0.03, 1 / 2000, 100.0, 2.0, 2.2,
                                        distortion=distortion)


def _ceiling(size_m: float) -> LampMap:
    """Lamps 0.6 m apart, 2.5 m high (the paper's section 5 room), over 4.2 x 3.6 m."""
    pos = np.array([(x, y, 2.5) for x in np.arange(-3, 4) * 0.6 for y in np.arange(-3, 4) * 0.6])
    return LampMap(np.arange(len(pos)), pos, size_m, 2000.0)


def test_blob_centroids_are_at_the_distorted_projection_and_undistort_to_the_pinhole():
    intr = _phone()
    lamps = _ceiling(0.05)  # the paper's 5 cm LEDs: ~35 px at 2.2 m
    T = still.look_up((0.05, -0.1, 0.3))
    # constant lamps: the still's camera and trajectory, the renderer without waveforms
    cam, traj = still.still_camera("phone", intr, T)
    model = ex.ExposureModel(intr.iso, intr.f_number, intr.gamma, intr.exposure_s, "area", 0.5, "sensor", seed=3)
    image = CameraRenderer(cam, model, lamps).render(traj, 0.0)
    ideal = intr.project(geometry.apply(geometry.invert(T), lamps.positions_m))
    image_px = intr.distort(ideal)
    inside = intr.in_image(image_px, margin_px=30)
    blobs = detect_leds_fast(image).blobs
    # the light-weighted centroid: the thresholded mask's mean is quantised by its edge
    # pixels (0.33 px max here, with or without the lens)
    found = np.array([b.centroid_weighted_px for b in blobs])
    d = np.linalg.norm(found[:, None, :] - image_px[None, inside, :], axis=2)
    cents = found[d.argmin(axis=0)]  # the blob nearest each lamp 30 px or more inside the frame
    err = cents - image_px[inside]
    shift = np.linalg.norm(image_px[inside] - ideal[inside], axis=1)
    assert inside.sum() >= 12 and len(np.unique(d.argmin(axis=0))) == inside.sum()  # one blob each
    assert shift.max() > 30  # the lens moves the outer lamps by tens of pixels: the test is real
    # measured 0.041 px max (0.005 px with the same scene through a pinhole lens): the
    # centroid of a face the lens bends is not quite its bent centre
    assert np.abs(err).max() < 0.1
    # and the receiver's undistortion gives back the pinhole projection
    back = intr.undistort(cents) - ideal[inside]
    assert np.abs(back).max() < 0.1


def test_visible_truth_gives_the_distorted_pixels():
    from drive_sim.camera.render import visible_truth

    intr = _phone()
    lamps = _ceiling(0.05)
    T = still.look_up((0.0, 0.0, 0.3))
    cam, traj = still.still_camera("phone", intr, T)
    truth = visible_truth(None, cam, traj, 0.0, lamps)
    uv = np.array([t.centre_px for t in truth])
    ref, _ = cv2.projectPoints(lamps.position_of([t.lamp_id for t in truth]), cv2.Rodrigues(T[:3, :3].T)[0],
                               -T[:3, :3].T @ T[:3, 3], intr.K, np.array(intr.distortion))
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6


def _light_centroids(h: np.ndarray) -> np.ndarray:
    n, labels = cv2.connectedComponents((h > 0).astype(np.uint8), connectivity=8)
    rows, cols = np.mgrid[0:h.shape[0], 0:h.shape[1]]
    out = []
    for k in range(1, n):
        w = np.where(labels == k, h, 0.0)
        out.append(((w * cols).sum() / w.sum(), (w * rows).sum() / w.sum(), w.sum()))
    return np.array(sorted(out))


def test_fast_equals_reference_through_a_distorted_lens():
    """The literal Algorithm 1 and the fast renderer distort the corners alike: a
    camera tilted 10 deg, moving at 5 m/s (each row's instant matters), faces cut by
    the frame's edge. Centre coverage: the same pixels (within rounding ties). Area
    coverage (the reference's 16 x 16 samples miss up to 1/32 px along an edge, which
    at a dark pixel is many grey levels): each lamp's light centroid and total."""
    from drive_sim.camera.reference import led_exposure_reference
    from drive_sim.camera.render import led_exposure_image

    intr = _phone((320, 240))
    lamps = _ceiling(0.12)
    T = geometry.transform(geometry.rotation_x(np.radians(10.0)), (0.1, 0.0, 0.3))
    cam, traj = still.still_camera("phone", intr, T, velocity_mps=5.0)
    model = ex.ExposureModel(intr.iso, intr.f_number, intr.gamma, intr.exposure_s, "centre", 0.0, "paper",
                             noise_fraction=0.05, seed=2)
    fast = CameraRenderer(cam, model, lamps).render(traj, 0.0, 1)
    ref = reference_frame(cam, model, traj, 0.0, lamps, None, 1)
    diff = np.abs(fast.astype(int) - ref.astype(int))
    assert (ref > 20).sum() > 2000  # lamps are drawn, out to the distorted corners
    assert (diff <= 1).mean() >= 0.999, f"{(diff > 1).sum()} pixels differ by more than 1"
    area = ex.ExposureModel(intr.iso, intr.f_number, intr.gamma, intr.exposure_s, "area", 0.0, "sensor", seed=2)
    cf = _light_centroids(led_exposure_image(cam, traj, 0.0, lamps, area))
    cr = _light_centroids(led_exposure_reference(cam, traj, 0.0, lamps, area))
    assert len(cf) == len(cr) >= 15
    np.testing.assert_allclose(cf[:, :2], cr[:, :2], atol=0.03)  # [px]: the samples quantise edges (measured 0.017)
    np.testing.assert_allclose(cf[:, 2], cr[:, 2], rtol=0.01)  # light per lamp


def test_scenario_camera_distortion_reaches_the_rig_and_is_checked(tmp_path):
    from drive_sim.world.scenario import ScenarioError, load

    base = Path(__file__).resolve().parents[1] / "scenarios" / "default.toml"
    good = tmp_path / "lens.toml"
    good.write_text(f'base = "{base}"\n[camera]\ndistortion = [-0.1, 0.04, 0.0, 0.0, 0.0]\n')
    assert all(c.intrinsics.distortion == (-0.1, 0.04, 0.0, 0.0, 0.0) for c in load(good).rig_model())
    bad = tmp_path / "fold.toml"
    bad.write_text(f'base = "{base}"\n[camera]\ndistortion = [-2.0, 0.0, 0.0, 0.0, 0.0]\n')
    with pytest.raises(ScenarioError, match=r"fold.toml: camera.distortion: the lens model folds back"):
        load(bad)
