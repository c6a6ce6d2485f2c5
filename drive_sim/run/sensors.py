"""The car's motion sensors: a speedometer and a yaw-rate gyro, seeded per run.

Speedometer (paper §4.3.1: "the error of a typical speedometer in a car is 10%"):
reading = true speed * (1 + b) * (1 + n), with a per-run scale bias b drawn uniformly
in [-error_fraction, +error_fraction] (or fixed by ``bias_fraction``) and per-reading
noise n ~ N(0, noise_fraction).
Gyro: reading = true yaw rate + b_g + n_g, b_g uniform in [-bias_rps, +bias_rps],
n_g ~ N(0, noise_rps).
GNSS (``[gnss]``): a fix x, y and a course, each with independent Gaussian noise of the
stds it reports, every frame. (A real receiver's errors are correlated over seconds;
the car uses the fix only to tell apart lamps hundreds of metres apart, where that
does not matter.)
"""

from __future__ import annotations

import math

import numpy as np

from drive_sim.world.scenario import Scenario
from positioning.records import CoarsePose

# Independent random streams of one run, all derived from the scenario seed.
STREAM_SENSORS = 1
STREAM_GNSS = 3  # its own stream: a car with GNSS reads the same speedometer as one without


class Sensors:
    """Speedometer and gyro of one run; ``read(truth)`` -> (speed [m/s], yaw rate [rad/s])."""

    def __init__(self, scenario: Scenario):
        self._rng = np.random.default_rng([scenario.seed, STREAM_SENSORS])
        sp, gy = scenario.speedometer, scenario.gyro
        drawn = float(self._rng.uniform(-sp.error_fraction, sp.error_fraction)) if sp.error_fraction > 0 else 0.0
        self.speed_bias_fraction = drawn if sp.bias_fraction is None else float(sp.bias_fraction)
        self.gyro_bias_rps = float(self._rng.uniform(-gy.bias_rps, gy.bias_rps)) if gy.bias_rps > 0 else 0.0
        self._speed_noise = sp.noise_fraction
        self._gyro_noise = gy.noise_rps
        self._gnss = scenario.gnss if scenario.gnss.enabled else None
        self._gnss_rng = np.random.default_rng([scenario.seed, STREAM_GNSS])

    def read(self, speed_mps: float, yaw_rate_rps: float) -> tuple[float, float]:
        speed = speed_mps * (1.0 + self.speed_bias_fraction) * (1.0 + self._rng.normal(0.0, self._speed_noise))
        gyro = yaw_rate_rps + self.gyro_bias_rps + self._rng.normal(0.0, self._gyro_noise)
        return max(0.0, float(speed)), float(gyro)

    def gnss(self, position_m, heading_rad: float) -> CoarsePose | None:
        """The GNSS fix of the true pose (None without a GNSS)."""
        g = self._gnss
        if g is None:
            return None
        sh = math.radians(g.heading_std_deg)
        xy = np.asarray(position_m, float)[:2] + self._gnss_rng.normal(0.0, g.position_std_m, 2)
        psi = float(heading_rad) + float(self._gnss_rng.normal(0.0, sh))
        return CoarsePose((float(xy[0]), float(xy[1])), psi, g.position_std_m, sh)
