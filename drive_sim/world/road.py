"""The world of a scenario: the ego trajectory (and traffic) from ``[drive]``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drive_sim.world import streets
from drive_sim.world.scenario import Scenario
from drive_sim.world.trajectory import ConstantTurn, Trajectory


@dataclass(frozen=True, eq=False)
class Traffic:
    """Other vehicles, sampled at frame times: t_s (K,), positions_m (K, M, 3) world [m],
    headings_rad (K, M); NaN rows for vehicles not on the road at a time. With ``[traffic]
    lights`` also at every highway-env sub-step, past the last frame's readout
    (``fine_*``, float64; None otherwise): where ``drive_sim.world.car_lights`` places them."""

    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    headings_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    fine_t_s: np.ndarray | None = None
    fine_positions_m: np.ndarray | None = None
    fine_headings_rad: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class World:
    trajectory: Trajectory
    traffic: Traffic = field(default_factory=Traffic)
    # each lane centre's world X on today's straight road, its offset from the centre line
    # (to the right) on a shaped or two-way one [m]
    lane_centres_x_m: tuple[float, ...] = (0.0,)
    lane_width_m: float = 4.0


def frame_times(scenario: Scenario) -> np.ndarray:
    """Start times [s] of every frame of the drive, shape (n_frames,)."""
    return np.arange(scenario.drive.n_frames) * scenario.drive.frame_interval_s


def highway_lane_centres_x_m(lanes: int, lane_width_m: float) -> tuple[float, ...]:
    """World X of highway-env's lane centres: lanes centred on the road axis X = 0 [m]."""
    return tuple(float((i - 0.5 * (lanes - 1)) * lane_width_m) for i in range(lanes))


def build_world(scenario: Scenario) -> World:
    """Ego trajectory and traffic for the scenario (``straight`` or ``highway-env``).

    A speed of 0 is a static vehicle whatever the source: parked at ``start_x_m`` on a
    straight road, or on the centre of lane ``lane`` of the highway-env road (no traffic
    simulation: highway-env's vehicles need the ego to drive)."""
    d = scenario.drive
    if d.source == "straight":
        traj = ConstantTurn(start_m=(d.start_x_m, d.start_y_m, 0.0), speed_mps=d.speed_mps)
        return World(traj, lane_centres_x_m=(d.start_x_m,), lane_width_m=d.lane_width_m)
    if not scenario.road.legacy:  # a shaped or two-way road: lanes by their offset from the centre line
        lanes = tuple(float(x) for x in streets.lane_offsets_m(d.lanes, d.lane_width_m, scenario.road.two_way)[0])
        if d.speed_kmh == 0:
            start, heading = scenario.start_pose()
            return World(ConstantTurn(start_m=tuple(start), heading0_rad=heading), lane_centres_x_m=lanes,
                         lane_width_m=d.lane_width_m)
    elif d.speed_kmh == 0:
        lanes = highway_lane_centres_x_m(d.lanes, d.lane_width_m)
        traj = ConstantTurn(start_m=(lanes[d.lane], d.start_y_m, 0.0), speed_mps=0.0)
        return World(traj, lane_centres_x_m=lanes, lane_width_m=d.lane_width_m)
    else:
        lanes = highway_lane_centres_x_m(d.lanes, d.lane_width_m)
    from drive_sim.world import highway  # highway-env is imported only when a drive needs it

    run = highway.simulate(scenario)
    traffic = Traffic(run.traffic_t_s, run.traffic_positions_m, run.traffic_headings_rad,
                      run.fine_t_s, run.fine_positions_m, run.fine_headings_rad)
    return World(run.trajectory, traffic, lanes, d.lane_width_m)
