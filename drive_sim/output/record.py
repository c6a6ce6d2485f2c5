"""The Rerun recording of a drive (``.rrd``): the 3D world, both cameras, error plots, log.

One ``Recorder`` per drive. It writes to ``NAME.partial.rrd`` beside ``NAME.rrd`` and
renames the file to ``NAME.rrd`` only when the drive completes (``close()``): a run
that dies (exception, Ctrl-C) leaves a readable (and viewable) ``NAME.partial.rrd`` and
never a ``NAME.rrd`` that looks complete (a ``NAME.rrd`` of an earlier run is left
alone until a run completes). A default blueprint is embedded in the file
(``RecordingStream.save(..., default_blueprint=...)``), so ``rerun NAME.rrd`` opens the
layout of ``blueprint()`` without a click (a layout the user changed in the viewer wins
until "Reset blueprint"). Read back with ``read_scalars`` and ``entity_paths``.

Entity tree (world frame: X right across the road, Y along the road, Z up [m])::

    world                          ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/road/surface|edges|markings  road from the lanes and the lamps' Y extent; a shaped or two-way road ([road])
                                   along its centre line, with centre_line on a two-way road (static)
    world/lamps                    lamp faces (Boxes3D) labelled with their IDs (static)
    world/vehicle                  Transform3D = truth world_from_vehicle, every frame
    world/vehicle/body             the car's box in the vehicle frame (static)
    world/vehicle/CAM              Transform3D = vehicle_from_camera (static)
    world/vehicle/CAM/image        Pinhole (static), JPEG frame every n-th frame, and
    world/vehicle/CAM/image/blobs|detections|truth   2D overlays in image pixels; with
                                   ids = "decode" each blob box is labelled with its ID and
                                   state and coloured by it (``ID_STATE_COLOURS``)
    world/vehicle/CAM/image/car_lights   the car lights the camera sees (truth), [traffic] lights
    world/traffic                  other vehicles (Boxes3D), every frame
    world/car_lights               their lights ([traffic] lights; Points3D: tail lights red,
                                   headlights white), every frame
    world/gnss                     the GNSS fix ([gnss]) on the road, its 2-sigma ellipse, every frame
    world/trajectory/NAME          NAME = truth, each solver, kalman: a 2-point segment
                                   and a point per frame; the blueprint shows each
                                   trajectory over all past frames (a trail)
    metrics/error/{x,y,z,total}/NAME   fix - truth [m], only on frames NAME gave one
    metrics/speed/{truth,speedometer,track}   [m/s]
    metrics/lamps_used/SOLVER, metrics/fix_rate/SOLVER (running fraction of frames fixed),
    metrics/outliers/SOLVER          observations the solver rejected (wrong IDs, map errors)
    metrics/nees/{kalman,expected}  the tracker's position NEES and its mean, 3
    metrics/detections/CAM, metrics/timing_ms/STAGE ([record] timings = true only)
    metrics/exposure_us/CAM        each camera's exposure of the frame [us] (a rig whose
                                   exposures change: [camera] exposure_schedule, or per camera)
    metrics/ids/STATE              ids = "decode": blobs per state this frame (both cameras;
                                   "decoded+associated" as decoded_associated)
    metrics/repeats/KEY            frames so far with a repeating message (drive_sim.run.messages)
    log                            TextLog of the step's messages at their own levels; a
                                   repeating one when it starts and stops

Timelines: ``frame`` (sequence, ``StepResult.index``) and ``sim_time`` (duration,
``StepResult.t_s`` [s]).

Image coordinates (the convention crossing into Rerun): ``positioning`` puts the
centre of the top-left pixel at (0, 0); Rerun puts that pixel's top-left *corner* at
(0, 0). The image is downscaled by ``[record].image_scale`` (s_x = w'/w, s_y = h'/h),
and every 2D overlay and the Pinhole are logged in the downscaled image's pixels:
``u' = (u + 0.5) * s_x`` and ``v' = (v + 0.5) * s_y``; the Pinhole gets
``f' = f * s`` and ``c' = (c + 0.5) * s``, so 3D projections land on the same pixels.
"""

from __future__ import annotations

import os
import sys
import time
import uuid
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")  # no network here; never phone home

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from drive_sim.world.scenario import RecordConfig, Scenario  # noqa: E402
from positioning.solvers import NAMES as SOLVERS  # noqa: E402
from drive_sim.run.step import StepResult  # noqa: E402
from drive_sim.world.trajectory import VehicleState  # noqa: E402
from drive_sim.world.road import World  # noqa: E402
from positioning import geometry  # noqa: E402
from positioning.camera import Rig  # noqa: E402
from positioning.lamps import LampMap  # noqa: E402
from drive_sim.run.messages import Repeats  # noqa: E402
from positioning.records import Fix  # noqa: E402

APPLICATION_ID = "vlc_drive_sim"
ERROR_AXES = ("x", "y", "z", "total")
IMAGE_PLANE_DISTANCE_M = 3.0  # how far in front of each camera its frustum's image is drawn [m]
CAR_LIGHT_COLOURS = ((255, 40, 40), (255, 255, 220))  # tail lights, headlights ([traffic] lights)
CAR_HALF_SIZE_M = (0.9, 2.25, 0.7)  # half width, half length, half height of a car [m]
EGO_BODY_CENTRE_M = (0.0, 1.25, 0.7)  # ego box centre in the vehicle frame (origin under the rear axle) [m]
DASH_M, GAP_M = 3.0, 9.0  # lane-marking dash and gap lengths [m]
ROAD_MARGIN_M = 25.0  # road drawn this far beyond the first and last lamp [m]
ROAD_STEP_M = 1.0  # a shaped road's outline sampled every this much arc length [m] (a 30 m ring: 4 mm chord error)
FLUSH_EVERY_FRAMES = 20  # the recorder writes its buffered rows to the file every n frames
PENDING_FRAMES = 2  # frames handed to the recorder's thread and not yet logged, at most (each holds its images)
FLUSH_TICK_S = 600.0  # Rerun's own batching tick, a backstop only [s]
FLUSH_NUM_BYTES = 8 * 1024 * 1024  # ... and Rerun flushes when this many bytes are buffered

# One colour per trajectory / series name (RGB); unknown names cycle through _PALETTE.
_COLOURS = {
    "truth": (40, 200, 80),
    "rig": (60, 140, 255),
    "rig_uncompensated": (150, 190, 255),
    "paper_dlt": (255, 150, 40),
    "paper_dlt_uncompensated": (255, 210, 120),
    "dlt": (230, 80, 80),
    "poselib": (0, 190, 190),
    "kalman": (220, 60, 220),
    "speedometer": (255, 150, 40),
    "track": (220, 60, 220),
}
_PALETTE = ((0, 190, 190), (190, 190, 0), (160, 100, 60), (120, 120, 120))


# blob box colours by ID state (ids = "decode", positioning.vlc.identify.STATES)
ID_STATE_COLOURS = {
    "decoded+associated": (60, 200, 80),  # green: the stripes and the map agree
    "associated": (70, 140, 255),  # blue: named by the map from the tracker's pose
    "decoded": (40, 220, 220),  # cyan: named by its stripes alone (the bootstrap)
    "rejected": (230, 40, 40),  # red: the stripes contradicted a confident association
    "partial": (250, 150, 30),  # orange: frame scheme, caught partly lit: its ID kept, its centroid not used
    "unknown": (150, 150, 150),  # grey: no ID, not used
}
ID_STATE_SHORT = {"decoded+associated": "dec+map", "associated": "map", "decoded": "dec", "rejected": "REJECTED",
                  "partial": "part", "unknown": "?"}


def colour_of(name: str) -> tuple[int, int, int]:
    """Fixed display colour (RGB) of a trajectory or series name."""
    if name in _COLOURS:
        return _COLOURS[name]
    return _PALETTE[sum(name.encode()) % len(_PALETTE)]


def downscale(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` resized to ``size`` (w, h) by area averaging: halved while the size is an
    even multiple of the target's (the mean over 2^k x m blocks is the mean of the 2 x 2
    means; OpenCV's 2 x 2 area mean has a vectorised path: 3600 x 2400 to a quarter in
    0.5 ms against 4.5 ms in one INTER_AREA step, one core; each halving rounds, so grey
    levels may differ from the one step by 1), then the rest in one step."""
    while img.shape[1] % (2 * size[0]) == 0 and img.shape[0] % (2 * size[1]) == 0:
        img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
    if (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
    return img


def _camera_entity(name: str) -> str:
    return f"world/vehicle/{name}"


def _image_entity(name: str) -> str:
    return f"world/vehicle/{name}/image"


def blueprint(camera_names: list[str], timings: bool = False, exposures: bool = False) -> rrb.Blueprint:
    """The default layout: 3D world (follows the car; an overview tab) above one 2D view
    per camera, and beside them the error / speed / lamp plots above the text log
    (``timings``: with a tab of the per-stage wall times; ``exposures``: of each
    camera's exposure, for a rig whose exposures change)."""
    trail = rrb.VisibleTimeRanges(
        timeline="frame", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
    )
    trails = {f"world/trajectory/{n}": trail for n in ("truth", *SOLVERS, "kalman")}
    # The follow view's origin is the car: the scene is drawn in the vehicle frame, so
    # the eye (behind and above the car, looking ahead) moves with it.
    follow = rrb.Spatial3DView(
        origin="world/vehicle",
        contents="world/**",
        name="World (follows the car)",
        overrides=trails,
        eye_controls=rrb.EyeControls3D(position=(7.0, -14.0, 8.0), look_target=(0.0, 25.0, 3.0), eye_up=(0.0, 0.0, 1.0)),
    )
    overview = rrb.Spatial3DView(origin="world", name="World (overview)", overrides=trails)
    cameras = [rrb.Spatial2DView(origin=_image_entity(n), name=n) for n in camera_names]

    def series(origin: str, name: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name)

    plots = rrb.Vertical(
        series("metrics/error/total", "Position error |fix - truth| [m]"),
        rrb.Tabs(
            series("metrics/error/x", "Error x [m]"),
            series("metrics/error/y", "Error y [m]"),
            series("metrics/error/z", "Error z [m]"),
        ),
        rrb.Tabs(
            series("metrics/speed", "Speed [m/s]"),
            series("metrics/lamps_used", "Lamps used"),
            series("metrics/fix_rate", "Fix rate"),
            series("metrics/nees", "Kalman NEES (3 dof)"),
            series("metrics/detections", "Detections per camera"),
            series("metrics/ids", "Blob IDs per frame, by state"),
            series("metrics/outliers", "Outliers rejected"),
            series("metrics/repeats", "Repeated messages (frames so far)"),
            *([series("metrics/timing_ms", "Timing [ms]")] if timings else []),
            *([series("metrics/exposure_us", "Exposure per camera [us]")] if exposures else []),
        ),
        rrb.TextLogView(origin="log", name="Log"),
        row_shares=[3, 2, 2, 2],
    )
    left = rrb.Vertical(rrb.Tabs(follow, overview), rrb.Horizontal(*cameras), row_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Horizontal(left, plots, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="frame", state="collapsed"),
    )


class Recorder:
    """Writes one drive to ``path`` (a Rerun ``.rrd``); a context manager.

    path : final recording path ``NAME.rrd``; data go to ``NAME.partial.rrd`` until ``close()``
    scenario : the drive's Scenario ([record] sets image scale, JPEG quality, cadence)
    lamps : the lamp map (drawn once, labelled with the IDs)
    rig : the car's cameras (frusta, 2D views)
    world : lane centres and width for the road drawing (None: no road, ``for_replay``)
    recording_id : Rerun recording id (default: derived from the scenario name and seed,
        so a rerun of a scenario is the same recording)
    live : a ``drive_sim.output.live.Live`` to stream to a viewer as well as to the file, or None

    ``close()`` finishes the file and renames it; ``abort()`` finishes the file and
    keeps the partial name. Leaving a ``with`` block by an exception aborts, and so does
    ``close()`` called while an exception propagates (e.g. from a ``finally`` block).
    """

    def __init__(self, path: str | os.PathLike, scenario: Scenario, lamps: LampMap, rig: Rig, world: World,
                 recording_id: str | None = None, live=None):
        self.path = Path(path)
        # NAME.partial.rrd, not NAME.rrd.partial: the viewer picks its importer by the
        # extension, so a partial recording opens as it is (`rerun NAME.partial.rrd`)
        self.partial_path = self.path.with_name(f"{self.path.stem}.partial{self.path.suffix or '.rrd'}")
        self.scenario = scenario
        settings = scenario.exposure_settings  # each camera's exposure schedule
        self._exposures_change = any(len(v) > 1 for v in settings.values()) or len(set(settings.values())) > 1
        self.rig = rig
        self.lamps = lamps
        self.world = world
        cfg = scenario.record
        self.image_scale = float(cfg.image_scale)
        self.jpeg_quality = int(cfg.jpeg_quality)
        self.every_n_frames = int(cfg.every_n_frames)
        self._last_position: dict[str, np.ndarray] = {}  # trajectory name -> last logged position [m]
        self._attempts: dict[str, int] = {}
        self._fixes: dict[str, int] = {}
        self._known_series: set[str] = set()
        self._traffic_logged = False
        self._frames_logged = 0
        self._closed = False
        self._repeats = Repeats()
        self._last_index, self._last_t_s = -1, 0.0
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="recorder")  # ``log_step``'s thread
        self._pending: deque[Future] = deque()
        self.thread_ms: list[float] = []  # each frame's logging on the recorder's thread [ms] (drive-sim bench)
        if recording_id is None:
            recording_id = str(uuid.uuid5(uuid.NAMESPACE_URL, f"vlc_drive_sim/{scenario.name}/{scenario.seed}"))
        # A frame of the drive takes 0.25-0.7 s; with Rerun's default 0.2 s batching tick
        # every entity got a chunk (and a ~1.5 kB schema) per frame: 67 kB/frame instead
        # of ~10 kB. So the recorder flushes every FLUSH_EVERY_FRAMES frames itself (the
        # same chunks however fast the machine); a hard kill loses at most that many
        # frames of the partial file (Ctrl-C and exceptions flush it, see abort()).
        batching = rr.ChunkBatcherConfig(flush_tick=FLUSH_TICK_S, flush_num_bytes=FLUSH_NUM_BYTES)
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, batcher_config=batching)
        self.rec.set_log_time_enabled(False)  # identical reruns: no wall clock in the file
        self.rec.set_log_tick_enabled(False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if live is None:
            self.rec.save(self.partial_path, default_blueprint=blueprint(rig.names, scenario.record.timings,
                                                                         self._exposures_change))
        else:  # the file and a viewer (drive_sim.output.live), the same blueprint
            live.attach(self.rec, self.partial_path, blueprint(rig.names, scenario.record.timings, self._exposures_change))
        self.rec.send_recording_name(scenario.name)
        self._log_static()

    @classmethod
    def for_replay(cls, path: str | os.PathLike, name: str, lamps: LampMap, rig: Rig,
                   record: RecordConfig = RecordConfig()) -> "Recorder":
        """A recorder of a logged drive's replay (``drive_sim.run.replay``): no road or
        traffic to draw, truth only where the log has it (``log_step`` of a step whose
        ``truth`` is None puts the car where the tracker, or the rig fix, says)."""
        return cls(path, Scenario(name=name, record=record), lamps, rig, None)

    # --- static scene -------------------------------------------------------------
    def _log_static(self) -> None:
        rec = self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/vehicle", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # the follow view's origin
        if self.world is not None:
            self._log_road()
        ids = [str(int(i)) for i in self.lamps.ids]
        half = np.stack([self.lamps.size_m / 2, self.lamps.size_m / 2, np.full(len(self.lamps), 0.05)], axis=1)
        rec.log("world/lamps", rr.Boxes3D(
            centers=self.lamps.positions_m, half_sizes=half, labels=ids, colors=(255, 230, 120),
            fill_mode="solid", show_labels=True,
        ), static=True)
        rec.log("world/vehicle/body", rr.Boxes3D(
            centers=[EGO_BODY_CENTRE_M], half_sizes=[CAR_HALF_SIZE_M], colors=(60, 140, 255), labels=["ego"],
        ), static=True)
        for cam in self.rig:
            T = cam.vehicle_from_camera
            rec.log(_camera_entity(cam.name), rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            sx, sy = self._scale(cam)
            (fx, fy), (cx, cy) = cam.intrinsics.focal_length_px, cam.intrinsics.principal_point_px
            K = np.array([[fx * sx, 0.0, (cx + 0.5) * sx], [0.0, fy * sy, (cy + 0.5) * sy], [0.0, 0.0, 1.0]])
            w, h = self._scaled_size(cam)
            rec.log(_image_entity(cam.name), rr.Pinhole(
                image_from_camera=K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=IMAGE_PLANE_DISTANCE_M, color=colour_of("truth"),
            ), static=True)
        rec.log("metrics/speed/truth", rr.SeriesLines(names="truth", colors=colour_of("truth")), static=True)
        rec.log("metrics/speed/speedometer", rr.SeriesLines(names="speedometer", colors=colour_of("speedometer")), static=True)
        rec.log("metrics/speed/track", rr.SeriesLines(names="kalman", colors=colour_of("track")), static=True)
        rec.log("metrics/nees/kalman", rr.SeriesLines(names="NEES", colors=colour_of("kalman")), static=True)
        rec.log("metrics/nees/expected", rr.SeriesLines(names="3 (consistent)", colors=(150, 150, 150)), static=True)

    def _log_road(self) -> None:
        if not self.scenario.road.legacy:
            return self._log_shaped_road()
        centres = np.sort(np.asarray(self.world.lane_centres_x_m, dtype=float))
        w = float(self.world.lane_width_m)
        x_left, x_right = centres[0] - w / 2, centres[-1] + w / 2
        ys = self.lamps.positions_m[:, 1]
        y0, y1 = float(ys.min()) - ROAD_MARGIN_M, float(ys.max()) + ROAD_MARGIN_M
        self.rec.log("world/road/surface", rr.Boxes3D(
            centers=[((x_left + x_right) / 2, (y0 + y1) / 2, -0.03)],
            half_sizes=[((x_right - x_left) / 2, (y1 - y0) / 2, 0.02)],
            colors=(55, 55, 60), fill_mode="solid",
        ), static=True)
        self.rec.log("world/road/edges", rr.LineStrips3D(
            [[(x, y0, 0.01), (x, y1, 0.01)] for x in (x_left, x_right)], colors=(235, 235, 235), radii=0.08,
        ), static=True)
        dashes = []
        starts = np.arange(y0, y1 - DASH_M, DASH_M + GAP_M)
        for x in (centres[1:] + centres[:-1]) / 2:  # lane separators between neighbouring lanes
            dashes.extend([[(x, s, 0.01), (x, s + DASH_M, 0.01)] for s in starts])
        if dashes:
            self.rec.log("world/road/markings", rr.LineStrips3D(dashes, colors=(235, 235, 235), radii=0.06), static=True)

    def _log_shaped_road(self) -> None:
        """A shaped or two-way road ([road]) along its centre line: the surface as a
        triangle strip, the edges, dashed lane separators and, on a two-way road, the
        centre line; over the ring, the polyline, or the stretch the drive covers."""
        sc = self.scenario
        centre, d = sc.centreline(), sc.drive
        w = float(d.lane_width_m)
        if centre.length_m is not None:
            s0, s1 = 0.0, float(centre.length_m)
        else:  # an unbounded straight: the drive's stretch
            s0, s1 = d.start_y_m - ROAD_MARGIN_M, d.start_y_m + sc.drive_distance_m() + 3 * ROAD_MARGIN_M
        s = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / ROAD_STEP_M)) + 1))
        left, right = (-d.lanes * w, d.lanes * w) if sc.road.two_way else (-d.lanes * w / 2, d.lanes * w / 2)

        def line(offset: float, z: float = 0.01) -> np.ndarray:
            xy = centre.offset(s, np.full(len(s), offset))
            return np.column_stack([xy, np.full(len(s), z)])

        a, b = line(left, -0.01), line(right, -0.01)
        n = len(s)
        vertices = np.vstack([a, b])
        k = np.arange(n - 1)
        triangles = np.vstack([np.column_stack([k, k + 1, n + k]), np.column_stack([k + 1, n + k + 1, n + k])])
        self.rec.log("world/road/surface", rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles,
                                                     vertex_colors=np.tile((55, 55, 60), (2 * n, 1))), static=True)
        self.rec.log("world/road/edges", rr.LineStrips3D([line(left), line(right)], colors=(235, 235, 235), radii=0.08),
                     static=True)
        offsets = np.arange(left + w, right - w / 2, w)
        dash = (np.mod(s - s0, DASH_M + GAP_M) < DASH_M)  # the samples on a dash
        dashes = []
        for off in offsets:
            if sc.road.two_way and abs(off) < 1e-9:
                continue  # the centre line: solid, below
            pts = line(off)
            edges = np.flatnonzero(np.diff(np.r_[0, dash.astype(int), 0]))  # starts and stops of each run
            dashes.extend(pts[i:j] for i, j in zip(edges[::2], edges[1::2]) if j - i >= 2)
        if dashes:
            self.rec.log("world/road/markings", rr.LineStrips3D(dashes, colors=(235, 235, 235), radii=0.06), static=True)
        if sc.road.two_way:
            self.rec.log("world/road/centre_line", rr.LineStrips3D([line(0.0)], colors=(240, 200, 60), radii=0.08),
                         static=True)

    # --- image geometry -------------------------------------------------------------
    def _scaled_size(self, cam) -> tuple[int, int]:
        """(w', h') of the recorded image [px]."""
        w, h = cam.intrinsics.resolution_px
        return max(1, int(round(w * self.image_scale))), max(1, int(round(h * self.image_scale)))

    def _scale(self, cam) -> tuple[float, float]:
        """(s_x, s_y) = recorded / full-resolution size."""
        w, h = cam.intrinsics.resolution_px
        ws, hs = self._scaled_size(cam)
        return ws / w, hs / h

    def to_recorded_px(self, cam_name: str, uv: np.ndarray) -> np.ndarray:
        """Full-resolution pixels (N, 2) (centre of top-left pixel = (0, 0)) -> Rerun
        pixels of the downscaled image (corner of top-left pixel = (0, 0))."""
        sx, sy = self._scale(self.rig[cam_name])
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        return (uv + 0.5) * np.array([sx, sy])

    def _encode(self, cam, image: np.ndarray) -> rr.EncodedImage:
        img = np.asarray(image)
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        if img.ndim == 3 and img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # cv2 encodes BGR
        size = self._scaled_size(cam)
        img = downscale(img, size)
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"JPEG encoding of {cam.name}'s frame failed")
        return rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")

    # --- per frame --------------------------------------------------------------------
    def log_step(self, step: StepResult) -> None:
        """Log one frame of the drive (timelines ``frame`` = step.index, ``sim_time`` =
        step.t_s), on the recorder's own thread: the call hands the step over and returns
        (the images' downscaling and JPEG encoding, ~20 ms a full-resolution frame pair,
        run beside the drive: OpenCV releases the GIL). At most ``PENDING_FRAMES`` wait; a
        failure of the logging comes back on the next call or on ``close``. One worker
        logs the frames in order, so the file is what logging in the drive's thread wrote."""
        if self._closed:
            raise RuntimeError("Recorder is closed")
        while self._pending and (self._pending[0].done() or len(self._pending) >= PENDING_FRAMES):
            self._pending.popleft().result()  # a failure of an earlier frame surfaces here
        self._pending.append(self._worker.submit(self._log_step_now, step))

    def _wait(self) -> None:
        """Every handed-over frame logged (the first failure raised)."""
        while self._pending:
            self._pending.popleft().result()

    def _log_step_now(self, step: StepResult) -> None:
        tic = time.perf_counter()
        self._log_step_at(step)
        self.thread_ms.append((time.perf_counter() - tic) * 1e3)

    def _log_step_at(self, step: StepResult) -> None:
        rec = self.rec
        rec.set_time("frame", sequence=int(step.index))
        rec.set_time("sim_time", duration=float(step.t_s))
        T = self._vehicle_pose(step)
        if T is not None:
            rec.log("world/vehicle", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self._log_traffic(step)
        self._log_car_lights(step)
        if step.gnss is not None:
            g = step.gnss
            rec.log("world/gnss", rr.Ellipsoids3D(centers=[(g.position_m[0], g.position_m[1], 0.05)],
                                                  half_sizes=[(2 * g.position_std_m, 2 * g.position_std_m, 0.05)],
                                                  colors=(250, 200, 40), fill_mode="solid"))
        self._log_trajectories(step)
        if step.index % self.every_n_frames == 0:
            for cam in self.rig:
                self._log_camera(step, cam)
        self._log_metrics(step)
        self._log_messages(self._repeats.frame(step.index, step.messages))
        for key, frames in self._repeats.counts.items():
            self._series(f"metrics/repeats/{key}", frames, key, colour_of(key))
        self._last_index, self._last_t_s = int(step.index), float(step.t_s)
        self._frames_logged += 1
        if self._frames_logged % FLUSH_EVERY_FRAMES == 0:
            rec.flush()

    def log_replay(self, frame, images: dict, out, errors_m: dict, nees: float | None, truth=None) -> None:
        """Log one frame of a replay (``drive_sim.run.replay``): the logged frame
        (``positioning.drivelog.LoggedFrame``) and its images, the receiver's answer
        (``ReceiverOutput``), its scores (``drive_sim.run.scoring.Scores.score``) and the
        log's truth row (``positioning.drivelog.TruthRow``, or None)."""
        state = None
        if truth is not None:
            c, s_ = np.cos(truth.heading_rad), np.sin(truth.heading_rad)
            state = VehicleState(truth.t_s, truth.position_m, truth.heading_rad,
                                 truth.speed_mps * np.array([-s_, c, 0.0]), truth.yaw_rate_rps)
        self.log_step(StepResult(
            index=frame.index, t_s=frame.t_s if truth is None else truth.t_s, truth=state, images=images,
            blobs=out.blobs, detections=out.frame.detections, blob_ids=out.blob_ids, observation=out.frame,
            fixes=out.fixes, track=out.track, nees=nees, speedometer_mps=frame.speed_mps,
            gyro_rps=frame.yaw_rate_rps or 0.0, gnss=frame.gnss, errors_m=errors_m, timing_ms=out.timing_ms))

    @staticmethod
    def _vehicle_pose(step: StepResult) -> np.ndarray | None:
        """world_from_vehicle (4, 4) where the car is drawn: the truth, or without it
        (a replay of a log without truth) the track, else the rig fix; None: nowhere yet."""
        if step.truth is not None:
            return np.asarray(step.truth.world_from_vehicle, dtype=float)
        if step.track is not None and step.track.initialised:
            return geometry.world_from_vehicle(step.track.position_m, step.track.heading_rad)
        fix = step.fixes.get("rig")
        return geometry.transform(fix.rotation, fix.position_m) if isinstance(fix, Fix) else None

    def _log_traffic(self, step: StepResult) -> None:
        pos = np.asarray(step.traffic_m, dtype=float).reshape(-1, 3)
        heading = np.asarray(step.traffic_headings_rad, dtype=float).reshape(-1)
        if len(heading) != len(pos):
            heading = np.zeros(len(pos))
        ok = np.all(np.isfinite(pos), axis=1) & np.isfinite(heading)
        pos, heading = pos[ok], heading[ok]
        if len(pos) == 0 and not self._traffic_logged:
            return
        self._traffic_logged = True
        # positions are vehicle origins (ground under the rear axle, as the ego's): the
        # box centre is EGO_BODY_CENTRE_M in each vehicle's own frame, turned by its heading
        c, s = np.cos(heading), np.sin(heading)
        bx, by, bz = EGO_BODY_CENTRE_M
        centres = pos + np.stack([c * bx - s * by, s * bx + c * by, np.full(len(pos), bz)], axis=1)
        self.rec.log("world/traffic", rr.Boxes3D(
            centers=centres, half_sizes=np.tile(CAR_HALF_SIZE_M, (len(pos), 1)), colors=(200, 200, 200),
            quaternions=[rr.Quaternion(xyzw=[0.0, 0.0, np.sin(h / 2), np.cos(h / 2)]) for h in heading],
        ))

    def _log_car_lights(self, step: StepResult) -> None:
        pos = np.asarray(step.car_lights_m, dtype=float).reshape(-1, 3)
        if len(pos) == 0:
            return
        kinds = np.asarray(step.car_light_kinds).reshape(-1)
        ok = np.all(np.isfinite(pos), axis=1)
        colours = np.where((kinds[ok] == 0)[:, None], np.array(CAR_LIGHT_COLOURS[0]), np.array(CAR_LIGHT_COLOURS[1]))
        self.rec.log("world/car_lights", rr.Points3D(pos[ok], colors=colours.astype(np.uint8), radii=0.1))

    def _estimates(self, step: StepResult) -> dict[str, np.ndarray]:
        """Name -> estimated vehicle position [m]: each solver's fix, and the filtered
        estimates that only have an error (kalman: truth + errors_m, by definition)."""
        out = {name: np.asarray(f.position_m, dtype=float) for name, f in step.fixes.items() if isinstance(f, Fix)}
        if step.truth is None:  # a replay without truth: the track as it is
            if step.track is not None and step.track.initialised:
                out["kalman"] = np.asarray(step.track.position_m, dtype=float)
            return out
        truth = np.asarray(step.truth.position_m, dtype=float)
        for name, err in step.errors_m.items():
            if name not in out:
                out[name] = truth + np.asarray(err, dtype=float)
        return out

    def _log_trajectories(self, step: StepResult) -> None:
        positions = self._estimates(step)
        if step.truth is not None:
            positions = {"truth": np.asarray(step.truth.position_m, dtype=float), **positions}
        for name, p in positions.items():
            entity = f"world/trajectory/{name}"
            colour = colour_of(name)
            prev = self._last_position.get(name, p)
            # One segment per frame (the blueprint shows all past frames: a trail), O(frames)
            self.rec.log(entity, rr.LineStrips3D([[prev, p]], colors=colour, radii=0.05),
                         rr.Points3D([p], colors=colour, radii=0.12))
            self._last_position[name] = p

    def _log_camera(self, step: StepResult, cam) -> None:
        name = cam.name
        entity = _image_entity(name)
        image = step.images.get(name)
        if image is None:
            self.rec.log("log", rr.TextLog(f"{name}: no image this frame", level=rr.TextLogLevel.WARN))
            return
        self.rec.log(entity, self._encode(cam, image))
        sx, sy = self._scale(cam)
        dets = [d for d in step.detections if d.camera == name]
        mins, sizes, centres, blob_labels, blob_colours = [], [], [], [], []
        ids = {b.index: b for b in step.blob_ids if b.camera == name}
        for i, b in enumerate(step.blobs.get(name, [])):
            (r0, r1), (c0, c1) = b.rows, b.cols  # inclusive pixel index ranges
            mins.append((c0 * sx, r0 * sy))
            sizes.append(((c1 - c0 + 1) * sx, (r1 - r0 + 1) * sy))
            u, v = (float(x) for x in b.centroid_px)
            centres.append((u, v))
            bid = ids.get(i)
            if bid is not None:  # the receiver's own ID and how it got it
                shown = bid.lamp_id if bid.lamp_id is not None else bid.decoded_id
                blob_labels.append(f"{shown if shown is not None else '?'} {ID_STATE_SHORT[bid.state]}")
                blob_colours.append(ID_STATE_COLOURS[bid.state])
            else:
                # the blob's lamp: the detection whose pixel lies on the blob (nearest the centroid)
                on_blob = [d for d in dets if c0 - 0.5 <= d.pixel[0] <= c1 + 0.5 and r0 - 0.5 <= d.pixel[1] <= r1 + 0.5]
                on_blob.sort(key=lambda d: (d.pixel[0] - u) ** 2 + (d.pixel[1] - v) ** 2)
                blob_labels.append(str(on_blob[0].lamp_id) if on_blob else f"? ({int(b.pixel_count)} px)")
                blob_colours.append((255, 120, 40))
        self.rec.log(f"{entity}/blobs", rr.Boxes2D(
            mins=np.reshape(mins, (-1, 2)), sizes=np.reshape(sizes, (-1, 2)), labels=blob_labels,
            colors=np.reshape(np.array(blob_colours, dtype=np.uint8), (-1, 3)), show_labels=True,
        ))
        self.rec.log(f"{entity}/detections", rr.Points2D(
            self.to_recorded_px(name, np.reshape(centres, (-1, 2))), colors=(255, 120, 40), radii=1.5,
        ))
        truth = step.truth_pixels.get(name, {})
        uv = np.array([truth[k] for k in sorted(truth)], dtype=float).reshape(-1, 2)
        self.rec.log(f"{entity}/truth", rr.Points2D(
            self.to_recorded_px(name, uv), colors=colour_of("truth"), radii=1.0,
            labels=[str(k) for k in sorted(truth)], show_labels=False,
        ))
        if step.car_light_pixels:  # [traffic] lights: where the camera sees the other cars' lights
            lights = step.car_light_pixels.get(name, {})
            kinds = np.asarray(step.car_light_kinds).reshape(-1)
            keys = sorted(lights)
            uv = np.array([lights[k] for k in keys], dtype=float).reshape(-1, 2)
            colours = np.array([CAR_LIGHT_COLOURS[int(kinds[k]) if k < len(kinds) else 0] for k in keys],
                               dtype=np.uint8).reshape(-1, 3)
            self.rec.log(f"{entity}/car_lights", rr.Points2D(
                self.to_recorded_px(name, uv), colors=colours, radii=2.0,
                labels=[("tail " if k < len(kinds) and kinds[k] == 0 else "head ") + str(k) for k in keys],
                show_labels=False,
            ))

    def _series(self, entity: str, value: float, name: str, colour) -> None:
        if entity not in self._known_series:
            self.rec.log(entity, rr.SeriesLines(names=name, colors=colour), static=True)
            self._known_series.add(entity)
        self.rec.log(entity, rr.Scalars(float(value)))

    def _log_metrics(self, step: StepResult) -> None:
        for name, err in step.errors_m.items():
            e = np.asarray(err, dtype=float).reshape(3)
            values = (*e, float(np.linalg.norm(e)))
            for axis, value in zip(ERROR_AXES, values):
                self._series(f"metrics/error/{axis}/{name}", value, name, colour_of(name))
        for name, result in step.fixes.items():
            ok = isinstance(result, Fix)
            self._attempts[name] = self._attempts.get(name, 0) + 1
            self._fixes[name] = self._fixes.get(name, 0) + int(ok)
            self._series(f"metrics/fix_rate/{name}", self._fixes[name] / self._attempts[name], name, colour_of(name))
            self._series(f"metrics/lamps_used/{name}", len(result.lamps_used) if ok else 0, name, colour_of(name))
            if ok:  # observations the solver rejected as outliers (wrong IDs, a wrong map entry)
                self._series(f"metrics/outliers/{name}", result.n_rejected, name, colour_of(name))
        rec = self.rec
        if step.truth is not None:
            rec.log("metrics/speed/truth", rr.Scalars(step.truth.speed_mps))
        if step.speedometer_mps is not None:  # None: no reading (a [faults] dropout)
            rec.log("metrics/speed/speedometer", rr.Scalars(float(step.speedometer_mps)))
        track = step.track
        if track is not None and track.initialised:
            rec.log("metrics/speed/track", rr.Scalars(float(track.speed_mps)))
        if step.nees is not None and np.isfinite(step.nees):  # computed once, by the drive loop
            rec.log("metrics/nees/kalman", rr.Scalars(float(step.nees)))
            rec.log("metrics/nees/expected", rr.Scalars(3.0))
        for cam in self.rig:
            n = sum(1 for d in step.detections if d.camera == cam.name)
            self._series(f"metrics/detections/{cam.name}", n, cam.name, colour_of(cam.name))
        if step.blob_ids:  # ids = "decode": how many blobs got their ID how
            counts = dict.fromkeys(ID_STATE_COLOURS, 0)
            for b in step.blob_ids:
                counts[b.state] += 1
            for state, n in counts.items():
                self._series(f"metrics/ids/{state.replace('+', '_')}", n, state, ID_STATE_COLOURS[state])
        if self._exposures_change:  # an exposure schedule, or cameras of different exposures
            for name, e in step.exposures_s.items():
                self._series(f"metrics/exposure_us/{name}", 1e6 * float(e), name, colour_of(name))
        if self.scenario.record.timings:  # wall times are the machine's: off unless asked for
            for stage, ms in step.timing_ms.items():
                self._series(f"metrics/timing_ms/{stage}", ms, stage, colour_of(stage))

    def _log_messages(self, messages) -> None:
        for m in messages:
            self.rec.log("log", rr.TextLog(m.text, level=m.level))

    # --- end of the drive -------------------------------------------------------------
    def _finish(self, aborting: bool) -> None:
        """Flush and close the file (its footer), whatever the flush meets. Aborting, a live
        viewer whose stream was cut (the flush raises RuntimeError) neither keeps the file
        from being finished nor replaces the exception that ends the run; nor does a frame
        whose logging failed."""
        try:
            try:
                self._wait()
            except Exception:
                if not aborting:
                    raise
            finally:
                self._pending.clear()
                self._worker.shutdown(wait=True)
            if self._last_index >= 0:  # the closing messages at the last frame's time, as the drive's thread had it
                self.rec.set_time("frame", sequence=self._last_index)
                self.rec.set_time("sim_time", duration=self._last_t_s)
            self._log_messages(self._repeats.finish(self._last_index))
            self.rec.flush()
        except RuntimeError:
            if not aborting:
                raise
        finally:
            self.rec.disconnect()  # closes the file (writes the footer)
            self._closed = True

    def close(self) -> None:
        """Finish the file and rename ``NAME.partial.rrd`` to ``NAME.rrd`` (idempotent). Called
        while an exception propagates (a ``finally`` block), it aborts instead."""
        if self._closed:
            return
        if sys.exc_info()[0] is not None:
            self.abort()
            return
        self._finish(aborting=False)
        os.replace(self.partial_path, self.path)

    def abort(self) -> None:
        """Finish the file but keep the partial name: the run did not complete."""
        if not self._closed:
            self._finish(aborting=True)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --- reading a recording back ----------------------------------------------------------

def read_scalars(path: str | os.PathLike, entity: str, timeline: str = "frame") -> tuple[np.ndarray, np.ndarray]:
    """A scalar series of a recording, sorted by ``timeline``.

    Returns (times, values): times (N,) — int frame numbers for ``frame``, seconds
    (float) for ``sim_time``; values (N,) float (or (N, k) if each row holds k scalars).
    The data come in several chunks; they are concatenated and sorted here.
    """
    from rerun.chunk import RrdReader

    entity = "/" + entity.strip("/")
    chunks = RrdReader(str(path)).stream().filter(
        content=entity, is_static=False, components="Scalars:scalars"
    ).to_chunks()
    times, values = [], []
    for chunk in chunks:
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if timeline not in names or "Scalars:scalars" not in names:
            continue
        t = batch.column(timeline)
        if timeline == "frame":
            times.append(np.asarray(t.to_numpy(zero_copy_only=False), dtype=np.int64))
        else:
            times.append(np.asarray(t.cast("int64").to_numpy(zero_copy_only=False), dtype=float) * 1e-9)
        values.extend(np.asarray(v, dtype=float) for v in batch.column("Scalars:scalars").to_pylist())
    if not times:
        return np.zeros(0), np.zeros(0)
    t = np.concatenate(times)
    v = np.array(values)
    if v.ndim == 2 and v.shape[1] == 1:
        v = v[:, 0]
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def entity_paths(path: str | os.PathLike) -> set[str]:
    """Every entity path with data in the recording (not the blueprint), without the
    leading slash, e.g. ``world/vehicle/cam1/image``."""
    from rerun.chunk import RrdReader

    return {chunk.entity_path.lstrip("/") for chunk in RrdReader(str(path)).stream().to_chunks()}
