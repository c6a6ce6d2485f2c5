"""``drive-sim replay DIR``: the receiver alone on a logged drive (``positioning.drivelog``),
as a car would run it on its own log: no simulator, only the log's frames, sensors,
rig, lamp map and receiver configuration. With a truth file in the folder (a simulated
drive's, ``drive-sim run --export``) the answers are scored by the drive loop's own
scorer (``drive_sim.run.scoring``); otherwise it only positions.

Outputs: FIXES.json (``positioning.obsfile``'s schema: every solver's fix or failure
and the track per frame), a Rerun recording of the receiver's view (its frames, blobs
and their IDs, fixes, track; truth where the log has it), the metrics JSON.
"""

from __future__ import annotations

import time
from pathlib import Path

from drive_sim.errors import InputError
from drive_sim.output.progress import progress as progress_reporter
from drive_sim.run.scoring import Scores
from positioning import drivelog
from positioning.obsfile import fixes_entry, write_json_atomic
from positioning.receiver import Receiver


def replay(folder: str | Path, out_fixes: str | Path | None = None, rrd: str | Path | None = None,
           metrics_path: str | Path | None = None, progress: bool = True,
           origin: tuple[float, float, float] | None = None) -> dict:
    """Position every frame of the logged drive in ``folder``; return the metrics dict
    (the drive's layout; without truth every error figure is None and only the fix rates
    and failures say something) and write the files asked for. ``drivelog.DriveLogError``
    or ``InputError`` (one line) for a log or an output path that cannot be used, before
    any frame. Interrupted (a KeyboardInterrupt: Ctrl-C or another signal), the
    recording so far is kept as ``NAME.partial.rrd`` and the metrics of the frames done
    are written with ``"partial": true``; each is noted on the exception. ``origin``
    (lat_deg, lon_deg, alt_m): the east-north-up origin of the log's geodetic lamps."""
    from drive_sim.output.outputs import check_outputs, keep_partial_metrics

    log = drivelog.read(folder, origin)
    check_outputs([("fixes", out_fixes), ("recording", rrd), ("metrics", metrics_path)])
    setup = log.setup
    if setup.positioning.ids != "decode":
        raise InputError(f"{Path(folder) / 'receiver.toml'}: positioning.ids: {setup.positioning.ids!r} is the "
                         "simulator's oracle: a replay decodes the IDs (set ids = 'decode')")
    rx = Receiver(log.rig, log.lamps, setup.positioning, setup.tracking, setup.sensors)
    n = max((fr.index for fr in log.frames), default=-1) + 1
    scores = Scores(n)
    recorder = None
    if rrd is not None:
        from drive_sim.output.record import Recorder

        recorder = Recorder.for_replay(rrd, Path(folder).name, log.lamps, log.rig)
    entries = []
    bar = progress_reporter(len(log.frames), f"replay {Path(folder).name}", enabled=progress)

    def summary() -> dict:
        return {"log": str(folder), "scored": log.truth is not None,
                **scores.summary(setup.positioning.solvers, rx.tracker is not None).to_json()}

    try:
        for fr in log.frames:
            tic = time.perf_counter()
            images = fr.images()
            out = rx.step(fr.t_s, images, fr.speed_mps, fr.yaw_rate_rps, fr.gnss, fr.exposures_s)
            entries.append(fixes_entry(out))
            truth = None if log.truth is None else log.truth.get(fr.index)
            errors, nees = scores.score(fr.index, out, None if truth is None else truth.position_m,
                                        None if truth is None else truth.stamp_position_m)
            for stage, ms in out.timing_ms.items():
                if stage in scores.timing:  # the metrics' stages (drive_sim.run.scoring.STAGES), as the drive loop keeps
                    scores.timing[stage][fr.index] = ms
            scores.timing["step"][fr.index] = (time.perf_counter() - tic) * 1e3
            if recorder is not None:
                recorder.log_replay(fr, images, out, errors, nees, truth)
            bar.update(1)
    except KeyboardInterrupt as exc:  # Ctrl-C or another signal (drive_sim.run.interrupt): keep what is done
        if recorder is not None:  # finished below, under its partial name
            exc.add_note(f"the recording so far: {recorder.partial_path}")
        keep_partial_metrics(exc, metrics_path, summary(), len(entries))
        raise
    finally:
        bar.close()
        if recorder is not None:
            recorder.close()
    metrics = summary()
    if rrd is not None:
        metrics["recording"] = str(rrd)
    if out_fixes is not None:
        write_json_atomic(out_fixes, {"source": str(folder), "solvers": list(setup.positioning.solvers),
                                      "frames": entries})
    if metrics_path is not None:
        write_json_atomic(metrics_path, metrics)
    return metrics
