"""Figures, per-sweep reports and ``docs/REPORT.md``: the paper's claims judged on
the sweeps' ``summary.csv`` (``drive_sim.sweep``).

Each claim of §4.3, §5 and §6 is a ``Claim`` with a judge: a function of the
summaries that returns a verdict ("reproduced", "not reproduced", "not applicable")
and our numbers, or None when the sweep it needs has not been run. A report made of
``--quick`` sweeps says so on every line: quick sweeps have 4x larger pixels and few
positions, so they judge trends, not the paper's centimetres.
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

# solver -> (colour, label): compensated solid, uncompensated the same colour, light
STYLE = {
    "paper_dlt": ("tab:blue", "paper DLT, compensated"),
    "paper_dlt_uncompensated": ("lightsteelblue", "paper DLT, uncompensated"),
    "rig": ("tab:red", "rig solver, compensated"),
    "rig_uncompensated": ("lightsalmon", "rig solver, uncompensated"),
    "kalman": ("tab:green", "Kalman (rig fixes)"),
    "dlt": ("tab:gray", "single-camera DLT"),
}
REPRODUCED, NOT_REPRODUCED, NOT_APPLICABLE = "reproduced", "not reproduced", "not applicable"


def _rows(summary, variant=None, solver=None):
    return [r for r in summary if (variant is None or r["variant"] == variant) and (solver is None or r["solver"] == solver)]


def _series(summary, variant, solver, key):
    rows = sorted(_rows(summary, variant, solver), key=lambda r: float(r["value"]))
    return np.array([float(r["value"]) for r in rows]), np.array([float(r[key]) for r in rows])


def plot(sweep, summary: list[dict], samples: list[tuple], path: Path) -> None:
    """The paper's axes: mean (solid) and max (dashed) error against the parameter per
    solver, one column per variant; below, the RMSE beside the CRLB from the measured
    centroid noise. ``distance``: Fig. 12's X and Y error along the road instead."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if sweep.name == "distance":
        _plot_distance(plt, samples, path)
        return
    variants = list(dict.fromkeys(r["variant"] for r in summary))
    fig, axes = plt.subplots(2, len(variants), figsize=(6.5 * len(variants), 8), squeeze=False)
    for col, variant in enumerate(variants):
        top, bottom = axes[0, col], axes[1, col]
        for solver in dict.fromkeys(r["solver"] for r in _rows(summary, variant)):
            colour, label = STYLE.get(solver, ("black", solver))
            x, mean = _series(summary, variant, solver, "mean_m")
            _, mx = _series(summary, variant, solver, "max_m")
            top.plot(x, 100 * mean, "-o", color=colour, label=f"{label}: mean")
            top.plot(x, 100 * mx, "--", color=colour, label=f"{label}: max")
            _, rmse = _series(summary, variant, solver, "rmse_m")
            bottom.plot(x, 100 * rmse, "-o", color=colour, label=f"{label}: RMSE")
        # the bound over the frames a solver fixed: the rig solver's (it fixes the most)
        ref = "rig" if _rows(summary, variant, "rig") else _rows(summary, variant)[0]["solver"]
        x, bound = _series(summary, variant, ref, "crlb_m")
        bottom.plot(x, 100 * bound, "k-", lw=2, label="CRLB (measured centroid noise)")
        top.set_title(variant)
        top.set_ylabel("positioning error [cm]")
        bottom.set_ylabel("RMSE and CRLB [cm]")
        for ax in (top, bottom):
            ax.set_xlabel(sweep.parameter)
            ax.set_yscale("log")
            if sweep.log_x:
                ax.set_xscale("log")
            ax.grid(True, which="both", alpha=0.3)
        top.legend(fontsize=7)
        bottom.legend(fontsize=7)
    fig.suptitle(f"drive-sim sweep {sweep.name} ({sweep.figure})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _plot_distance(plt, samples, path: Path) -> None:
    """Fig. 12 (a) without and (b) with compensation: X and Y error along the road."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 10), sharex=True)
    pairs = ((axes[0], ("paper_dlt_uncompensated", "rig_uncompensated"), "(a) without compensation"),
             (axes[1], ("paper_dlt", "rig"), "(b) with compensation"))
    for ax, solvers, title in pairs:
        for solver in solvers:
            rows = [r for r in samples if r[6] == solver]
            y = np.array([r[5] for r in rows])
            colour, label = STYLE[solver]
            ax.plot(y, 100 * np.array([r[9] for r in rows]), ":", color=colour, label=f"{label}: X error")
            ax.plot(y, 100 * np.array([r[10] for r in rows]), "-", color=colour, label=f"{label}: Y error")
        ax.set_title(title)
        ax.set_ylabel("error [cm]")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    rows = [r for r in samples if r[6] == "rig"]
    axes[2].plot([r[5] for r in rows], [100 * r[13] for r in rows], "k-", label="CRLB (measured centroid noise)")
    axes[2].set_ylabel("CRLB [cm]")
    axes[2].set_xlabel("position along the road [m]")
    axes[2].grid(True, alpha=0.3)
    axes[2].legend(fontsize=7)
    fig.suptitle("drive-sim sweep distance (Fig. 12)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _cm(x) -> str:
    x = float(x)
    return "-" if not np.isfinite(x) else f"{100 * x:.2f}"


def summary_table(summary: list[dict]) -> str:
    """The summary as a markdown table (cm)."""
    lines = ["| variant | value | solver | fix rate | mean cm | max cm | RMSE cm | noise px | CRLB cm | RMSE/CRLB | failures |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        ratio = float(r["rmse_over_crlb"])
        lines.append(f"| {r['variant']} | {float(r['value']):g} | {r['solver']} | {100 * float(r['fix_rate']):.0f} % | "
                     f"{_cm(r['mean_m'])} | {_cm(r['max_m'])} | {_cm(r['rmse_m'])} | {float(r['centroid_noise_px']):.2f} | "
                     f"{_cm(r['crlb_m'])} | {'-' if not np.isfinite(ratio) else f'{ratio:.1f}'} | {r['failures'] or '-'} |")
    return "\n".join(lines)


def sweep_markdown(sweep, summary: list[dict], meta: dict, png: str) -> str:
    """The short report of one sweep: figure, the paper's claim, the verdicts, the table."""
    label = f"QUICK ({meta['quick_note']})" if meta["quick"] else "full"
    verdicts = [c for c in CLAIMS if sweep.name in c.sweeps]
    lines = [f"# drive-sim sweep {sweep.name} ({sweep.figure}) -- {label}", "",
             f"![{sweep.name}]({png})", "", f"**The paper:** {sweep.claim}", "",
             f"{meta['tasks']} tasks, {meta['frames']} frames, {meta['wall_s']} s wall time ({meta['executor']}"
             f"{_machine(meta)}).", ""]
    for c in verdicts:
        judged = c.judge({sweep.name: summary})
        if judged is not None:
            lines.append(f"- **{judged[0]}** ({c.section}): {c.text} -- {judged[1]}")
    lines += ["", summary_table(summary), ""]
    return "\n".join(lines)


# --- the claims ------------------------------------------------------------------------

@dataclass(frozen=True)
class Claim:
    section: str
    text: str
    sweeps: tuple[str, ...]
    judge: Callable[[dict], "tuple[str, str] | None"]


def _need(data, *names):
    return all(n in data for n in names)


def _mean_at(summary, variant, solver, pick, column="mean_m"):
    """``column`` of ``solver`` at the swept value pick(values) picks (np.argmin: the lowest)."""
    x, y = _series(summary, variant, solver, column)
    return float(y[pick(x)]) if len(x) else float("nan")


def _first(summary, prefix):
    return next(r["variant"] for r in summary if r["variant"].startswith(prefix))


def _judge_uncompensated_grows(data):
    if not _need(data, "speed"):
        return None
    s = data["speed"]
    v = _first(s, "speedometer exact")
    parts, ok = [], True
    for solver in ("paper_dlt_uncompensated", "rig_uncompensated"):
        lo, hi = _mean_at(s, v, solver, np.argmin), _mean_at(s, v, solver, np.argmax)
        ok &= hi > 1.25 * lo  # grows: by a quarter at least from the lowest to the highest speed
        parts.append(f"{solver} mean {_cm(lo)} cm at the lowest speed, {_cm(hi)} cm at the highest")
    return (REPRODUCED if ok else NOT_REPRODUCED), "; ".join(parts)


def _judge_compensated_exact(data):
    # judged on the rig solver, which reaches the CRLB; the paper's fused DLT is degenerate
    # on these coplanar effective points (DESIGN.md): ~1 m at every speed, its trend is noise
    if not _need(data, "speed"):
        return None
    s = data["speed"]
    v = _first(s, "speedometer exact")
    lo, hi = _mean_at(s, v, "rig", np.argmin), _mean_at(s, v, "rig", np.argmax)
    b_lo, b_hi = _mean_at(s, v, "rig", np.argmin, "crlb_m"), _mean_at(s, v, "rig", np.argmax, "crlb_m")
    d_lo, d_hi = _mean_at(s, v, "paper_dlt", np.argmin), _mean_at(s, v, "paper_dlt", np.argmax)
    ok = hi < 0.9 * lo  # falls: by a tenth at least from the lowest to the highest speed
    text = (f"rig mean {_cm(lo)} cm at the lowest speed, {_cm(hi)} cm at the highest; its CRLB {_cm(b_lo)} -> "
            f"{_cm(b_hi)} cm; paper_dlt {_cm(d_lo)} -> {_cm(d_hi)} cm (degenerate here: its trend is noise)")
    if ok and b_hi < b_lo:
        text += (" -- the bound falls with the error: at speed the rows of one frame are read along a longer stretch "
                 "of road, a wider baseline for the same lamps")
    elif not ok:
        text += (" -- with an exact speedometer our compensation removes the rolling shutter at any speed and what "
                 "is left is the centroid noise; the paper explains its fall by nearer lamps at speed, Fig. 10")
    return (REPRODUCED if ok else NOT_REPRODUCED), text


def _judge_compensated_stable(data):
    if not _need(data, "speed"):
        return None
    s = data["speed"]
    v = _first(s, "speedometer +10")
    parts, ok = [], True
    for solver in ("paper_dlt", "rig"):
        _, y = _series(s, v, solver, "mean_m")
        spread = float(np.nanmax(y) / np.nanmin(y))
        ok &= spread < 3.0  # "stable": within a factor 3 from 1 to 100 km/h
        parts.append(f"{solver} mean {_cm(np.nanmin(y))}-{_cm(np.nanmax(y))} cm (x{spread:.1f})")
    why = "" if ok else " (a 10 % speed error at speed v moves every lamp by 0.1 v x its row time: it grows with v " \
                        "for any solver that trusts the speedometer)"
    return (REPRODUCED if ok else NOT_REPRODUCED), "; ".join(parts) + why


def _judge_always_better(data):
    pairs = (("paper_dlt", "paper_dlt_uncompensated"), ("rig", "rig_uncompensated"))
    paper = [n for n in ("speed", "resolution", "exposure", "focal", "blooming") if n in data]
    if not paper:
        return None
    worse = {comp: [] for comp, _ in pairs}
    total = {comp: 0 for comp, _ in pairs}
    for name in paper:
        for r in data[name]:
            for comp, unc in pairs:
                if r["solver"] != comp:
                    continue
                other = [q for q in data[name] if q["solver"] == unc and q["variant"] == r["variant"] and q["value"] == r["value"]]
                if other:
                    total[comp] += 1
                    if not float(r["mean_m"]) < float(other[0]["mean_m"]):
                        worse[comp].append(f"{name} {float(r['value']):g}")
    verdict = REPRODUCED if not any(worse.values()) else NOT_REPRODUCED
    parts = [f"{comp}: compensated mean below uncompensated at {total[comp] - len(worse[comp])} of {total[comp]} points"
             + (f" (not at {', '.join(worse[comp][:6])}{', ...' if len(worse[comp]) > 6 else ''})" if worse[comp] else "")
             for comp, _ in pairs if total[comp]]
    return verdict, f"over {', '.join(paper)}: " + "; ".join(parts)


def _judge_distance(data):
    if not _need(data, "distance"):
        return None
    s = data["distance"]
    v = s[0]["variant"]
    rows = {r["solver"]: r for r in _rows(s, v)}
    unc, comp = rows["rig_uncompensated"], rows["rig"]
    x_small = unc["mean_abs_x_m"] < 0.5 * unc["mean_abs_y_m"]
    # "almost the same" on the figure's scale: compensation changes X by under a tenth of
    # what it changes Y (Fig. 12 plots both on one axis)
    dx = abs(unc["mean_abs_x_m"] - comp["mean_abs_x_m"])
    dy = abs(unc["mean_abs_y_m"] - comp["mean_abs_y_m"])
    x_same = dx < 0.1 * dy
    y_better = comp["mean_abs_y_m"] < 0.5 * unc["mean_abs_y_m"]
    ok = x_small and x_same and y_better
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"compensation changes the rig's mean |x| by {_cm(dx)} cm and |y| by {_cm(dy)} cm; "
        f"rig uncompensated mean |x| {_cm(unc['mean_abs_x_m'])} cm vs |y| {_cm(unc['mean_abs_y_m'])} cm; compensated "
        f"|x| {_cm(comp['mean_abs_x_m'])} cm, |y| {_cm(comp['mean_abs_y_m'])} cm; paper DLT uncompensated |x| "
        f"{_cm(rows['paper_dlt_uncompensated']['mean_abs_x_m'])}, |y| {_cm(rows['paper_dlt_uncompensated']['mean_abs_y_m'])} cm")


def _judge_resolution(data):
    # judged on the rig solver's maximum error: its mean is the +10 % speedometer's bias
    # (~3.7 cm at every resolution), which no pixel count changes; the paper's fused DLT
    # is degenerate here and its numbers are given, not judged
    if not _need(data, "resolution"):
        return None
    s = data["resolution"]
    v = s[0]["variant"]

    def at_mp(solver, key):
        x, y = _series(s, v, solver, key)
        at = {float(a): float(b) for a, b in zip(x, y)}
        mid = min(at, key=lambda m: abs(m - 5))
        return (min(at), mid, max(at)), (at[min(at)], at[mid], at[max(at)])

    (l, m, h), (lo, mid, hi) = at_mp("rig", "max_m")
    ok = lo > 1.2 * mid and hi > 0.8 * mid  # worse at the lowest; under 20 % gained beyond ~5 MP
    _, (mlo, mmid, mhi) = at_mp("rig", "mean_m")
    _, (dlo, dmid, dhi) = at_mp("paper_dlt", "mean_m")
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"rig max {_cm(lo)} / {_cm(mid)} / {_cm(hi)} cm at {l:g} / {m:g} / {h:g} MP (its mean {_cm(mlo)} / "
        f"{_cm(mmid)} / {_cm(mhi)} cm is the speedometer's bias); paper_dlt mean {_cm(dlo)} / {_cm(dmid)} / {_cm(dhi)} cm")


def _judge_exposure(data):
    if not _need(data, "exposure"):
        return None
    s = data["exposure"]
    v = s[0]["variant"]
    _, comp = _series(s, v, "rig", "mean_m")
    _, pd = _series(s, v, "paper_dlt", "mean_m")
    spread = float(np.nanmax(comp) / np.nanmin(comp))
    ok = spread < 1.5  # "remains the same": within 50 %
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"rig compensated mean {_cm(np.nanmin(comp))}-{_cm(np.nanmax(comp))} cm over the exposures (x{spread:.2f}); "
        f"paper DLT {_cm(np.nanmin(pd))}-{_cm(np.nanmax(pd))} cm")


def _judge_focal(data):
    if not _need(data, "focal"):
        return None
    s = data["focal"]
    v = s[0]["variant"]
    parts, ok = [], True
    for solver in ("paper_dlt", "rig"):
        x, y = _series(s, v, solver, "mean_m")
        best = float(x[int(np.nanargmin(y))])
        ok &= 45 <= best <= 60
        parts.append(f"{solver} best at {best:g} mm ({_cm(np.nanmin(y))} cm)")
    x, y = _series(s, v, "rig", "mean_m")
    spread = float(np.nanmax(y[x >= 40]) / np.nanmin(y[x >= 40])) if np.any(x >= 40) else float("nan")
    why = "" if ok else (f" -- the rig's mean is within x{spread:.2f} from 40 mm on (the +10 % speedometer's bias "
                         "dominates it), so it has no clear optimum; its CRLB keeps falling with the focal length")
    return (REPRODUCED if ok else NOT_REPRODUCED), "; ".join(parts) + why


def _judge_blooming(data):
    if not _need(data, "blooming"):
        return None
    s = data["blooming"]
    v = s[0]["variant"]
    x, y = _series(s, v, "rig", "mean_m")
    _, noise = _series(s, v, "rig", "centroid_noise_px")
    _, bound = _series(s, v, "rig", "crlb_m")
    ratio = float(y[-1] / y[0])
    ok = 1.02 <= ratio < 2.0  # grows (by 2 % at least), but by less than double at the highest level
    why = "" if ok else (f" -- the measured centroid noise grows ({noise[0]:.2f} -> {noise[-1]:.2f} px, the CRLB "
                         f"{_cm(bound[0])} -> {_cm(bound[-1])} cm), but the error is the +10 % speedometer's bias, "
                         "which blooming does not change: no impact at all rather than a small one")
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"rig compensated mean {_cm(y[0])} cm at level {x[0]:g}, {_cm(y[-1])} cm at level {x[-1]:g} (x{ratio:.2f})" + why)


def _judge_horizontal(data):
    paper = [n for n in ("speed", "distance", "resolution", "exposure", "focal", "blooming") if n in data]
    if not paper:
        return None
    worst = {}
    for solver in ("paper_dlt", "rig"):
        vals = [float(r["max_horizontal_m"]) for n in paper for r in data[n] if r["solver"] == solver]
        worst[solver] = float(np.nanmax(vals))
    ok = worst["paper_dlt"] < 0.10
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"max horizontal error over {', '.join(paper)}: paper DLT {_cm(worst['paper_dlt'])} cm, rig {_cm(worst['rig'])} cm")


def _judge_vertical(data):
    if not _need(data, "speed"):
        return None
    s = data["speed"]
    v = _first(s, "speedometer +10")
    r = max(_rows(s, v, "paper_dlt"), key=lambda q: float(q["value"]))
    rr = max(_rows(s, v, "rig"), key=lambda q: float(q["value"]))
    ok = 0.05 < r["mean_abs_z_m"] < 0.45 and 0.5 < r["max_abs_z_m"] < 4.5  # 15 and 150 cm within a factor 3
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"Table 1 setting ({float(r['value']):g} km/h, +10 %): paper DLT mean |z| {_cm(r['mean_abs_z_m'])} cm, max "
        f"{_cm(r['max_abs_z_m'])} cm; rig {_cm(rr['mean_abs_z_m'])} / {_cm(rr['max_abs_z_m'])} cm")


def _indoor_levels(s, solver):
    rows = sorted(_rows(s, s[0]["variant"], solver), key=lambda q: float(q["value"]))
    return ", ".join(f"k={float(q['value']):g}: " + (f"{_cm(q['mean_m'])} cm" if float(q["fix_rate"]) > 0 else "no fix")
                     + (f" ({q['failures']})" if q["failures"] else "") for q in rows)


def _judge_indoor(data):
    if not _need(data, "indoor"):
        return None
    s = data["indoor"]
    v = s[0]["variant"]
    # Fig. 23's "low levels": 1/32000-1/2500 s, k <= 3
    low = [q for q in _rows(s, v, "paper_dlt") if float(q["value"]) <= 3]
    ok = bool(low) and all(float(q["fix_rate"]) > 0.5 and float(q["mean_m"]) < 0.5 for q in low)
    rig_low = [q for q in _rows(s, v, "rig") if float(q["value"]) <= 3]
    rig_ok = bool(rig_low) and all(float(q["fix_rate"]) > 0.5 and float(q["mean_m"]) < 0.5 for q in rig_low)
    why = "" if ok else (" -- the paper's fused DLT: every LED at one height and both cameras at another make every "
                         "effective point coplanar, and the DLT is degenerate (DESIGN.md)" + ("; the rig solver meets the claim" if rig_ok else ""))
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"paper DLT {_indoor_levels(s, 'paper_dlt')}; rig {_indoor_levels(s, 'rig')}" + why)


def _judge_indoor_blooming(data):
    if not _need(data, "indoor"):
        return None
    s = data["indoor"]
    rows = sorted(_rows(s, s[0]["variant"], "rig"), key=lambda q: float(q["value"]))
    fixed = [q for q in rows if float(q["fix_rate"]) > 0.5]
    # grows: the last level with a fix at least twice the error of the first, and by a
    # millimetre at least (sub-0.1 mm errors doubling is noise, not growth)
    grows = len(fixed) >= 2 and float(fixed[-1]["mean_m"]) > max(2.0 * float(fixed[0]["mean_m"]),
                                                                   float(fixed[0]["mean_m"]) + 0.001)
    lost = [float(q["value"]) for q in rows if float(q["fix_rate"]) <= 0.5]
    lost_like_paper = bool(lost) and 10 <= min(lost) <= 13
    why = []
    if not grows:
        why.append("the error does not grow before the loss: the renderer's halo is a symmetric Gaussian about each "
                   "LED, so the weighted centroids stay put (the detector's window widens to the saturated disc, "
                   "``positioning.detect.fit_kernel_px``)")
    if lost:
        why.append(f"positions are lost from level {min(lost):g}, where the saturated discs of neighbouring LEDs "
                   "merge into one saturated region (a third of the frame at level 12) in which no blob is a single "
                   "lamp (too_few_lamps)")
    verdict = REPRODUCED if grows and lost_like_paper else NOT_REPRODUCED
    return verdict, f"rig {_indoor_levels(s, 'rig')}" + (" -- " + "; ".join(why) if why else "")


def _judge_indoor_single_camera(data):
    if not _need(data, "indoor"):
        return None
    rows = _rows(data["indoor"], data["indoor"][0]["variant"], "dlt")
    ok = all(float(q["fix_rate"]) == 0 or float(q["mean_m"]) > 5.0 for q in rows)
    return (REPRODUCED if ok else NOT_REPRODUCED), f"single-camera DLT {_indoor_levels(data['indoor'], 'dlt')}"


def _judge_indoor_noise(data):
    if not _need(data, "indoor"):
        return None
    s = data["indoor"]
    x, noise = _series(s, s[0]["variant"], "rig", "centroid_noise_px")
    seen = np.isfinite(noise)
    numbers = "measured centroid error " + ", ".join(
        f"k={k:g}: {n:.2f} px" if np.isfinite(n) else f"k={k:g}: no lamp detected" for k, n in zip(x, noise))
    if seen.sum() < 2:
        return NOT_APPLICABLE, numbers + " (too few levels with detections)"
    detected = noise[seen]
    # grows: never falls from one detected level to the next, and the last is above the
    # first by a fifth and by 0.02 px at least (what a few frames' scatter can fake)
    ok = bool(np.all(np.diff(detected) >= 0) and detected[-1] > max(1.2 * detected[0], detected[0] + 0.02))
    why = "" if ok else (" -- the renderer's halo is a symmetric Gaussian about the lamp, so it leaves the centroid "
                         "where it was (the paper measured a growing scatter on real images)")
    return (REPRODUCED if ok else NOT_REPRODUCED), numbers + why


def _judge_ids(data):
    if not _need(data, "ids"):
        return None
    s = data["ids"]
    parts, ok = [], True
    for value in sorted({float(r["value"]) for r in s}):
        dec = [r for r in s if r["solver"] == "rig" and float(r["value"]) == value and r["variant"].startswith("decoded")]
        tru = [r for r in s if r["solver"] == "rig" and float(r["value"]) == value and r["variant"].startswith("truth")]
        if not dec or not tru:
            continue
        d, t = dec[0], tru[0]
        # as the acceptance: decoded within 20 % of truth, and (almost) every frame fixed
        ok &= float(d["rmse_m"]) <= 1.2 * float(t["rmse_m"]) and float(d["fix_rate"]) >= 0.95
        parts.append(f"{value:g} km/h: rig RMSE {_cm(d['rmse_m'])} cm decoded, {_cm(t['rmse_m'])} cm truth; fix rate "
                     f"{100 * float(d['fix_rate']):.1f} % decoded, {100 * float(t['fix_rate']):.1f} % truth")
    return (REPRODUCED if ok else NOT_REPRODUCED), "; ".join(parts)


def _judge_crlb(data):
    rows = [r for name in ("speed",) if name in data for r in data[name]
            if r["solver"] == "rig" and r["variant"].startswith("speedometer exact")]
    if not rows:
        return None
    ratios = np.array([float(r["rmse_over_crlb"]) for r in rows])
    ok = bool(np.all((ratios > 0.5) & (ratios < 3.0)))  # efficient: within a few times the bound
    return (REPRODUCED if ok else NOT_REPRODUCED), (
        f"rig RMSE/CRLB with an exact speedometer: {', '.join(f'{x:.1f}' for x in ratios)} over the speeds "
        f"(the 10 % speedometer adds a bias no bound covers: see the speed report)")


CLAIMS = (
    Claim("§4.3.1, Fig. 9", "without compensation the mean and maximum error grow with the speed", ("speed",),
          _judge_uncompensated_grows),
    Claim("§4.3.1, Fig. 9", "with compensation and an exact speedometer the error falls as the speed grows", ("speed",),
          _judge_compensated_exact),
    Claim("§4.3.1, Fig. 11; §6", "with a 10 % speedometer error the compensated error stays stable as speed grows",
          ("speed",), _judge_compensated_stable),
    Claim("§6", "with compensation the accuracy is always higher than without",
          ("speed", "resolution", "exposure", "focal", "blooming"), _judge_always_better),
    Claim("§4.3.2, Fig. 12", "X errors are small next to Y errors and the same with and without compensation; "
          "compensation removes most of the Y error", ("distance",), _judge_distance),
    Claim("§4.3.3, Fig. 13; §6", "4-6 MP are enough; little gain beyond 6 MP", ("resolution",), _judge_resolution),
    Claim("§4.3.4, Fig. 15; §6", "the exposure time has a small effect; with compensation the error stays the same",
          ("exposure",), _judge_exposure),
    Claim("§4.3.5, Fig. 17; §6", "the best focal length is 50-55 mm", ("focal",), _judge_focal),
    Claim("§4.3.6, Fig. 19; §6", "the error grows with blooming, but not much", ("blooming",), _judge_blooming),
    Claim("§6", "the maximum horizontal error is below 10 cm in every simulated case",
          ("speed", "distance", "resolution", "exposure", "focal", "blooming"), _judge_horizontal),
    Claim("§6", "at the normal setting the mean and maximum vertical errors are 15 cm and 150 cm", ("speed",),
          _judge_vertical),
    Claim("§5, Fig. 23", "indoors the two-camera algorithm positions below 0.5 m at low blooming levels (k <= 3)",
          ("indoor",), _judge_indoor),
    Claim("§5, Fig. 23", "indoors the error grows with blooming, drastically above level 8, no position at 12-13",
          ("indoor",), _judge_indoor_blooming),
    Claim("§5.2", "without the two-camera algorithm (one camera, collinear-in-a-line LEDs) positioning fails",
          ("indoor",), _judge_indoor_single_camera),
    Claim("§5, Fig. 22", "the LED pixel-coordinate error grows with the blooming level", ("indoor",), _judge_indoor_noise),
    Claim("(ours) the limit", "the rig solver reaches the CRLB of the geometry at the measured centroid noise",
          ("speed",), _judge_crlb),
    Claim("(ours) VLC", "IDs decoded from the light position as well as known IDs (RMSE within 20 %, >= 95 % of frames "
          "fixed, first frames before a decode included)", ("ids",), _judge_ids),
)


def read_summary(path: Path) -> list[dict]:
    """summary.csv back as dicts (numbers as float, the rest as text)."""
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            conv = {}
            for k, v in row.items():
                try:
                    conv[k] = float(v) if k not in ("sweep", "variant", "solver", "compensated", "failures") else v
                except ValueError:
                    conv[k] = v
            out.append(conv)
    return out


def _machine(meta: dict) -> str:
    """', on N cores at load L': what the wall time was measured on (older runs: nothing)."""
    m = meta.get("machine")
    if not m:
        return ""
    return f", {m['cpus']} cores, load average {m['load_start']:g} at the start, {m['load_end']:g} at the end"


def gather(specs: dict, sweeps_dir: Path, docs_dir: Path) -> Path:
    """docs/REPORT.md from every sweep of ``specs`` (name -> ``sweep.SweepSpec``) found
    under ``sweeps_dir`` (their plots copied to ``docs_dir/sweeps/``): each claim with its
    verdict, or "not run yet"."""
    data, metas = {}, {}
    for name in specs:
        d = sweeps_dir / name
        if (d / "summary.csv").exists() and (d / "meta.json").exists():
            data[name] = read_summary(d / "summary.csv")
            metas[name] = json.loads((d / "meta.json").read_text(encoding="utf-8"))
    (docs_dir / "sweeps").mkdir(parents=True, exist_ok=True)
    quick = any(m["quick"] for m in metas.values())
    lines = ["# The paper's claims against the simulator", "",
             "Do & Yoo (2017), §4.3, §5 and §6, judged by `drive-sim sweep NAME` (`drive_sim/sweep.py`); regenerate "
             "with `drive-sim sweep report`.", ""]
    if quick:
        note = next(m["quick_note"] for m in metas.values() if m["quick"])
        lines += [f"**QUICK DATA.** Sweeps marked quick ran with {note}. The full runs are still to come.", ""]
    lines += ["| claim | where | verdict | our numbers |", "|---|---|---|---|"]
    for c in CLAIMS:
        judged = c.judge(data)
        tag = " (quick)" if judged is not None and any(metas.get(n, {}).get("quick") for n in c.sweeps if n in data) else ""
        verdict, numbers = judged if judged is not None else ("not run yet", f"needs `drive-sim sweep {c.sweeps[0]}`")
        lines.append(f"| {c.text} | {c.section} | **{verdict}**{tag} | {numbers} |")
    lines += ["", "## Where this simulator and the paper differ", "",
              "- **The paper's fused DLT is degenerate here.** Every lamp stands at one height and the two cameras "
              "are 0.3 m apart in height, so the effective points of Eq. 18 are nearly coplanar and its 12-unknown DLT "
              "is ill-conditioned: 0.3 px of centroid noise gives metre-level errors (the paper DLT's curves at "
              "~1 m in `sweeps/speed.png`; `degenerate` failures indoors, where the LEDs are exactly coplanar). The "
              "rig solver (``positioning/rig.py``) solves the same observations to the CRLB; where a claim is about "
              "the method, it is judged on the rig solver and says so.",
              "- **The paper's exposure wipes out VLC stripes.** At Table 1's 1/2000 s a row integrates 24 rows' "
              "worth of the lamp's waveform, so a lamp shows no stripes and no ID can be decoded from them: decode "
              "rate 0 at 1/2000 s at every distance in `vlc_decode.png` (``docs/vlc_decode.py``). The paper assumes "
              "the IDs known; its scenarios here keep `ids = \"truth\"`, and the default drive decodes its IDs at "
              "a one-row exposure (`ids` sweep); at 1/2000 s only the frame-rate scheme, one sample per frame, "
              "decodes (`scenarios/frame_street.toml`: first fix after 1.9 s).",
              "- **Blooming is a symmetric halo.** The renderer's blooming spreads light evenly about each lamp, so "
              "it does not move centroids as the paper's real images did (Fig. 22); positions are lost only where "
              "saturated discs merge.", ""]
    lines += ["## Sweeps", ""]
    for name, meta in metas.items():
        png = sweeps_dir / name / f"{name}.png"
        if png.exists():
            shutil.copyfile(png, docs_dir / "sweeps" / png.name)
        label = "quick" if meta["quick"] else "full"
        lines += [f"### {name} ({specs[name].figure}), {label}: {meta['frames']} frames in {meta['wall_s']} s "
                  f"({meta['executor']}{_machine(meta)})", "", f"**The paper:** {specs[name].claim}", "",
                  f"![{name}](sweeps/{png.name})", ""]
    missing = [n for n in specs if n not in metas]
    if missing:
        lines += [f"Not run yet: {', '.join(missing)}.", ""]
    out = docs_dir / "REPORT.md"
    out.write_text("\n".join(lines), encoding="utf-8")
    return out
