"""``drive-sim bench``: each stage timed on its own, at full resolution.

Geometry: the scenario's (default ``scenarios/paper_table1.toml``, Table 1), forced to
a 3600x2400 sensor, a straight drive at 100 km/h and the fast renderer. Frames are
taken one frame interval apart so the lamps move through the image.

Stages (``--stages``, comma list or "all"):
- render     fast renderer, ms per camera frame (both cameras), the physical camera
             (area coverage, lens blur, sensor noise; goal <= 15 ms median) and the
             paper's (pixel-centre coverage, the paper's noise) for its cost
- reference  the literal Algorithm 1 against the fast renderer at 900x600 (same FOV):
             speed-up (goal >= 1000x) and pixel agreement; plus one 3600x2400 frame
- detect     ``positioning.detect.detect_leds`` (Algorithm 2) and ``detect_leds_fast`` (the
             drive loop's path) on full-resolution rendered frames
- solve      registered solvers (``positioning.solvers.solve``: rig, poselib, paper_dlt)
             on projected-point frames, clean and with 20 % wrong IDs
A row whose solver cannot run here (PoseLib not installed) is skipped with a note.
- identify   lamp IDs with ``ids = "decode"`` (``positioning.vlc.identify``: stripe
             decoding, blob tracking, map association) on the default drive
             (``scenarios/default.toml``, 3600x2400, straight 100 km/h): ms per camera
             frame, on the frames after the first fix (goal <= 3 ms), and before it
- long       (by name only) long drives in fresh processes: peak memory of a one-minute
             and a ``LONG_MINUTES`` drive without recording, and the .rrd size of
             recorded drives of ``LONG_RECORD_MINUTES`` (MB per minute of drive, verified
             by ``rerun rrd verify``). The default street at 10 Hz on a 900x600 sensor
             (the same field of view): memory flatness is about what a drive keeps per
             frame, not about the frame size.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np

from drive_sim import scenario as scenario_mod

STAGES = ("render", "reference", "detect", "identify", "solve")  # "all"
IDENTIFY_SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "default.toml"
IDENTIFY_GOAL_MS = 3.0  # decoding + tracking + association per full-resolution camera frame [ms]
EXTRA_STAGES = ("long",)  # asked for by name only (minutes of work)
LONG_MINUTES = 60.0  # the long drive of the "long" stage [min of drive]
LONG_RECORD_MINUTES = (1.0, 10.0)  # recorded drives whose .rrd sizes show the growth [min]
DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "paper_table1.toml"


def _stats_ms(times_s: list[float]) -> dict:
    ms = np.array(times_s) * 1e3
    return {"n": int(len(ms)), "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "min_ms": float(ms.min()), "max_ms": float(ms.max())}


def bench_scenario(path: str | None) -> scenario_mod.Scenario:
    """The bench's scenario: the file's (or Table 1's) geometry at 3600x2400, 100 km/h straight."""
    if path is not None:
        sc = scenario_mod.load(path)
    elif DEFAULT_SCENARIO.exists():
        sc = scenario_mod.load(DEFAULT_SCENARIO)
    else:
        sc = scenario_mod.Scenario.paper()
    return sc.replace(camera__resolution_px=(3600, 2400), drive__source="straight", drive__speed_kmh=100.0,
                      render__renderer="fast")


def _frame_times(sc, n: int) -> np.ndarray:
    return 0.1 + np.arange(n) * sc.drive.frame_interval_s


# The two cameras the render stage times: the physical default and the paper's Algorithm 1.
CAMERAS = {
    "area+sensor": dict(effects__coverage="area", effects__psf_sigma_px=0.3, effects__noise="sensor"),
    "centre+paper": dict(effects__coverage="centre", effects__psf_sigma_px=0.0, effects__noise="paper"),
}


def bench_render(sc, repeats: int) -> tuple[dict, dict]:
    """Fast renderer at full resolution, per camera frame, with the physical camera
    (``render``: area coverage, lens blur, sensor noise, the default) and the paper's
    (``render_centre``); the renderer is built once, as in a drive. Returns (figures
    by key, the physical camera's last frames)."""
    from drive_sim import render
    from drive_sim.world import build_world

    traj = build_world(sc).trajectory
    lamps = sc.lamp_map()
    out, frames = {}, {}
    for key, (label, changes) in zip(("render", "render_centre"), CAMERAS.items()):
        renderer = render.RigRenderer(sc.replace(**changes), lamps)
        tic = time.perf_counter()
        renderer.render(traj, 0.0, 0)  # warm-up: the first frame builds the noise tables
        warm = time.perf_counter() - tic
        times, per_cam = [], {r.camera.name: [] for r in renderer.cameras}
        for k, t in enumerate(_frame_times(sc, repeats)):
            imgs = {}
            for r in renderer.cameras:
                tic = time.perf_counter()
                imgs[r.camera.name] = r.render(traj, float(t), k + 1)
                dt = time.perf_counter() - tic
                times.append(dt)
                per_cam[r.camera.name].append(dt)
            if key == "render":
                frames = imgs  # keep only the last frames (for detect), as the drive loop does
        out[key] = {"camera": label, "resolution_px": list(renderer.rig.cameras[0].intrinsics.resolution_px),
                    "exposure_s": sc.camera.exposure_s, "lamps": len(lamps), "warmup_ms": warm * 1e3, **_stats_ms(times),
                    "per_camera_median_ms": {n: float(np.median(v) * 1e3) for n, v in per_cam.items()},
                    "goal_median_ms": 15.0}
    out["render"]["cost_vs_centre"] = out["render"]["median_ms"] / out["render_centre"]["median_ms"]
    return out, frames


def bench_reference(sc, repeats: int) -> dict:
    """Fast vs literal Algorithm 1 at 900x600 (Table 1 field of view)."""
    from drive_sim import render
    from drive_sim.reference import render_camera_reference
    from drive_sim.world import build_world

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


def bench_detect(sc, frames: dict, repeats: int) -> dict:
    """Both detection paths on the same full-resolution frames: Algorithm 2 as written
    (``detect_leds``) and the fast path the drive loop runs (``detect_leds_fast``), with
    the largest difference of their recommended centroids [px]."""
    try:
        from positioning.detect import detect_leds, detect_leds_fast
    except ImportError as exc:
        return {"skipped": f"positioning.detect not importable yet: {exc}"}
    if not frames:
        from drive_sim import render
        from drive_sim.world import build_world

        frames = render.render_rig(sc, build_world(sc).trajectory, 0.1)
    out = {}
    results = {}
    for label, fn in (("algorithm2", detect_leds), ("fast", detect_leds_fast)):
        times, n_blobs = [], []
        for _ in range(repeats):
            for name, img in frames.items():
                tic = time.perf_counter()
                res = fn(img)
                times.append(time.perf_counter() - tic)
                n_blobs.append(len(res.blobs))
                results[label, name] = res
        out[label] = {**_stats_ms(times), "blobs_per_frame": float(np.mean(n_blobs))}
    diffs = []
    for name in frames:
        a = sorted(b.pixel for b in results["algorithm2", name].blobs)
        f = sorted(b.pixel for b in results["fast", name].blobs)
        if len(a) != len(f):
            out["fast"]["blob_count_differs"] = True
            continue
        diffs += [float(np.hypot(p[0] - q[0], p[1] - q[1])) for p, q in zip(a, f)]
    out["max_centroid_diff_px"] = max(diffs, default=float("nan"))
    return out


def bench_identify(repeats: int) -> dict:
    """``Receiver.identify`` on the drive loop's own frames of the default drive (decoded
    IDs), ms per camera frame (the rig frame's time over its cameras), after and before
    the first fix; the rendering and detection around it are not timed."""
    from drive_sim import loop

    sc = scenario_mod.load(IDENTIFY_SCENARIO).replace(
        camera__resolution_px=(3600, 2400), drive__source="straight", drive__speed_kmh=100.0,
        drive__frames=max(6, repeats), drive__duration_s=None, drive__lane_changes=())
    d = loop.Drive(sc)
    n_cams = len(d.rig)
    after, before = [], []
    for k in range(sc.drive.n_frames):
        fixed_before = d.receiver.tracker is not None and d.receiver.tracker.initialised
        st = d.step(k)
        ms = st.timing_ms.get("identify")
        if ms is not None:
            (after if fixed_before else before).append(ms / 1e3 / n_cams)
    out = {"goal_median_ms": IDENTIFY_GOAL_MS}
    out["after_first_fix"] = _stats_ms(after) if after else {"skipped": "no fix in these frames"}
    out["before_first_fix"] = _stats_ms(before) if before else {"skipped": "fixed from the first frame"}
    return out


# solve-stage rows: (row name, registry name, option changes, frame set)
SOLVE_ROWS = (
    ("rig", "rig", {}, "clean"),
    ("rig, 20% wrong IDs", "rig", {}, "wrong_ids"),
    ("rig, no RANSAC", "rig", {"ransac": False}, "clean"),
    ("poselib", "poselib", {}, "clean"),
    ("poselib, 20% wrong IDs", "poselib", {}, "wrong_ids"),
    ("paper_dlt", "paper_dlt", {}, "clean"),
)


def bench_solve(sc, repeats: int) -> dict:
    """Solvers through the registry on projected-point frames (0.3 px noise, exact
    speedometer), clean and with 20 % wrong IDs: ms per solve, failures, p95 error."""
    from drive_sim.synthetic import observe
    from drive_sim.world import build_world
    from positioning import solvers

    traj = build_world(sc).trajectory
    lamps, rig = sc.lamp_map(), sc.rig_model()
    rng = np.random.default_rng(sc.seed)
    times_s = [float(t) + sc.camera.exposure_s / 2 for t in _frame_times(sc, repeats)]
    sets = {"clean": [observe(rig, lamps, traj, t, rng) for t in times_s],
            "wrong_ids": [observe(rig, lamps, traj, t, rng, wrong_id_fraction=0.2) for t in times_s]}
    out = {}
    for row, name, changes, which in SOLVE_ROWS:
        missing = solvers.spec(name).unavailable_reason()
        if missing:
            out[row] = {"skipped": missing}
            continue
        options = solvers.options_for(name, **changes)
        times, errors, failures = [], [], 0
        for frame, truth in sets[which]:
            tic = time.perf_counter()
            fix = solvers.solve(name, frame, rig, lamps, options)
            times.append(time.perf_counter() - tic)
            if fix.ok:
                errors.append(float(np.linalg.norm(fix.position_m - truth.position_m)))
            else:
                failures += 1
        out[row] = {**_stats_ms(times), "failures": failures,
                    "p95_error_m": float(np.percentile(errors, 95)) if errors else None,
                    "detections_per_frame": float(np.mean([len(f.detections) for f, _ in sets[which]]))}
    return out


def run_bench(scenario_path: str | None, repeats: int = 20, stages=STAGES) -> dict:
    """All requested stages; returns the figures as a JSON-ready dict."""
    sc = bench_scenario(scenario_path)
    results: dict = {"scenario": sc.name, "source": sc.source, "repeats": repeats}
    frames: dict = {}
    if "render" in stages:
        figures, frames = bench_render(sc, repeats)
        results.update(figures)
    if "reference" in stages:
        results["reference"] = bench_reference(sc, repeats)
    if "detect" in stages:
        results["detect"] = bench_detect(sc, frames, max(1, repeats // 4))
    if "identify" in stages:
        results["identify"] = bench_identify(repeats)
    if "solve" in stages:
        results["solve"] = bench_solve(sc, repeats)
    if "long" in stages:
        results["long"] = bench_long()
    return results


_LONG_DRIVE = """
import json, resource, sys, time
from drive_sim import loop, scenario
minutes, out, record = float(sys.argv[1]), sys.argv[2], sys.argv[3] == "1"
sc = scenario.load(sys.argv[4]).replace(camera__resolution_px=(900, 600), drive__duration_s=60.0 * minutes,
                                        drive__lane_changes=())
tic = time.perf_counter()
m = loop.run_scenario(sc, out_rrd=out if record else None, record=record, progress=False)
print(json.dumps({"frames": m["frames"], "seconds": time.perf_counter() - tic,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "rig_p95_m": m["solvers"]["rig"]["error_m"]["p95"]}))
"""


def _long_drive(minutes: float, out_rrd: Path | None) -> dict:
    import os
    import subprocess
    import sys

    default = Path(__file__).resolve().parent.parent / "scenarios" / "default.toml"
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
