"""``drive-sim``: the thin command layer (argument parsing only) over library calls.

Bad input (a scenario or observation file that cannot be used, a bad option) prints
one line ``drive-sim: error: <where>: <what>`` and exits with code 2, leaving nothing
half-written.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("RERUN_ANALYTICS", "0")  # no network here; never phone home


class InputError(ValueError):
    """Bad user input: one line, exit code 2."""


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drive-sim",
        description="VLC street-light vehicle positioning with rolling-shutter cameras: simulate, solve, record.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("render", help="render both cameras' frames at one instant (PNG + truth.json)")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--at-s", type=_positive_float, default=0.0, help="frame start time [s] (default 0)")
    p.add_argument("--out", required=True, help="output directory")

    p = sub.add_parser("solve", help="position every frame of an observation file (OBS.json -> FIXES.json)")
    p.add_argument("obs", help="observation JSON file")
    p.add_argument("--out", required=True, help="fixes JSON file to write")
    p.add_argument("--solvers", default="paper_dlt,rig", help="comma-separated solver names (default paper_dlt,rig)")

    p = sub.add_parser("run", help="drive a scenario end to end and record it")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", help="recording path (default recordings/NAME.rrd)")
    p.add_argument("--metrics", help="metrics JSON path (default: none)")
    p.add_argument("--frames", type=_positive_int, help="stop after N frames")
    p.add_argument("--no-record", action="store_true", help="do not write a recording")
    p.add_argument("--obs", help="also write what the receiver was given as OBS.json (for drive-sim solve)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("bench", help="time each stage at full resolution")
    p.add_argument("--scenario", default=None, help="scenario TOML (default scenarios/paper_table1.toml geometry)")
    p.add_argument("--repeats", type=_positive_int, default=20, help="frames timed per stage")
    p.add_argument("--stages", default="all", help="comma-separated: render,reference,detect,solve (default all)")
    p.add_argument("--out", default=None, help="write the figures as JSON here")

    p = sub.add_parser("compare", help="rig solver vs PoseLib on the same projected observations")
    p.add_argument("--frames", type=_positive_int, default=200, help="frames compared")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from drive_sim.scenario import ScenarioError
    from positioning.obsfile import ObsFileError

    try:
        if args.command == "render":
            from drive_sim import render

            render.render_command(args.scenario, args.at_s, args.out)
        elif args.command == "solve":
            from positioning import obsfile

            obsfile.solve_file(args.obs, args.out, tuple(s for s in args.solvers.split(",") if s))
        elif args.command == "run":
            from drive_sim import loop

            return loop.run_command(args)
        elif args.command == "bench":
            from drive_sim import bench

            bench.bench_command(args)
        elif args.command == "compare":
            from drive_sim import compare

            compare.compare_command(args)
    except KeyboardInterrupt:
        # the recorder keeps what it flushed as NAME.partial.rrd; no final file is written
        print("drive-sim: interrupted (a recording in progress is kept as NAME.partial.rrd)", file=sys.stderr)
        return 130
    except (ScenarioError, ObsFileError, InputError) as exc:
        print(f"drive-sim: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
