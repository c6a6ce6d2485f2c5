"""``drive-sim bench``: what each stage costs, on any scenario's own drive, full resolution.

One run, after a warm-up, on the scenario's drive as it is (highway-env traffic and
lane changes included), medians; the stages one at a time on one core (OpenCV's own
threads set to 1; ``render`` draws its background noise on a second thread meanwhile,
as the renderer always does: ``CameraRenderer.render``), the steps as a drive runs them
(both cores, the render in its own process):

- ``stages_ms``: per camera frame ``render`` (the scenario's physical camera),
  ``render_paper`` (the same geometry with the paper's camera: pixel-centre coverage,
  its 0-10 % noise), ``detect`` (the receiver's whole-frame detector,
  ``positioning.detect.detect``), ``detect_tracked`` (its tracked mode on the same
  frame: only around the lamps the tracker predicts, ``detect_tracked``),
  ``demodulate``; per rig frame ``identify``, ``solve_rig``, ``solve_poselib``,
  ``solve_paper_dlt`` (each on the frame the receiver's solvers saw, with its options),
  ``track``, ``record`` (``Recorder.log_step`` in the drive's thread; the logging itself
  runs on the recorder's thread: ``record_thread_ms``);
- ``receiver_ms``: ``Receiver.step`` per rig frame (everything the receiver runs);
- ``step_hz``, ``step_hz_recording``: whole drive steps per second, without and with
  the recording (``run_scenario``: 1 / its median step), and ``drive_s``,
  ``drive_s_recording``: those runs' wall times, set-up included;
- ``peak_rss_mb``: the peak memory of the process and its render process (``peak_rss_mb``); ``machine``: cores, load average before
  and after, library versions (timings are the machine's: read them with its load).

``--quick``: fewer frames (a smoke run; figures are rougher). Extra sections by name
(``--stages``): ``reference`` (the literal Algorithm 1 against the fast renderer) and
``long`` (peak memory and .rrd growth of long drives, minutes of work). ``scaling``
(``drive-sim bench --scaling``): the receiver's and the step's cost against the sensor's
resolution and the lamps in view. What the figures were on this machine:
docs/performance.md.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from drive_sim.world import scenario as scenario_mod
from drive_sim.world.catalog import SCENARIOS_DIR

DEFAULT_SCENARIO = SCENARIOS_DIR / "default.toml"
STAGE_KEYS = ("render", "render_paper", "detect", "detect_tracked", "demodulate", "identify", "solve_rig",
              "solve_poselib", "solve_paper_dlt", "track", "record")
PER_CAMERA = ("render", "render_paper", "detect", "detect_tracked", "demodulate")  # the rest: per rig frame
EXTRA_STAGES = ("reference", "long")  # asked for by name (--stages)
FRAMES = {False: (5, 40), True: (3, 6)}  # (warm-up, timed) frames: full, --quick
LONG_MINUTES = 60.0  # the long drive of the "long" stage [min of drive]
LONG_RECORD_MINUTES = (1.0, 10.0)  # recorded drives whose .rrd sizes show the growth [min]
# --scaling: sensors of 1, 2, 4, 8.6 and 24 MP on Table 1's 36 x 24 mm, and lamp spacings [m]
SCALING_RESOLUTIONS_PX = ((1224, 816), (1732, 1155), (2450, 1633), (3600, 2400), (6000, 4000))
SCALING_SPACINGS_M = (10.0, 25.0, 50.0)


def peak_rss_mb() -> float:
    """Peak resident memory [MB] of this process plus its largest child that ended (the
    drive's render process, ``drive_sim.run.render_ahead``): an upper bound of the drive's
    peak, the pages the fork shares counted twice."""
    return sum(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024.0


def _median_ms(values) -> float | None:
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else None


def machine() -> dict:
    """What the figures were measured on."""
    import cv2
    import rerun
    import scipy

    return {"cores": os.cpu_count(), "load_average": list(os.getloadavg()), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__, "rerun": rerun.__version__, "opencv_threads": cv2.getNumThreads()}


def bench_scenario(path: str | None) -> scenario_mod.Scenario:
    """The bench's scenario: the file's (default ``scenarios/default.toml``) as it is."""
    return scenario_mod.load(path or DEFAULT_SCENARIO)


def _family_options(config, name: str):
    """The receiver's options of solver ``name`` (its family's record, the solver's own
    compensation), for a solver the scenario may not run."""
    from positioning import solvers

    spec = solvers.spec(name)
    return dataclasses.replace(getattr(config, spec.family), compensation=spec.compensated and config.compensation)


def bench_drive(sc, warmup: int, n: int) -> dict:
    """The stages, ``receiver_ms`` and the detector's modes on the scenario's drive, one
    stage at a time on one core (OpenCV's own threads set to 1 meanwhile)."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return _bench_drive(sc, warmup, n)
    finally:
        cv2.setNumThreads(threads)


def _bench_drive(sc, warmup: int, n: int) -> dict:
    import cv2

    from drive_sim.run import loop
    from drive_sim.camera import render
    from drive_sim.output.record import Recorder
    from positioning import solvers
    from positioning.detect import detect, detect_tracked
    from positioning.vlc.stripes import demodulate_blobs

    d = loop.Drive(sc)
    rx = d.receiver
    n_cams = len(d.rig)
    paper = render.RigRenderer(sc.replace(effects__coverage="centre", effects__psf_sigma_px=0.0, effects__noise="paper"),
                               d.lamps)
    times = {k: [] for k in (*STAGE_KEYS, "receiver")}
    options = {name: _family_options(rx.config, name) for name in ("rig", "paper_dlt", "poselib")}
    available = {name: solvers.spec(name).unavailable_reason() is None for name in options}
    last_full: dict = {}
    tracked_found = whole_found = 0
    with tempfile.TemporaryDirectory() as tmp:
        recorder = Recorder(Path(tmp) / "bench.rrd", sc, d.lamps, d.rig, d.world)
        try:
            for k in range(min(warmup + n, len(d.times))):
                timed = k >= warmup
                t_s = sc.frame_time_s(float(d.times[k]))
                pred = rx.tracker.predict_state(t_s) if rx.tracker is not None else None
                pred = pred if pred is not None and pred.initialised else None
                st = d.step(k)
                if st.dropped:
                    continue
                tic = time.perf_counter()
                recorder.log_step(st)
                record_ms = (time.perf_counter() - tic) * 1e3
                recorder._wait()  # its thread done before the next stage is timed: one stage at a time
                tic = time.perf_counter()
                paper.render(d.world.trajectory, float(d.times[k]), frame_index=k, waveforms=d.waveforms)
                paper_ms = (time.perf_counter() - tic) * 1e3
                if not timed:
                    continue
                times["record"].append(record_ms)
                times["render_paper"].append(paper_ms / n_cams)
                times["render"].append(st.timing_ms["render"] / n_cams)
                times["receiver"].append(st.timing_ms["receiver"])
                for key in ("identify", "track"):
                    times[key].append(st.timing_ms.get(key))
                for cam in d.rig:
                    image = st.images[cam.name]
                    tic = time.perf_counter()
                    full = detect(image, rx.config.detect, cam.intrinsics.gamma)
                    times["detect"].append((time.perf_counter() - tic) * 1e3)
                    tic = time.perf_counter()
                    demodulate_blobs(image, full.blobs, cam.intrinsics.gamma)
                    times["demodulate"].append((time.perf_counter() - tic) * 1e3)
                    if pred is not None and cam.name in last_full:
                        regions = rx._predicted_regions(cam, pred)
                        tic = time.perf_counter()
                        tracked = detect_tracked(image, regions, last_full[cam.name], rx.config.detect, cam.intrinsics.gamma)
                        if tracked is not None:
                            times["detect_tracked"].append((time.perf_counter() - tic) * 1e3)
                            tracked_found += len(tracked.blobs)
                            whole_found += len(full.blobs)
                    last_full[cam.name] = full
                for name, opts in options.items():
                    if available[name] and st.observation is not None:
                        tic = time.perf_counter()
                        solvers.solve(name, st.observation, rx.rig, rx.lamps, opts)
                        times[f"solve_{name}"].append((time.perf_counter() - tic) * 1e3)
        finally:
            recorder.close()
    return {"stages_ms": {k: _median_ms(times[k]) for k in STAGE_KEYS},
            "record_thread_ms": _median_ms(recorder.thread_ms[warmup:]),
            "receiver_ms": _median_ms(times["receiver"]),
            "frames_timed": len(times["receiver"]),
            "detect_tracked_found_fraction": (tracked_found / whole_found) if whole_found else None}


def bench_steps(sc, frames: int) -> dict:
    """Whole drive steps per second (``run_scenario``), without and with the recording:
    1 / the median of its steps' wall times (a step: waiting for the frame the other core
    rendered, the receiver, the scoring, the recording's share in the drive's thread),
    and ``drive_s``, each run's whole wall time with the set-up (the world, highway-env,
    the renderers, the recorder). The rate was frames / that whole time until
    2026-12-22, which on --quick's 6 frames was mostly the set-up: 6.6 Hz for ~30."""
    from drive_sim.run import loop

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key, record in (("step_hz", False), ("step_hz_recording", True)):
            tic = time.perf_counter()
            m = loop.run_scenario(sc, out_rrd=Path(tmp) / "steps.rrd" if record else None, frames=frames,
                                  record=record, progress=False)
            out[key.replace("step_hz", "drive_s")] = time.perf_counter() - tic
            out[key] = 1e3 / m["timing_ms"]["step"]
    return out


def run_bench(scenario_path: str | None = None, quick: bool = False, stages=()) -> dict:
    """Every stage of the scenario's drive (module docstring) and the extra ``stages``;
    returns the figures as a JSON-ready dict."""
    sc = bench_scenario(scenario_path)
    warmup, n = FRAMES[quick]
    results: dict = {"scenario": sc.name, "source": sc.source, "quick": quick,
                     "units": {"stages_ms": f"median ms per camera frame ({', '.join(PER_CAMERA)}), "
                                            "per rig frame (the others)", "receiver_ms": "median ms per rig frame"}}
    load_before = list(os.getloadavg())
    results.update(bench_drive(sc, warmup, n))
    results.update(bench_steps(sc, warmup + n))
    if "reference" in stages:
        results["reference"] = bench_reference(sc.replace(camera__resolution_px=(3600, 2400)), 3 if quick else 10)
    if "long" in stages:
        results["long"] = bench_long()
    results["peak_rss_mb"] = peak_rss_mb()
    results["machine"] = {**machine(), "load_average_before": load_before}
    return results


def run_scaling(scenario_path: str | None = None, quick: bool = False) -> dict:
    """The scaling tables: ``receiver_ms``, the stages and ``step_hz`` of the scenario's
    drive at each of ``SCALING_RESOLUTIONS_PX`` (the same 36 x 24 mm sensor, so the same
    field of view) and each of ``SCALING_SPACINGS_M`` (more or fewer lamps in view)."""
    sc = bench_scenario(scenario_path)
    warmup, n = FRAMES[True] if quick else (3, 15)
    rows = {"resolution": [], "spacing": []}
    for res in SCALING_RESOLUTIONS_PX:
        s = sc.replace(camera__resolution_px=res)
        r = bench_drive(s, warmup, n)
        rows["resolution"].append({"resolution_px": list(res), "megapixels": res[0] * res[1] / 1e6, **r,
                                   **bench_steps(s, warmup + n)})
    for spacing in SCALING_SPACINGS_M:
        length = sc.lights.spacing_m * sc.lights.count_per_row
        s = sc.replace(lights__spacing_m=spacing, lights__count_per_row=int(np.ceil(length / spacing)))
        r = bench_drive(s, warmup, n)
        rows["spacing"].append({"spacing_m": spacing, **r, **bench_steps(s, warmup + n)})
    return {"scenario": sc.name, "rows": rows, "machine": machine()}


def _frame_times(sc, n: int) -> np.ndarray:
    return 0.1 + np.arange(n) * sc.drive.frame_interval_s


def bench_reference(sc, repeats: int) -> dict:
    """Fast vs literal Algorithm 1 at 900x600 (Table 1 field of view)."""
    from drive_sim.camera import render
    from drive_sim.camera.reference import render_camera_reference
    from drive_sim.world.road import build_world

    small = sc.replace(camera__resolution_px=(900, 600))
    traj = build_world(small).trajectory
    lamps, rig = small.lamp_map(), small.rig_model()
    n = max(1, min(repeats, 3))  # the reference takes about a second a frame
    for cam in rig:
        render.render_camera(small, cam, traj, 0.0, lamps)  # warm-up
    fast_t, ref_t, within1, identical, max_diff = [], [], [], [], 0
    for k, t in enumerate(_frame_times(small, n)):
        for cam in rig:
            ft = []
            for _ in range(5):  # the fast one is quick: best-of-5 median for a stable ratio
                tic = time.perf_counter()
                fast = render.render_camera(small, cam, traj, float(t), lamps, frame_index=k)
                ft.append(time.perf_counter() - tic)
            fast_t.append(statistics.median(ft))
            tic = time.perf_counter()
            ref = render_camera_reference(small, cam, traj, float(t), lamps, frame_index=k)
            ref_t.append(time.perf_counter() - tic)
            d = np.abs(fast.astype(int) - ref.astype(int))
            within1.append(float((d <= 1).mean()))
            identical.append(float((d == 0).mean()))
            max_diff = max(max_diff, int(d.max()))
    f, r = float(np.median(fast_t)), float(np.median(ref_t))
    out = {"resolution_px": [900, 600], "frames": len(ref_t), "fast_median_ms": f * 1e3,
           "reference_median_ms": r * 1e3, "speedup": r / f, "goal_speedup": 1000.0,
           "speedup_of_best_times": min(ref_t) / min(fast_t),
           "min_fraction_within_1_grey": min(within1), "min_fraction_identical": min(identical),
           "max_abs_grey_diff": max_diff}
    # one full-resolution frame too (the reference takes several seconds there)
    traj = build_world(sc).trajectory
    cam, lamps = sc.rig_model().cameras[0], sc.lamp_map()
    ft = []
    for _ in range(5):
        tic = time.perf_counter()
        fast = render.render_camera(sc, cam, traj, 0.1, lamps, frame_index=1)
        ft.append(time.perf_counter() - tic)
    tic = time.perf_counter()
    ref = render_camera_reference(sc, cam, traj, 0.1, lamps, frame_index=1)
    rt = time.perf_counter() - tic
    d = np.abs(fast.astype(int) - ref.astype(int))
    out["full_resolution"] = {"resolution_px": list(cam.intrinsics.resolution_px), "frames": 1,
                              "fast_ms": statistics.median(ft) * 1e3, "reference_ms": rt * 1e3,
                              "speedup": rt / statistics.median(ft), "fraction_identical": float((d == 0).mean()),
                              "max_abs_grey_diff": int(d.max())}
    return out


_LONG_DRIVE = """
import json, sys, time
from drive_sim.run import loop
from drive_sim.studies.bench import peak_rss_mb
from drive_sim.world import scenario
minutes, out, record = float(sys.argv[1]), sys.argv[2], sys.argv[3] == "1"
sc = scenario.load(sys.argv[4]).replace(camera__resolution_px=(900, 600), drive__duration_s=60.0 * minutes,
                                        drive__lane_changes=())
tic = time.perf_counter()
m = loop.run_scenario(sc, out_rrd=out if record else None, record=record, progress=False)
print(json.dumps({"frames": m["frames"], "seconds": time.perf_counter() - tic,
                  "peak_rss_mb": peak_rss_mb(),
                  "rig_p95_m": m["solvers"]["rig"]["error_m"]["p95"]}))
"""


def _long_drive(minutes: float, out_rrd: Path | None) -> dict:
    import os
    import subprocess
    import sys

    default = DEFAULT_SCENARIO
    proc = subprocess.run([sys.executable, "-c", _LONG_DRIVE, str(minutes), str(out_rrd or ""), "1" if out_rrd else "0",
                           str(default)], capture_output=True, text=True, check=True,
                          env={**os.environ, "RERUN_ANALYTICS": "0"})
    return json.loads(proc.stdout.strip().splitlines()[-1])


def bench_long(minutes: float = LONG_MINUTES, record_minutes=LONG_RECORD_MINUTES) -> dict:
    """Peak RSS of a one-minute and a long drive (no recording) and the .rrd growth of
    recorded drives, each in a fresh process (see the module docstring)."""
    import shutil
    import subprocess
    import tempfile

    out = {"no_record": {}, "record": {}}
    for m in sorted({1.0, float(minutes)}):
        out["no_record"][f"{m:g} min"] = _long_drive(m, None)
    rss = [r["peak_rss_mb"] for r in out["no_record"].values()]
    out["peak_rss_ratio_long_over_1min"] = rss[-1] / rss[0]
    rerun = shutil.which("rerun") or str(Path(sys_prefix_bin()) / "rerun")
    with tempfile.TemporaryDirectory() as tmp:
        for m in record_minutes:
            path = Path(tmp) / f"d{m:g}.rrd"
            r = _long_drive(m, path)
            r["rrd_mb"] = path.stat().st_size / 1e6
            r["rrd_mb_per_min"] = r["rrd_mb"] / m
            r["verified"] = subprocess.run([rerun, "rrd", "verify", str(path)], capture_output=True).returncode == 0
            out["record"][f"{m:g} min"] = r
    return out


def sys_prefix_bin() -> str:
    import sys

    return str(Path(sys.executable).parent)
