"""``drive-sim consistency``: is the Kalman stage's covariance honest? Judged the way
the localisation field judges a filter (Bar-Shalom, Li & Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, 2001, §5.4.2; OpenVINS's evaluation).

N Monte-Carlo runs of one scenario, seeds ``seed`` .. ``seed + N - 1``: every random
draw of a run comes from its seed (the renderer's noise, the speedometer's bias, the
traffic, a survey's errors), the road and the schedule of events stay. At every frame
k the position NEES (3 dof) is averaged over the runs that track there, the average
NEES (ANEES_k), and compared with the two-sided 95 % chi^2 band of a mean of n_k runs:

    [chi2.ppf(0.025, 3 n_k) / n_k, chi2.ppf(0.975, 3 n_k) / n_k]   (n_k = 25: 2.12-4.03)

A consistent filter's ANEES lies in the band at about 95 % of the frames; above it the
filter is overconfident (its covariance too small for its errors), below it too
cautious. The NIS of the fixes it was given (3 dof, gated ones too) likewise. One run's
NEES averaged over its frames cannot tell this: neighbouring frames share lamps and
errors, so a time average has far fewer independent samples than frames.

``--set KEY=VALUE`` changes the scenario for every run (e.g. the ablation with the map
taken as exact: ``--set positioning.rig.map_std_m=0``).

Writes ``frames.csv`` (per frame), ``summary.json`` and ``consistency.png`` into
``--out``.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drive_sim.errors import ArgumentError
from drive_sim.world import scenario as scenario_mod

DOF = 3  # the position NEES and NIS
CONFIDENCE = 0.95  # the two-sided band


def band(n_runs: int, dof: int = DOF, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The two-sided chi^2 band of the mean of ``n_runs`` NEES values of ``dof`` dof."""
    from scipy.stats import chi2

    a = (1 - confidence) / 2
    return float(chi2.ppf(a, dof * n_runs) / n_runs), float(chi2.ppf(1 - a, dof * n_runs) / n_runs)


def parse_set(items: list[str] | tuple[str, ...]) -> dict:
    """``KEY=VALUE`` items (``positioning.rig.map_std_m=0``; the value in TOML) as
    ``Scenario.replace`` keywords; ArgumentError naming ``set`` otherwise."""
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key or any(not part for part in key.split(".")):
            raise ArgumentError("set", f"expected KEY=VALUE such as positioning.rig.map_std_m=0, got {item!r}")
        try:
            out[key.replace(".", "__")] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            raise ArgumentError("set", f"{key}: {value!r} is not a TOML value (a number, true/false, \"text\", [..])") from None
    return out


def _apply(scenario: scenario_mod.Scenario, changes: dict) -> scenario_mod.Scenario:
    """``scenario`` with the ``--set`` changes, each value converted to its key's type by
    the scenario loader's own converter; ArgumentError (one line) for a key the scenario
    has not or a value it refuses."""
    import dataclasses
    import typing

    from positioning.config import ConfigError, convert

    typed = {}
    for key, value in changes.items():
        dotted, obj = key.replace("__", "."), scenario
        *parents, name = key.split("__")
        for part in parents:
            obj = getattr(obj, part, None) if dataclasses.is_dataclass(obj) else None
        if not dataclasses.is_dataclass(obj) or name not in {f.name for f in dataclasses.fields(obj)} or name == "source":
            raise ArgumentError("set", f"{dotted}: no such scenario key (scenarios/README.md lists them)")
        try:
            typed[key] = convert(value, typing.get_type_hints(type(obj))[name], dotted)
        except ConfigError as exc:
            raise ArgumentError("set", str(exc)) from None
    out = scenario
    for key, value in typed.items():
        try:
            out = out.replace(**{key: value})
        except ValueError as exc:  # a record's own check names its field: say where it is
            parents = key.split("__")[:-1]
            text = str(exc)
            raise ArgumentError("set", ".".join(parents + [text]) if parents and not text.startswith(parents[0]) else text) from None
    return out


@dataclass(frozen=True)
class _Run:
    """One run's task: the scenario (its seed set) and how many frames."""

    scenario: scenario_mod.Scenario
    frames: int


def _drive(task: _Run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One run: per frame its time [s], the Kalman stage's NEES and its fix's NIS (NaN:
    not tracked / no fix)."""
    from drive_sim.run.loop import Drive

    d = Drive(task.scenario)
    t = np.full(task.frames, np.nan)
    for k in range(task.frames):
        t[k] = d.step(k).t_s
    return t, d.acc.nees[: task.frames].copy(), d.acc.nis[: task.frames].copy()


def run_consistency(path: str | Path, runs: int = 25, frames: int | None = None, workers: int = 1,
                    changes: dict | None = None, out_dir: str | Path | None = None, progress: bool = True) -> dict:
    """``runs`` seeds of the scenario at ``path`` (module docstring); the summary, and
    with ``out_dir`` its files."""
    from tqdm import tqdm

    if runs < 2:
        raise ArgumentError("runs", f"needs at least 2 runs to average, got {runs}")
    base = _apply(scenario_mod.load(path), changes or {})
    n = min(frames or base.drive.n_frames, base.drive.n_frames)
    tasks = [_Run(base.replace(seed=(base.seed + i) % (scenario_mod.SEED_MAX + 1)), n) for i in range(runs)]
    results: list = [None] * runs
    bar = tqdm(total=runs, desc="consistency", unit="run", disable=not progress)
    try:
        if workers <= 1:
            for i, task in enumerate(tasks):
                results[i] = _drive(task)
                bar.update()
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            from drive_sim.run.interrupt import ignore_signals
            from drive_sim.studies.sweep import _kill_workers

            with ProcessPoolExecutor(max_workers=workers, initializer=ignore_signals) as pool:
                try:
                    futures = {pool.submit(_drive, task): i for i, task in enumerate(tasks)}
                    for f in as_completed(futures):
                        results[futures[f]] = f.result()
                        bar.update()
                except BaseException:
                    _kill_workers(pool)
                    raise
    finally:
        bar.close()
    summary = summarise(results, base, runs, changes or {})
    if out_dir is not None:
        write(summary, Path(out_dir))
    return summary


def _averaged(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per frame (columns of ``values``, runs x frames): the runs that have a value, their
    mean, and the band's low and high ends for that many runs (NaN: fewer than 2)."""
    count = np.isfinite(values).sum(axis=0)
    with np.errstate(invalid="ignore"):
        mean = np.where(count > 0, np.nansum(values, axis=0) / np.maximum(count, 1), np.nan)
    bands = {int(c): band(int(c)) for c in np.unique(count) if c >= 2}
    lo = np.array([bands[int(c)][0] if c >= 2 else np.nan for c in count])
    hi = np.array([bands[int(c)][1] if c >= 2 else np.nan for c in count])
    return count, np.where(count >= 2, mean, np.nan), lo, hi


def summarise(results: list, base: scenario_mod.Scenario, runs: int, changes: dict) -> dict:
    """The per-frame averages and their verdict (module docstring)."""
    t = np.nanmean(np.array([r[0] for r in results]), axis=0)
    out = {"scenario": base.name, "source": base.source, "runs": runs, "first_seed": base.seed,
           "set": {k.replace("__", "."): v for k, v in changes.items()}, "frames": int(len(t)),
           "dof": DOF, "confidence": CONFIDENCE, "band_for_runs": list(band(runs)), "per_frame": {"t_s": t.tolist()}}
    for name, col in (("nees", 1), ("nis", 2)):
        values = np.array([r[col] for r in results], float)
        count, mean, lo, hi = _averaged(values)
        judged = np.isfinite(mean)
        inside = judged & (mean >= lo) & (mean <= hi)
        n_all = int(np.isfinite(values).sum())
        out[name] = {
            "frames_judged": int(judged.sum()),
            "fraction_in_band": float(inside.sum() / judged.sum()) if judged.any() else None,
            "fraction_above": float((judged & (mean > hi)).sum() / judged.sum()) if judged.any() else None,
            "fraction_below": float((judged & (mean < lo)).sum() / judged.sum()) if judged.any() else None,
            # every (run, frame) value pooled: the mean, for reference (its samples are correlated)
            "mean": float(np.nanmean(values)) if n_all else None,
            "median_of_averages": float(np.nanmedian(mean)) if judged.any() else None,
        }
        out["per_frame"].update({f"{name}_runs": count.tolist(), f"{name}_average": mean.tolist(),
                                 f"{name}_low": lo.tolist(), f"{name}_high": hi.tolist()})
    return out


def write(summary: dict, out: Path) -> None:
    """``frames.csv``, ``summary.json`` (without the per-frame columns) and ``consistency.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    pf = summary["per_frame"]
    columns = list(pf)
    with open(out / "frames.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["frame", *columns])
        for k in range(summary["frames"]):
            w.writerow([k, *(_cell(pf[c][k]) for c in columns)])
    (out / "summary.json").write_text(json.dumps({k: v for k, v in summary.items() if k != "per_frame"}, indent=2) + "\n",
                                      encoding="utf-8")
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for ax, name in zip(axes, ("nees", "nis")):
        t = np.array(pf["t_s"])
        ax.fill_between(t, pf[f"{name}_low"], pf[f"{name}_high"], color="0.85", label=f"95 % band ({summary['runs']} runs)")
        ax.plot(t, pf[f"{name}_average"], "b.-", ms=3, lw=0.8, label=f"average {name.upper()}")
        ax.axhline(DOF, color="k", lw=0.5)
        ax.set_yscale("log")
        frac = summary[name]["fraction_in_band"]
        ax.set_ylabel(f"{name.upper()} ({DOF} dof)")
        ax.set_title(f"{name.upper()}: {'-' if frac is None else f'{100 * frac:.0f} %'} of the frames in the band",
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("time [s]")
    changes = ", ".join(f"{k} = {v}" for k, v in summary["set"].items())
    fig.suptitle(f"{summary['scenario']}: {summary['runs']} Monte-Carlo runs" + (f" ({changes})" if changes else ""),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "consistency.png", dpi=110)
    plt.close(fig)


def _cell(x) -> str:
    return "" if isinstance(x, float) and not math.isfinite(x) else repr(x) if isinstance(x, float) else str(x)


def table(summary: dict) -> str:
    """The verdict as plain text, one line per statistic."""
    lines = [f"{summary['scenario']}: {summary['runs']} runs x {summary['frames']} frames, seeds {summary['first_seed']}-"
             f"{summary['first_seed'] + summary['runs'] - 1}"
             + (f", set {', '.join(f'{k} = {v}' for k, v in summary['set'].items())}" if summary["set"] else "")
             + f"; band for {summary['runs']} runs: {summary['band_for_runs'][0]:.2f}-{summary['band_for_runs'][1]:.2f}"]
    for name in ("nees", "nis"):
        s = summary[name]
        if not s["frames_judged"]:
            lines.append(f"{name.upper()}: no frame tracked in 2 runs")
            continue
        lines.append(f"{name.upper()}: {100 * s['fraction_in_band']:.1f} % of {s['frames_judged']} frames in the band "
                     f"({100 * s['fraction_above']:.1f} % above, {100 * s['fraction_below']:.1f} % below); "
                     f"median average {s['median_of_averages']:.2f}, pooled mean {s['mean']:.2f} ({DOF} dof)")
    return "\n".join(lines)
