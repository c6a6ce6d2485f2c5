"""Ego trajectory and traffic from highway-env 1.12 (``[drive] source = "highway-env"``).

A straight road of ``lanes`` lanes ``lane_width_m`` wide. The ego (``EgoVehicle``) is
a highway-env controlled vehicle (cruise control at the scenario speed, cascaded
lateral controller) that changes lane only when ``lane_changes`` requests it, one lane
at a time and once the target lane is safe, by setting its ``target_lane_index``; it
brakes (adaptive cruise control) only for a vehicle closer ahead than IDM's desired
gap. Its lateral control is softened: highway-env's
stock time constants (TAU_LATERAL 0.6 s, TAU_HEADING 0.2 s) turn the car at a peak yaw
rate of about 1.2-1.5 rad/s, stepped from 0 within one step, and change lane in ~1.2 s,
where real lane changes peak at 0.1-0.3 rad/s over 3-6 s; ours (1.5 s, 0.5 s and a
0.3 s steering lag) peak at about 0.12 rad/s and 0.6 rad/s^2 at 100 km/h, 90 % of the
lateral move in ~2.6 s. The other vehicles are highway-env IDM/MOBIL traffic spawned
ahead of the ego by ``create_random`` (as ``HighwayEnv`` does) with target speeds 5-25 %
above the ego's, so the ego mostly holds the scenario speed exactly; it slows only when
traffic bunches up ahead of it (IDM followers and MOBIL cut-ins drop below their target
speeds). A crash, should one still happen, is reported with a warning.

highway-env has no per-sub-step hook, so ``simulate`` steps ``road.act(); road.step(dt)``
itself: ``n_sub`` sub-steps per camera frame interval (sub-step <= ``MAX_SUBSTEP_S``),
recording the ego at every sub-step into a cubic Hermite ``SampledTrajectory``
(continuous in time: the renderer asks for poses inside each frame's readout) and the
traffic at every frame start. Every random draw comes from ``scenario.seed``
(``road.np_random``); nothing is ever rendered (no pygame window).

Vehicle origin (ego and traffic): the point on the ground under the rear axle. In
highway-env's kinematic bicycle the position is the centre of the 5 m x 2 m box and
the rear axle is ``LENGTH / 2`` behind it (``heading_rate = v sin(beta) / (LENGTH / 2)``),
i.e. at the rear edge of the box; that point moves exactly along the heading
(velocity ``v cos(beta)`` forward, no side slip), which is what a vehicle frame with
heading = direction of travel needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import os
import warnings

import numpy as np

from drive_sim.world.scenario import Scenario
from drive_sim.world.trajectory import SampledTrajectory

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # highway_env imports pygame; we never render

from highway_env.road.lane import LineType, StraightLane  # noqa: E402
from highway_env.road.road import Road, RoadNetwork  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.controller import ControlledVehicle  # noqa: E402

MAX_SUBSTEP_S = 0.02  # longest integration step of the highway-env dynamics [s]
TRAFFIC_SPEED_GAIN = (0.05, 0.25)  # other vehicles drive (1 + U(lo, hi)) x the ego speed


class EgoVehicle(IDMVehicle):
    """The ego: highway-env's controlled vehicle (cruise control at ``target_speed``,
    lateral cascade to ``target_lane_index``) with

    - softer lateral control and a first-order steering actuator (module docstring;
      without the lag a commanded lane change steps the yaw rate from 0 to its peak
      within one sub-step, an infinite yaw acceleration);
    - adaptive cruise control: it brakes only when a vehicle ahead (in its lane or the
      lane it is moving into) is closer than IDM's desired gap d*, with the IDM gap term
      shifted to vanish at d = d*: a = KP_A (v0 - v) - a_max max(0, (d*/d)^2 - 1);
    - requested lane changes (``requested_lane``) taken one lane at a time and only when
      the target lane is safe (MOBIL's safety criterion: the new follower would brake
      less than LANE_CHANGE_MAX_BRAKING_IMPOSED, and the new leader is beyond d*/2).
      Its own MOBIL lane changes are off.
    """

    TAU_LATERAL = 1.5  # lateral position loop time constant [s] (stock 0.6)
    TAU_HEADING = 0.5  # heading loop time constant [s] (stock 0.2)
    TAU_PURSUIT = 0.5 * TAU_HEADING  # look-ahead time for the lane heading [s]
    KP_LATERAL = 1 / TAU_LATERAL  # [1/s]
    KP_HEADING = 1 / TAU_HEADING  # [1/s]
    TAU_STEERING = 0.3  # steering actuator lag [s]
    sub_step_s = MAX_SUBSTEP_S  # integration step the lag is discretised with [s] (set by simulate)
    steering_rad = 0.0  # actual steering angle [rad]
    requested_lane: int | None = None  # lane index the driver wants to reach

    def _safe_to_enter(self, lane_index) -> bool:
        ahead, behind = self.road.neighbour_vehicles(self, lane_index)
        if ahead is not None and self.lane_distance_to(ahead) < 0.5 * self.desired_gap(self, ahead):
            return False
        if behind is not None:
            return self.acceleration(ego_vehicle=behind, front_vehicle=self) >= -self.LANE_CHANGE_MAX_BRAKING_IMPOSED
        return True

    def act(self, action=None) -> None:
        _from, _to, lane = self.target_lane_index
        if self.requested_lane is not None and self.lane_index == self.target_lane_index:
            if lane == self.requested_lane:
                self.requested_lane = None
            else:
                step = (_from, _to, lane + (1 if self.requested_lane > lane else -1))
                if self._safe_to_enter(step):
                    self.target_lane_index = step
        ControlledVehicle.act(self)  # steering command and cruise acceleration -> self.action
        brake = 0.0
        for lane_index in {self.lane_index, self.target_lane_index}:
            front, _ = self.road.neighbour_vehicles(self, lane_index)
            if front is not None:
                d = max(self.lane_distance_to(front), 1e-3)
                brake = max(brake, (self.desired_gap(self, front) / d) ** 2 - 1.0)
        acceleration = self.action["acceleration"] - self.COMFORT_ACC_MAX * brake  # adaptive cruise control
        self.action["acceleration"] = float(np.clip(acceleration, -self.ACC_MAX, self.ACC_MAX))
        alpha = 1.0 - math.exp(-self.sub_step_s / self.TAU_STEERING)
        self.steering_rad += alpha * (self.action["steering"] - self.steering_rad)  # first-order lag
        self.action["steering"] = self.steering_rad


def world_from_highway(xy_hw: np.ndarray, heading_hw: np.ndarray, x0_hw: float, road_centre_y_hw: float,
                       start_y_m: float, velocity_hw: np.ndarray | None = None,
                       yaw_rate_hw: np.ndarray | None = None):
    """The one adapter from highway-env's road frame to the world frame.

    highway-env: x along the road [m], y to the right of travel [m] (lane i centre at
    y = i * lane_width), heading measured from +x towards +y [rad] (a right turn is
    positive). World (DESIGN.md): X across the road to the right, Y along the road
    forward, Z up [m]; heading 0 = +Y, counter-clockwise seen from above (a right turn
    is negative). So

        X = y_hw - road_centre_y_hw      (lanes centred on X = 0)
        Y = x_hw - x0_hw + start_y_m     (the ego starts at Y = start_y_m)
        Z = 0                            (flat road)
        heading = -heading_hw
        (vX, vY, vZ) = (vy_hw, vx_hw, 0),  yaw rate = -yaw_rate_hw

    xy_hw : array, shape (..., 2) highway-env positions [m] (NaN passes through)
    heading_hw : array, shape (...) highway-env headings [rad]
    velocity_hw : optional array, shape (..., 2) [m/s]; yaw_rate_hw : optional (...) [rad/s]
    Returns positions (..., 3) [m], headings (...) [rad], velocities (..., 3) [m/s] or
    None, yaw rates (...) [rad/s] or None, in the world.
    """
    xy_hw = np.asarray(xy_hw, dtype=float)
    zeros = np.where(np.isnan(xy_hw[..., 0]), np.nan, 0.0)
    p = np.stack([xy_hw[..., 1] - road_centre_y_hw, xy_hw[..., 0] - x0_hw + start_y_m, zeros], axis=-1)
    v = None
    if velocity_hw is not None:
        velocity_hw = np.asarray(velocity_hw, dtype=float)
        v = np.stack([velocity_hw[..., 1], velocity_hw[..., 0], np.zeros(velocity_hw.shape[:-1])], axis=-1)
    w = None if yaw_rate_hw is None else -np.asarray(yaw_rate_hw, dtype=float)
    return p, -np.asarray(heading_hw, dtype=float), v, w


def _rear_axle(vehicle) -> np.ndarray:
    """Vehicle origin in highway-env's frame: ground under the rear axle [m], (2,)."""
    return vehicle.position - 0.5 * vehicle.LENGTH * vehicle.direction


def _ego_rates(ego) -> tuple[np.ndarray, float]:
    """Rear-axle velocity (2,) [m/s] and yaw rate [rad/s] in highway-env's frame for the
    action about to be applied (the kinematic bicycle of ``Vehicle.step``)."""
    ego.clip_actions()
    beta = np.arctan(0.5 * np.tan(ego.action["steering"]))  # slip angle at the centre
    velocity = ego.speed * np.cos(beta) * ego.direction  # rear axle: no side slip
    yaw_rate = ego.speed * np.sin(beta) / (0.5 * ego.LENGTH)
    return velocity, float(yaw_rate)


def _road(lanes: int, lane_width_m: float, length_m: float, rng: np.random.RandomState) -> Road:
    """Straight lanes along +x, lane i centred at y = i * lane_width_m, no speed limit
    (every vehicle keeps its own target speed)."""
    net = RoadNetwork()
    for i in range(lanes):
        line_types = (LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                      LineType.CONTINUOUS_LINE if i == lanes - 1 else LineType.NONE)
        y = i * lane_width_m
        net.add_lane("0", "1", StraightLane([0.0, y], [length_m, y], width=lane_width_m,
                                            line_types=line_types, speed_limit=None))
    return Road(network=net, np_random=rng, record_history=False)


@dataclass(frozen=True, eq=False)
class HighwayRun:
    """What a highway-env drive produced, in world coordinates (``world_from_highway``):
    the ego's continuous trajectory and the other vehicles at every frame start
    (t_s (K,) [s], positions_m (K, M, 3) [m], headings_rad (K, M) [rad]; NaN rows for
    vehicles not on the road). ``drive_sim.world.road.build_world`` assembles the World."""

    trajectory: SampledTrajectory
    traffic_t_s: np.ndarray
    traffic_positions_m: np.ndarray
    traffic_headings_rad: np.ndarray


def simulate(scenario: Scenario) -> HighwayRun:
    """Drive the scenario's highway: ego trajectory (continuous) and traffic per frame.

    The simulation runs for ``n_frames`` frame intervals plus a margin covering the last
    frame's readout and exposure, so poses inside every frame's readout are samples, not
    extrapolation. Same scenario (and seed) -> identical run.
    """
    d = scenario.drive
    if d.speed_mps <= 0:
        raise ValueError("highway-env needs speed_kmh > 0 (build_world parks a static vehicle without it)")
    frame_dt = d.frame_interval_s
    n_sub = max(1, math.ceil(frame_dt / MAX_SUBSTEP_S - 1e-9))
    dt = frame_dt / n_sub
    margin_frames = math.ceil((scenario.camera.readout_time_s + scenario.camera.exposure_s) / frame_dt) + 1
    n_steps = (d.n_frames + margin_frames) * n_sub

    duration_s = n_steps * dt
    length_m = 2000.0 + 3.0 * d.speed_mps * duration_s  # the road never ends during the drive
    road = _road(d.lanes, d.lane_width_m, length_m, np.random.RandomState(scenario.seed))
    lane_index = ("0", "1", d.lane)
    spawn = EgoVehicle.create_random(road, speed=d.speed_mps, lane_id=d.lane, spacing=2.0)
    ego = EgoVehicle(road, spawn.position, spawn.heading, d.speed_mps, target_lane_index=lane_index,
                     target_speed=d.speed_mps, enable_lane_change=False)
    ego.sub_step_s = dt
    road.vehicles.append(ego)
    others = []
    for _ in range(d.vehicles):
        speed = d.speed_mps * (1.0 + road.np_random.uniform(*TRAFFIC_SPEED_GAIN))
        v = IDMVehicle.create_random(road, speed=speed)
        v.randomize_behavior()
        road.vehicles.append(v)
        others.append(v)

    changes = sorted(d.lane_changes, key=lambda c: c.at_s)
    t = np.arange(n_steps + 1) * dt
    xy = np.zeros((n_steps + 1, 2))
    vel = np.zeros((n_steps + 1, 2))
    head = np.zeros(n_steps + 1)
    yaw = np.zeros(n_steps + 1)
    traffic_xy = np.full((d.n_frames, len(others), 2), np.nan)
    traffic_head = np.full((d.n_frames, len(others)), np.nan)
    for k in range(n_steps + 1):
        while changes and changes[0].at_s <= t[k] + 1e-9:
            ego.requested_lane = changes.pop(0).lane
        road.act()
        xy[k], head[k] = _rear_axle(ego), ego.heading
        vel[k], yaw[k] = _ego_rates(ego)
        if k % n_sub == 0 and k // n_sub < d.n_frames:
            for m, v in enumerate(others):
                traffic_xy[k // n_sub, m], traffic_head[k // n_sub, m] = _rear_axle(v), v.heading
        if k < n_steps:
            road.step(dt)
    if ego.crashed:
        warnings.warn(f"{scenario.source}: the highway-env ego crashed; its trajectory after the crash is erratic")
    if ego.requested_lane is not None:
        warnings.warn(f"{scenario.source}: the ego did not reach the requested lane {ego.requested_lane} "
                      f"before the drive ended (traffic blocked it; it is in lane {ego.target_lane_index[2]})")

    centre_y = 0.5 * (d.lanes - 1) * d.lane_width_m
    args = dict(x0_hw=float(xy[0, 0]), road_centre_y_hw=centre_y, start_y_m=d.start_y_m)
    pos, heading, vel_world, yaw_world = world_from_highway(xy, head, velocity_hw=vel, yaw_rate_hw=yaw, **args)
    del xy, head, vel, yaw  # the spline's construction is the drive's memory peak: only its inputs stay
    traj = SampledTrajectory(t, pos, vel_world, heading, yaw_world)
    del pos, heading, vel_world, yaw_world
    traffic_pos, traffic_heading, _, _ = world_from_highway(traffic_xy, traffic_head, **args)
    # traffic is drawn, never measured: float32 holds a position to 4 mm at 100 km (half the memory)
    return HighwayRun(traj, np.arange(d.n_frames) * frame_dt, traffic_pos.astype(np.float32),
                      traffic_heading.astype(np.float32))
