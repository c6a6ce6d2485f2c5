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

from drive_sim.world import streets
from drive_sim.world.scenario import Scenario
from drive_sim.world.trajectory import SampledTrajectory

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # highway_env imports pygame; we never render

from highway_env.road.lane import CircularLane, LineType, PolyLaneFixedWidth, StraightLane  # noqa: E402
from highway_env.road.road import Road, RoadNetwork  # noqa: E402
from highway_env import utils  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.controller import ControlledVehicle  # noqa: E402

MAX_SUBSTEP_S = 0.02  # longest integration step of the highway-env dynamics [s]
TRAFFIC_SPEED_GAIN = streets.TRAFFIC_SPEED_GAIN  # other vehicles drive (1 + U(lo, hi)) x the ego speed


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
    # look-ahead time for the lane heading [s]: the heading loop's own time constant, so
    # that on a curve the heading a look-ahead ahead commands the lane's yaw rate in full
    # (kappa v tau / tau) and the car holds the lane's centre (stock 0.5 TAU_HEADING holds
    # half of it and runs wide until the lateral loop makes up the rest: 0.5 m on a 30 m
    # ring at 36 km/h). A straight lane's heading is one number: nothing changes there.
    TAU_PURSUIT = TAU_HEADING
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

    CURVATURE_BASE_M = 5.0  # half the base of the lane curvature's central difference [m]

    def steering_control(self, target_lane_index) -> float:
        """highway-env's steering cascade (``ControlledVehicle.steering_control``) with the
        body's slip angle on a curve taken out of the heading reference: the kinematic
        bicycle's box centre moves at heading + beta, so a heading loop that aims the body
        along the lane (as the stock one does) turns tighter than the lane by beta until
        the lateral loop balances it, beta v TAU_LATERAL inside (1.25 m on a 30 m ring at
        36 km/h). beta_ff = arcsin(kappa L / 2) of the lane's curvature a look-ahead ahead;
        on a straight lane kappa = 0 and this is the stock controller to the bit."""
        lane = self.road.network.get_lane(target_lane_index)
        long, lat = lane.local_coordinates(self.position)
        ahead = long + self.speed * self.TAU_PURSUIT
        heading_ahead = lane.heading_at(ahead)
        b = self.CURVATURE_BASE_M
        kappa = utils.wrap_to_pi(lane.heading_at(ahead + b) - lane.heading_at(ahead - b)) / (2.0 * b)
        slip_ff = np.arcsin(np.clip(kappa * self.LENGTH / 2, -1, 1))
        lateral_speed_command = -self.KP_LATERAL * lat
        heading_command = np.arcsin(np.clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
        heading_ref = heading_ahead + np.clip(heading_command, -np.pi / 4, np.pi / 4) - slip_ff
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(np.clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        return float(np.clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))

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
    vehicles not on the road). ``drive_sim.world.road.build_world`` assembles the World.
    With ``[traffic] lights`` also at every sub-step (``fine_*``; None otherwise)."""

    trajectory: SampledTrajectory
    traffic_t_s: np.ndarray
    traffic_positions_m: np.ndarray
    traffic_headings_rad: np.ndarray
    fine_t_s: np.ndarray | None = None
    fine_positions_m: np.ndarray | None = None
    fine_headings_rad: np.ndarray | None = None


class _PolyLane(PolyLaneFixedWidth):
    """highway-env's fixed-width poly-line lane with its Frenet projection vectorised:
    the nearest point of the polyline (highway-env's searches its 1 m samples one by one
    in Python, ~0.3 ms a call on a 300 m road; every vehicle asks every lane every step)."""

    def __init__(self, lane_points, **kwargs):
        super().__init__(lane_points, **kwargs)
        p = np.asarray(lane_points, float)
        self._a, self._d = p[:-1], np.diff(p, axis=0)
        self._len = np.linalg.norm(self._d, axis=1)
        self._s0 = np.concatenate([[0.0], np.cumsum(self._len)[:-1]])

    def local_coordinates(self, position):
        rel = np.asarray(position, float) - self._a
        u = np.clip(np.einsum("ij,ij->i", rel, self._d) / self._len**2, 0.0, 1.0)
        k = int(np.argmin(np.sum((rel - u[:, None] * self._d) ** 2, axis=1)))
        t = self._d[k] / self._len[k]
        r = rel[k]
        along = float(r @ t)
        if 0 < k < len(self._a) - 1:
            along = min(max(along, 0.0), self._len[k])
        return self._s0[k] + along, float(t[0] * r[1] - t[1] * r[0])


@dataclass(frozen=True, eq=False)
class _Shaped:
    """A shaped or two-way road in highway-env (``_shaped_road``): the centre line, the
    arc lengths that bound its segments (an edge of the network each, nodes "f0",
    "f1", ... forward and "o0", "o1", ... oncoming), and the lanes' lateral offsets."""

    centre: streets.Centreline
    bounds: np.ndarray
    ours_m: np.ndarray
    oncoming_m: np.ndarray

    def edge(self, s: float, oncoming: bool = False) -> tuple[str, str]:
        if self.centre.closed:
            s = s % self.centre.length_m
        k = int(np.clip(np.searchsorted(self.bounds, s, side="right") - 1, 0, len(self.bounds) - 2))
        n = len(self.bounds) - 1
        nxt = (k + 1) % n if self.centre.closed else k + 1
        return (f"o{nxt}", f"o{k}") if oncoming else (f"f{k}", f"f{nxt}")


MAX_ARC_RAD = 0.5 * math.pi  # longest arc of one CircularLane (its Frenet frame wraps at +-pi) [rad]


def _hw(xy: np.ndarray) -> np.ndarray:
    """World X, Y -> highway-env x, y (x along the road's start, y right of it): a swap
    (``world_from_highway`` with no shift)."""
    return np.asarray(xy, float)[..., ::-1].copy()


def _lane(centre: streets.Centreline, s0: float, s1: float, d: float, width: float, line_types, reverse: bool):
    """One highway-env lane of the centre line's segment [s0, s1] at lateral offset d,
    driven from s1 to s0 when ``reverse`` (oncoming)."""
    kw = dict(width=width, line_types=line_types, speed_limit=None)
    if isinstance(centre, streets.Straight):
        a, b = _hw(centre.offset([s0, s1], [d, d]))
        return StraightLane(b, a, **kw) if reverse else StraightLane(a, b, **kw)
    if isinstance(centre, streets.Arc):
        R = centre.radius_m
        rho = abs(R + d)  # lane point = C + (R + d) (cos s/R, sin s/R); highway-env's phase = pi/2 - s/R (+pi if R + d < 0)
        base = 0.5 * math.pi + (math.pi if R + d < 0 else 0.0)
        p0, p1 = base - s0 / R, base - s1 / R
        centre_hw = _hw(centre.centre_m)
        if reverse:
            return CircularLane(centre_hw, rho, p1, p0, clockwise=not (R < 0), **kw)
        return CircularLane(centre_hw, rho, p0, p1, clockwise=R < 0, **kw)
    s = np.linspace(s0, s1, max(2, int(math.ceil((s1 - s0) / 2.0)) + 1))  # every ~2 m of the spline
    pts = _hw(centre.offset(s, np.full(len(s), d)))
    return _PolyLane([tuple(p) for p in (pts[::-1] if reverse else pts)], **kw)


def _shaped_road(scenario: Scenario, rng: np.random.RandomState, duration_s: float) -> tuple[Road, _Shaped]:
    """The scenario's road as a highway-env network in highway-env's frame (``_hw``): each
    segment of the centre line an edge of ``lanes`` lanes (``_lane``), oncoming edges
    mirrored left of it for a two-way road, the ring closed."""
    d = scenario.drive
    centre = scenario.centreline()
    ours, oncoming = streets.lane_offsets_m(d.lanes, d.lane_width_m, scenario.road.two_way)
    if isinstance(centre, streets.Straight):
        end = centre.length_m if centre.length_m is not None else d.start_y_m + 2000.0 + 3.0 * d.max_speed_mps * duration_s
        bounds = np.array([min(0.0, d.start_y_m) - 200.0, end])
    elif isinstance(centre, streets.Arc):
        n = max(1, math.ceil(centre.length_m / abs(centre.radius_m) / MAX_ARC_RAD - 1e-9))
        bounds = np.linspace(0.0, centre.length_m, n + 1)
    else:
        bounds = np.array([0.0, centre.length_m])
    shaped = _Shaped(centre, bounds, ours, oncoming)
    net = RoadNetwork()
    for k in range(len(bounds) - 1):
        s0, s1 = bounds[k], bounds[k + 1]
        for offsets, reverse in ((ours, False), (oncoming, True)):
            for i, off in enumerate(offsets):
                line_types = (LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                              LineType.CONTINUOUS_LINE if i == len(offsets) - 1 else LineType.NONE)
                net.add_lane(*shaped.edge(0.5 * (s0 + s1), reverse),
                             _lane(centre, s0, s1, float(off), d.lane_width_m, line_types, reverse))
    return Road(network=net, np_random=rng, record_history=False), shaped


def _place(road: Road, shaped: _Shaped, s: float, lane: int, oncoming: bool = False):
    """Lane index, highway-env position (the box centre on the lane's centre) and heading
    of a vehicle at arc length s of the centre line in lane ``lane``."""
    offsets = shaped.oncoming_m if oncoming else shaped.ours_m
    index = (*shaped.edge(s, oncoming), lane)
    lane_obj = road.network.get_lane(index)
    long, _ = lane_obj.local_coordinates(_hw(shaped.centre.offset([s], [offsets[lane]])[0]))
    return index, lane_obj.position(long, 0.0), float(lane_obj.heading_at(long))


def _steady_steering(shaped: _Shaped, s: float, d_lane: float, length_m: float) -> float:
    """highway-env steering angle that holds the lane's curvature at s (the kinematic
    bicycle's yaw rate v sin(beta) / (L/2) = v kappa; world left = highway-env negative)."""
    kappa = float(shaped.centre.curvature([s])[0])
    kappa_lane = kappa / (1.0 + kappa * d_lane)
    beta = math.asin(float(np.clip(-kappa_lane * 0.5 * length_m, -1.0, 1.0)))
    return math.atan(2.0 * math.tan(beta))


def _shaped_traffic(scenario: Scenario, road: Road, shaped: _Shaped, duration_s: float):
    """The ego at arc length ``start_y_m`` in lane ``lane`` (steered for the lane's
    curvature from the start), and the traffic: ahead of it one after the other at
    highway-env's spacing (``streets.traffic_gap_m``, as ``create_random``), random
    lanes; on a two-way road every second vehicle oncoming instead, spread so that they
    meet the ego through the drive."""
    d = scenario.drive
    s_ego = d.start_y_m
    # the box centre half a length ahead: the vehicle's origin (the rear axle) at s_ego
    index, pos, heading = _place(road, shaped, s_ego + 0.5 * EgoVehicle.LENGTH, d.lane)
    ego = EgoVehicle(road, pos, heading, d.speed_mps, target_lane_index=index, target_speed=d.speed_mps,
                     enable_lane_change=False)
    ego.steering_rad = _steady_steering(shaped, s_ego, float(shaped.ours_m[d.lane]), ego.LENGTH)
    road.vehicles.append(ego)
    n_oncoming = d.vehicles // 2 if scenario.road.two_way else 0
    others, s_last = [], s_ego
    end = shaped.centre.length_m if (shaped.centre.length_m is not None and not shaped.centre.closed) else shaped.bounds[-1]
    for m in range(d.vehicles):
        speed = d.speed_mps * (1.0 + road.np_random.uniform(*TRAFFIC_SPEED_GAIN))
        oncoming = scenario.road.two_way and m % 2 == 1
        if oncoming:
            j = m // 2
            s = s_ego + 40.0 + (d.speed_mps + speed) * duration_s * (j + 0.5) / max(n_oncoming, 1)
            lane = int(road.np_random.choice(len(shaped.oncoming_m)))
        else:
            s = s_last + streets.traffic_gap_m(speed, d.lanes) * road.np_random.uniform(0.9, 1.1)
            s_last = s
            lane = int(road.np_random.choice(len(shaped.ours_m)))
        if not shaped.centre.closed and s > end:
            continue  # beyond the road's end
        _, pos, heading = _place(road, shaped, s, lane, oncoming)
        v = IDMVehicle(road, pos, heading, speed)
        v.randomize_behavior()
        road.vehicles.append(v)
        others.append(v)
    return ego, others


def _legacy_traffic(road: Road, d):
    """Today's straight road: the ego and the traffic by highway-env's ``create_random``."""
    lane_index = ("0", "1", d.lane)
    spawn = EgoVehicle.create_random(road, speed=d.speed_mps, lane_id=d.lane, spacing=2.0)
    ego = EgoVehicle(road, spawn.position, spawn.heading, d.speed_mps, target_lane_index=lane_index,
                     target_speed=d.speed_mps, enable_lane_change=False)
    road.vehicles.append(ego)
    others = []
    for _ in range(d.vehicles):
        speed = d.speed_mps * (1.0 + road.np_random.uniform(*TRAFFIC_SPEED_GAIN))
        v = IDMVehicle.create_random(road, speed=speed)
        v.randomize_behavior()
        road.vehicles.append(v)
        others.append(v)
    return ego, others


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
    rng = np.random.RandomState(scenario.seed)
    if scenario.road.legacy:
        length_m = 2000.0 + 3.0 * d.max_speed_mps * duration_s  # the road never ends during the drive
        road = _road(d.lanes, d.lane_width_m, length_m, rng)
        ego, others = _legacy_traffic(road, d)
    else:
        road, shaped = _shaped_road(scenario, rng, duration_s)
        ego, others = _shaped_traffic(scenario, road, shaped, duration_s)
    ego.sub_step_s = dt

    changes = sorted(d.lane_changes, key=lambda c: c.at_s)
    # [drive] speed_changes: a new cruise target; highway-env's speed loop (KP_A, clipped
    # at ACC_MAX) and the adaptive cruise control brake or accelerate the ego to it
    speed_changes = sorted(d.speed_changes, key=lambda c: c.at_s)
    ramp = None  # (goal [m/s], rate [m/s^2]) of a speed change with rate_mps2 > 0
    t = np.arange(n_steps + 1) * dt
    xy = np.zeros((n_steps + 1, 2))
    vel = np.zeros((n_steps + 1, 2))
    head = np.zeros(n_steps + 1)
    yaw = np.zeros(n_steps + 1)
    traffic_xy = np.full((d.n_frames, len(others), 2), np.nan)
    traffic_head = np.full((d.n_frames, len(others)), np.nan)
    # [traffic] lights: the traffic at every sub-step too (the renderer places each light
    # where its vehicle was while a row was exposed: drive_sim.world.car_lights)
    fine = scenario.traffic.lights
    fine_xy = np.full((n_steps + 1, len(others), 2), np.nan) if fine else None
    fine_head = np.full((n_steps + 1, len(others)), np.nan) if fine else None
    for k in range(n_steps + 1):
        while changes and changes[0].at_s <= t[k] + 1e-9:
            ego.requested_lane = changes.pop(0).lane
        while speed_changes and speed_changes[0].at_s <= t[k] + 1e-9:
            command = speed_changes.pop(0)
            if command.rate_mps2 > 0:  # the cruise target ramps to the new speed
                ramp = (command.speed_kmh / 3.6, command.rate_mps2)
            else:
                ego.target_speed, ramp = command.speed_kmh / 3.6, None
        if ramp is not None:
            goal, rate = ramp
            step = rate * dt
            ego.target_speed = goal if abs(goal - ego.target_speed) <= step else ego.target_speed + math.copysign(step, goal - ego.target_speed)
        road.act()
        xy[k], head[k] = _rear_axle(ego), ego.heading
        vel[k], yaw[k] = _ego_rates(ego)
        if k % n_sub == 0 and k // n_sub < d.n_frames:
            for m, v in enumerate(others):
                traffic_xy[k // n_sub, m], traffic_head[k // n_sub, m] = _rear_axle(v), v.heading
        if fine:
            for m, v in enumerate(others):
                fine_xy[k, m], fine_head[k, m] = _rear_axle(v), v.heading
        if k < n_steps:
            road.step(dt)
    if ego.crashed:
        warnings.warn(f"{scenario.source}: the highway-env ego crashed; its trajectory after the crash is erratic")
    if ego.requested_lane is not None:
        warnings.warn(f"{scenario.source}: the ego did not reach the requested lane {ego.requested_lane} "
                      f"before the drive ended (traffic blocked it; it is in lane {ego.target_lane_index[2]})")

    if scenario.road.legacy:  # lanes centred on X = 0, the ego's start at Y = start_y_m
        centre_y = 0.5 * (d.lanes - 1) * d.lane_width_m
        args = dict(x0_hw=float(xy[0, 0]), road_centre_y_hw=centre_y, start_y_m=d.start_y_m)
    else:  # the road was built in the world's own frame (``_hw``: a swap)
        args = dict(x0_hw=0.0, road_centre_y_hw=0.0, start_y_m=0.0)
    pos, heading, vel_world, yaw_world = world_from_highway(xy, head, velocity_hw=vel, yaw_rate_hw=yaw, **args)
    del xy, head, vel, yaw  # the spline's construction is the drive's memory peak: only its inputs stay
    traj = SampledTrajectory(t, pos, vel_world, heading, yaw_world)
    del pos, heading, vel_world, yaw_world
    traffic_pos, traffic_heading, _, _ = world_from_highway(traffic_xy, traffic_head, **args)
    # traffic is drawn, never measured: float32 holds a position to 4 mm at 100 km (half the memory)
    fine_run = {}
    if fine:  # float64: these place the lights the cameras see
        fine_pos, fine_heading, _, _ = world_from_highway(fine_xy, fine_head, **args)
        fine_run = dict(fine_t_s=t, fine_positions_m=fine_pos, fine_headings_rad=fine_heading)
    return HighwayRun(traj, np.arange(d.n_frames) * frame_dt, traffic_pos.astype(np.float32),
                      traffic_heading.astype(np.float32), **fine_run)
