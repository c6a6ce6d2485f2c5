"""``drive-sim schedules``: the trade an exposure schedule makes between how fast the IDs
come and how well the car is positioned (issue 23).

A short exposure (one row, 1/48000 s at ISO 2400) shows the lamps' Manchester stripes,
so their IDs can be decoded, but collects 24x less charge than 1/2000 s at ISO 100: its
far lamps drown in shot noise and its centroids are ~4x noisier. The receiver needs a
decoded ID only to start and to confirm; between, the tracker's pose names every blob
through the map. So a schedule exposes one frame in N short and the others long, for
each camera (``[camera] exposure_schedule``, per camera in ``[[rig]] camera``).

For each share of short frames (1 in 1, 2, 4, 8) and each phase -- ``together`` (both
cameras short in the same frames) and ``staggered`` (camera j's short frames j N / C
frames later, C cameras: with N >= C a short frame in a different rig frame for each camera)
-- the base scenario (the default drive, with its ``[positioning] centroid_noise``
weighing each detection by its exposure) is driven with that schedule, and per drive:

- the rig solver's and the Kalman stage's p95 error [m], the rig fix rate, the time to
  the first fix [s], the IDs used wrong, the Kalman NEES mean (``Drive.metrics``);
- the centroid error of every detection against its lamp's rolling-shutter truth
  projection, RMS per axis per exposure [px] (what the receiver's ``centroid_noise``
  should be near);
- the rig fixes' RMSE against the Cramér-Rao bound of the lamps each fix used
  (``positioning.crlb.position_crlb`` at the truth pixels, each detection at the
  measured noise of its exposure: the bound is in metres), ``rmse_over_crlb``; and
  ``rmse_over_crlb_settled`` without the fixes of the first ``SETTLE_S`` after the first
  fix, while the compensation still takes the raw speedometer (10 % high on the default
  drive: a bias the bound, a bound for noise, leaves out).

Writes ``summary.csv`` and ``schedules.png`` (rig p95 and first-fix time against the
share of short frames) into ``--out`` (``docs/schedules/`` in the docs).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from drive_sim.world import scenario as scenario_mod
from drive_sim.world.catalog import SCENARIOS_DIR

BASE = SCENARIOS_DIR / "exposure_schedule.toml"
SHORT = scenario_mod.ExposureSetting(0.05 / 2400, 2400.0)  # one row of Table 1's sensor: the stripes show
LONG = scenario_mod.ExposureSetting(1.0 / 2000.0, 100.0)  # Table 1's exposure: 18 chips, brighter far lamps
SHARES = (1, 2, 3, 4, 8)  # one short frame in N (the 1, 2, 4, 8, and 3 between)
SETTLE_S = 1.0  # the "settled" RMSE leaves out the fixes of the first second after the first fix [s]
PHASES = ("together", "staggered")
COLUMNS = ("share", "phase", "frames", "rig_p95_m", "rig_max_m", "rig_fix_rate", "kalman_p95_m", "kalman_max_m",
           "time_to_first_fix_s", "used_wrong_fraction", "nees_mean", "rig_rmse_m", "crlb_m", "rmse_over_crlb",
           "rmse_over_crlb_settled", "noise_short_px", "noise_long_px")


def schedule(n: int, offset: int) -> tuple[scenario_mod.ExposureSetting, ...]:
    """One short frame in ``n``, the short one ``offset`` frames into the cycle."""
    return tuple(SHORT if k == offset % n else LONG for k in range(n))


def variant(base: scenario_mod.Scenario, n: int, phase: str) -> scenario_mod.Scenario:
    """``base`` with every camera on a one-in-``n`` schedule, in ``phase``."""
    cams = len(base.rig)
    rig = tuple(dataclasses.replace(entry, camera=dataclasses.replace(
        entry.camera, exposure_s=None, iso=None,
        exposure_schedule=schedule(n, 0 if phase == "together" else round(j * n / cams))))
        for j, entry in enumerate(base.rig))
    return base.replace(name=f"{base.name}_1in{n}_{phase}", rig=rig, camera__exposure_schedule=())


def measure(scenario: scenario_mod.Scenario, frames: int | None = None) -> dict:
    """One drive of ``scenario``: its metrics, the centroid noise per exposure and the
    rig fixes' RMSE against their CRLB (module docstring)."""
    from drive_sim.run.loop import Drive
    from positioning.crlb import position_crlb
    from positioning.records import Detection, Fix, ObservationFrame

    d = Drive(scenario)
    n = min(frames or scenario.drive.n_frames, scenario.drive.n_frames)
    errors = defaultdict(list)  # exposure [s] -> centroid errors (u, v) [px]
    used = []  # per rig fix: (frame time, truth pose, speed, yaw rate, [(detection at truth, exposure)], error [m])
    for k in range(n):
        st = d.step(k)
        if st.dropped:
            continue
        fix = st.fixes.get("rig")
        truth_dets = []
        for det in st.detections:
            t = st.truth_pixels.get(det.camera, {}).get(det.lamp_id)
            if t is None:
                continue
            exposure = st.exposures_s[det.camera]
            errors[exposure].append((det.pixel[0] - t[0], det.pixel[1] - t[1]))
            if isinstance(fix, Fix) and det.lamp_id in fix.lamps_used:
                truth_dets.append((Detection(det.camera, det.lamp_id, t), exposure))
        if isinstance(fix, Fix):
            used.append((st.t_s, st.truth, truth_dets, float(np.linalg.norm(st.errors_m["rig"]))))
    first_s = used[0][0] if used else math.nan
    m = d.metrics()
    noise = {e: float(np.sqrt(np.mean(np.square(v)))) for e, v in errors.items()}  # RMS per axis [px]
    bounds = []
    for t_s, truth, dets, _ in used:
        frame = ObservationFrame(t_s, tuple(dataclasses.replace(det, noise_px=noise[e]) for det, e in dets))
        bounds.append(position_crlb(frame, d.rig, d.lamps, truth.world_from_vehicle, truth.speed_mps, truth.yaw_rate_rps))
    bounds = np.array(bounds, float).reshape(-1)
    errs = np.array([u[3] for u in used], float)
    settled = np.array([u[0] >= first_s + SETTLE_S for u in used], bool)

    def ratio(sel) -> tuple[float, float, float]:
        """RMSE, RMS CRLB and their ratio over the fixes ``sel`` (NaN: none)."""
        ok = sel & np.isfinite(bounds)
        if not ok.any():
            return math.nan, math.nan, math.nan
        rmse, crlb = math.sqrt(np.mean(errs[ok] ** 2)), math.sqrt(np.mean(bounds[ok] ** 2))
        return rmse, crlb, rmse / crlb

    rmse, crlb, over = ratio(np.ones(len(used), bool))
    rig, kal = m["solvers"]["rig"], m["solvers"].get("kalman", {})
    return {
        "frames": n,
        "rig_p95_m": rig["error_m"]["p95"], "rig_max_m": rig["error_m"]["max"], "rig_fix_rate": rig["fix_rate"],
        "kalman_p95_m": (kal.get("error_m") or {}).get("p95"), "kalman_max_m": (kal.get("error_m") or {}).get("max"),
        "time_to_first_fix_s": m["ids"]["time_to_first_fix_s"], "used_wrong_fraction": m["ids"]["used_wrong_fraction"],
        "nees_mean": (m.get("tracking") or {}).get("nees_mean"),
        "rig_rmse_m": rmse, "crlb_m": crlb, "rmse_over_crlb": over, "rmse_over_crlb_settled": ratio(settled)[2],
        "noise_short_px": noise.get(SHORT.exposure_s, math.nan), "noise_long_px": noise.get(LONG.exposure_s, math.nan),
    }


def run_schedules(base_path: str | Path | None = None, out_dir: str | Path | None = None, quick: bool = False,
                  progress: bool = True) -> list[dict]:
    """Every share and phase of ``SHARES`` x ``PHASES`` on the base scenario (1 in 1 once:
    both phases are every frame short); ``quick``: 1 and 2 in 12 frames. Writes
    ``summary.csv`` and ``schedules.png`` into ``out_dir`` if given."""
    from tqdm import tqdm

    base = scenario_mod.load(base_path or BASE)
    shares = (1, 2) if quick else SHARES
    cases = [(n, phase) for n in shares for phase in (PHASES[:1] if n == 1 else PHASES)]
    rows = []
    for n, phase in tqdm(cases, desc="schedules", unit="drive", disable=not progress):
        rows.append({"share": n, "phase": phase, **measure(variant(base, n, phase), 12 if quick else None)})
    if out_dir is not None:
        write(rows, Path(out_dir), base)
    return rows


def write(rows: list[dict], out: Path, base: scenario_mod.Scenario) -> None:
    """``summary.csv``, ``meta.json`` and ``schedules.png`` of the rows into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows({k: r[k] for k in COLUMNS} for r in rows)
    (out / "meta.json").write_text(json.dumps({"base": base.source, "shares": sorted({r["share"] for r in rows}),
                                               "frames": rows[0]["frames"] if rows else 0}, indent=2) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for phase, marker in zip(PHASES, "os"):
        sel = [r for r in rows if r["phase"] == phase or r["share"] == 1]
        x = [r["share"] for r in sel]
        axes[0].plot(x, [100 * _nan(r["rig_p95_m"]) for r in sel], marker=marker, label=f"rig, {phase}")
        axes[0].plot(x, [100 * _nan(r["kalman_p95_m"]) for r in sel], marker=marker, ls="--", label=f"Kalman, {phase}")
        axes[1].plot(x, [_nan(r["time_to_first_fix_s"]) for r in sel], marker=marker, label=phase)
    for ax in axes:
        ax.set_xscale("log", base=2)
        ax.set_xticks(SHARES, [f"1 in {n}" for n in SHARES])
        ax.set_xlabel("short frames of each camera")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("p95 error [cm]")
    axes[0].legend(fontsize=7)
    axes[1].set_ylabel("time to first fix [s]")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"exposure schedules on {base.name}: 1/48000 s short, 1/2000 s long", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "schedules.png", dpi=110)
    plt.close(fig)


def _nan(x) -> float:
    """None (no fix, never fixed) as NaN, for plots."""
    return math.nan if x is None else float(x)


def table(rows: list[dict]) -> str:
    """The rows as a Markdown table (cm, s)."""

    def cm(x):
        return "-" if not np.isfinite(_nan(x)) else f"{100 * x:.2f}"

    lines = ["| short frames | phase | rig p95 [cm] | Kalman p95 [cm] | rig fix rate | first fix [s] | IDs used wrong "
             "| NEES | RMSE / CRLB (settled) | centroid noise short / long [px] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ttff = "never" if r["time_to_first_fix_s"] is None else f"{r['time_to_first_fix_s']:.1f}"
        nees = "-" if not np.isfinite(_nan(r["nees_mean"])) else f"{r['nees_mean']:.2f}"
        lines.append(f"| 1 in {r['share']} | {r['phase'] if r['share'] > 1 else '-'} | {cm(r['rig_p95_m'])} | "
                     f"{cm(r['kalman_p95_m'])} | {r['rig_fix_rate']:.3f} | {ttff} | {100 * r['used_wrong_fraction']:.3f} % "
                     f"| {nees} | {r['rmse_over_crlb']:.2f} ({r['rmse_over_crlb_settled']:.2f}) | "
                     f"{r['noise_short_px']:.3f} / {r['noise_long_px']:.3f} |")
    return "\n".join(lines)
