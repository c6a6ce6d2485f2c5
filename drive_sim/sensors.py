"""The car's motion sensors: a speedometer and a yaw-rate gyro, seeded per run.

Speedometer (paper §4.3.1: "the error of a typical speedometer in a car is 10%"):
reading = true speed * (1 + b) * (1 + n), with a per-run scale bias b drawn uniformly
in [-error_fraction, +error_fraction] (or fixed by ``bias_fraction``) and per-reading
noise n ~ N(0, noise_fraction).
Gyro: reading = true yaw rate + b_g + n_g, b_g uniform in [-bias_rps, +bias_rps],
n_g ~ N(0, noise_rps).
"""

from __future__ import annotations

import numpy as np

from drive_sim.scenario import Scenario

# Independent random streams of one run, all derived from the scenario seed.
STREAM_SENSORS = 1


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

    def read(self, speed_mps: float, yaw_rate_rps: float) -> tuple[float, float]:
        speed = speed_mps * (1.0 + self.speed_bias_fraction) * (1.0 + self._rng.normal(0.0, self._speed_noise))
        gyro = yaw_rate_rps + self.gyro_bias_rps + self._rng.normal(0.0, self._gyro_noise)
        return max(0.0, float(speed)), float(gyro)
