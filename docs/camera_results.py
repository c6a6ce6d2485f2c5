"""The camera table of docs/results.md: the default and the paper drive with the
physical camera (area coverage + lens blur + sensor noise) and with the paper's
(pixel-centre coverage + the paper's noise), the rest of each scenario unchanged.

    .venv/bin/python docs/camera_results.py [--frames N] [--out docs/camera_results.json]

Per run: rig and Kalman error (mean / p95 / max [m]), fix rates, lamps used per frame
(labelled detections of both cameras), the farthest lamp detected [m] (camera to lamp
centre), render and detect ms per frame (median, both cameras).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from drive_sim.run import loop
from drive_sim.world import scenario as scenario_mod

ROOT = Path(__file__).resolve().parents[1]
CAMERAS = {
    "area+sensor": dict(effects__coverage="area", effects__psf_sigma_px=0.3, effects__noise="sensor"),
    "centre+paper": dict(effects__coverage="centre", effects__psf_sigma_px=0.0, effects__noise="paper"),
}


def run(scenario, frames: int | None) -> dict:
    drive = loop.Drive(scenario)
    n = len(drive.times) if frames is None else min(frames, len(drive.times))
    lamps_used, farthest, timing = [], 0.0, {"render": [], "detect": []}
    pos = {int(i): p for i, p in zip(drive.lamps.ids, drive.lamps.positions_m)}
    for k in range(n):
        step = drive.step(k)
        lamps_used.append(len(step.detections))
        for key, v in timing.items():
            v.append(step.timing_ms[key])
        T = drive.world.trajectory.world_from_vehicle(np.array([step.t_s]))[0]
        for d in step.detections:
            cam = drive.rig[d.camera]
            c = (T @ cam.vehicle_from_camera)[:3, 3]
            farthest = max(farthest, float(np.linalg.norm(pos[d.lamp_id] - c)))
    m = drive.metrics()
    out = {"frames": n, "lamps_used_per_frame": float(np.mean(lamps_used)), "farthest_lamp_detected_m": farthest,
           "render_ms": float(np.median(timing["render"])), "detect_ms": float(np.median(timing["detect"]))}
    for name in ("rig", "kalman"):
        if name in m["solvers"]:
            s = m["solvers"][name]
            out[name] = {"fix_rate": s["fix_rate"], **{k: s["error_m"][k] for k in ("mean", "p95", "max")}}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=None, help="frames per drive (default: all)")
    p.add_argument("--scenarios", default="default,paper_table1")
    p.add_argument("--out", default=str(ROOT / "docs" / "camera_results.json"))
    args = p.parse_args()
    results = {}
    for name in args.scenarios.split(","):
        base = scenario_mod.load(ROOT / "scenarios" / f"{name}.toml")
        for cam, changes in CAMERAS.items():
            results[f"{name} {cam}"] = r = run(base.replace(**changes), args.frames)
            print(name, cam, json.dumps(r), flush=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
