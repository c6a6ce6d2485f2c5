"""The shipped scenarios (``scenarios/*.toml`` of the checkout), one line each."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from drive_sim.run import checks
from drive_sim.world.scenario import Scenario, load

SCENARIOS_DIR = Path(__file__).resolve().parents[2] / "scenarios"  # the shipped scenarios, beside the package


@dataclass(frozen=True)
class Entry:
    name: str
    path: Path
    drives: str  # what it drives, e.g. "highway-env, 3 lanes, 8 vehicles, 100 km/h, 121 frames at 10 Hz"
    checks: str  # what it checks, e.g. "rig.error_m.p95 <= 0.03, ..."


def drives(s: Scenario) -> str:
    d = s.drive
    road = f"highway-env, {d.lanes} lanes, {d.vehicles} vehicles" if d.source == "highway-env" else "straight"
    rate = f"every {d.sample_every_m:g} m" if d.sample_every_m else f"at {d.frame_rate_hz:g} Hz"
    return f"{road}, {d.speed_kmh:g} km/h, {d.n_frames} frames {rate}, solvers {', '.join(s.positioning.solvers)}"


def shipped(folder: Path = SCENARIOS_DIR) -> list[Entry]:
    """Every scenario file of ``folder``, loaded (a broken one raises ScenarioError)."""
    out = []
    for path in sorted(folder.glob("*.toml")):
        s = load(path)
        out.append(Entry(s.name, path, drives(s), checks.describe(s.check)))
    return out
