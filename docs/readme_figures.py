"""The documents' figures that come from committed data, rewritten in place.

    .venv/bin/python docs/readme_figures.py [--check]

Each block of a page of ``PAGES`` (``README.md``, ``docs/vlc.md``, ``docs/results.md``)
between ``<!-- generated: NAME ... -->`` and ``<!-- end generated -->`` is rewritten
from the data it names (``make docs`` first writes that data); each block is on one
page:

- ``default-drive`` (README.md): the default drive as ``make run`` drives it, from
  ``docs/default.metrics.json`` (``drive-sim run scenarios/default.toml --metrics ...``);
- ``schedule-drive`` (README.md): the same drive with an exposure schedule, from
  ``docs/exposure_schedule.metrics.json`` (``scenarios/exposure_schedule.toml``);
- ``schedules`` (docs/schedules.md): ``drive-sim schedules``' table, from
  ``docs/schedules/summary.csv``;
- ``check`` (README.md): what ``drive-sim run scenarios/default.toml --check`` prints
  for that drive, its ``[[check]]`` bounds evaluated on the same file;
- ``ids`` (docs/vlc.md): decoded IDs against the truth oracle on that drive, from
  ``docs/default.metrics.json`` and ``docs/default_truth.metrics.json``
  (``docs/default_truth.toml``: the same drive with ``ids = "truth"``);
- ``report`` (docs/results.md): the verdict counts of ``docs/REPORT.md``, from
  ``docs/sweeps/``.

``--check``: change nothing, exit 1 if a block differs from what the data gives (the
test suite runs this).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
README = DOCS.parent / "README.md"
PAGES = (README, DOCS / "vlc.md", DOCS / "results.md", DOCS / "schedules.md")  # the pages with generated blocks
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+)[^>]*-->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def _metrics(name: str) -> dict:
    return json.loads((DOCS / name).read_text(encoding="utf-8"))


def _cm(x) -> str:
    return "–" if x is None else f"{100 * x:.2f}"


def default_drive(scenario: str = "default") -> str:
    m = _metrics(f"{scenario}.metrics.json")
    lines = [f"`drive-sim run scenarios/{scenario}.toml --metrics docs/{scenario}.metrics.json`: {m['frames']} frames, "
             f"seed {m['seed']}, speedometer bias {100 * m['speedometer_bias_fraction']:+.0f} %; errors are the 3D "
             "distance between the fix and the true vehicle origin at the frame's time.", "",
             "| solver | fix rate | mean | p95 | max | mean abs x / y / z | failures |", "|---|---|---|---|---|---|---|"]
    for name, s in m["solvers"].items():
        e = s["error_m"]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(s["failures"].items(), key=lambda kv: -kv[1])) or "–"
        lines.append(f"| `{name}` | {100 * s['fix_rate']:.1f} % | {_cm(e['mean'])} cm | {_cm(e['p95'])} cm | "
                     f"{_cm(e['max'])} cm | {_cm(e['mean_abs_x'])} / {_cm(e['mean_abs_y'])} / {_cm(e['mean_abs_z'])} cm "
                     f"| {fails} |")
    return "\n".join(lines) + "\n"


def ids() -> str:
    lines = ["| ids | time to first fix | rig fix rate (after first fix) | rig mean / p95 / max | Kalman p95 | "
             "decoded lamps | wrong IDs used | associated | rejected |", "|---|---|---|---|---|---|---|---|---|"]
    for label, name in (("`decode`", "default.metrics.json"), ("`truth` (oracle)", "default_truth.metrics.json")):
        m = _metrics(name)
        rig, kal, i = m["solvers"]["rig"], m["solvers"]["kalman"], m["ids"]
        e = rig["error_m"]
        decoding = i["mode"] == "decode"
        cells = [label, f"{i['time_to_first_fix_s']:g} s" if decoding else "0 s",
                 f"{100 * rig['fix_rate']:.1f} % ({100 * i['fix_rate_after_first_fix']:.1f} %)" if decoding
                 else f"{100 * rig['fix_rate']:.1f} %",
                 f"{_cm(e['mean'])} / {_cm(e['p95'])} / {_cm(e['max'])} cm", f"{_cm(kal['error_m']['p95'])} cm"]
        cells += ([f"{i['decoded_lamps']}, {i['decode_wrong']} wrong", f"{100 * i['used_wrong_fraction']:.3f} %",
                   str(i["associated"]), str(i["rejected"])] if decoding else ["–"] * 4)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def check() -> str:
    sys.path.insert(0, str(DOCS.parent))
    from drive_sim.run import checks
    from drive_sim.world.scenario import load

    outcomes = checks.evaluate(load(DOCS.parent / "scenarios" / "default.toml").check, _metrics("default.metrics.json"))
    return "\n".join(["```", "$ drive-sim run scenarios/default.toml --check", "...",
                      *(o.line() for o in outcomes), "```"]) + "\n"


def report() -> str:
    sys.path.insert(0, str(DOCS.parent))
    from drive_sim.studies import sweep, sweep_report

    return sweep_report.headline(sweep.SWEEPS, DOCS / "sweeps")


def schedule_drive() -> str:
    return default_drive("exposure_schedule")


def schedules() -> str:
    import csv

    sys.path.insert(0, str(DOCS.parent))
    from drive_sim.studies.schedules import table

    def value(k, v):
        if k == "phase":
            return v
        return None if v == "" else (int(v) if k in ("share", "frames") else float(v))

    with open(DOCS / "schedules" / "summary.csv", encoding="utf-8") as f:
        rows = [{k: value(k, v) for k, v in r.items()} for r in csv.DictReader(f)]
    return table(rows) + "\n"


MAKERS = {"default-drive": default_drive, "schedule-drive": schedule_drive, "check": check, "ids": ids,
          "report": report, "schedules": schedules}


def render(text: str) -> str:
    """``text`` (a page of ``PAGES``) with every generated block rewritten."""
    def fill(m):
        return m.group(1) + MAKERS[m.group("name")]() + m.group(4)

    return BLOCK.sub(fill, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a page is not what the data gives")
    args = ap.parse_args(argv)
    stale = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        new = render(text)
        if new != text:
            stale.append(page.relative_to(DOCS.parent))
            if not args.check:
                page.write_text(new, encoding="utf-8")
    if args.check and stale:
        print(f"{', '.join(map(str, stale))}: a generated block is stale (run `make docs` or docs/readme_figures.py)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
