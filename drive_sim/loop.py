"""The drive loop: at every camera frame render both rolling-shutter frames, detect
the lamps, label them (``ids``), solve with every configured solver, track, record.

A run is a pure function of (scenario, seed): same scenario file, same numbers.
Time convention: frame k starts (row 0 starts exposing) at ``t_frame = k * interval``;
the receiver's time of the frame is ``t_s = t_frame + exposure/2`` (the middle of row
0's exposure, so a blob centroid at row v was seen at ``t_s + v * row_time``); fixes
and truth are compared at ``t_s``.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drive_sim import ids as ids_mod
from drive_sim import render
from drive_sim.errors import InputError
from drive_sim.scenario import Scenario, load
from drive_sim.sensors import Sensors
from drive_sim.step import StepResult
from drive_sim.world import build_world, frame_times
from positioning.detect import detect_leds_fast
from positioning.obsfile import write_json_atomic, write_obs
from positioning.receiver import Receiver
from positioning.records import Fix
from positioning.tracking import nees

STAGES = ("render", "detect", "solve", "track", "record", "step")  # "detect" includes the lamp-ID labelling


@dataclass
class _Accumulator:
    """Per-solver error and fix bookkeeping for the metrics."""

    errors: dict[str, list[np.ndarray]] = field(default_factory=dict)
    attempts: dict[str, int] = field(default_factory=dict)
    failures: dict[str, dict[str, int]] = field(default_factory=dict)
    nees: list[float] = field(default_factory=list)
    nis: list[float] = field(default_factory=list)  # every fix's NIS, gated ones too (3 dof)
    timing: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})

    def add(self, name: str, error: np.ndarray | None, failure_kind: str | None = None) -> None:
        self.attempts[name] = self.attempts.get(name, 0) + 1
        self.errors.setdefault(name, [])
        if error is not None:
            self.errors[name].append(np.asarray(error, dtype=float))
        elif failure_kind is not None:
            kinds = self.failures.setdefault(name, {})
            kinds[failure_kind] = kinds.get(failure_kind, 0) + 1


def error_stats(errors: list[np.ndarray]) -> dict:
    """mean / p95 / max of the 3D error and mean |x|, |y|, |z| [m] (None when no fix:
    the metrics file is strict JSON)."""
    if not errors:
        return dict.fromkeys(("mean", "p95", "max", "mean_abs_x", "mean_abs_y", "mean_abs_z"))
    e = np.asarray(errors)
    n = np.linalg.norm(e, axis=1)
    return {
        "mean": float(n.mean()),
        "p95": float(np.percentile(n, 95)),
        "max": float(n.max()),
        "mean_abs_x": float(np.abs(e[:, 0]).mean()),
        "mean_abs_y": float(np.abs(e[:, 1]).mean()),
        "mean_abs_z": float(np.abs(e[:, 2]).mean()),
    }


class Drive:
    """One drive of a scenario, stepped frame by frame (``run`` drives it all)."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.world = build_world(scenario)
        self.rig = scenario.rig_model()
        self.lamps = scenario.lamp_map()
        self.sensors = Sensors(scenario)
        self.times = frame_times(scenario)
        # the receiver gets only what a car knows of itself: its own config, the tracker's
        # tuning, and the sensors' spec bounds and noise levels (never the drawn biases)
        self.receiver = Receiver(self.rig, self.lamps, scenario.positioning, scenario.tracking, scenario.sensor_specs())
        self.acc = _Accumulator()

    def step(self, k: int) -> StepResult:
        sc = self.scenario
        traj = self.world.trajectory
        t_frame = float(self.times[k])
        t_s = t_frame + sc.camera.exposure_s / 2.0
        truth = traj.state(t_s)
        step = StepResult(index=k, t_s=t_s, truth=truth)

        # --- render -------------------------------------------------------------
        tic = time.perf_counter()
        step.images = render.render_rig(sc, traj, t_frame, frame_index=k, lamps=self.lamps)
        step.timing_ms["render"] = (time.perf_counter() - tic) * 1e3

        # --- detect + lamp IDs (the truth stand-in, drive_sim.ids) ----------------
        tic = time.perf_counter()
        detections = []
        for cam in self.rig:
            result = detect_leds_fast(step.images[cam.name], min_pixels=sc.positioning.min_blob_pixels)
            step.blobs[cam.name] = list(result.blobs)
            truth_list = render.visible_truth(sc, cam, traj, t_frame, lamps=self.lamps)
            step.truth_pixels[cam.name] = {int(t.lamp_id): (float(t.centre_px[0]), float(t.centre_px[1])) for t in truth_list}
            labelled, notes = ids_mod.truth_ids(cam.name, result.blobs, step.truth_pixels[cam.name])
            detections.extend(labelled)
            step.messages.extend(notes)
        step.detections = tuple(detections)
        step.timing_ms["detect"] = (time.perf_counter() - tic) * 1e3

        # --- the receiver: solvers and tracker (positioning.receiver) ---------------
        step.speedometer_mps, step.gyro_rps = self.sensors.read(truth.speed_mps, truth.yaw_rate_rps)
        out = self.receiver.process(t_s, step.detections, step.speedometer_mps, step.gyro_rps)
        step.observation = out.frame
        step.fixes, step.track = out.fixes, out.track
        step.timing_ms.update(out.timing_ms)
        for name, result in out.fixes.items():
            if isinstance(result, Fix):
                step.errors_m[name] = np.asarray(result.position_m) - truth.position_m
                self.acc.add(name, step.errors_m[name])
            else:
                step.messages.append(f"frame {k}: {result}")
                self.acc.add(name, None, result.kind)
        if step.track is not None:
            if step.track.initialised:
                step.errors_m["kalman"] = np.asarray(step.track.position_m) - truth.position_m
                self.acc.add("kalman", step.errors_m["kalman"])
                step.nees = float(nees(step.track, truth.position_m))
                self.acc.nees.append(step.nees)
                if step.track.nis is not None:
                    self.acc.nis.append(float(step.track.nis))
                if not step.track.fix_accepted and out.tracked_fix is not None:
                    step.messages.append(f"frame {k}: kalman: {step.track.reason}")
            else:
                self.acc.add("kalman", None, "not_initialised")
        if len(self.world.traffic.t_s):
            kk = min(k, len(self.world.traffic.t_s) - 1)
            step.traffic_m = self.world.traffic.positions_m[kk]
            step.traffic_headings_rad = self.world.traffic.headings_rad[kk]
        return step

    def metrics(self) -> dict:
        acc = self.acc
        tracking = self.receiver.tracker is not None
        names = list(self.scenario.positioning.solvers) + (["kalman"] if tracking else [])
        solvers = {}
        for name in names:
            n = acc.attempts.get(name, 0)
            solvers[name] = {
                "fix_rate": (len(acc.errors.get(name, [])) / n) if n else 0.0,
                "fixes": len(acc.errors.get(name, [])),
                "error_m": error_stats(acc.errors.get(name, [])),
                "failures": acc.failures.get(name, {}),
            }
        out = {
            "scenario": self.scenario.name,
            "seed": self.scenario.seed,
            "frames": int(max(acc.attempts.values(), default=0)),
            "solvers": solvers,
            "timing_ms": {s: (float(np.median(v)) if v else None) for s, v in acc.timing.items()},  # None: not run
            "speedometer_bias_fraction": self.sensors.speed_bias_fraction,
        }
        if tracking:
            out["tracking"] = {
                "error_m": solvers["kalman"]["error_m"],
                "nees_mean": float(np.mean(acc.nees)) if acc.nees else None,
                "nees_dof": 3,
                "nis_mean": float(np.mean(acc.nis)) if acc.nis else None,  # fix position innovations
                "nis_dof": 3,
            }
        return out


def run_scenario(
    scenario: Scenario,
    out_rrd: str | Path | None = None,
    metrics_path: str | Path | None = None,
    frames: int | None = None,
    record: bool = True,
    progress: bool = True,
    obs_path: str | Path | None = None,
) -> dict:
    """Drive ``scenario`` end to end; return the metrics dict (and write the files).

    out_rrd : recording path (default recordings/NAME.rrd); ignored with record=False
    metrics_path : where to write the metrics JSON (atomically), or None
    frames : stop after this many frames (default: the whole drive)
    obs_path : where to write what the receiver was given, as OBS.json (labelled
        detections, speedometer, gyro, heading prior per frame; rig and lamp map), so
        that ``drive-sim solve`` can position it again offline
    """
    out_rrd = (Path(out_rrd) if out_rrd else Path("recordings") / f"{scenario.name}.rrd") if record else None
    check_outputs(p for p in (out_rrd, metrics_path, obs_path) if p is not None)  # fail now, not after the drive
    drive = Drive(scenario)
    n = len(drive.times) if frames is None else min(int(frames), len(drive.times))
    recorder = None
    if record:
        from drive_sim.record import Recorder

        recorder = Recorder(str(out_rrd), scenario, drive.lamps, drive.rig, drive.world)
    from tqdm import tqdm

    observations = []
    bar = tqdm(total=n, desc=scenario.name, unit="frame", disable=not progress, file=sys.stderr, leave=False)
    try:
        for k in range(n):
            tic = time.perf_counter()
            step = drive.step(k)
            observations.append(step.observation)
            if recorder is not None:
                t_rec = time.perf_counter()
                recorder.log_step(step)
                step.timing_ms["record"] = (time.perf_counter() - t_rec) * 1e3
            step.timing_ms["step"] = (time.perf_counter() - tic) * 1e3
            for s in STAGES:
                if s in step.timing_ms:
                    drive.acc.timing[s].append(step.timing_ms[s])
            bar.update(1)
            rig_err = step.errors_m.get("rig")
            if rig_err is not None:
                bar.set_postfix_str(f"rig {np.linalg.norm(rig_err) * 100:.1f} cm")
    finally:
        bar.close()
        if recorder is not None:
            recorder.close()
    metrics = drive.metrics()
    if record:
        metrics["recording"] = str(out_rrd)
    if metrics_path is not None:
        write_json_atomic(metrics_path, metrics)
    if obs_path is not None:
        write_obs(obs_path, drive.rig, drive.lamps, observations)
    return metrics


def check_outputs(paths) -> None:
    """Every output path must be a file path in a folder we can write (created if
    missing); raise InputError (one line) otherwise."""
    for path in map(Path, paths):
        if path.is_dir():
            raise InputError(f"{path}: is a directory, need a file path")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{path}: cannot create its folder: {exc.strerror}") from None
        if not os.access(path.parent, os.W_OK):
            raise InputError(f"{path}: folder is not writable")
