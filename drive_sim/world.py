"""The world of a scenario: the ego trajectory (and traffic) from ``[drive]``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drive_sim.scenario import Scenario
from drive_sim.trajectory import ConstantTurn, Trajectory


@dataclass(frozen=True, eq=False)
class Traffic:
    """Other vehicles, sampled at frame times: t_s (K,), positions_m (K, M, 3) world [m],
    headings_rad (K, M); NaN rows for vehicles not on the road at a time."""

    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    headings_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


@dataclass(frozen=True, eq=False)
class World:
    trajectory: Trajectory
    traffic: Traffic = field(default_factory=Traffic)
    lane_centres_x_m: tuple[float, ...] = (0.0,)  # world X of each lane centre [m]
    lane_width_m: float = 4.0


def frame_times(scenario: Scenario) -> np.ndarray:
    """Start times [s] of every frame of the drive, shape (n_frames,)."""
    return np.arange(scenario.drive.n_frames) * scenario.drive.frame_interval_s


def build_world(scenario: Scenario) -> World:
    """Ego trajectory and traffic for the scenario (``straight`` or ``highway-env``)."""
    d = scenario.drive
    if d.source == "straight":
        traj = ConstantTurn(start_m=(d.start_x_m, d.start_y_m, 0.0), speed_mps=d.speed_mps)
        return World(traj, lane_centres_x_m=(d.start_x_m,), lane_width_m=d.lane_width_m)
    from drive_sim import highway

    return highway.simulate(scenario)
