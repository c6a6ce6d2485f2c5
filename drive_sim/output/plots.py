"""The drive at a glance: a small PNG beside the recording (matplotlib, headless Agg).

Three panels over the drive's time [s]: each solver's (and the filter's) position
error [cm] on a log scale, each solver's running fix rate [%], and the lamps each
solver used. Written by ``drive-sim run`` as ``NAME.png`` next to ``NAME.rrd``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from drive_sim.run.step import StepResult
from positioning.records import Fix

FIGURE_IN = (8.0, 6.0)  # figure size [in]
DPI = 100  # 800 x 600 px


class DriveSeries:
    """Per-frame numbers for the PNG, collected step by step (``add``) into arrays
    allocated once per drive (a long drive costs a few bytes per frame and solver).

    t_s : (n,) receiver time of each frame [s] (NaN: frame not run or dropped)
    error_m : name -> (n,) |fix - truth| [m] (NaN: no fix)
    outcome : solver -> (n,) 1 fixed, 0 failed, -1 not attempted
    lamps_used : solver -> (n,) lamps in the fix (0 without one)
    """

    def __init__(self, n_frames: int):
        self.n = int(n_frames)
        self.t_s = np.full(self.n, np.nan)
        self.error_m: dict[str, np.ndarray] = {}
        self.outcome: dict[str, np.ndarray] = {}
        self.lamps_used: dict[str, np.ndarray] = {}

    def _row(self, table: dict, name: str, fill, dtype) -> np.ndarray:
        if name not in table:
            table[name] = np.full(self.n, fill, dtype=dtype)
        return table[name]

    def add(self, step: StepResult) -> None:
        k = int(step.index)
        self.t_s[k] = step.t_s
        for name, err in step.errors_m.items():
            self._row(self.error_m, name, np.nan, np.float32)[k] = np.linalg.norm(err)
        for name, result in step.fixes.items():
            ok = isinstance(result, Fix)
            self._row(self.outcome, name, -1, np.int8)[k] = int(ok)
            self._row(self.lamps_used, name, 0, np.int16)[k] = len(result.lamps_used) if ok else 0


def write_png(path: str | os.PathLike, series: DriveSeries, title: str) -> Path:
    """Draw ``series`` into ``path`` (PNG, 800 x 600 px); returns the path."""
    import matplotlib

    matplotlib.use("Agg")  # no display: render to a file
    import matplotlib.pyplot as plt

    from drive_sim.output.record import colour_of

    def colour(name):
        return tuple(c / 255 for c in colour_of(name))

    t = series.t_s
    fig, (ax_err, ax_rate, ax_lamps) = plt.subplots(3, 1, figsize=FIGURE_IN, dpi=DPI, sharex=True,
                                                    gridspec_kw={"height_ratios": [2, 1, 1]})
    for name, err in series.error_m.items():
        ok = np.isfinite(err)
        ax_err.plot(t[ok], np.maximum(err[ok] * 100, 1e-3), ".-", ms=3, lw=1, color=colour(name), label=name)
    ax_err.set_yscale("log")
    ax_err.set_ylabel("error [cm]")
    ax_err.set_title(title)
    for name, outcome in series.outcome.items():
        tried = outcome >= 0
        rate = np.cumsum(outcome[tried] == 1) / np.arange(1, tried.sum() + 1)  # running fraction of frames fixed
        ax_rate.plot(t[tried], rate * 100, lw=1.5, color=colour(name), label=name)
        ax_lamps.plot(t[tried], series.lamps_used[name][tried], lw=1, color=colour(name), label=name)
    ax_rate.set_ylabel("fix rate [%]")
    ax_rate.set_ylim(-5, 105)
    ax_lamps.set_ylabel("lamps used")
    ax_lamps.set_xlabel("time [s]")
    for ax in (ax_err, ax_rate, ax_lamps):
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.tight_layout()
    path = Path(path)
    partial = path.with_name(f"{path.stem}.partial.png")  # never a half-written NAME.png
    fig.savefig(partial, dpi=DPI, format="png")
    plt.close(fig)
    os.replace(partial, path)
    return path
