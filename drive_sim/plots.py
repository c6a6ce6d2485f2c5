"""The drive at a glance: a small PNG beside the recording (matplotlib, headless Agg).

Three panels over the drive's time [s]: each solver's (and the filter's) position
error [cm] on a log scale, each solver's running fix rate [%], and the lamps each
solver used. Written by ``drive-sim run`` as ``NAME.png`` next to ``NAME.rrd``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drive_sim.step import StepResult
from positioning.records import Fix

FIGURE_IN = (8.0, 6.0)  # figure size [in]
DPI = 100  # 800 x 600 px


@dataclass
class DriveSeries:
    """Per-frame numbers for the PNG, collected step by step (``add``)."""

    t_s: list[float] = field(default_factory=list)
    error_m: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # name -> (t [s], |error| [m])
    fixed: dict[str, list[bool]] = field(default_factory=dict)  # solver -> fixed on each frame
    lamps_used: dict[str, list[int]] = field(default_factory=dict)  # solver -> lamps in the fix (0: no fix)

    def add(self, step: StepResult) -> None:
        self.t_s.append(float(step.t_s))
        for name, err in step.errors_m.items():
            self.error_m.setdefault(name, []).append((float(step.t_s), float(np.linalg.norm(err))))
        for name, result in step.fixes.items():
            ok = isinstance(result, Fix)
            self.fixed.setdefault(name, []).append(ok)
            self.lamps_used.setdefault(name, []).append(len(result.lamps_used) if ok else 0)


def write_png(path: str | os.PathLike, series: DriveSeries, title: str) -> Path:
    """Draw ``series`` into ``path`` (PNG, 800 x 600 px); returns the path."""
    import matplotlib

    matplotlib.use("Agg")  # no display: render to a file
    import matplotlib.pyplot as plt

    from drive_sim.record import colour_of

    def colour(name):
        return tuple(c / 255 for c in colour_of(name))

    t = np.asarray(series.t_s)
    fig, (ax_err, ax_rate, ax_lamps) = plt.subplots(3, 1, figsize=FIGURE_IN, dpi=DPI, sharex=True,
                                                    gridspec_kw={"height_ratios": [2, 1, 1]})
    for name, rows in series.error_m.items():
        ts, err = np.asarray(rows).T
        ax_err.plot(ts, np.maximum(err * 100, 1e-3), ".-", ms=3, lw=1, color=colour(name), label=name)
    ax_err.set_yscale("log")
    ax_err.set_ylabel("error [cm]")
    ax_err.set_title(title)
    for name, fixed in series.fixed.items():
        rate = np.cumsum(fixed) / np.arange(1, len(fixed) + 1)
        ax_rate.plot(t[:len(rate)], rate * 100, lw=1.5, color=colour(name), label=name)
        ax_lamps.plot(t[:len(fixed)], series.lamps_used[name], lw=1, color=colour(name), label=name)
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
