"""Figures, per-sweep reports and ``docs/REPORT.md``: the claims of ``drive_sim.studies.claims``
judged on the sweeps' published data (``drive_sim.studies.sweep``).

``docs/REPORT.md`` is a pure function of ``docs/sweeps/NAME/summary.csv``,
``meta.json`` and (``ids``) ``paired.csv``, committed with it, and of
``docs/vlc_decode.json``: ``drive-sim sweep report`` on a fresh clone gives it byte for
byte. A report made of ``--quick`` sweeps says so in its header and on every verdict:
quick sweeps have 4x larger pixels and few positions, so they judge trends, not the
paper's centimetres.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from drive_sim.studies import claims
from positioning.textfile import write_text_atomic

# The sample rows these plots read are drive_sim.studies.sweep.Sample records (by field
# name); not imported: the sweep module imports this one to write its report.

# solver -> (colour, label): compensated solid, uncompensated the same colour, light
STYLE = {
    "paper_dlt": ("tab:blue", "paper DLT, compensated"),
    "paper_dlt_uncompensated": ("lightsteelblue", "paper DLT, uncompensated"),
    "rig": ("tab:red", "rig solver, compensated"),
    "rig_uncompensated": ("lightsalmon", "rig solver, uncompensated"),
    "kalman": ("tab:green", "Kalman (rig fixes)"),
    "dlt": ("tab:gray", "single-camera DLT"),
}


_rows, _series = claims.rows_of, claims.series


def plot(sweep, summary: list[dict], samples: list, path: Path) -> None:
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


def _plot_distance(plt, samples: list, path: Path) -> None:
    """Fig. 12 (a) without and (b) with compensation: X and Y error along the road."""
    fig, axes = plt.subplots(3, 1, figsize=(11, 10), sharex=True)
    pairs = ((axes[0], ("paper_dlt_uncompensated", "rig_uncompensated"), "(a) without compensation"),
             (axes[1], ("paper_dlt", "rig"), "(b) with compensation"))
    for ax, solvers, title in pairs:
        for solver in solvers:
            rows = [r for r in samples if r.solver == solver]
            y = np.array([r.position_y_m for r in rows])
            colour, label = STYLE[solver]
            ax.plot(y, 100 * np.array([r.error_x_m for r in rows]), ":", color=colour, label=f"{label}: X error")
            ax.plot(y, 100 * np.array([r.error_y_m for r in rows]), "-", color=colour, label=f"{label}: Y error")
        ax.set_title(title)
        ax.set_ylabel("error [cm]")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    rows = [r for r in samples if r.solver == "rig"]
    axes[2].plot([r.position_y_m for r in rows], [100 * r.crlb_m for r in rows], "k-", label="CRLB (measured centroid noise)")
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


# --- reading the data --------------------------------------------------------------------

TEXT_COLUMNS = ("sweep", "variant", "variant_a", "variant_b", "solver", "compensated", "failures")


def read_summary(path: Path) -> list[dict]:
    """A sweep's CSV (summary.csv, paired.csv) back as dicts: numbers as float, the
    text columns as text."""
    out = []
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            conv = {}
            for k, v in row.items():
                try:
                    conv[k] = v if k in TEXT_COLUMNS else float(v)
                except ValueError:
                    conv[k] = v
            out.append(conv)
    return out


def load(names, data_dir: Path) -> tuple[claims.Sweeps, dict[str, dict]]:
    """The published data of every sweep of ``names`` found in ``data_dir``
    (``NAME/summary.csv`` and ``NAME/meta.json``, ``NAME/paired.csv`` where the sweep
    pairs its runs) and their metas."""
    summaries, paired, metas = {}, {}, {}
    for name in names:
        d = Path(data_dir) / name
        if (d / "summary.csv").exists() and (d / "meta.json").exists():
            summaries[name] = read_summary(d / "summary.csv")
            metas[name] = json.loads((d / "meta.json").read_text(encoding="utf-8"))
            if (d / "paired.csv").exists():
                paired[name] = read_summary(d / "paired.csv")
    return claims.Sweeps(summaries, paired), metas


# --- the reports -------------------------------------------------------------------------

def _judge(claim: claims.Claim, data: claims.Sweeps) -> list[tuple[claims.Algorithm, claims.Judgement | None]]:
    return [(algo, claim.judge(data, algo)) for algo in claim.columns]


def _quick(claim: claims.Claim, metas: dict) -> bool:
    return any(metas.get(n, {}).get("quick") for n in claim.sweeps)


def _note(n: claims.Note) -> str:
    return n.text if n.computed else f"*interpretation:* {n.text}"


def sweep_markdown(sweep, summary: list[dict], meta: dict, png: str, paired: list[dict] | None = None) -> str:
    """The short report of one sweep: figure, the paper's claim, the verdicts, the table."""
    label = f"QUICK ({meta['quick_note']})" if meta["quick"] else "full"
    data = claims.Sweeps({sweep.name: summary}, {sweep.name: paired} if paired else {})
    lines = [f"# drive-sim sweep {sweep.name} ({sweep.figure}) -- {label}", "",
             f"![{sweep.name}]({png})", "", f"**The paper:** {sweep.claim}", "",
             f"{meta['tasks']} tasks, {meta['frames']} frames, {meta['wall_s']} s wall time ({meta['executor']}"
             f"{_machine(meta)}).", ""]
    for c in claims.CLAIMS:
        if sweep.name not in c.sweeps:
            continue
        for algo, j in _judge(c, data):
            if j is not None:
                lines.append(f"- **{j.verdict}** (claim {c.number}, {c.where}, {algo.label}): {c.short} -- {j.numbers}")
    lines += ["", summary_table(summary), ""]
    return "\n".join(lines)


def _machine(meta: dict) -> str:
    """', on N cores at load L': what the wall time was measured on (older runs: nothing)."""
    m = meta.get("machine")
    if not m:
        return ""
    return f", {m['cpus']} cores, load average {m['load_start']:g} at the start, {m['load_end']:g} at the end"


def _provenance(meta: dict) -> str:
    """'code 1a2b3c4 (with uncommitted changes), 2026-12-22': what made the data."""
    code = meta.get("code") or {}
    parts = []
    if code.get("commit"):
        parts.append(f"code {code['commit']}" + (" with uncommitted changes" if code.get("dirty") else ""))
    if meta.get("date_utc"):
        parts.append(f"run {meta['date_utc']}")
    return "; ".join(parts) if parts else "code and date not recorded"


def _count(results: list[str]) -> str:
    order = (claims.REPRODUCED, claims.NOT_REPRODUCED, claims.NOT_APPLICABLE, NOT_RUN)
    return ", ".join(f"{results.count(v)} {v}" for v in order if results.count(v))


NOT_RUN = "not run yet"


def _verdict_cell(j: claims.Judgement | None, quick: bool) -> str:
    if j is None:
        return NOT_RUN
    return f"**{j.verdict}**" + (" (quick)" if quick else "")


def _differences(data: claims.Sweeps, docs_dir: Path) -> list[str]:
    """Where the simulator and the paper differ, each with the numbers that show it."""
    out = []
    dlt = []
    s, v = claims.open_sweep(data, "speed", claims.BIASED)
    if v is not None:
        x, _ = claims.series(s, v, "rig", "mean_m")
        top = float(x[-1])
        dlt.append(f"at {top:g} km/h with the speedometer 10 % high the paper DLT's mean error is "
                   f"{claims.cm(claims.value_at(s, v, 'paper_dlt', top, 'mean_m'))} cm, the rig solver's "
                   f"{claims.cm(claims.value_at(s, v, 'rig', top, 'mean_m'))} cm on the same frames (speed sweep)")
    indoor, room = claims.open_sweep(data, "indoor", claims.ROOM)
    _, raised = claims.open_sweep(data, "indoor", claims.RAISED_ROOM)
    if room is not None:
        rows = claims.rows_of(indoor, room, "paper_dlt")
        frames = sum(int(r["frames"]) for r in rows)
        dlt.append(f"in §5's room, where every effective point is exactly coplanar, it refuses "
                   f"{claims.failure_count(rows, 'degenerate')} of {frames} frames as degenerate")
    if raised is not None:
        rows = [r for r in claims.rows_of(indoor, raised, "paper_dlt") if claims.positioned(r)]
        if rows:
            dlt.append(f"with the second camera 0.3 m higher it positions at {claims.cm(min(float(r['mean_m']) for r in rows))}-"
                       f"{claims.cm(max(float(r['mean_m']) for r in rows))} cm")
    if dlt:
        text = "; ".join(dlt)
        out.append("- **The paper's fused DLT is poorly conditioned here.** " + text[0].upper() + text[1:] + ". *Interpretation:* "
                   "every lamp stands at one height and the cameras are 0.3 m apart in height, so the effective points "
                   "of Eq. 18 are nearly coplanar and its 12-unknown DLT is ill-conditioned (DESIGN.md, measured on "
                   "projected points); the rig solver, which knows the intrinsics and the mounting, has 6 unknowns.")
    vlc = docs_dir / "vlc_decode.json"
    if vlc.exists():
        d = json.loads(vlc.read_text(encoding="utf-8"))
        long = [r for r in d.values() if r["exposure_rows"] > 3]
        one = [r for r in d.values() if r["exposure_rows"] == 1]
        if long and one:
            rows = long[0]["exposure_rows"]
            reach = max((r["distance_m"] for r in one if r["decode_rate"] >= 1.0), default=float("nan"))
            out.append(f"- **The paper's exposure wipes out VLC stripes.** At an exposure of {rows} rows (Table 1's "
                       f"1/2000 s) the stripe decoder decodes {100 * max(r['decode_rate'] for r in long):g} % of its trials at "
                       f"{min(r['distance_m'] for r in long):g}-{max(r['distance_m'] for r in long):g} m; at one row, "
                       f"every trial out to {reach:g} m (`docs/vlc_decode.json`, `docs/vlc_decode.py`). The paper "
                       "assumes the IDs known; its scenarios here keep `ids = \"truth\"`, and the `ids` sweep decodes "
                       "them on the default drive at a one-row exposure (claim 17).")
    halo = []
    if room is not None:
        _, noise = claims.series(indoor, room, "rig", "centroid_noise_px")
        if np.any(np.isfinite(noise)):
            halo.append(f"indoors the measured centroid error stays at {np.nanmin(noise):.3f}-{np.nanmax(noise):.3f} "
                        "px at every level with detections")
    s, v = claims.open_sweep(data, "blooming")
    if v is not None:
        lo, hi, n0, n1 = claims.ends(s, v, "rig", "centroid_noise_px")
        halo.append(f"on the street it goes from {n0:.2f} px at level {lo:g} to {n1:.2f} px at level {hi:g}")
    if halo:
        text = "; ".join(halo)
        out.append("- **Blooming.** " + text[0].upper() + text[1:] + ". *Interpretation:* the renderer's halo is symmetric about "
                   "each lamp, so it does not move centroids as the paper's real images did (Fig. 22); positions are "
                   "lost where saturated discs merge.")
    return out


def _headline(judged: dict, metas: dict) -> list[str]:
    """The claims counted, the paper's and the project's apart, and the QUICK warning."""
    paper = [c for c in claims.CLAIMS if c.origin == "paper"]
    ours = [c for c in claims.CLAIMS if c.origin == "project"]

    def tally(cs, algo):
        return [(j.verdict if j is not None else NOT_RUN) for c in cs for a, j in judged[c.number]
                if a is algo or a is claims.DETECTOR]

    lines = [f"**The paper's claims: {len(paper)}.** Each is judged on the paper's own algorithm (its fused "
             "two-camera DLT with its compensation, `paper_dlt`) and on the project's rig solver (`rig`: the same two "
             "cameras and compensation, 6 unknowns, a solver that reaches the CRLB). "
             f"Paper DLT: {_count(tally(paper, claims.PAPER))}. Rig solver: {_count(tally(paper, claims.RIG))}.", "",
             f"**The project's claims: {len(ours)}** (rig solver): {_count(tally(ours, claims.RIG))}.", ""]
    quick = [n for n, m in metas.items() if m["quick"]]
    if quick:
        note = metas[quick[0]]["quick_note"]
        lines += [f"**QUICK DATA.** {len(quick)} of the {len(metas)} sweeps here ran with {note} "
                  f"({', '.join(quick)}). Their verdicts judge trends; the paper's numbers need the full sweeps "
                  "(`make sweeps`).", ""]
    return lines


def headline(specs: dict, data_dir: Path) -> str:
    """The report's verdict counts (and QUICK warning) alone, for docs/results.md."""
    data, metas = load(specs, data_dir)
    return "\n".join(_headline({c.number: _judge(c, data) for c in claims.CLAIMS}, metas)).rstrip() + "\n"


def build_report(specs: dict, data_dir: Path, docs_dir: Path | None = None) -> str:
    """``docs/REPORT.md``'s text from the data published in ``data_dir`` for the sweeps
    of ``specs`` (name -> ``sweep.SweepSpec``); ``docs_dir`` (default data_dir's parent)
    holds the other data it cites (``vlc_decode.json``). A pure function of those files."""
    data_dir = Path(data_dir)
    docs_dir = data_dir.parent if docs_dir is None else Path(docs_dir)
    data, metas = load(specs, data_dir)
    judged = {c.number: _judge(c, data) for c in claims.CLAIMS}
    lines = ["# Does the paper hold? Do & Yoo (2017) against the simulator", "",
             "The claims of Do & Yoo (2017), *Visible light communication based vehicle positioning using LED street "
             "light and rolling shutter CMOS sensors* (§4.3, §5, §6), judged on the sweeps of `drive-sim sweep NAME` "
             "(`drive_sim/studies/sweep.py`). The rules are `drive_sim/studies/claims.py`; this file is `drive-sim sweep report` "
             "run on the data committed in `docs/sweeps/` (a test checks it is, byte for byte), and `make sweeps` "
             "regenerates that data.", ""] + _headline(judged, metas)
    lines += ["How the rules read the paper's words: \"the same\", \"stable\", \"almost identical\": every value "
              f"within {100 * claims.TOLERANCE:g} % of the others, or within {1000 * claims.FLOOR_M:g} mm; \"increase\", "
              f"\"decrease\": a change of at least {100 * claims.TOLERANCE:g} % and at least {1000 * claims.FLOOR_M:g} mm "
              "from the first to the last value of the sweep. Numbers are in centimetres, three significant "
              "digits.", "",
              "## The claims", "",
              "| # | claim | where | paper DLT | rig solver |", "|---|---|---|---|---|"]
    for c in claims.CLAIMS:
        cells = {a.key: _verdict_cell(j, _quick(c, metas)) for a, j in judged[c.number]}
        if "detector" in cells:
            cells = {"paper": cells["detector"] + " (detector)", "rig": cells["detector"] + " (detector)"}
        tag = "" if c.origin == "paper" else " (project)"
        lines.append(f"| {c.number} | {c.short}{tag} | {c.where} | {cells.get('paper', '-')} | {cells.get('rig', '-')} |")
    lines += ["", "## Each claim", ""]
    for c in claims.CLAIMS:
        lines += [f"### {c.number}. {c.short} ({c.where})", ""]
        if c.quote:
            lines += [f"> {c.quote}", ""]
        else:
            lines += ["(The project's claim, not the paper's.)", ""]
        lines += [f"- **Metric:** {c.metric}.", f"- **Rule:** {c.rule}.", f"- **Why this rule:** {c.reading}."]
        for algo, j in judged[c.number]:
            if j is None:
                lines.append(f"- **{algo.label}: {NOT_RUN}** (needs `drive-sim sweep {c.sweeps[0]}`)")
                continue
            tag = " (quick data)" if _quick(c, metas) else ""
            lines.append(f"- **{algo.label}: {j.verdict}**{tag}. {j.numbers}.")
            lines += [f"  - {_note(n)}" for n in j.notes]
        lines.append("")
    lines += ["## Rules whose form differs from the obvious reading", "",
              "- Every claim of the paper is judged on two solvers: its sentences are about its fused DLT, which is "
              "poorly conditioned on this road (below), so each is also judged on the rig solver, which sees the same "
              "frames through the same two cameras with the same compensation.",
              f"- The words \"the same\", \"increase\" and \"decrease\" are read with one tolerance, "
              f"{100 * claims.TOLERANCE:g} % and {1000 * claims.FLOOR_M:g} mm, in every rule: a reading of the words, not a "
              "measured scatter; a trend is read from the first to the last value of the sweep."]
    lines += [f"- Claim {c.number} ({c.short}): {c.differs}" for c in claims.CLAIMS if c.differs]
    lines += ["", "## Where this simulator and the paper differ", ""] + _differences(data, docs_dir)
    lines += ["", "## Sentences of the paper not judged here", ""]
    lines += [f"- {where}: {what} -- {why}." for where, what, why in claims.NOT_JUDGED]
    lines += ["", "## Sweeps", ""]
    for name, spec in specs.items():
        if name not in metas:
            continue
        meta = metas[name]
        label = "quick" if meta["quick"] else "full"
        command = f"drive-sim sweep {name}" + (" --quick" if meta["quick"] else "")
        lines += [f"### {name} ({spec.figure}), {label}", "",
                  f"`{command}`: {meta['tasks']} tasks, {meta['frames']} frames in {meta['wall_s']} s "
                  f"({meta['executor']}{_machine(meta)}); {_provenance(meta)}.", "",
                  f"**The paper:** {spec.claim}", "", f"![{name}](sweeps/{name}/{name}.png)", ""]
        if spec.figure == "beyond the paper":
            lines += [beyond_table(data[name]), ""]
    missing = [n for n in specs if n not in metas]
    if missing:
        lines += [f"Not run yet: {', '.join(missing)}.", ""]
    return "\n".join(lines)


def beyond_table(summary: list[dict]) -> str:
    """A sweep beyond the paper in short: per point the rig fixes' and the Kalman stage's
    mean and maximum error [cm] and the rig's fix rate."""
    lines = ["| variant | value | rig fix rate | rig mean / max cm | Kalman mean / max cm |", "|---|---|---|---|---|"]
    points = list(dict.fromkeys((r["variant"], float(r["value"])) for r in summary))
    for variant, value in points:
        at = {r["solver"]: r for r in summary if r["variant"] == variant and float(r["value"]) == value}
        rig, kal = at.get("rig"), at.get("kalman")

        def pair(r):
            return "-" if r is None else f"{claims.cm(r['mean_m'])} / {claims.cm(r['max_m'])}"

        rate = "-" if rig is None else f"{100 * float(rig['fix_rate']):.0f} %"
        lines.append(f"| {variant} | {value:g} | {rate} | {pair(rig)} | {pair(kal)} |")
    return "\n".join(lines)


def gather(specs: dict, data_dir: Path, out: Path, docs_dir: Path | None = None) -> Path:
    """Write ``build_report`` to ``out`` (whole or not at all); returns ``out``."""
    out = Path(out)
    write_text_atomic(out, build_report(specs, data_dir, docs_dir))
    return out
