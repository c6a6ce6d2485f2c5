"""The plot ``docs/centroid_error.png``: centroid error against lamp distance for both
coverage modes, on the Table 1 drive (``scenarios/paper_table1.toml``, both cameras,
3600 x 2400, 100 km/h), against the independent rolling-shutter projection
(``drive_sim.studies.centroids``).

    .venv/bin/python docs/centroid_error.py [--frames 20] [--out docs/centroid_error.png]

Top: |detected centroid - projected centre| [px] per lamp and frame, with the median in
distance bins. Bottom: the fraction of the lamps in the image that were detected.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drive_sim.world import scenario as scenario_mod  # noqa: E402
from drive_sim.studies.centroids import check_centroids  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODES = {
    "area + lens blur + sensor noise (default)": dict(effects__coverage="area", effects__psf_sigma_px=0.3, effects__noise="sensor"),
    "centre (Algorithm 1) + paper noise": dict(effects__coverage="centre", effects__psf_sigma_px=0.0, effects__noise="paper"),
}
BINS_M = np.array([0, 25, 50, 75, 100, 125, 150, 175, 200, 250, 300, 400, 500, 750])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--out", default=str(ROOT / "docs" / "centroid_error.png"))
    args = p.parse_args()
    base = scenario_mod.load(ROOT / "scenarios" / "paper_table1.toml")
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    summary = {}
    for (label, changes), colour in zip(MODES.items(), ("tab:blue", "tab:orange")):
        res = check_centroids(base.replace(**changes), args.frames)
        d, e, det = res.distance_m, res.error_norm_px, res.detected
        ax.scatter(d[det], e[det], s=4, alpha=0.25, color=colour)
        idx = np.digitize(d, BINS_M) - 1
        mids, med, frac = [], [], []
        for b in range(len(BINS_M) - 1):
            m = idx == b
            if not m.any():
                continue
            mids.append(0.5 * (BINS_M[b] + BINS_M[b + 1]))
            med.append(np.median(e[m & det]) if (m & det).any() else np.nan)
            frac.append(det[m].mean())
        ax.plot(mids, med, "-o", color=colour, label=f"{label}: median per bin")
        ax2.plot(mids, frac, "-o", color=colour)
        wide = res.width_px >= 6.0
        summary[label] = {"lamps": int(len(d)), "wide_lamps": int(wide.sum()),
                          "wide_detected": int(det[wide].sum()),
                          "median_px_wide": float(np.nanmedian(e[wide])), "max_px_wide": float(np.nanmax(e[wide])),
                          "farthest_detected_m": float(d[det].max())}
    ax.set_ylabel("|centroid - projected centre| [px]")
    ax.set_ylim(0, 1.0)
    ax.axvline(175, color="grey", lw=0.8, ls="--")
    ax.text(178, 0.92, "6 px wide", color="grey", fontsize=8)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(f"Table 1 drive, both cameras, {args.frames} frames at 100 km/h, 3600 x 2400")
    ax2.set_ylabel("detected")
    ax2.set_xlabel("distance camera - lamp [m]")
    ax2.set_ylim(0, 1.05)
    ax2.set_xscale("log")
    ax2.set_xticks([10, 25, 50, 100, 175, 300, 500, 750], ["10", "25", "50", "100", "175", "300", "500", "750"])
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
