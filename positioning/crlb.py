"""The Cramér–Rao lower bound of the vehicle position from one frame's geometry.

With white Gaussian centroid noise of std sigma [px] per axis on every observation,
the Fisher information of the pose theta = [p (3) [m], phi (3) [rad]] is
F = J^T J / sigma^2, J = d pixels / d theta of the rig solver's own rolling-shutter
model (``positioning.rig``: lamps seen at their row times, the speed along the
vehicle's forward axis known). Any unbiased estimator from the same observations has
cov(theta) >= F^-1 (Kay, *Fundamentals of Statistical Signal Processing: Estimation
Theory*, 1993, Ch. 3, p. 44); the position block of F^-1 marginalises the rotation.

The bound scales with sigma, so it is computed per unit noise: ``position_crlb``
returns sqrt(trace of the position block) [m per px of noise]; multiply by the
centroid noise measured on the rendered frames to get the bound in metres.
It is a bound for noise only: a speedometer bias or a map error adds a bias no
estimator removes, so the achieved RMSE over it (``RMSE / CRLB``) shows how much
of the error is noise (near 1) and how much is something else (>> 1).

With the rig solver's road prior (``RigOptions.road_prior_std``: the height, roll and
pitch of the car known from the road plane) the bound takes the same three prior
residuals: F = (J^T J + W^2) / sigma^2 with W the prior rows at weight sigma / std, the
Bayesian information of Gaussian priors (Van Trees, *Detection, Estimation, and
Modulation Theory* I, 1968, Sec. 2.4). It then no longer scales with sigma: it is
computed at the given ``noise_px`` and still returned per px of it (times ``noise_px``:
metres). It is finite for lamps on one line (a median row), which the prior makes
determined. On a simulated flat road the prior's mean is the truth, so an estimator can
do somewhat better than this bound (it is the bound for a prior that errs as its std).
"""

from __future__ import annotations

import numpy as np

from positioning import rig as rig_solver
from positioning.camera import Rig
from positioning.lamps import LampMap
from positioning.records import ObservationFrame


def position_crlb(
    frame: ObservationFrame,
    rig: Rig,
    lamps: LampMap,
    world_from_vehicle: np.ndarray,
    speed_mps: float,
    yaw_rate_rps: float = 0.0,
    road_prior_std: tuple[float, float, float] | None = None,
    noise_px: float = 1.0,
) -> float:
    """Root of the trace of the position CRLB per unit centroid noise [m/px].

    frame : the observations (camera, lamp id, pixel) whose rows give each one's time;
        evaluate at noise-free pixels (the bound is taken at the true parameters). A
        detection that carries its own noise (``Detection.noise_px``, e.g. short and long
        exposures) counts with it, so where every detection does, the bound is in metres
        at those noises (not per px)
    rig : calibrated cameras; lamps : the lamp map
    world_from_vehicle : array, shape (4, 4), the vehicle pose at ``frame.t_s``
    speed_mps : forward speed during the readout [m/s]; yaw_rate_rps : [rad/s]
    road_prior_std : None, or the rig solver's road prior (z [m], roll [deg], pitch [deg])
    noise_px : the centroid noise the prior is weighed against [px] (only with the prior:
        without it the bound per px does not depend on it)

    Returns inf when the observations do not determine the pose (fewer than three
    lamps, collinear lamps: a singular Fisher matrix).

    Checked against a Monte Carlo of the rig solver, which is efficient at small
    noise: its RMS error is this bound times the noise (tests/test_sweep.py).
    """
    T = np.asarray(world_from_vehicle, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"world_from_vehicle must be 4x4, got {T.shape}")
    data, why = rig_solver._gather(frame, rig, lamps, compensate=True, pixel_noise_px=1.0)
    if data is None:
        raise ValueError(why)
    if len(np.unique(data.lamp_ids)) < 3:
        return float("inf")
    prior = None
    if road_prior_std is not None:
        prior = rig_solver.RigOptions(pixel_noise_px=float(noise_px), road_prior_std=tuple(road_prior_std)).road_prior_weights()
    model = rig_solver._Model("forward_speed", "gyro", float(speed_mps), None, float(yaw_rate_rps), road_prior=prior)
    _, _, J = model.evaluate(model.pack(T[:3, 3], speed_mps, yaw_rate_rps), T[:3, :3], data, jac=True)
    JtJ = J.T @ J  # sigma^2 F
    if np.linalg.cond(JtJ) > rig_solver.MAX_CONDITION:
        return float("inf")
    cov = np.linalg.inv(JtJ)  # F^-1 at sigma = 1 px
    return float(np.sqrt(np.trace(cov[:3, :3])))
