"""The Rerun recording: write a short drive of hand-made steps, read it back."""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from drive_sim.world import scenario as scenario_mod
from drive_sim.run.messages import Message
from drive_sim.output.record import Recorder, entity_paths, read_scalars
from drive_sim.run.step import StepResult
from drive_sim.world.road import build_world
from positioning.records import Detection, Fix, SolveFailure

FRAMES = 5
EVERY_N = 2


@dataclass
class FakeBlob:
    """Stand-in for positioning.detect.Blob (the attributes the recorder reads)."""

    centroid_px: tuple[float, float]
    rows: tuple[int, int]
    cols: tuple[int, int]
    pixel_count: int


def small_scenario(frames: int = FRAMES, every_n: int = EVERY_N):
    return scenario_mod.from_dict({
        "name": "t",
        "drive": {"frames": frames},
        "camera": {"resolution_px": [360, 240], "sensor_mm": [36, 24], "focal_length_mm": 3.5},
        "record": {"every_n_frames": every_n},
        "positioning": {"ids": "truth"},
    })


def fake_step(k: int, sc, world, rig, lamps) -> StepResult:
    """Frame k of the scenario's straight drive; the rig solver
    always fixes (1 cm off), the paper DLT fails on odd frames, kalman 5 mm off."""
    t = k * sc.drive.frame_interval_s
    truth = world.trajectory.state(t)
    T = truth.world_from_vehicle
    images, blobs, truth_px, dets = {}, {}, {}, []
    for cam in rig:
        w, h = cam.intrinsics.resolution_px
        img = np.full((h, w), 10, dtype=np.uint8)
        uv = cam.project_world(T, lamps.positions_m)
        seen = cam.intrinsics.in_image(uv, margin_px=3)
        truth_px[cam.name] = {int(i): (float(u), float(v)) for i, (u, v) in zip(lamps.ids[seen], uv[seen])}
        blobs[cam.name] = []
        for lamp_id, (u, v) in truth_px[cam.name].items():
            ui, vi = int(round(u)), int(round(v))
            img[vi - 1:vi + 2, ui - 1:ui + 2] = 255
            blobs[cam.name].append(FakeBlob((u, v), (vi - 1, vi + 1), (ui - 1, ui + 1), 9))
            dets.append(Detection(cam.name, lamp_id, (u, v)))
        images[cam.name] = img
    fixes = {"rig": Fix("rig", truth.position_m + [0.01, 0.0, 0.0], np.eye(3), 0.0, 0.2, lamps_used=(1, 2, 3))}
    if k % 2:
        fixes["paper_dlt"] = SolveFailure("paper_dlt", "degenerate", "coplanar effective points")
    else:
        fixes["paper_dlt"] = Fix("paper_dlt", truth.position_m + [0.0, 0.3, 0.4], np.eye(3), 0.0, 0.5, lamps_used=(1, 2))
    errors = {n: np.asarray(f.position_m) - truth.position_m for n, f in fixes.items() if isinstance(f, Fix)}
    errors["kalman"] = np.array([0.0, 0.005, 0.0])
    return StepResult(
        index=k, t_s=t, truth=truth, images=images, blobs=blobs, detections=tuple(dets),
        truth_pixels=truth_px, fixes=fixes, speedometer_mps=truth.speed_mps * 1.05, errors_m=errors,
        traffic_m=np.array([[4.0, truth.position_m[1] + 20.0, 0.0], [np.nan, np.nan, np.nan]]),
        timing_ms={"render": 12.0},
        messages=[Message.warn(f"frame {k}: {fixes['paper_dlt']}", key="paper_dlt/degenerate")] if k % 2 else [],
    )


def _parts(sc):
    return sc.lamp_map(), sc.rig_model(), build_world(sc)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    sc = small_scenario()
    lamps, rig, world = _parts(sc)
    path = tmp_path_factory.mktemp("rec") / "drive.rrd"
    with Recorder(path, sc, lamps, rig, world) as rec:
        steps = [fake_step(k, sc, world, rig, lamps) for k in range(FRAMES)]
        for step in steps:
            rec.log_step(step)
    return path, steps, rec


def _frames_of(path, entity: str, component: str) -> np.ndarray:
    from rerun.chunk import RrdReader

    chunks = RrdReader(str(path)).stream().filter(content=entity, is_static=False, components=component).to_chunks()
    return np.sort(np.concatenate([np.asarray(c.to_record_batch().column("frame")) for c in chunks]))


def test_entity_paths(recording):
    path, _, _ = recording
    paths = entity_paths(path)
    expected = {
        "world", "world/road/surface", "world/road/edges", "world/lamps", "world/vehicle", "world/vehicle/body",
        "world/traffic", "world/trajectory/truth", "world/trajectory/rig", "world/trajectory/paper_dlt",
        "world/trajectory/kalman", "log", "metrics/speed/truth", "metrics/speed/speedometer",
    }
    for cam in ("cam1", "cam2"):
        expected |= {f"world/vehicle/{cam}", f"world/vehicle/{cam}/image", f"world/vehicle/{cam}/image/blobs",
                     f"world/vehicle/{cam}/image/detections", f"world/vehicle/{cam}/image/truth"}
    for solver in ("rig", "paper_dlt", "kalman"):
        expected |= {f"metrics/error/{axis}/{solver}" for axis in ("x", "y", "z", "total")}
    for solver in ("rig", "paper_dlt"):
        expected |= {f"metrics/lamps_used/{solver}", f"metrics/fix_rate/{solver}"}
    assert expected <= paths, sorted(expected - paths)


def test_error_series_one_row_per_fix(recording):
    path, _, _ = recording
    frames, total = read_scalars(path, "metrics/error/total/paper_dlt")
    np.testing.assert_array_equal(frames, [0, 2, 4])  # fails on odd frames: no row there
    np.testing.assert_allclose(total, 0.5, atol=1e-9)  # |(0, 0.3, 0.4)| = 0.5 m
    frames, x = read_scalars(path, "metrics/error/x/rig")
    np.testing.assert_array_equal(frames, np.arange(FRAMES))
    np.testing.assert_allclose(x, 0.01, atol=1e-9)
    t, _ = read_scalars(path, "metrics/error/x/rig", timeline="sim_time")
    np.testing.assert_allclose(t, np.arange(FRAMES) * 0.1, atol=1e-9)  # 10 Hz [s]
    _, rate = read_scalars(path, "metrics/fix_rate/paper_dlt")
    np.testing.assert_allclose(rate, [1, 1 / 2, 2 / 3, 2 / 4, 3 / 5])


def test_images_every_n_frames(recording):
    path, _, _ = recording
    for cam in ("cam1", "cam2"):
        frames = _frames_of(path, f"/world/vehicle/{cam}/image", "EncodedImage:blob")
        np.testing.assert_array_equal(frames, [0, 2, 4])


def test_overlays_in_recorded_pixels(recording):
    """Truth centres are logged as (u + 0.5) * scale in the downscaled image."""
    from rerun.chunk import RrdReader

    path, steps, rec = recording
    chunks = RrdReader(str(path)).stream().filter(
        content="/world/vehicle/cam1/image/truth", is_static=False, components="Points2D:positions").to_chunks()
    batch = chunks[0].to_record_batch()
    first = np.array(batch.column("Points2D:positions").to_pylist()[0])
    truth = steps[0].truth_pixels["cam1"]
    uv = np.array([truth[k] for k in sorted(truth)])
    assert len(uv) > 0
    np.testing.assert_allclose(first, (uv + 0.5) * 0.25, atol=1e-4)  # 360x240 -> 90x60


def test_blueprint_embedded(recording):
    from rerun.chunk import RrdReader

    path, _, _ = recording
    reader = RrdReader(str(path))
    (bp,) = reader.blueprints()
    assert bp.application_id == "vlc_drive_sim"
    bp_paths = {c.entity_path for c in reader.stream(store=bp).to_chunks()}
    assert "/viewport" in bp_paths
    assert sum(p.startswith("/view/") and p.count("/") == 2 for p in bp_paths) >= 5  # 3D, 2 cameras, plots, log


def test_rrd_verify(recording):
    cli = shutil.which("rerun") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun")
    if not Path(cli).exists():
        pytest.skip("the rerun CLI is not installed")
    path, _, _ = recording
    out = subprocess.run([cli, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]


def test_partial_renamed_only_on_close(tmp_path):
    sc = small_scenario(frames=2)
    lamps, rig, world = _parts(sc)
    path = tmp_path / "d.rrd"
    rec = Recorder(path, sc, lamps, rig, world)
    rec.log_step(fake_step(0, sc, world, rig, lamps))
    assert rec.partial_path == tmp_path / "d.partial.rrd"  # .rrd last: the viewer opens it as it is
    assert rec.partial_path.exists() and not path.exists()
    rec.close()
    assert path.exists() and not rec.partial_path.exists()
    rec.close()  # idempotent
    assert "world/vehicle" in entity_paths(path)


def test_exception_leaves_partial_only(tmp_path):
    sc = small_scenario(frames=3)
    lamps, rig, world = _parts(sc)
    path = tmp_path / "d.rrd"
    with pytest.raises(RuntimeError, match="boom"):
        with Recorder(path, sc, lamps, rig, world) as rec:
            rec.log_step(fake_step(0, sc, world, rig, lamps))
            rec.log_step(fake_step(1, sc, world, rig, lamps))
            raise RuntimeError("boom")
    assert not path.exists()
    partial = tmp_path / "d.partial.rrd"
    frames, _ = read_scalars(partial, "metrics/error/x/rig")  # the partial file stays readable
    np.testing.assert_array_equal(frames, [0, 1])


def test_close_in_finally_during_exception_aborts(tmp_path):
    """The drive loop's pattern: ``try: ... finally: recorder.close()``."""
    sc = small_scenario(frames=1)
    lamps, rig, world = _parts(sc)
    path = tmp_path / "d.rrd"
    rec = Recorder(path, sc, lamps, rig, world)
    with pytest.raises(KeyboardInterrupt):
        try:
            rec.log_step(fake_step(0, sc, world, rig, lamps))
            raise KeyboardInterrupt
        finally:
            rec.close()
    assert not path.exists() and rec.partial_path.exists()


def test_blobs_labelled_with_lamp_ids(recording):
    from rerun.chunk import RrdReader

    path, steps, _ = recording
    chunks = RrdReader(str(path)).stream().filter(
        content="/world/vehicle/cam2/image/blobs", is_static=False, components="Boxes2D:labels").to_chunks()
    labels = chunks[0].to_record_batch().column("Boxes2D:labels").to_pylist()[0]
    expected = [str(d.lamp_id) for d in steps[0].detections if d.camera == "cam2"]
    assert labels == expected and len(expected) > 0


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # expected: the process never closed it
def test_hard_kill_leaves_readable_partial(tmp_path):
    """A process that dies without any cleanup (os._exit, like SIGKILL) keeps every
    frame up to the recorder's last flush in NAME.partial.rrd."""
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import dataclasses, os, sys
        sys.path[:0] = [{str(Path(__file__).parent)!r}, {str(Path(__file__).parents[1])!r}]
        import test_record as T
        from drive_sim.output.record import FLUSH_EVERY_FRAMES, Recorder
        sc = T.small_scenario(frames=FLUSH_EVERY_FRAMES + 2, every_n=1000)
        lamps, rig, world = T._parts(sc)
        rec = Recorder({str(tmp_path / "d.rrd")!r}, sc, lamps, rig, world)
        step = T.fake_step(0, sc, world, rig, lamps)
        for k in range(FLUSH_EVERY_FRAMES + 2):  # a step per frame: the recorder logs it on its own thread
            rec.log_step(dataclasses.replace(step, index=k, t_s=k * 0.1))
        os._exit(1)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1, out.stderr[-2000:]
    assert not (tmp_path / "d.rrd").exists()
    frames, _ = read_scalars(tmp_path / "d.partial.rrd", "metrics/error/x/rig")
    from drive_sim.output.record import FLUSH_EVERY_FRAMES

    assert FLUSH_EVERY_FRAMES <= len(frames) <= FLUSH_EVERY_FRAMES + 2
    np.testing.assert_array_equal(frames, np.arange(len(frames)))


@pytest.mark.parametrize("name", ["roundabout", "staggered_two_way"])
def test_a_shaped_road_is_drawn_along_its_centre_line(tmp_path, name):
    """The recording's road edges follow the [road] centre line (a ring, a two-way
    street) at the road's half width, not a straight road: every edge point lies half
    the road's width from the centre line (to 2 cm: the outline's 1 m chords)."""
    from rerun.chunk import RrdReader

    root = Path(__file__).resolve().parents[1]
    sc = scenario_mod.load(root / "scenarios" / f"{name}.toml").replace(drive__frames=3)
    lamps, rig, world = _parts(sc)
    path = tmp_path / "road.rrd"
    with Recorder(path, sc, lamps, rig, world):
        pass
    chunks = RrdReader(str(path)).stream().filter(content="/world/road/edges", is_static=True,
                                                  components="LineStrips3D:strips").to_chunks()
    strips = chunks[0].to_record_batch().column("LineStrips3D:strips").to_pylist()[0]
    assert len(strips) == 2
    d = sc.drive
    half = d.lanes * d.lane_width_m * (1.0 if sc.road.two_way else 0.5)
    centre = sc.centreline()
    s = np.linspace(0.0, centre.length_m, 20001) if centre.length_m else np.linspace(-100.0, 600.0, 20001)
    line = centre.point(s)
    for strip in strips:
        pts = np.asarray(strip)[:, :2]
        dist = np.min(np.linalg.norm(pts[::7, None, :] - line[None, ::4, :], axis=2), axis=1)
        np.testing.assert_allclose(dist, half, atol=0.02)
    if sc.road.two_way:
        assert "world/road/centre_line" in entity_paths(path)


def test_a_rigs_changing_exposures_are_plotted_per_camera(tmp_path):
    """An exposure schedule: each camera's exposure of every frame under
    metrics/exposure_us/CAM [us], in its own tab; a rig of one fixed exposure logs none."""
    from rerun.chunk import RrdReader

    sc = small_scenario().replace(camera__exposure_schedule=(
        scenario_mod.ExposureSetting(2.0833e-05, 2400.0), scenario_mod.ExposureSetting(5e-4, 100.0)))
    lamps, rig, world = _parts(sc)
    path = tmp_path / "sched.rrd"
    with Recorder(path, sc, lamps, rig, world) as rec:
        for k in range(FRAMES):
            step = fake_step(k, sc, world, rig, lamps)
            step.exposures_s = sc.exposures_s(k)
            rec.log_step(step)
    chunks = RrdReader(str(path)).stream().filter(content="/metrics/exposure_us/cam1", is_static=False,
                                                  components="Scalars:scalars").to_chunks()
    values = np.concatenate([np.asarray(c.to_record_batch().column("Scalars:scalars").to_pylist(), float).ravel()
                             for c in chunks])
    np.testing.assert_allclose(sorted(values), sorted([20.833, 500.0, 20.833, 500.0, 20.833]), rtol=1e-4)
    plain = tmp_path / "plain.rrd"
    with Recorder(plain, small_scenario(), lamps, rig, world) as rec:
        rec.log_step(fake_step(0, sc, world, rig, lamps))
    assert not any(p.startswith("metrics/exposure_us") for p in entity_paths(plain))


@pytest.mark.parametrize("shape,size", [((2400, 3600), (900, 600)), ((240, 360, 3), (90, 60)), ((241, 362), (90, 60)),
                                        ((240, 360), (120, 80)), ((240, 360), (360, 240))])
def test_downscale_is_the_area_mean_within_one_grey(shape, size):
    """The recorded image, halved step by step, is one INTER_AREA resize to within one grey
    level (each halving rounds); the exact size asked for, odd sizes and colour included."""
    import cv2

    from drive_sim.output.record import downscale

    img = np.random.default_rng(3).integers(0, 256, shape, dtype=np.uint8)
    got = downscale(img, size)
    want = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    assert got.shape == want.shape and got.dtype == np.uint8
    assert np.abs(got.astype(int) - want.astype(int)).max() <= 1
    assert np.mean(got != want) < 0.5  # mostly the same grey: a rounding, not a different filter
