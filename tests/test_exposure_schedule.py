"""Exposure schedules (issue 23): per-camera and frame-by-frame exposures, the timing of
a rig whose cameras expose differently, the receiver decoding only the frames that show
stripes, and the rig solver weighing each detection by its own centroid noise."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from drive_sim.camera import render
from drive_sim.run import loop
from drive_sim.studies.synthetic import observe
from drive_sim.world import scenario as sc
from drive_sim.world.road import build_world
from positioning.drivelog import LogWriter, read
from positioning.receiver import CentroidNoise, ReceiverConfig
from positioning.rig import RigOptions, solve_rig
from positioning.vlc.scheme import IdScheme

SHORT = {"exposure_s": 0.05 / 2400, "iso": 2400.0}  # one row: the stripes show
LONG = {"exposure_s": 5e-4, "iso": 100.0}  # 1/2000 s: 18 chips, no stripes
SMALL = {"resolution_px": [900, 600]}  # 4x larger pixels: a test-sized frame
ROOT = Path(__file__).resolve().parents[1]


def _scenario(camera=None, rig=None, frames=4, **tables) -> sc.Scenario:
    table = {"drive": {"frames": frames, "source": "straight"}, "camera": {**SMALL, **(camera or {})}, **tables}
    if rig is not None:
        table["rig"] = rig
    return sc.from_dict(table, "test.toml")


def test_what_a_scheme_reads_at_an_exposure():
    m = IdScheme("manchester")  # chip 27.8 us
    assert m.unreadable(0.05 / 2400) is None  # 20.8 us: 3/4 chip
    assert m.unreadable(m.chip_s) is None and "averages chips" in m.unreadable(1.01 * m.chip_s)
    f = IdScheme("frame", frame_rate_hz=10.0)  # 400 Hz carrier: at most 0.35 / 405 Hz = 864 us
    assert f.unreadable(8.6e-4) is None and "0.35 carrier periods" in f.unreadable(8.7e-4)
    assert IdScheme("none").unreadable(1.0) is None  # nothing to read, nothing refused


def test_a_schedule_times_every_camera_from_the_middle_of_row_0():
    s = _scenario({"exposure_schedule": [SHORT, LONG]})
    e_s, e_l = SHORT["exposure_s"], LONG["exposure_s"]
    assert s.longest_exposure_s == e_l
    assert s.frame_time_s(0.3) == 0.3 + e_l / 2  # the middle of row 0's exposure in every camera
    assert s.exposures_s(0) == {"cam1": e_s, "cam2": e_s} and s.exposures_s(3) == {"cam1": e_l, "cam2": e_l}
    # the short exposure starts late by half the difference: its middle is the frame's time
    assert s.start_offset_s("cam1", 0) == pytest.approx((e_l - e_s) / 2, abs=1e-18)
    assert s.start_offset_s("cam1", 1) == 0.0
    assert s.exposure_of("cam2", 2).iso == 2400.0
    # without a schedule: one exposure, the old convention t_frame + exposure / 2 exactly
    plain = _scenario()
    assert plain.frame_time_s(0.3) == 0.3 + plain.camera.exposure_s / 2
    assert plain.start_offset_s("cam1", 5) == 0.0
    # per camera: cam2 keeps the shared shutter, cam1 its own
    per_cam = _scenario(rig=[{"name": "cam1", "offset_m": [0.5, 1.0, 1.3], "camera": {"exposure_schedule": [LONG, SHORT]}},
                             {"name": "cam2", "offset_m": [-0.5, 2.0, 1.6]}])
    assert per_cam.exposures_s(0) == {"cam1": e_l, "cam2": e_s} and per_cam.exposures_s(1) == {"cam1": e_s, "cam2": e_s}


def test_each_scheduled_frame_is_the_frame_of_a_camera_set_to_that_exposure():
    """The renderer of a schedule against two renderers with one fixed exposure each,
    started at the schedule's trigger times: the same images, bit for bit (the noise is
    seeded by camera and frame number, the model by the exposure and ISO)."""
    s = _scenario({"exposure_schedule": [SHORT, LONG]})
    traj = build_world(s).trajectory
    scheduled = render.RigRenderer(s)
    for k, setting in ((0, SHORT), (1, LONG)):
        fixed = _scenario(setting, positioning={"ids": "truth"})  # (a long exposure alone reads no IDs)
        t_frame = k * s.drive.frame_interval_s
        got = scheduled.render(traj, t_frame, frame_index=k)
        want = render.RigRenderer(fixed).render(traj, t_frame + s.start_offset_s("cam1", k), frame_index=k)
        for name in ("cam1", "cam2"):
            assert np.array_equal(got[name], want[name]), (k, name)
    # the same exposure index (ISO x exposure: 2400 x 1/48000 = 100 x 1/2000), 24x the
    # charge: the long frame's background is far less noisy (shot noise ~ 1/sqrt(charge))
    images = [scheduled.render(traj, k * s.drive.frame_interval_s, frame_index=k)["cam1"].astype(float) for k in (0, 1)]
    spread = [np.median(np.abs(im - np.median(im))) for im in images]
    assert spread[1] < 0.5 * spread[0]


def test_the_receiver_decodes_only_the_frames_that_show_stripes():
    """Six rendered frames of the default drive (one-row exposure), handed to two
    receivers: one told the true exposure decodes IDs and fixes; one told each frame was
    1/2000 s (no stripes can show) reads nothing, names no lamp and never fixes."""
    s = sc.load(ROOT / "scenarios" / "default.toml").replace(drive__frames=6)
    d = loop.Drive(s)
    told_long = loop.build_receiver(d.built)
    fixed = decoded = 0
    for k in range(6):
        images, _, _ = d.render_frame(k)
        t_s = s.frame_time_s(float(d.times[k]))
        out = d.receiver.step(t_s, images, 27.8, 0.0, exposures_s=s.exposures_s(k))
        fixed += out.tracked_fix is not None
        decoded += sum(b.decoded_id is not None for b in out.blob_ids)
        blind = told_long.step(t_s, images, 27.8, 0.0, exposures_s={"cam1": 5e-4, "cam2": 5e-4})
        assert blind.timing_ms["demodulate"] == 0.0 and blind.tracked_fix is None
        assert all(b.decoded_id is None and b.lamp_id is None for b in blind.blob_ids)
        assert all(len(t.samples) == 0 for tracks in told_long.identifier.tracks.values() for t in tracks)
    assert decoded > 0 and fixed >= 2  # the case is real: the stripes are there to read


def test_the_rig_solver_weighs_each_detection_by_its_noise(table1, straight_100kmh):
    """Projected lamps, cam1's centroids with 0.1 px of noise and cam2's with 1 px. Told
    each detection's noise, the rig solver weighs cam1's 100x more than cam2's: its errors
    shrink against an unweighted solve, and its covariance describes them (NEES)."""
    _, rig, lamps = table1
    rng = np.random.default_rng(3)
    sigma = {"cam1": 0.1, "cam2": 1.0}
    o = RigOptions(pixel_noise_px=0.3)
    err_w, err_u, nees = [], [], []
    for k in range(40):
        frame, truth = observe(rig, lamps, straight_100kmh, k * 0.025, rng, noise_px=0.0)
        noisy = tuple(dataclasses.replace(d, pixel=tuple(np.add(d.pixel, rng.normal(0.0, sigma[d.camera], 2))))
                      for d in frame.detections)
        plain = dataclasses.replace(frame, detections=noisy)
        told = dataclasses.replace(frame, detections=tuple(dataclasses.replace(d, noise_px=sigma[d.camera]) for d in noisy))
        fw, fu = solve_rig(told, rig, lamps, o), solve_rig(plain, rig, lamps, o)
        assert fw.ok and fu.ok
        e = fw.position_m - truth.position_m
        err_w.append(np.linalg.norm(e))
        err_u.append(np.linalg.norm(fu.position_m - truth.position_m))
        nees.append(float(e @ np.linalg.solve(fw.covariance[:3, :3], e)))
        # the reported residual RMS is in pixels as observed, not in weighted units
        assert 0.1 < fw.reprojection_rms_px < 3.0
    rms_w, rms_u = math.sqrt(np.mean(np.square(err_w))), math.sqrt(np.mean(np.square(err_u)))
    # weighting by 1/sigma^2 is the best linear unbiased estimate: below the unweighted
    # solve's error (which lets cam2's 1 px pull as hard as cam1's 0.1 px), by a margin
    assert rms_w < 0.8 * rms_u
    # consistent: the mean NEES of 40 frames (3 dof) within the chi^2 95 % band for 120
    # dof scaled to a mean (2.28 - 3.81), widened to 1.8 - 4.5 for the frames' correlation
    # (neighbouring frames see the same lamps) and the linearisation
    assert 1.8 < np.mean(nees) < 4.5


def test_a_detection_at_the_solvers_own_noise_solves_as_one_without():
    """noise_px equal to pixel_noise_px everywhere is the unweighted problem: the same fix to the bit."""
    s = sc.Scenario.paper()
    rig, lamps = s.rig_model(), s.lamp_map()
    from drive_sim.world.trajectory import ConstantTurn

    frame, _ = observe(rig, lamps, ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=27.8), 0.0, np.random.default_rng(1))
    told = dataclasses.replace(frame, detections=tuple(dataclasses.replace(d, noise_px=0.3) for d in frame.detections))
    a, b = solve_rig(frame, rig, lamps, RigOptions()), solve_rig(told, rig, lamps, RigOptions())
    assert np.array_equal(a.position_m, b.position_m) and np.array_equal(a.covariance, b.covariance)


def test_the_centroid_noise_of_a_camera_at_an_exposure():
    c = ReceiverConfig(centroid_noise=(CentroidNoise(2e-5, 0.3), CentroidNoise(5e-4, 0.15), CentroidNoise(5e-4, 0.1, "cam2")))
    assert c.noise_px("cam1", 2e-5) == 0.3 and c.noise_px("cam1", 5e-4) == 0.15
    assert c.noise_px("cam1", 1e-4) == 0.3  # nearest in log exposure: 1e-4 is 5x from 2e-5, 5x from 5e-4 -> the first
    assert c.noise_px("cam1", 1.1e-4) == 0.15
    assert c.noise_px("cam2", 2e-5) == 0.1  # a camera's own entries before the shared ones
    assert ReceiverConfig().noise_px("cam1", 2e-5) is None
    with pytest.raises(ValueError, match="centroid_noise: no camera 'cam9'"):
        s = sc.Scenario.paper()
        from positioning.receiver import Receiver

        Receiver(s.rig_model(), s.lamp_map(), ReceiverConfig(ids="truth", centroid_noise=(CentroidNoise(5e-4, 0.1, "cam9"),)))


def test_a_logged_drive_keeps_each_frames_exposure(tmp_path):
    s = _scenario({"exposure_schedule": [SHORT, LONG]})
    d = loop.Drive(s)
    w = LogWriter(tmp_path / "log", d.rig, d.lamps, d.built.receiver)
    blank = {cam.name: np.zeros((600, 900), np.uint8) for cam in d.rig}
    for k in range(3):
        w.frame(k, s.frame_time_s(k * 0.1), blank, 27.8, 0.0, exposures_s=s.exposures_s(k))
    w.close()
    log = read(tmp_path / "log")
    assert [f.exposures_s for f in log.frames] == [s.exposures_s(k) for k in range(3)]



def test_a_face_parallel_to_the_image_has_no_offset_and_an_oblique_one_leans_to_its_near_edge():
    """``face_offset_px``: a horizontal face seen by a camera looking straight up is
    parallel to its image plane, imaged without perspective: offset 0 wherever it is.
    Seen by a camera looking ahead (the default rig, pitched up 5 deg), the face above
    and ahead is a trapezoid whose near edge is the longer, and its area centroid lies
    toward that edge: down the image, toward the near edge's row, a fraction of a pixel."""
    from positioning import geometry
    from positioning.camera import CameraIntrinsics, RigCamera, face_offset_px

    intr = CameraIntrinsics((3500.0, 3500.0), (1799.5, 1199.5), (3600, 2400), 0.0, 1e-3)
    T = geometry.world_from_vehicle(np.zeros(3), 0.0)
    h = 0.15  # a 30 cm face 7 m up (5.7 m above the camera)
    square = np.array([[-h, -h, 7.0], [h, -h, 7.0], [h, h, 7.0], [-h, h, 7.0]])
    up = RigCamera.mounted("up", intr, (0.0, 0.0, 1.3), (90.0, 0.0, 0.0))
    for y in (0.0, 4.0):
        assert np.abs(face_offset_px(up, T, (square + [0.0, y, 0.0])[None])[0]).max() < 1e-9
    ahead = RigCamera.mounted("ahead", intr, (0.0, 0.0, 1.3), (5.0, 0.0, 0.0))
    face = square + [0.0, 13.0, 0.0]  # 13 m ahead: the nearest lamp of a Table 1 frame
    off = face_offset_px(ahead, T, face[None])[0]
    v_centre, v_near = ahead.project_world(T, np.array([[0.0, 13.0, 7.0], [0.0, 13.0 - h, 7.0]]))[:, 1]
    assert abs(off[0]) < 1e-9  # on the camera's axis: no sideways lean
    assert 0.01 < off[1] * np.sign(v_near - v_centre) < 0.5  # toward the near edge, a fraction of a pixel


def test_face_centroid_moves_only_the_frames_whose_centroid_is_the_lights_own():
    """With face_centroid, a long (undemodulated) frame's detections move by their faces'
    offsets at the predicted pose; a frame that shows stripes (demodulated) does not."""
    from positioning.receiver import Receiver

    s = sc.load(ROOT / "scenarios" / "exposure_schedule.toml").replace(drive__frames=6)
    d = loop.Drive(s)
    plain = loop.build_receiver(d.built)
    assert d.receiver.config.face_centroid and not dataclasses.replace(plain.config, face_centroid=False).face_centroid
    plain = Receiver(d.rig, d.lamps, dataclasses.replace(plain.config, face_centroid=False), plain.tracker.params,
                     plain.sensors)
    moved = {"cam1": [], "cam2": []}
    for k in range(6):
        images, _, _ = d.render_frame(k)
        t_s, e = s.frame_time_s(float(d.times[k])), s.exposures_s(k)
        a = d.receiver.step(t_s, images, 27.8, 0.0, exposures_s=e)
        b = plain.step(t_s, images, 27.8, 0.0, exposures_s=e)
        pa = {(x.camera, x.lamp_id): x.pixel for x in a.frame.detections}
        for x in b.frame.detections:
            if (x.camera, x.lamp_id) in pa:
                moved[x.camera].append((e[x.camera], float(np.hypot(*np.subtract(pa[(x.camera, x.lamp_id)], x.pixel)))))
    for cam, rows in moved.items():
        short = [m for ex, m in rows if ex < 1e-4]
        long_ = [m for ex, m in rows if ex > 1e-4]
        assert short and long_
        assert max(short) == 0.0  # demodulated: untouched
        assert 0.0 < max(long_) < 0.5  # moved by the perspective, a fraction of a pixel


def test_a_reported_exposure_out_of_range_is_refused_in_one_line():
    s = _scenario(positioning={"ids": "truth"})
    from positioning.receiver import Receiver

    rx = Receiver(s.rig_model(), s.lamp_map(), s.positioning)
    rx.identifier = object()  # never reached: the exposures are checked first
    blank = {cam.name: np.zeros((600, 900), np.uint8) for cam in s.rig_model()}
    with pytest.raises(ValueError, match=r"^exposures_s\['cam1'\]: must be in \(0, 1\] s, got 0.0$"):
        rx.step(0.0, blank, 27.8, 0.0, exposures_s={"cam1": 0.0})
