"""The drive loop: at every camera frame render both rolling-shutter frames, hand them
to the receiver (``positioning.receiver.Receiver.step``: detect, demodulate, identify,
solve, track), score its answer against truth, record.

A run is a pure function of (scenario, seed): same scenario file, same numbers.
Time convention: frame k starts at ``t_frame = k * interval``; the receiver's time of
the frame is ``t_s = t_frame + E_max/2`` (``Scenario.frame_time_s``: the middle of row
0's exposure in every camera, E_max the longest exposure of the rig's schedules, a
shorter exposure triggered later by half the difference; with one exposure
``t_frame + exposure/2``), so a blob centroid at row v was seen at ``t_s + v * row_time``;
fixes and truth are compared at ``t_s``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import cv2
import numpy as np

from drive_sim.run import checks
from drive_sim.output import plots
from drive_sim.run import ids as ids_mod
from drive_sim.camera import render
from drive_sim.world import vlc
from drive_sim.world.car_lights import CarLights
from drive_sim.output.outputs import check_export_dir, check_outputs, keep_partial_metrics
from drive_sim.run.messages import Message
from drive_sim.output.progress import progress as progress_reporter
from drive_sim.run.faults import Faults
from drive_sim.run.render_ahead import RenderAhead
from drive_sim.world.scenario import Built, Scenario, load
from drive_sim.run.scoring import STAGES, ErrorStats, Scores
from drive_sim.run.sensors import Sensors
from drive_sim.run.step import StepResult
from drive_sim.world.road import build_world, frame_times
from positioning.obsfile import write_json_atomic, write_obs
from positioning.receiver import Receiver
from positioning.records import Fix



class _IdScore:
    """How the blobs got their lamp IDs, scored against truth (``metrics()["ids"]``):

    mode : "decode" or "truth"
    time_to_first_fix_s : from the first frame to the first rig fix [s] (None: none)
    decoded_lamps : lamps decoded right at least once (by a track or both cameras)
    decode_wrong : tracks whose decoded ID was not the lamp they showed
    used_wrong_fraction : of the detections handed to the solvers, those whose ID was
        not the lamp the blob showed (or that showed no lamp)
    associated : detections labelled (or confirmed) by map association
    rejected : decoded IDs that contradicted a confident association (not used)
    fix_rate_after_first_fix : rig fixes / frames from the first fix on
    ambiguous : decodes of a code several lamps share that nothing told apart (not used)
    coarse_prior : "gnss" with a [gnss] fix, else None
    clutter_blobs : blobs the receiver reported and did not identify as a lamp (its
        ``BlobId``s without a lamp ID; with ids = "truth" its blobs less its detections),
        per delivered frame: mean, max, total, and (from truth) how many of them lay on
        another car's light (``car_lights``: the light's projected centre on the blob's box)
    car_light_blobs : the receiver's blobs on another car's light ([traffic] lights):
        total, and those it handed to the solvers with a lamp ID (``given_id``)
    """

    def __init__(self, mode: str):
        self.mode = mode
        self.first_fix_t: float | None = None
        self.frames_after = self.fixes_after = 0
        self.decoded: set[int] = set()
        self.wrong_tracks: set[tuple[str, int]] = set()
        self.used = self.used_wrong = self.associated = self.rejected = 0
        self.frames = self.clutter = self.clutter_max = self.clutter_cars = 0
        self.car_blobs = self.car_blobs_given_id = 0

    def add(self, step: StepResult, fixed: bool) -> None:
        if fixed and self.first_fix_t is None:
            self.first_fix_t = step.t_s
        if self.first_fix_t is not None:
            self.frames_after += 1
            self.fixes_after += int(fixed)
        for b in step.blob_ids:
            truth = step.blob_truth.get(b.camera, [])[b.index] if b.index < len(step.blob_truth.get(b.camera, [])) else None
            if b.decoded_id is not None:
                if b.decoded_id == truth:
                    self.decoded.add(int(truth))
                else:
                    self.wrong_tracks.add((b.camera, b.track))
            if b.lamp_id is not None:
                self.used += 1
                self.used_wrong += int(b.lamp_id != truth)
            self.associated += int(b.state in ("associated", "decoded+associated"))
            self.rejected += int(b.state == "rejected")
        self._add_clutter(step)

    def _add_clutter(self, step: StepResult) -> None:
        """The frame's blobs that were no lamp to the receiver, and those on car lights."""
        clutter = 0
        lights = step.car_light_pixels
        on_cars = {cam: [bool(x) for x in ids_mod.blob_lamps(blobs, lights[cam])]
                   for cam, blobs in step.blobs.items() if lights.get(cam)}
        if self.mode == "decode":
            for b in step.blob_ids:
                on_car = b.index < len(on_cars.get(b.camera, ())) and on_cars[b.camera][b.index]
                self.car_blobs += int(on_car)
                if b.lamp_id is None:
                    clutter += 1
                    self.clutter_cars += int(on_car)
                else:
                    self.car_blobs_given_id += int(on_car)
        else:
            for cam, blobs in step.blobs.items():
                clutter += max(len(blobs) - sum(d.camera == cam for d in step.detections), 0)
                if cam not in on_cars:
                    continue
                on_lamp = ids_mod.blob_lamps(blobs, step.truth_pixels.get(cam, {}))
                for on_car, lamps in zip(on_cars[cam], on_lamp):
                    if on_car:
                        self.car_blobs += 1
                        # the oracle labels a blob only when a lamp's centre lies on it
                        self.clutter_cars += int(not lamps)
        self.frames += 1
        self.clutter += clutter
        self.clutter_max = max(self.clutter_max, clutter)

    def metrics(self, acc: Scores, t0_s: float, identifier, gnss: bool) -> dict:
        """``identifier``: the receiver's (``positioning.vlc.identify.Identifier``, None
        without decoding); ``gnss``: the car has a [gnss] fix."""
        decode = self.mode == "decode"
        return {
            "mode": self.mode,
            "time_to_first_fix_s": None if self.first_fix_t is None else float(self.first_fix_t - t0_s),
            "fix_rate_after_first_fix": (self.fixes_after / self.frames_after) if self.frames_after else 0.0,
            "decoded_lamps": len(self.decoded) if decode else None,
            "decode_wrong": len(self.wrong_tracks) if decode else None,
            "used_wrong_fraction": (self.used_wrong / self.used if self.used else 0.0) if decode else 0.0,
            "associated": self.associated if decode else None,
            "rejected": self.rejected if decode else None,
            "ambiguous": None if identifier is None else identifier.counts["ambiguous"],
            "coarse_prior": "gnss" if gnss else None,
            "clutter_blobs": {"mean": (self.clutter / self.frames) if self.frames else 0.0, "max": self.clutter_max,
                              "total": self.clutter, "car_lights": self.clutter_cars},
            "car_light_blobs": {"total": self.car_blobs, "given_id": self.car_blobs_given_id if decode else None},
        }


def build_receiver(built: Built, rig=None, lamps=None, identifier=None) -> Receiver:
    """The receiver a drive runs, built from its scenario's configuration alone
    (``built``: ``Scenario.build()``): what a car knows of itself -- its rig (``rig``: a
    miscalibrated one, say), its lamp map (``lamps``: the true one unless given),
    ``[positioning]`` listening for what the lamps broadcast, the tracker's tuning, the
    sensors' spec bounds and noise levels (never the drawn biases). ``identifier``: the
    labelled oracle (``ids = "truth"``), else the receiver decodes by itself."""
    setup = built.receiver
    return Receiver(built.rig if rig is None else rig, built.lamps if lamps is None else lamps,
                    setup.positioning, setup.tracking, setup.sensors, identifier)


class Drive:
    """One drive of a scenario, stepped frame by frame (``run`` drives it all): render,
    the receiver's frame pipeline (``positioning.receiver.Receiver.step``), score.

    receiver_rig : the rig the receiver believes it has (default: the true one with
        [faults] mount_error_deg and focal_error_fraction applied); the renderer keeps the true one
    """

    def __init__(self, scenario: Scenario, receiver_rig=None):
        self.scenario = scenario
        self.built = scenario.build()  # the rig, the lamp map, the receiver's configuration: once
        self.world = build_world(scenario)
        self.rig, self.lamps = self.built.rig, self.built.lamps
        # the other vehicles' lights ([traffic] lights; None without): drawn like the lamps, never in the map
        self.car_lights = CarLights.for_world(scenario, self.world.traffic)
        self.renderer = render.RigRenderer(scenario, self.lamps, self.rig, self.car_lights)  # each camera's exposure model, once per drive
        self.sensors = Sensors(scenario)
        self.times = frame_times(scenario)
        self.faults = Faults(scenario, self.lamps)
        self.decode = scenario.positioning.ids == "decode"
        # ids = "truth": the one labelled door for truth (drive_sim.run.ids), shown each frame's truth pixels
        self.oracle = None if self.decode else ids_mod.TruthIds()
        lamps = self.faults.receiver_lamps(self.lamps)  # the receiver's map: [faults] survey_std_m, map_errors applied
        if receiver_rig is None:  # the true rig, or with [faults] mount_error_deg, focal_error_fraction
            receiver_rig = self.faults.receiver_rig(self.rig)
        self.receiver = build_receiver(self.built, receiver_rig, lamps, self.oracle)
        self.receiver.identifier = self.faults.wrap_ids(self.receiver.identifier)  # [faults] wrong_id_fraction
        # what the lamps broadcast ([vlc]); a dead lamp ([faults]) stays dark whatever it would send
        self.waveforms = {**(vlc.waveforms(scenario.vlc, self.lamps, scenario.seed, scenario.drive.frame_rate_hz) or {}),
                          **(self.faults.waveforms() or {})} or None
        self.ids = _IdScore(scenario.positioning.ids)
        self.acc = Scores(len(self.times))
        self._pending: list[Message] = []  # messages of dropped frames, logged with the next frame

    def render_frame(self, k: int) -> tuple[dict, dict, float] | None:
        """Frame ``k`` as the cameras see it: (camera -> uint8 image before any fault,
        camera -> the lamps' true rolling-shutter pixels {id: (u, v)}, render time [ms]);
        None for a frame the cameras never deliver. A function of ``k`` alone (the noise
        is seeded by the frame number), so ``run_scenario`` renders the next frame on the
        other core while the receiver works on this one."""
        if self.faults.dropped(k):
            return None
        sc, traj, t_frame = self.scenario, self.world.trajectory, float(self.times[k])
        tic = time.perf_counter()
        images = self.renderer.render(traj, t_frame, frame_index=k, waveforms=self.waveforms)
        render_ms = (time.perf_counter() - tic) * 1e3
        truth_pixels = {cam.name: {int(t.lamp_id): (float(t.centre_px[0]), float(t.centre_px[1]))
                                   for t in render.visible_truth(sc, cam, traj, t_frame, lamps=self.lamps)}
                        for cam in self.rig}
        return images, truth_pixels, render_ms

    def step(self, k: int, rendered: tuple | None = None) -> StepResult:
        """Frame ``k`` of the drive: the sensors, the cameras' frames (``rendered``: this
        frame's ``render_frame``, if done already), the receiver's answer and its score."""
        sc = self.scenario
        traj = self.world.trajectory
        t_frame = float(self.times[k])
        t_s = sc.frame_time_s(t_frame)
        truth = traj.state(t_s)
        step = StepResult(index=k, t_s=t_s, truth=truth)
        faults = self.faults
        blind = faults.blind_cameras(t_s)
        step.speedometer_mps, step.gyro_rps = self.sensors.read(truth.speed_mps, truth.yaw_rate_rps)
        step.speedometer_mps = faults.speedometer(t_s, step.speedometer_mps)
        events = faults.events(k, t_s, blind)
        if faults.dropped(k):  # the cameras never deliver this frame: the receiver sees nothing
            faults.counts["dropped_frames"] += 1
            step.dropped = True
            self._pending += events
            return step
        step.messages += self._pending + events
        self._pending = []

        # --- render (and the lamps' true pixels: to score the receiver, and the oracle's labels)
        step.images, step.truth_pixels, step.timing_ms["render"] = rendered or self.render_frame(k)
        if self.car_lights is not None:  # truth: where each camera sees the car lights (to score and record)
            for cam in self.rig:
                ids, uv, _ = self.car_lights.visible(cam, traj, t_s)
                step.car_light_pixels[cam.name] = {int(i): (float(p[0]), float(p[1])) for i, p in zip(ids, uv)}
            step.car_lights_m, step.car_light_kinds = self.car_lights.centres_at([t_s])[0], self.car_lights.kind
        for name in blind:  # a blind camera delivers a black frame
            step.images[name] = np.zeros_like(step.images[name])
            faults.counts["blind_frames"][name] += 1

        # --- the receiver: detect, demodulate, identify, solve, track (positioning.receiver)
        t_stamp = faults.receiver_time(t_s)  # the frame time the receiver is given (one stamp per frame)
        if self.decode:
            step.gnss = self.sensors.gnss(truth.position_m, truth.heading_rad)
        else:
            self.oracle.see(step.truth_pixels)
        tic = time.perf_counter()
        step.exposures_s = sc.exposures_s(k)  # what each camera reports with its frame
        out = self.receiver.step(t_stamp, step.images, step.speedometer_mps, step.gyro_rps, step.gnss, step.exposures_s)
        step.timing_ms["receiver"] = (time.perf_counter() - tic) * 1e3
        if self.oracle is not None:
            step.messages += self.oracle.messages
            self.oracle.messages = []
        step.blobs, step.blob_ids, step.detections = out.blobs, out.blob_ids, out.frame.detections
        if self.decode:  # truth only to score the receiver's IDs
            step.blob_truth = {cam: ids_mod.truth_labels(bl, step.truth_pixels[cam]) for cam, bl in step.blobs.items()}
        step.observation = out.frame
        step.fixes, step.track = out.fixes, out.track
        step.timing_ms.update(out.timing_ms)

        # --- score ------------------------------------------------------------------
        # the receiver's notes (a sensor it did not use) repeat while the condition lasts
        step.messages += [Message.warn(f"frame {k}: {note}", key=f"receiver/{note.split(':')[0]}") for note in out.notes]
        self.acc.faulty[k] = bool(blind) or faults.speedometer_faulty(t_s)  # a transient fault is active
        self.ids.add(step, isinstance(out.fixes.get("rig"), Fix))
        # the tracker estimates the car at its stamp (a time on the car's clock); a fix, of
        # the instant its rows were read, is scored at that instant
        at_stamp = truth if t_stamp == t_s else traj.state(t_stamp)
        step.errors_m, step.nees = self.acc.score(k, out, truth.position_m, at_stamp.position_m)
        for name, result in out.fixes.items():
            if not isinstance(result, Fix):
                step.messages.append(Message.warn(f"frame {k}: {result}", key=f"{name}/{result.kind}"))
        if step.track is not None and step.track.initialised and not step.track.fix_accepted \
                and out.tracked_fix is not None:
            step.messages.append(Message.warn(f"frame {k}: kalman: {step.track.reason}", key="kalman/rejected"))
        if len(self.world.traffic.t_s):
            kk = min(k, len(self.world.traffic.t_s) - 1)
            step.traffic_m = self.world.traffic.positions_m[kk]
            step.traffic_headings_rad = self.world.traffic.headings_rad[kk]
        return step

    def log_writer(self, folder: Path):
        """A ``positioning.drivelog.LogWriter`` of this drive: the receiver's rig, map (each
        lamp's broadcast code listed) and configuration."""
        from positioning.drivelog import LogWriter

        lamps, scheme = self.receiver.lamps, self.receiver.scheme
        if scheme.decodes and lamps.codes is None:
            lamps = dataclasses.replace(lamps, codes=lamps.broadcast_codes(scheme.id_bits))
        return LogWriter(folder, self.receiver.rig, lamps, self.built.receiver)

    def export_step(self, writer, step: StepResult) -> None:
        """Log a delivered frame as the car would (the stamp it was given, its sensors'
        readings) and its truth."""
        from positioning.drivelog import TruthRow

        t_stamp = step.observation.t_s
        writer.frame(step.index, t_stamp, step.images, step.speedometer_mps, step.gyro_rps, step.gnss, step.exposures_s)
        at_stamp = step.truth if t_stamp == step.t_s else self.world.trajectory.state(t_stamp)
        writer.truth(step.index, TruthRow(step.t_s, step.truth.position_m, step.truth.heading_rad, step.truth.speed_mps,
                                          step.truth.yaw_rate_rps, at_stamp.position_m))

    def metrics(self) -> dict:
        acc = self.acc
        out = {"scenario": self.scenario.name, "seed": self.scenario.seed,
               **acc.summary(self.scenario.positioning.solvers, self.receiver.tracker is not None).to_json(),
               "speedometer_bias_fraction": self.sensors.speed_bias_fraction}
        out["ids"] = self.ids.metrics(self.acc, self.scenario.frame_time_s(float(self.times[0])),
                                      self.receiver.identifier if self.decode else None, self.scenario.gnss.enabled)
        if self.scenario.faults.any:
            out["faults"] = self._fault_metrics(list(out["solvers"]))
        return out

    def _fault_metrics(self, names: list[str]) -> dict:
        """What the faults did: their counts, the outliers each solver rejected, and the
        error on the frames with a transient fault (blind camera, speedometer) against
        the others."""
        acc = self.acc
        during = {name: dataclasses.asdict(ErrorStats.of(acc.errors_of(name, acc.faulty))) for name in names}
        outside = {name: dataclasses.asdict(ErrorStats.of(acc.errors_of(name, ~acc.faulty))) for name in names}
        return {**self.faults.counts, "faulty_frames": int(acc.faulty.sum()), "outliers_rejected": dict(acc.rejected),
                "error_m_during_faults": during, "error_m_outside_faults": outside}


def run_scenario(
    scenario: Scenario,
    out_rrd: str | Path | None = None,
    metrics_path: str | Path | None = None,
    frames: int | None = None,
    record: bool = True,
    progress: bool = True,
    obs_path: str | Path | None = None,
    live=None,
    export_dir: str | Path | None = None,
) -> dict:
    """Drive ``scenario`` end to end; return the metrics dict (and write the files).

    out_rrd : recording path (default recordings/NAME.rrd); ignored with record=False
    metrics_path : where to write the metrics JSON (atomically), or None
    frames : stop after this many frames (default: the whole drive)
    obs_path : where to write what the receiver was given, as OBS.json (labelled
        detections, speedometer, gyro, heading prior per frame; rig and lamp map), so
        that ``drive-sim solve`` can position it again offline
    live : a ``drive_sim.output.live.Live``: also stream the recording to a viewer (needs record=True)
    export_dir : where to write what the car would have logged (``positioning.drivelog``:
        its frames as PNG, frames.csv, sensors.csv, rig.yaml, lamps.csv, receiver.toml) and
        the drive's truth (truth.csv), for ``drive-sim replay``; written into
        ``DIR.partial`` and renamed to ``DIR`` when the drive completes

    With a recording, ``NAME.png`` beside ``NAME.rrd`` shows the errors, fix rates and
    lamps used over the drive (``drive_sim.output.plots``). The scenario's [[check]] metric
    paths and every output path are validated before the first frame (``InputError``).
    Interrupted (a KeyboardInterrupt: Ctrl-C or another signal, ``drive_sim.run.interrupt``):
    the recording so far is finished as ``NAME.partial.rrd``, the metrics of the frames
    done are written with ``"partial": true`` and ``"frames_done"``, an export keeps the
    frames done in ``DIR.partial``; each is noted on the exception, which propagates.
    """
    out_rrd = (Path(out_rrd) if out_rrd else Path("recordings") / f"{scenario.name}.rrd") if record else None
    png = out_rrd.with_suffix(".png") if record else None
    # fail now, not after the drive
    check_outputs([("recording", out_rrd), ("plot", png), ("metrics", metrics_path), ("observations", obs_path)])
    if export_dir is not None:
        export_dir = check_export_dir(export_dir)
    drive = Drive(scenario)
    checks.validate_paths(scenario.check, drive.metrics(), scenario.source)
    n = len(drive.times) if frames is None else min(int(frames), len(drive.times))
    recorder = export = None
    observations = []
    series = plots.DriveSeries(n) if record else None  # the PNG's numbers
    done = 0  # frames the loop has gone through
    # the drive runs its own threads and process (the next frame's render, the recorder's
    # encoding); OpenCV's pool on top of them oversubscribed the 2-core machine: 46 against
    # 63 ms of CPU a recorded default step, 30 against 24 steps/s (one thread: on small
    # boxes the receiver's OpenCV calls gain nothing from more). Set before the render
    # process is forked, which inherits it (OpenCV's pool does not survive a fork)
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    ahead = bar = None
    try:
        # the next frame renders on the other core while the receiver works on this one:
        # in a forked process (drive_sim.run.render_ahead), before the threads below start
        ahead = RenderAhead(drive, process=None if n > 1 else False)
        bar = progress_reporter(n, scenario.name, enabled=progress)
        if record:
            from drive_sim.output.record import Recorder

            recorder = Recorder(str(out_rrd), scenario, drive.lamps, drive.rig, drive.world, live=live)
        if export_dir is not None:
            export = drive.log_writer(export_dir.with_name(export_dir.name + ".partial"))
        # the drive's draws stay in frame order here
        if n:
            ahead.request(0)
        for k in range(n):
            tic = time.perf_counter()
            rendered = ahead.result()
            if k + 1 < n:
                ahead.request(k + 1)
            step = drive.step(k, rendered)
            if obs_path is not None and not step.dropped:  # kept only when asked for: long drives stay flat
                # the speedometer as read (the frame holds the reading the receiver used)
                observations.append(dataclasses.replace(step.observation, speed_mps=step.speedometer_mps))
            if series is not None and not step.dropped:
                series.add(step)
            if export is not None and not step.dropped:
                drive.export_step(export, step)
            if recorder is not None and not step.dropped:
                t_rec = time.perf_counter()
                recorder.log_step(step)
                step.timing_ms["record"] = (time.perf_counter() - t_rec) * 1e3
            step.timing_ms["step"] = (time.perf_counter() - tic) * 1e3
            for s in STAGES:
                if s in step.timing_ms:
                    drive.acc.timing[s][k] = step.timing_ms[s]
            bar.update(1)
            rig_err = step.errors_m.get("rig")
            if rig_err is not None:
                bar.set_postfix_str(f"rig {np.linalg.norm(rig_err) * 100:.1f} cm")
            done = k + 1
    except KeyboardInterrupt as exc:  # Ctrl-C or another signal (drive_sim.run.interrupt): keep what is done
        if recorder is not None:  # finished below, under its partial name
            exc.add_note(f"the recording so far: {recorder.partial_path}")
        if export is not None:
            export.close()
            exc.add_note(f"the log so far: {export.folder}")
        keep_partial_metrics(exc, metrics_path, drive.metrics(), done)
        raise
    finally:
        if ahead is not None:
            ahead.close()
        cv2.setNumThreads(cv_threads)
        if bar is not None:
            bar.close()
        if recorder is not None:
            recorder.close()
    metrics = drive.metrics()
    if export is not None:
        export.close()
        export.folder.rename(export_dir)
        metrics["export"] = str(export_dir)
    if record:
        metrics["recording"] = str(out_rrd)
        metrics["plot"] = str(plots.write_png(png, series, f"{scenario.name}: {metrics['frames']} frames"))
    if metrics_path is not None:
        write_json_atomic(metrics_path, metrics)
    if obs_path is not None:
        write_obs(obs_path, drive.receiver.rig, drive.receiver.lamps, observations, drive.built.receiver)
    return metrics
