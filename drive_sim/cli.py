"""``drive-sim``: the thin command layer over library calls.

Each ``_cmd_*`` function turns parsed arguments into one library call
(``loop.run_scenario``, ``render.write_frames``, ``obsfile.solve_file``,
``bench.run_bench``, ``compare.compare``, ``positioning.vlc.photo.decode_photo``) and
prints its summary table (the tables are here too); library modules never see
argparse objects.

Bad input (a scenario or observation file that cannot be used, a bad option, an
output path that cannot be written: each command declares its output options with
its parser, ``outputs`` and ``output_dirs``, checked before anything else) prints one
line ``drive-sim: error: <where>: <what>`` and exits with code 2, leaving nothing
half-written. The flags are this module's: library errors name scenario keys, files
and parameters (``drive_sim.errors.ArgumentError``), and each command's ``arguments``
say which of its options stands for which library parameter, so that the line names
the option the user typed. A signal (Ctrl-C, SIGTERM, SIGHUP: ``drive_sim.run.interrupt``)
prints one line saying what was kept and exits with 128 + its number. Exit codes:
``EXIT_CODES``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

os.environ.setdefault("RERUN_ANALYTICS", "0")  # no network here; never phone home

from drive_sim.errors import ArgumentError, InputError  # noqa: E402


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


def _origin(text: str | None) -> tuple[float, float, float] | None:
    """``--origin LAT,LON,ALT``: the east-north-up origin of a lamp file's geodetic lamps
    (None: not given); InputError, one line, for anything else."""
    if text is None:
        return None
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--origin: need lat_deg,lon_deg,alt_m (three numbers), got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise InputError(f"--origin: need a latitude in [-90, 90] deg, a longitude in [-180, 180] deg and a "
                         f"finite height [m], got {text!r}")
    return lat, lon, alt


ORIGIN_HELP = ("the east-north-up origin (x east, y north, z up) of the lamp file's lat_deg,lon_deg,alt_m lamps: "
               "WGS84 [deg] and the road's ellipsoidal height there [m], so that z is the height above the road "
               "(default: the file's first geodetic lamp at 0 m; a file mixing x_m,y_m,z_m and geodetic lamps "
               "needs it)")

EXIT_CODES = ("exit codes: 0 success; 1 a --check bound failed; 2 bad input (scenario, option, file); "
              "128 + the signal's number when interrupted: 130 SIGINT (Ctrl-C), 143 SIGTERM, 129 SIGHUP "
              "(what was done so far is kept)")


def _default_solvers() -> str:
    from positioning.solvers import DEFAULT_SOLVERS

    return ",".join(DEFAULT_SOLVERS)


def _schemes() -> str:
    from positioning.vlc.photo import SCHEMES

    return ", ".join(SCHEMES)


# Help texts that list a registry name it only when the help is shown: importing the
# registries (SciPy, OpenCV) would cost every command over a second before its first check.
_REGISTRY_HELP = {"{default_solvers}": _default_solvers, "{schemes}": _schemes}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default; an option without one (None) says in
    its own words what happens when it is not given."""

    def _get_help_string(self, action):
        text = action.help
        for key, fill in _REGISTRY_HELP.items():
            if text and key in text:
                text = text.replace(key, fill())
        default = action.default
        if default is None or default is argparse.SUPPRESS or not action.option_strings:
            return text
        if isinstance(default, bool):
            default = "on" if default else "off"
        elif isinstance(default, tuple):
            default = ",".join(map(str, default))
        return f"{text} (default: {default})"


def _solver_list(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drive-sim",
        description="VLC street-light vehicle positioning with rolling-shutter cameras: simulate, solve, record.",
        epilog=EXIT_CODES, formatter_class=_HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def command(name, **kwargs):
        return sub.add_parser(name, formatter_class=_HelpFormatter, epilog=EXIT_CODES, **kwargs)

    p = command("render", help="render both cameras' frames at one instant (PNG + truth.json)")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--at-s", type=_positive_float, default=0.0, help="frame start time [s]")
    p.add_argument("--out", required=True, help="output directory (required)")
    p.set_defaults(func=_cmd_render, output_dirs=("--out",), arguments={"at_s": "--at-s"})

    p = command("solve", help="position every frame of an observation file (OBS.json -> FIXES.json)")
    p.add_argument("obs", help="observation JSON file")
    p.add_argument("--out", required=True, help="fixes JSON file to write (required)")
    p.add_argument("--solvers", type=_solver_list, default=None,
                   help="comma-separated solver names (`drive-sim solvers` lists them) in place of the receiver's "
                        "(default: the receiver's; {default_solvers} when the file carries none)")
    p.add_argument("--receiver", default=None, metavar="RECEIVER.toml",
                   help="the receiver's configuration (default: the one the file carries, as a drive's --obs "
                        "writes it; without one the frames are solved on their own)")
    p.set_defaults(func=_cmd_solve, outputs=("--out",))

    p = command("replay", help="run the receiver alone on a logged drive (a folder as --export writes it)",
                description="Run the receiver alone on a logged drive: per camera its frames (PNG), frames.csv, "
                            "sensors.csv, rig.yaml, lamps.csv, receiver.toml (positioning/drivelog.py says each "
                            "file's columns). With a truth.csv in the folder the answers are scored.")
    p.add_argument("log", help="the logged drive's folder")
    p.add_argument("--out", default=None, metavar="FIXES.json", help="every frame's fixes and track (default: none written)")
    p.add_argument("--rrd", default=None, metavar="PATH", help="a Rerun recording of the receiver's view "
                                                             "(default: none written)")
    p.add_argument("--metrics", default=None, help="metrics JSON path (default: none written)")
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT", help=ORIGIN_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress")
    p.set_defaults(func=_cmd_replay, outputs=("--out", "--rrd", "--metrics"))

    p = command("solvers", help="list the registered solvers (name, family, what each needs)")
    p.set_defaults(func=_cmd_solvers)

    p = command("scenarios", help="list the shipped scenarios: name, what each drives, what it checks")
    p.set_defaults(func=_cmd_scenarios)

    from drive_sim.output.live import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, grpc_url

    p = command("run", help="drive a scenario end to end and record it",
                       description="Drive a scenario end to end; save the .rrd (default), or stream it live to a "
                                   "viewer as well (--spawn, --connect, --serve-web), with the same layout.")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", "--save", dest="out", metavar="PATH",
                   help="recording path; NAME.png (errors, fix rate, lamps used) is written beside it "
                        "(default: recordings/NAME.rrd)")
    p.add_argument("--metrics", help="metrics JSON path (default: none written)")
    p.add_argument("--frames", type=_positive_int, help="stop after N frames (default: the whole drive)")
    p.add_argument("--obs", help="also write what the receiver was given as OBS.json, for drive-sim solve "
                                 "(default: none written)")
    p.add_argument("--export", metavar="DIR", help="also write what the car would have logged (frames as PNG, "
                   "frames.csv, sensors.csv, rig.yaml, lamps.csv, receiver.toml) and the drive's truth, for "
                   "drive-sim replay, into this new folder (default: none written)")
    p.add_argument("--check", action="store_true",
                   help="evaluate the scenario's [[check]] bounds after the drive: one line each, exit 1 if one fails")
    p.add_argument("--quiet", action="store_true", help="no progress (a bar on a terminal, a line every 5 %% otherwise)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--no-record", action="store_true", help="write no recording (and no PNG)")
    where.add_argument("--spawn", action="store_true",
                       help="also start the desktop viewer and stream the drive to it live (it stays open)")
    where.add_argument("--connect", nargs="?", const=grpc_url(DEFAULT_GRPC_PORT), metavar="URL",
                       help=f"also stream live to a running viewer (default URL when given bare: {grpc_url(DEFAULT_GRPC_PORT)})")
    where.add_argument("--serve-web", action="store_true",
                       help="also serve the drive live to a browser on 127.0.0.1, and keep serving after it until Ctrl-C")
    p.add_argument("--port", type=_positive_int, default=DEFAULT_GRPC_PORT,
                   help="gRPC port of the viewer started by --spawn / --serve-web")
    p.add_argument("--web-viewer-port", type=_positive_int, default=DEFAULT_WEB_PORT,
                   help="port of the web viewer's page for --serve-web")
    p.set_defaults(func=_cmd_run, outputs=("--out", "--metrics", "--obs"), output_dirs=("--export",),
                   arguments={"spawn": "--spawn", "connect": "--connect", "serve_web": "--serve-web",
                              "grpc_port": "--port", "web_port": "--web-viewer-port"})

    p = command("decode", help="decode the lamps in one photo (PNG or JPEG): pixel, size, tone, ID as JSON",
                description="Decode the lamps in one photo (PNG or JPEG, any size) and print JSON "
                            '{"blobs": [{"pixel": [u, v], "size_px": [w, h], "frequency_hz": f or null, '
                            '"id": n or null, "confidence": c}]} ("conflict": true on blobs that decoded to an '
                            "ID another blob has too). An ID is the index of the decoded tone in --tones-hz; null "
                            "when unsure (never a guess).")
    p.add_argument("image", help="PNG or JPEG file")
    p.add_argument("--row-time-s", type=float, required=True,
                   help="time between successive lines along the scan axis [s], e.g. 21e-6 (required)")
    p.add_argument("--scheme", default="tones", help="decoding scheme: {schemes}")
    p.add_argument("--scan", choices=("rows", "cols"), default="rows",
                   help="image axis along which the rolling shutter advances (a portrait photo stored rotated: cols)")
    p.add_argument("--tones-hz", default=None,
                   help="comma-separated listed tones [Hz]; a decoded tone's ID is its index (default: no IDs)")
    p.add_argument("--chip-s", type=float, default=None,
                   help="--scheme manchester: one chip [s] (default: the drive's, 27.8 us; a phone photo needs "
                        "a chip of several lines)")
    p.add_argument("--id-bits", type=int, default=None, help="--scheme manchester: bits of the code (default: 6)")
    p.add_argument("--out", default=None, help="also write the JSON here (default: none written)")
    p.set_defaults(func=_cmd_decode, outputs=("--out",))

    p = command("locate", help="position one camera of any pose from one photo of decodable lamps (POSE.json)",
                description="Decode the lamps in one photo, name them by the lamp file, undistort, and solve the "
                            "camera's 6-DoF pose (P3P in RANSAC, then least squares; positioning.locate). Prints "
                            "POSE.json: status ok | ambiguous | too_few_lamps | degenerate, position_m, rotation "
                            "(world_from_camera), covariance_m2, lamps_used, candidates, conflicts. A photo without "
                            "lamps is not an error (status too_few_lamps, exit 0).")
    p.add_argument("image", help="PNG or JPEG file, pixels as stored")
    p.add_argument("--camera", required=True, help="camera YAML (ROS camera_info layout plus row_time_s, scan, "
                                                   "exposure_s) (required)")
    p.add_argument("--lamps", required=True, help="lamps CSV: id,x_m,y_m,z_m (or lat_deg,lon_deg,alt_m)[,code]"
                                                  "[,frequency_hz] (required)")
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT", help=ORIGIN_HELP)
    p.add_argument("--scheme", default="tones", help="what the lamps broadcast: tones (frequency_hz) or manchester (code)")
    p.add_argument("--scan", choices=("rows", "cols"), default=None,
                   help="override the camera file's scan: the image axis along which the shutter advances "
                        "(default: the file's)")
    p.add_argument("--row-time-s", type=float, default=None,
                   help="override the camera file's row_time_s [s] (default: the file's)")
    p.add_argument("--velocity-mps", default=None,
                   help="the camera's world-frame velocity vx,vy,vz [m/s] during the readout, for the rolling "
                        "shutter (default: a still camera)")
    p.add_argument("--pixel-noise-px", type=float, default=1.0, help="std of a lamp's pixel, for the covariance [px]")
    p.add_argument("--chip-s", type=float, default=None,
                   help="--scheme manchester: one chip [s] (default: the drive's, 27.8 us)")
    p.add_argument("--id-bits", type=int, default=None, help="--scheme manchester: bits of the code (default: 6)")
    p.add_argument("--out", default=None, help="also write POSE.json here (default: none written)")
    p.set_defaults(func=_cmd_locate, outputs=("--out",))

    p = command("bench", help="what each stage of a scenario's drive costs, at its resolution (medians, JSON)")
    p.add_argument("--scenario", default=None, help="any scenario TOML (default: scenarios/default.toml)")
    p.add_argument("--quick", action="store_true", help="a few frames only (a smoke run)")
    p.add_argument("--stages", default="", help="extra sections: comma-separated of reference, long (minutes)")
    p.add_argument("--scaling", action="store_true",
                   help="instead: the cost against the resolution (1-24 MP) and the lamps in view (spacing 10-50 m)")
    p.add_argument("--json", "--out", dest="json", default=None, metavar="PATH",
                   help="write the figures as JSON here (default: none written)")
    p.set_defaults(func=_cmd_bench, outputs=("--json",))

    p = command("schedules", help="exposure schedules: rig and Kalman p95 and first-fix time against the share of "
                                  "short (ID-reading) frames (CSV, PNG, a Markdown table)")
    p.add_argument("--scenario", default=None,
                   help="the base scenario (default: scenarios/exposure_schedule.toml); its rig's schedules are replaced")
    p.add_argument("--quick", action="store_true", help="1 in 1 and 1 in 2 only, 12 frames each (a smoke run)")
    p.add_argument("--out", default=None, help="output directory: summary.csv, meta.json, schedules.png (default: none written)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_schedules, output_dirs=("--out",))

    p = command("consistency", help="the Kalman stage's NEES and NIS averaged over Monte-Carlo runs (seeds) at every "
                                    "frame, against the chi^2 band for that many runs (CSV, JSON, PNG)")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--runs", type=_positive_int, default=25, help="Monte-Carlo runs: seeds SEED .. SEED + RUNS - 1")
    p.add_argument("--frames", type=_positive_int, default=None, help="frames of each run (default: the whole drive)")
    p.add_argument("--workers", type=_positive_int, default=1, help="local worker processes")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change a scenario key for every run (TOML value), e.g. positioning.rig.map_std_m=0; repeatable")
    p.add_argument("--out", default=None, help="output directory: frames.csv, summary.json, consistency.png "
                                               "(default: none written)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_consistency, output_dirs=("--out",), arguments={"set": "--set", "runs": "--runs"})

    p = command("compare", help="solvers side by side (default rig vs PoseLib) on the same projected observations")
    p.add_argument("--frames", type=_positive_int, default=200, help="frames compared")
    p.add_argument("--seed", type=int, default=0, help="seed of the projected observations")
    p.add_argument("--solvers", type=_solver_list, default=("rig", "poselib"), help="comma-separated solver names")
    p.add_argument("--out", default=None, help="write the figures as JSON here (default: none written)")
    p.set_defaults(func=_cmd_compare, outputs=("--out",))

    p = command("sweep", help="one of the paper's figures as a sweep (CSV, PNG, report), or `report`")
    p.add_argument("name", help="speed, distance, resolution, exposure, focal, blooming, indoor, map_error, "
                                "calibration, ids; or report (docs/REPORT.md from the data in docs/sweeps/)")
    p.add_argument("--quick", action="store_true", help="reduced version: fewer points, 900x600 px sensor")
    p.add_argument("--workers", type=_positive_int, default=None, help="local worker processes (default all cores)")
    p.add_argument("--scheduler", default=None, help="run the tasks on a Dask cluster at tcp://HOST:PORT (default: local worker processes)")
    p.add_argument("--out", default=None, help="output directory (default recordings/sweeps/NAME/); "
                                               "for report: the report's file (default docs/REPORT.md)")
    p.add_argument("--publish", default=None, metavar="DIR",
                   help="publish the summary (summary.csv, meta.json, NAME.png, paired.csv) into DIR/NAME/ (default: "
                        "docs/sweeps/ for a full sweep, nowhere for a --quick one); for report: the folder it reads "
                        "(default docs/sweeps/)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep, arguments={"scheduler": "--scheduler"})
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from drive_sim.run.interrupt import signal_of, signals_raise

    with signals_raise():
        try:
            _check_output_options(args)
            return int(args.func(args) or 0)
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM, SIGHUP: the run noted what it kept
            sig = signal_of(exc)
            kept = "; ".join(getattr(exc, "__notes__", ()))
            print(f"drive-sim: interrupted by {sig.name}" + (f"; kept {kept}" if kept else ""), file=sys.stderr)
            return 128 + sig
        except Exception as exc:
            if not _is_bad_input(exc):
                raise
            message = exc.naming(getattr(args, "arguments", {})) if isinstance(exc, ArgumentError) else exc
            print(f"drive-sim: error: {message}", file=sys.stderr)
            return 2


def _check_output_options(args) -> None:
    """The command's output options (its parser's ``outputs``: files, ``output_dirs``:
    folders) checked before anything is read or imported: one line, exit code 2."""
    from drive_sim.output.outputs import check_output_dirs, check_outputs

    def given(options):
        return [(option, getattr(args, option.lstrip("-").replace("-", "_"))) for option in options]

    check_outputs(given(getattr(args, "outputs", ())))
    check_output_dirs(given(getattr(args, "output_dirs", ())))


def _is_bad_input(exc: Exception) -> bool:
    if isinstance(exc, InputError):  # before the imports below: an early refusal stays quick
        return True
    from positioning.config import ConfigError
    from positioning.drivelog import DriveLogError
    from positioning.obsfile import ObsFileError

    return isinstance(exc, (ConfigError, ObsFileError, DriveLogError))


# --- commands ------------------------------------------------------------------------

def _cmd_render(args) -> int:
    from drive_sim.camera import render
    from drive_sim.world.scenario import load

    if not math.isfinite(args.at_s):
        raise InputError(f"--at-s: must be a finite number >= 0, got {args.at_s!r}")
    render.write_frames(load(args.scenario, receiver=False), args.at_s, args.out)  # frames only: no receiver to check
    return 0


def _cmd_solve(args) -> int:
    from positioning import obsfile, solvers
    from positioning.config import read_receiver_config

    if args.solvers is not None:
        try:
            solvers.check_names(args.solvers)
        except ValueError as exc:
            raise InputError(f"--solvers: {exc}") from None

    setup = None if args.receiver is None else read_receiver_config(args.receiver)
    obsfile.solve_file(args.obs, args.out, args.solvers, setup)
    return 0


def _cmd_replay(args) -> int:
    from drive_sim.run.replay import replay

    metrics = replay(args.log, out_fixes=args.out, rrd=args.rrd, metrics_path=args.metrics, progress=not args.quiet,
                     origin=_origin(args.origin))
    print(f"replay {args.log}: {metrics['frames']} frames" + ("" if metrics["scored"] else " (no truth.csv: not scored)"))
    print(summary_table(metrics))
    for key, label in (("recording", "recording"),):
        if key in metrics:
            print(f"{label}: {metrics[key]}")
    for path, label in ((args.out, "fixes"), (args.metrics, "metrics")):
        if path:
            print(f"{label}: {path}")
    return 0


def _cmd_solvers(args) -> int:
    from positioning import solvers

    print(solvers_table(solvers.REGISTRY))
    return 0


def _live(args):
    """The live mode the options ask for (drive_sim.output.live.Live), or None."""
    from drive_sim.output.live import Live

    if args.spawn:
        return Live("spawn", grpc_port=args.port)
    if args.connect:
        return Live("connect", url=args.connect)
    if args.serve_web:
        if args.port == args.web_viewer_port:
            raise InputError(f"--serve-web: --port and --web-viewer-port are both {args.port}; give two ports")
        return Live("serve_web", grpc_port=args.port, web_port=args.web_viewer_port)
    return None


def _cmd_run(args) -> int:
    import contextlib

    live = _live(args)
    if live is not None:
        live.check_usable()
    if args.export is not None:
        from drive_sim.output.outputs import check_export_dir

        check_export_dir(args.export, "--export")
    from drive_sim.run import checks, loop
    from drive_sim.world.scenario import load

    scenario = load(args.scenario)
    if args.check and not scenario.check:
        raise InputError(f"{args.scenario}: --check: the scenario has no [[check]] entries")
    with live.session() if live is not None else contextlib.nullcontext():
        if live is not None:  # where to look, before the first frame
            print(live.where, flush=True)
        metrics = loop.run_scenario(
            scenario,
            out_rrd=None if args.no_record else args.out,
            metrics_path=args.metrics,
            frames=args.frames,
            record=not args.no_record,
            progress=not args.quiet,
            obs_path=args.obs,
            live=live,
            export_dir=args.export,
        )
        print(f"scenario {metrics['scenario']}: {metrics['frames']} frames")
        print(summary_table(metrics))
        if "recording" in metrics:
            print(f"recording: {metrics['recording']}  (open with: rerun {metrics['recording']})")
            print(f"plot: {metrics['plot']}")
        if args.metrics:
            print(f"metrics: {args.metrics}")
        if args.obs:
            print(f"observations: {args.obs}  (position them again with: drive-sim solve {args.obs} --out FIXES.json)")
        if args.export:
            print(f"logged drive: {args.export}  (run the receiver on it with: drive-sim replay {args.export})")
        outcomes = checks.evaluate(scenario.check, metrics) if args.check else []
        for outcome in outcomes:
            print(outcome.line())
        if live is not None and live.mode == "serve_web":
            _serve_until_interrupted(live.page_url)
    return 1 if any(not o.passed for o in outcomes) else 0


def _serve_until_interrupted(page_url: str) -> None:
    """After the drive: serve until Ctrl-C, SIGTERM or SIGHUP, the mode's normal end
    (the command's exit code is the drive's)."""
    import time

    try:  # the line inside: a signal right after it (a waiting user, a test) is a clean stop too
        print(f"the drive is done; still serving it at {page_url}  (Ctrl-C to stop)", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("stopped serving", flush=True)


def _cmd_scenarios(args) -> int:
    from drive_sim.world import catalog

    entries = catalog.shipped()
    width = max((len(e.name) for e in entries), default=0) + 2
    for e in entries:
        print(f"{e.name:<{width}}{e.drives}; checks: {e.checks}")
    return 0


def _cmd_decode(args) -> int:
    import json

    from positioning.obsfile import write_json_atomic
    from positioning.vlc import photo

    if not (math.isfinite(args.row_time_s) and args.row_time_s > 0):
        raise InputError(f"--row-time-s: must be a finite time > 0 [s], got {args.row_time_s!r}")
    if args.scheme not in photo.SCHEMES:
        raise InputError(f"--scheme: unknown scheme {args.scheme!r} (have {', '.join(photo.SCHEMES)})")
    from positioning.vlc.packet import ManchesterPacket

    default = ManchesterPacket()
    try:
        packet = ManchesterPacket(chip_s=default.chip_s if args.chip_s is None else args.chip_s,
                                  id_bits=default.id_bits if args.id_bits is None else args.id_bits)
    except ValueError as exc:
        raise InputError(f"--chip-s/--id-bits: {exc}") from None
    tones_hz = ()
    if args.tones_hz is not None:
        try:
            tones_hz = photo.check_tones(float(x) for x in args.tones_hz.split(","))
        except ValueError:
            raise InputError(f"--tones-hz: need comma-separated frequencies > 0 [Hz], each once, "
                             f"got {args.tones_hz!r}") from None
    try:
        grey = photo.read_grey(args.image)
    except photo.PhotoError as exc:
        raise InputError(str(exc)) from None
    blobs = photo.decode_photo(grey, args.row_time_s, scheme=args.scheme, scan=args.scan, tones_hz=tones_hz,
                               packet=packet)
    result = {"blobs": [b.to_json() for b in blobs]}
    print(json.dumps(result, indent=1))
    if args.out:
        write_json_atomic(args.out, result)
    return 0


def _cmd_locate(args) -> int:
    import json

    from positioning import locate
    from positioning.obsfile import write_json_atomic
    from positioning.vlc.packet import ManchesterPacket

    if args.row_time_s is not None and not (math.isfinite(args.row_time_s) and args.row_time_s > 0):
        raise InputError(f"--row-time-s: must be a finite time > 0 [s], got {args.row_time_s!r}")
    if args.scheme not in locate.SCHEMES:
        raise InputError(f"--scheme: unknown scheme {args.scheme!r} (have {', '.join(locate.SCHEMES)})")
    velocity = None
    if args.velocity_mps is not None:
        try:
            velocity = tuple(float(x) for x in args.velocity_mps.split(","))
        except ValueError:
            velocity = ()
        if len(velocity) != 3 or not all(math.isfinite(x) for x in velocity):
            raise InputError(f"--velocity-mps: need three finite numbers vx,vy,vz [m/s], got {args.velocity_mps!r}")
    try:
        options = locate.LocateOptions(args.pixel_noise_px, velocity_mps=velocity)
        default = ManchesterPacket()
        packet = ManchesterPacket(chip_s=default.chip_s if args.chip_s is None else args.chip_s,
                                  id_bits=default.id_bits if args.id_bits is None else args.id_bits)
    except ValueError as exc:
        raise InputError(f"--pixel-noise-px/--chip-s/--id-bits: {exc}") from None
    try:
        result = locate.locate_files(args.image, args.camera, args.lamps, args.scheme, args.scan, args.row_time_s,
                                     packet, options, origin=_origin(args.origin)).to_json()
    except locate.LocateInputError as exc:
        raise InputError(str(exc)) from None
    print(json.dumps(result, indent=1))
    if args.out:
        write_json_atomic(args.out, result)
    return 0


def _cmd_bench(args) -> int:
    from drive_sim.studies import bench
    from positioning.obsfile import write_json_atomic

    stages = _solver_list(args.stages)
    unknown = [s for s in stages if s not in bench.EXTRA_STAGES]
    if unknown:
        raise InputError(f"--stages: unknown stage(s) {', '.join(unknown)} (have {', '.join(bench.EXTRA_STAGES)})")
    if args.scaling:
        results = bench.run_scaling(args.scenario, args.quick)
        print(scaling_table(results))
    else:
        results = bench.run_bench(args.scenario, args.quick, stages)
        print(bench_table(results))
    if args.json:
        write_json_atomic(args.json, results)
    return 0


def _cmd_schedules(args) -> int:
    from drive_sim.studies import schedules

    rows = schedules.run_schedules(args.scenario, args.out, args.quick, progress=not args.quiet)
    print(schedules.table(rows))
    if args.out:
        print(f"summary: {args.out}/summary.csv, plot: {args.out}/schedules.png")
    return 0


def _cmd_consistency(args) -> int:
    from drive_sim.studies import consistency

    changes = consistency.parse_set(args.set)
    summary = consistency.run_consistency(args.scenario, args.runs, args.frames, args.workers, changes, args.out,
                                          progress=not args.quiet)
    print(consistency.table(summary))
    if args.out:
        print(f"frames: {args.out}/frames.csv, summary: {args.out}/summary.json, plot: {args.out}/consistency.png")
    return 0


def _cmd_compare(args) -> int:
    from drive_sim.studies import compare
    from positioning import solvers
    from positioning.obsfile import write_json_atomic

    try:
        names = solvers.check_names(args.solvers, require_available=False)
    except ValueError as exc:
        raise InputError(f"--solvers: {exc}") from None
    result = compare.compare(frames=args.frames, seed=args.seed, solvers=names)
    print(compare_table(result))
    if args.out:
        write_json_atomic(args.out, result)
    return 0


def _cmd_sweep(args) -> int:
    from pathlib import Path

    from drive_sim.output.outputs import check_output_dirs, check_outputs

    if args.name != "report":  # for report --out is the report's file, --publish the data it reads
        check_output_dirs([("--out", args.out), ("--publish", args.publish)])
    from drive_sim.studies import sweep, sweep_report

    if args.name == "report":
        out = Path(args.out) if args.out else sweep.DOCS_SWEEPS.parent / "REPORT.md"
        check_outputs([("--out", out)])
        out = sweep_report.gather(sweep.SWEEPS, Path(args.publish) if args.publish else sweep.DOCS_SWEEPS, out,
                                  docs_dir=sweep.DOCS_SWEEPS.parent)
        print(f"report: {out}")
        return 0
    meta = sweep.run_sweep(args.name, quick=args.quick, workers=args.workers, scheduler=args.scheduler,
                           out_dir=args.out, progress=not args.quiet, publish_dir=args.publish)
    resumed = f" ({meta['tasks_resumed']} done before, resumed)" if meta["tasks_resumed"] else ""
    print(f"sweep {meta['sweep']}{' (quick)' if meta['quick'] else ''}: {meta['tasks']} tasks{resumed}, {meta['frames']} "
          f"frames in {meta['wall_s']} s ({meta['executor']})")
    for key in ("samples", "summary", "plot", "report", "published"):
        if key in meta:
            print(f"{key}: {meta[key]}")
    return 0


# --- summary tables ------------------------------------------------------------------

def _cm(value_m: float | None) -> str:
    return "-" if value_m is None else f"{value_m * 100:.2f}"


def summary_table(metrics: dict) -> str:
    """A plain-text table: one row per solver (errors in cm)."""
    cm = _cm
    rows = [f"{'solver':<26}{'fix rate':>9}{'mean cm':>10}{'p95 cm':>10}{'max cm':>10}{'|x| cm':>9}{'|y| cm':>9}{'|z| cm':>9}"]
    for name, s in metrics["solvers"].items():
        e = s["error_m"]
        rows.append(
            f"{name:<26}{s['fix_rate'] * 100:>8.1f}%{cm(e['mean']):>10}{cm(e['p95']):>10}{cm(e['max']):>10}"
            f"{cm(e['mean_abs_x']):>9}{cm(e['mean_abs_y']):>9}{cm(e['mean_abs_z']):>9}"
        )
    for name, s in metrics["solvers"].items():
        if s["failures"]:
            kinds = ", ".join(f"{k} {n}" for k, n in sorted(s["failures"].items(), key=lambda kv: -kv[1]))
            rows.append(f"{name} failures: {kinds}")
    t = metrics.get("tracking")
    if t and t["nees_mean"] is not None:
        rows.append(f"kalman NEES mean {t['nees_mean']:.2f} (3 dof: consistent near 3)")
    if t and "reinitialised" in t and (t["reinitialised"] or t["fixes_gated"]):
        rows.append(f"kalman: {t['fixes_gated']} fixes gated, {t['fixes_taken_at_manoeuvre_level']} taken at the "
                    f"manoeuvre level, re-initialised {t['reinitialised']} times")
    ids = metrics.get("ids") or {}
    cars, clutter = ids.get("car_light_blobs"), ids.get("clutter_blobs")
    if cars and clutter and cars["total"]:  # [traffic] lights: what the receiver made of the other cars' lights
        given = "-" if cars["given_id"] is None else cars["given_id"]
        rows.append(f"car lights: {cars['total']} blobs, {given} given a lamp ID; blobs not a lamp "
                    f"{clutter['mean']:.1f} a frame ({clutter['car_lights'] / max(metrics['frames'], 1):.1f} on car lights)")
    tm = metrics["timing_ms"]
    rows.append("median ms per frame: " + ", ".join(f"{k} {v:.1f}" for k, v in tm.items() if v is not None))
    return "\n".join(rows)


def _ms(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def bench_table(results: dict) -> str:
    """The figures of ``bench.run_bench`` as plain text (medians)."""
    m = results["machine"]
    lines = [f"drive-sim bench: {results['scenario']} ({results['source']}){' --quick' if results['quick'] else ''}, "
             f"{results['frames_timed']} frames; {m['cores']} cores, load {m['load_average_before'][0]:.2f} -> "
             f"{m['load_average'][0]:.2f}",
             f"{'stage':<18}{'median ms':>10}  per"]
    from drive_sim.studies.bench import PER_CAMERA

    for stage, ms in results["stages_ms"].items():
        lines.append(f"{stage:<18}{_ms(ms):>10}  {'camera frame' if stage in PER_CAMERA else 'rig frame'}")
    found = results.get("detect_tracked_found_fraction")
    if found is not None:
        lines.append(f"{'':<18}{'':>10}  (the tracked mode found {100 * found:.1f} % of the whole frame's blobs)")
    lines += [f"{'':<18}{_ms(results['record_thread_ms']):>10}  rig frame on the recorder's own thread",
              f"{'receiver':<18}{_ms(results['receiver_ms']):>10}  rig frame (Receiver.step)",
              f"step {results['step_hz']:.1f} Hz without recording, {results['step_hz_recording']:.1f} Hz recording "
              f"(median steps; the runs took {results['drive_s']:.1f} and {results['drive_s_recording']:.1f} s with "
              f"their set-up); peak RSS {results['peak_rss_mb']:.0f} MB"]
    r = results.get("reference")
    if r is not None:
        lines.append(f"reference 900x600: {r['reference_median_ms']:.1f} ms, fast {r['fast_median_ms']:.2f} ms -> "
                     f"speed-up {r['speedup']:.0f}x (goal >= {r['goal_speedup']:g}x); within 1 grey "
                     f"{100 * r['min_fraction_within_1_grey']:.3f} %, identical {100 * r['min_fraction_identical']:.3f} %")
    if "long" in results:
        r = results["long"]
        for name, x in r["no_record"].items():
            lines.append(f"long drive {name}: {x['frames']} frames, peak RSS {x['peak_rss_mb']:.0f} MB, "
                         f"{x['seconds']:.0f} s, no recording, rig p95 {100 * x['rig_p95_m']:.2f} cm")
        lines.append(f"peak RSS long / 1 min = {r['peak_rss_ratio_long_over_1min']:.3f}")
        for name, x in r["record"].items():
            lines.append(f"recorded drive {name}: {x['frames']} frames, .rrd {x['rrd_mb']:.1f} MB = "
                         f"{x['rrd_mb_per_min']:.2f} MB per minute, verified {x['verified']}")
    return "\n".join(lines)


def scaling_table(results: dict) -> str:
    """``bench.run_scaling`` as two plain-text tables (medians, ms)."""
    head = f"{'receiver':>9}{'detect':>8}{'tracked':>8}{'identify':>9}{'solve rig':>10}{'render':>8}{'step Hz':>8}"

    def cells(r):
        st = r["stages_ms"]
        return (f"{_ms(r['receiver_ms']):>9}{_ms(st['detect']):>8}{_ms(st['detect_tracked']):>8}{_ms(st['identify']):>9}"
                f"{_ms(st['solve_rig']):>10}{_ms(st['render']):>8}{r['step_hz']:>8.1f}")

    lines = [f"{'resolution':<16}{'MP':>5}" + head]
    lines += [f"{'x'.join(map(str, r['resolution_px'])):<16}{r['megapixels']:>5.1f}" + cells(r) for r in results["rows"]["resolution"]]
    lines += ["", f"{'lamp spacing m':<21}" + head]
    lines += [f"{r['spacing_m']:<21g}" + cells(r) for r in results["rows"]["spacing"]]
    return "\n".join(lines)


def compare_table(result: dict) -> str:
    """The figures of ``compare.compare`` as a plain-text table (cm, ms)."""
    names = result["solvers"]
    pair = f"{names[0]}/{names[1]} p95" if len(names) >= 2 else ""
    lines = [
        f"{' vs '.join(names) or 'no solver'}: {result['frames']} frames, seed {result['seed']}, 100 km/h, "
        f"{result['noise_px']} px noise, speedometer x{result['speed_scale']}",
        f"{'case':18s} {'solver':10s} {'p50 cm':>7s} {'p95 cm':>7s} {'max cm':>7s} {'ms':>6s} {'fail':>5s}  {pair}",
    ]
    cm = lambda x: f"{100 * x:7.2f}" if x is not None else f"{'-':>7s}"  # noqa: E731
    for case_name, case in result["cases"].items():
        for k, solver in enumerate(names):
            s = case[solver]
            ms = f"{s['ms_per_solve']:6.2f}" if s["ms_per_solve"] is not None else f"{'-':>6s}"
            ratio = case.get("ratio_p95") if k == 0 else None
            lines.append(f"{case_name:18s} {solver:10s} {cm(s['p50_m'])} {cm(s['p95_m'])} {cm(s['max_m'])} {ms} "
                         f"{s['failures']:5d}  {'' if ratio is None else f'{ratio:.2f}'}")
    for solver, why in result["unavailable"].items():
        lines.append(f"({solver} left out: {why})")
    return "\n".join(lines)


def solvers_table(registry) -> str:
    """One line per registered solver: name, family, needs, availability, summary."""
    rows = [f"{'solver':<26}{'family':<9}{'needs':<25}summary"]
    for spec in registry.values():
        needs = ", ".join(sorted(spec.needs)) or "-"
        missing = spec.unavailable_reason()
        note = f"  [unavailable: {missing}]" if missing else ""
        rows.append(f"{spec.name:<26}{spec.family:<9}{needs:<25}{spec.summary}{note}")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
