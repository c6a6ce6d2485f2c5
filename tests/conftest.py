"""Shared fixtures: a synthetic Table 1 scene (lamps, rig, straight 100 km/h drive);
drive-sim started as a terminal or `timeout` starts it, a small drive to interrupt,
``rerun rrd verify``.

Rerun analytics are off for every test (no network here).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

import numpy as np
import pytest

# the browser harness (tools/browser.py): a tool of the tests and the docs, not of the package
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from drive_sim.world import scenario as scenario_mod
from drive_sim.world.trajectory import ConstantTurn


@pytest.fixture
def table1():
    """Table 1 geometry: 36x24 mm, 3600x2400 px, 35 mm, readout 0.05 s, lamps 7 m high,
    25 m apart, rows at X = -5 and +5 m; the default two-camera rig (heights 1.3/1.6 m)."""
    sc = scenario_mod.Scenario.paper()
    return sc, sc.rig_model(), sc.lamp_map()


@pytest.fixture
def straight_100kmh():
    """Straight drive along +Y at 100 km/h from (0, 0, 0), heading 0."""
    return ConstantTurn(start_m=(0.0, 0.0, 0.0), speed_mps=100 / 3.6)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def no_poselib(monkeypatch):
    """PoseLib made unimportable for one test (as without the ``compare`` extra)."""
    import builtins

    real_import = builtins.__import__

    def guarded(name, *args, **kwargs):
        if name == "poselib":
            raise ImportError("No module named 'poselib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", guarded)


# --- commands run the way a terminal, `timeout` or a CI job runs them ----------------------

ROOT = Path(__file__).resolve().parents[1]


def _signals_at_their_defaults() -> None:
    """SIGINT, SIGTERM and SIGHUP as a terminal has them: a job started with `&` by a
    non-interactive shell (a CI runner) ignores SIGINT, `nohup` SIGHUP, children inherit
    that, and drive-sim leaves an ignored signal ignored (drive_sim.run.interrupt)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


@pytest.fixture
def drive_sim_process():
    """Start ``drive-sim ARGS`` (``python -m drive_sim.cli``, or ``python SCRIPT ARGS``) in
    its own process group with the signals at their defaults: a test signals the group
    (``os.killpg``), as Ctrl-C and a hangup reach a terminal's foreground group and
    `timeout` its command's group. What still runs at the end of the test is stopped."""
    from browser import stop_group

    started = []

    def start(*args, script=None, env=None, stdout=subprocess.PIPE, stderr=subprocess.PIPE) -> subprocess.Popen:
        program = ["-m", "drive_sim.cli"] if script is None else [str(script)]
        proc = subprocess.Popen([sys.executable, *program, *map(str, args)], stdout=stdout, stderr=stderr,
                                text=True, cwd=ROOT, env={**os.environ, "RERUN_ANALYTICS": "0", **(env or {})},
                                start_new_session=True, preexec_fn=_signals_at_their_defaults)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            stop_group(proc.pid)
            proc.wait(timeout=30)


@pytest.fixture
def small_drive(tmp_path) -> Path:
    """The default drive (121 frames, decoded IDs) on a 900 x 600 px sensor: ~10 s of
    frames on a 2-core machine, long enough to be interrupted while it runs."""
    path = tmp_path / "small.toml"
    path.write_text(f'base = "{ROOT / "scenarios" / "default.toml"}"\nname = "small"\n'
                    "[camera]\nresolution_px = [900, 600]\n")
    return path


@pytest.fixture
def rrd_verify():
    """``rerun rrd verify PATH``: (exit code, output)."""
    from browser import rerun_cli

    if not Path(rerun_cli()).exists():
        pytest.skip("the rerun CLI is not installed")

    def verify(path) -> tuple[int, str]:
        out = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
        return out.returncode, out.stdout + out.stderr

    return verify


@pytest.fixture
def geodetic_lamp_file():
    """write(src, dst, origin): the lamp file ``src`` (x_m, y_m, z_m) as ``dst`` with each
    lamp in lat_deg, lon_deg, alt_m of the east-north-up frame of ``origin`` = (lat_deg,
    lon_deg, alt_m) (pymap3d), every other column as it was."""
    import pymap3d

    def write(src: Path, dst: Path, origin: tuple[float, float, float]) -> Path:
        rows = [line.split(",") for line in Path(src).read_text().splitlines()]
        head, body = rows[0], rows[1:]
        pos = [head.index(c) for c in ("x_m", "y_m", "z_m")]
        keep = [i for i in range(len(head)) if i not in pos]
        lines = [",".join([head[i] for i in keep] + ["lat_deg", "lon_deg", "alt_m"])]
        for r in body:
            lat, lon, alt = pymap3d.enu2geodetic(*(float(r[i]) for i in pos), *origin)
            lines.append(",".join([r[i] for i in keep] + [f"{lat:.12f}", f"{lon:.12f}", f"{alt:.6f}"]))
        Path(dst).write_text("\n".join(lines) + "\n")
        return Path(dst)

    return write
