"""The position CRLB of a scenario's drive, frame by frame: the rig solver's bound
(``positioning.crlb.position_crlb``, with the scenario's [positioning.rig] road prior when
it sets one) at the true pose, for the lamps whose centres the cameras see (in the image,
in front, ``--max-range`` metres at most), at the rig's ``pixel_noise_px``. No image is
rendered: the bound is the geometry's, known before the drive is measured.

    .venv/bin/python tools/scenario_crlb.py scenarios/freeway.toml [--max-range 300]

Prints the bound's rms, p50, p95 and max over the frames [cm] and the lamps in view.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from drive_sim.camera import render
from drive_sim.world.road import build_world, frame_times
from drive_sim.world.scenario import load
from positioning import crlb
from positioning.records import Detection, ObservationFrame


def frame_bounds(path: str, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(bound [m], lamps in view) per frame of the scenario at ``path``."""
    sc = load(path)
    built = sc.build()
    world = build_world(sc)
    rig, lamps, o = built.rig, built.lamps, built.receiver.positioning.rig
    bounds, counts = [], []
    for t_frame in frame_times(sc):
        t_s = sc.frame_time_s(float(t_frame))
        truth = world.trajectory.state(t_s)
        dets = []
        for cam in rig:
            for lt in render.visible_truth(sc, cam, world.trajectory, float(t_frame), lamps=lamps):
                far = math.hypot(*(lamps.position_of([lt.lamp_id])[0][:2] - truth.position_m[:2]))
                if far <= max_range_m:
                    dets.append(Detection(cam.name, lt.lamp_id, lt.centre_px))
        frame = ObservationFrame(t_s, tuple(dets))
        per_px = crlb.position_crlb(frame, rig, lamps, truth.world_from_vehicle, truth.speed_mps, truth.yaw_rate_rps,
                                    road_prior_std=o.road_prior_std, noise_px=o.pixel_noise_px)
        bounds.append(per_px * o.pixel_noise_px)
        counts.append(len({d.lamp_id for d in dets}))
    return np.array(bounds), np.array(counts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--max-range", type=float, default=300.0, help="lamps farther than this are not counted [m]")
    a = ap.parse_args()
    b, n = frame_bounds(a.scenario, a.max_range)
    ok = np.isfinite(b)
    print(f"{a.scenario}: {len(b)} frames, bound finite on {ok.sum()}, lamps in view {n.min()}-{n.max()} "
          f"(median {np.median(n):g})")
    if ok.any():
        f = 100 * b[ok]
        print(f"position CRLB [cm]: rms {math.sqrt(np.mean(f**2)):.2f}, p50 {np.median(f):.2f}, "
              f"p95 {np.percentile(f, 95):.2f}, max {f.max():.2f}")


if __name__ == "__main__":
    main()
