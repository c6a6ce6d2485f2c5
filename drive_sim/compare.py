"""``drive-sim compare``: the rig solver against PoseLib on the same observations.

Projected lamp centres (``drive_sim.synthetic.observe``) on Table 1 geometry with the
default rig, 100 km/h, 0.3 px centroid noise and a speedometer reading 10 % high, in
three cases: clean IDs, 20 % wrong IDs, and a yaw rate of 0.2 rad/s (a lane change);
and a fourth with an exact speedometer (what a tracker's bias-corrected speed gives).

PoseLib (``estimate_generalized_absolute_pose``: gp3p in LO-RANSAC + refinement) has no
rolling-shutter model, so it is given the lamps shifted by Lemma 1: X - v * dt with
dt = v_row * row_time and v the speedometer along the frame's heading prior; its
cameras are the rig's (PINHOLE [fx, fy, cx, cy], camera_ext = cam_from_rig), so its
answer rig_from_world is the vehicle pose directly (rig frame = vehicle frame). The
rig solver gets the same frame (speedometer, gyro) and solves heading itself.

Frame k starts a fresh drive at (0, k * 2.78 m, 0), heading 0 (so the turn case has
the same lamp geometry at every frame, only the motion during readout differs).
"""

from __future__ import annotations

import time

import numpy as np

from drive_sim.scenario import Scenario
from drive_sim.synthetic import observe
from drive_sim.trajectory import ConstantTurn
from positioning import geometry
from positioning.rig import solve_rig

SPEED_MPS = 100 / 3.6
FRAME_SPACING_M = SPEED_MPS * 0.1  # 10 Hz along the road
CASES = {  # name: (wrong_id_fraction, yaw_rate_rps, speedometer scale or None = the run's)
    "clean": (0.0, 0.0, None),
    "wrong_ids_20pct": (0.2, 0.0, None),
    "yaw_rate_0.2": (0.0, 0.2, None),
    "exact_speed": (0.0, 0.0, 1.0),  # what a bias-corrected (tracker) speed gives both
}
POSELIB_RANSAC = {"max_reproj_error": 4.0}  # [px]; the rig solver's inlier threshold is 3 px, its hypothesis threshold 9 px


def _poselib_inputs(rig):
    import poselib

    cameras, exts = [], []
    for cam in rig:
        intr = cam.intrinsics
        cameras.append({"model": "PINHOLE", "width": intr.width, "height": intr.height,
                        "params": [*intr.focal_length_px, *intr.principal_point_px]})
        T = cam.camera_from_vehicle  # cam_from_rig: the rig frame is the vehicle frame
        ext = poselib.CameraPose()
        ext.R, ext.t = T[:3, :3], T[:3, 3]
        exts.append(ext)
    return cameras, exts


def solve_poselib(frame, rig, lamps, cameras, exts):
    """PoseLib generalized absolute pose with Lemma 1-shifted lamps.

    Returns (position_m (3,), world_from_vehicle rotation (3, 3)) or None.
    """
    import poselib

    heading = frame.heading_rad or 0.0
    v = frame.speed_mps * geometry.forward(heading)
    pts2, pts3 = [], []
    for cam in rig:
        dets = [d for d in frame.detections if d.camera == cam.name and lamps.has(d.lamp_id)]
        uv = np.array([d.pixel for d in dets], dtype=float).reshape(-1, 2)
        X = lamps.position_of([d.lamp_id for d in dets]) if dets else np.zeros((0, 3))
        dt = uv[:, 1] * cam.intrinsics.row_time_s
        pts2.append(uv)
        pts3.append(X - v * dt[:, None])  # Lemma 1: camera displaced by v dt == lamp at X - v dt
    pose, info = poselib.estimate_generalized_absolute_pose(pts2, pts3, exts, cameras, POSELIB_RANSAC, {})
    if not info.get("num_inliers", 0):
        return None
    rig_from_world = geometry.transform(np.asarray(pose.R), np.asarray(pose.t))
    world_from_vehicle = geometry.invert(rig_from_world)
    return world_from_vehicle[:3, 3], world_from_vehicle[:3, :3]


def _stats(errors: list[float], times_s: list[float], failures: int) -> dict:
    e = np.asarray(errors, dtype=float)
    if len(e) == 0:
        return {"p50_m": None, "p95_m": None, "max_m": None, "ms_per_solve": None, "failures": failures}
    return {
        "p50_m": float(np.median(e)),
        "p95_m": float(np.percentile(e, 95)),
        "max_m": float(e.max()),
        "ms_per_solve": float(1e3 * np.median(times_s)),
        "failures": int(failures),
    }


def compare(frames: int = 200, seed: int = 0, speed_scale: float = 1.1, noise_px: float = 0.3) -> dict:
    """Run both solvers on the same observations of every case; returns the figures."""
    try:
        import poselib  # noqa: F401
        have_poselib = True
    except ImportError:
        have_poselib = False
    sc = Scenario()
    rig, lamps = sc.rig_model(), sc.lamp_map()
    cameras, exts = _poselib_inputs(rig) if have_poselib else (None, None)
    out = {"frames": int(frames), "seed": int(seed), "speed_scale": speed_scale, "noise_px": noise_px,
           "poselib": have_poselib, "cases": {}}
    for case_index, (name, (wrong, yaw_rate, scale)) in enumerate(CASES.items()):
        scale = speed_scale if scale is None else scale
        rng = np.random.default_rng([seed, case_index])
        err = {"rig": [], "poselib": []}
        times = {"rig": [], "poselib": []}
        fails = {"rig": 0, "poselib": 0}
        for k in range(frames):
            traj = ConstantTurn((0.0, k * FRAME_SPACING_M, 0.0), SPEED_MPS, 0.0, yaw_rate)
            frame, truth = observe(rig, lamps, traj, 0.0, rng, noise_px=noise_px,
                                   speed_scale=scale, wrong_id_fraction=wrong)
            t = time.perf_counter()
            fix = solve_rig(frame, rig, lamps, seed=seed)
            times["rig"].append(time.perf_counter() - t)
            if fix.ok:
                err["rig"].append(float(np.linalg.norm(fix.position_m - truth.position_m)))
            else:
                fails["rig"] += 1
            if have_poselib:
                t = time.perf_counter()
                res = solve_poselib(frame, rig, lamps, cameras, exts)
                times["poselib"].append(time.perf_counter() - t)
                if res is None:
                    fails["poselib"] += 1
                else:
                    err["poselib"].append(float(np.linalg.norm(res[0] - truth.position_m)))
        case = {"wrong_id_fraction": wrong, "yaw_rate_rps": yaw_rate, "speed_scale": scale,
                "rig": _stats(err["rig"], times["rig"], fails["rig"])}
        if have_poselib:
            case["poselib"] = _stats(err["poselib"], times["poselib"], fails["poselib"])
            a, b = case["rig"]["p95_m"], case["poselib"]["p95_m"]
            case["ratio_p95_rig_over_poselib"] = (a / b) if a is not None and b else None
            a, b = case["rig"]["p50_m"], case["poselib"]["p50_m"]
            case["ratio_p50_rig_over_poselib"] = (a / b) if a is not None and b else None
        out["cases"][name] = case
    return out


def format_table(result: dict) -> str:
    """The figures as a plain-text table (cm, ms)."""
    lines = [
        f"rig vs PoseLib: {result['frames']} frames, seed {result['seed']}, 100 km/h, "
        f"{result['noise_px']} px noise, speedometer x{result['speed_scale']}",
        f"{'case':18s} {'solver':8s} {'p50 cm':>7s} {'p95 cm':>7s} {'max cm':>7s} {'ms':>6s} {'fail':>5s}  rig/PoseLib p95",
    ]
    for name, case in result["cases"].items():
        for solver in ("rig", "poselib"):
            if solver not in case:
                continue
            s = case[solver]
            cm = lambda x: f"{100 * x:7.2f}" if x is not None else f"{'-':>7s}"
            ms = f"{s['ms_per_solve']:6.2f}" if s["ms_per_solve"] is not None else f"{'-':>6s}"
            ratio = case.get("ratio_p95_rig_over_poselib") if solver == "rig" else None
            lines.append(f"{name:18s} {solver:8s} {cm(s['p50_m'])} {cm(s['p95_m'])} {cm(s['max_m'])} {ms} "
                         f"{s['failures']:5d}  {'' if ratio is None else f'{ratio:.2f}'}")
    if not result["poselib"]:
        lines.append("(poselib is not installed: rig only)")
    return "\n".join(lines)


def compare_command(args) -> None:
    """``drive-sim compare --frames N --seed S [--out FIGURES.json]``."""
    result = compare(frames=args.frames, seed=args.seed)
    print(format_table(result))
    if args.out:
        from positioning.obsfile import write_json_atomic

        write_json_atomic(args.out, result)
