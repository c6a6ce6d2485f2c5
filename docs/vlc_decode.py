"""The plot ``docs/vlc_decode.png``: how often and how fast the stripe decoder reads a
lamp's ID, against the lamp's distance and the exposure (docs/vlc.md).

    .venv/bin/python docs/vlc_decode.py [--seeds 8] [--frames 10] [--out docs/vlc_decode.png]

One lamp straight ahead of one camera (Table 1 pixels, lens and row time on a 400 x 400
sensor pitched up 20 deg), the car creeping at 5 km/h, 10 Hz; per exposure the chip is
4/3 of it (off the frame rate by half a chip), the default packet otherwise (6-bit code,
CRC-8, 34 chips); every seed draws the lamp's clock phase and drift and the sensor
noise afresh. A trial decodes when the track's samples give the lamp's code within
``--frames`` frames; the time to decode is the time of that frame. A wrong code is
counted separately (there should be none). Writes ``docs/vlc_decode.json`` too.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drive_sim.camera import render  # noqa: E402
from drive_sim.world import vlc  # noqa: E402
from drive_sim.world import scenario as scenario_mod  # noqa: E402
from drive_sim.world.road import build_world  # noqa: E402
from positioning.vlc.scheme import IdScheme  # noqa: E402
from positioning.detect import DetectOptions, detect_leds_fast  # noqa: E402
from positioning.vlc import stripes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ROW_S = 0.05 / 2400
EXPOSURE_ROWS = (1, 2, 3, 24)  # 1/48000 (default), 1/24000, 1/16000 (the issue's), 1/2000 (the paper's)
DISTANCES_M = (10.0, 15.0, 20.0, 30.0, 40.0, 60.0)
LAMP_ID = 37


def trial(distance_m: float, exposure_rows: int, seed: int, frames: int) -> tuple[float | None, bool, float]:
    """(time to decode [s] or None, wrong code seen, median face height [rows])."""
    exposure_s = exposure_rows * ROW_S
    period = 0.1
    chip = (period / (round(period / (exposure_s * 4 / 3)) + 0.5) if exposure_rows < 24
            else IdScheme().chip_s)
    th = math.radians(20.0)
    travel = 5.0 / 3.6 * frames * period
    lamp = (0.5, distance_m * math.cos(th) + 1.0 + travel / 2, 1.3 + distance_m * math.sin(th))
    sc = scenario_mod.from_dict({
        "name": "vlc_decode", "seed": seed,
        "drive": {"source": "straight", "speed_kmh": 5.0, "frames": frames, "frame_rate_hz": 10.0},
        "lights": {"lamp": [{"id": LAMP_ID, "position_m": list(lamp)}]},
        "camera": {"sensor_mm": [4.0, 4.0], "resolution_px": [400, 400], "readout_time_s": 400 * ROW_S,
                   "exposure_s": 400 * ROW_S / 400 * exposure_rows, "iso": 100.0 * 0.0005 / exposure_s,
                   "pose_deg": [20.0, 0.0, 0.0]},
        "rig": [{"name": "cam", "offset_m": [0.5, 1.0, 1.3]}],
        "vlc": {"scheme": "manchester", "chip_s": chip},
        "positioning": {"ids": "truth"},  # a render fixture: the stripe decoder is called on its frames below
    })
    world, renderer = build_world(sc), render.RigRenderer(sc)
    waveforms = vlc.waveforms(sc.vlc, sc.lamp_map(), sc.seed, 10.0)
    track, heights, wrong = stripes.StripeTrack(), [], False
    for k in range(frames):
        t_frame = k * period
        img = renderer.render(world.trajectory, t_frame, k, waveforms)["cam"]
        for b in detect_leds_fast(img, DetectOptions(kernel_px=81)).blobs:
            heights.append(b.rows[1] - b.rows[0] + 1)
            track.add(*stripes.row_samples(img, b.rows, b.cols, t_frame + sc.camera.exposure_s / 2, ROW_S))
        res = track.decode(sc.vlc.packet)
        if res.code is not None and res.confidence >= 0.2:
            if res.code == sc.vlc.packet.code_of(LAMP_ID):
                return t_frame + sc.camera.exposure_s, wrong, float(np.median(heights))
            wrong = True
    return None, wrong, float(np.median(heights)) if heights else 0.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--out", default=str(ROOT / "docs" / "vlc_decode.png"))
    args = p.parse_args()
    results = {}
    for e in EXPOSURE_ROWS:
        for d in DISTANCES_M:
            runs = [trial(d, e, seed, args.frames) for seed in range(args.seeds)]
            times = [t for t, _, _ in runs if t is not None]
            results[f"{e}/{d}"] = {
                "exposure_rows": e, "distance_m": d, "rows": float(np.median([h for _, _, h in runs])),
                "decode_rate": len(times) / len(runs), "median_time_s": float(np.median(times)) if times else None,
                "wrong": int(sum(w for _, w, _ in runs)),
            }
            print(results[f"{e}/{d}"])
    Path(args.out).with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True)
    for e in EXPOSURE_ROWS:
        rs = [results[f"{e}/{d}"] for d in DISTANCES_M]
        label = f"exposure {e} row{'s' if e > 1 else ''} (1/{round(1 / (e * ROW_S))} s)"
        a1.plot(DISTANCES_M, [r["decode_rate"] for r in rs], "o-", label=label)
        a2.plot(DISTANCES_M, [r["median_time_s"] if r["median_time_s"] is not None else np.nan for r in rs], "o-",
                label=label)
    rows = [results[f"1/{d}"]["rows"] for d in DISTANCES_M]
    a1.set_ylabel(f"decoded within {args.frames} frames")
    a1.set_ylim(-0.05, 1.05)
    a1.legend(fontsize=8)
    a1.set_title(f"One lamp, {args.seeds} seeds, 10 Hz; face height {rows[0]:.0f} rows at {DISTANCES_M[0]:g} m, "
                 f"{rows[-1]:.0f} at {DISTANCES_M[-1]:g} m", fontsize=9)
    a2.set_ylabel("median time to decode [s]")
    a2.set_xlabel("lamp distance [m]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
