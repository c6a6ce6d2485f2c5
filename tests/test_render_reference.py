"""The fast renderer against the literal Algorithm 1 (``drive_sim.camera.reference``).

Small sensors with Table 1 optics (36x24 mm, 35 mm lens, readout 0.05 s; the focal
length in pixels scales with the resolution so the field of view is kept), a few lamps
near the car, speeds 0 / 50 / 100 km/h, exposures 1/2000 s and 1/15 s.
Required: within 1 grey level on >= 99.9 % of pixels, blob centroids within 0.01 px.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drive_sim.camera import render
from drive_sim.world import scenario as scenario_mod
from drive_sim.camera.reference import render_camera_reference
from drive_sim.world.road import build_world
from positioning.lamps import LampMap

PAPER_CAMERA = dict(effects__coverage="centre", effects__noise="paper", effects__psf_sigma_px=0.0)  # Algorithm 1
LAMPS = LampMap.rows((-5.0, 5.0), 25.0, 7.0, 25.0, 2)  # 4 lamps 11-50 m ahead


def _centroids(img: np.ndarray) -> np.ndarray:
    # lamps: 20 grey levels above the background (median), intensity-free centroids
    n, _, _, cents = cv2.connectedComponentsWithStats((img > np.median(img) + 20).astype(np.uint8), connectivity=8)
    return cents[1:]


def _compare(sc, cameras, t_frame=0.2, waveforms=None, frame_index=1):
    traj = build_world(sc).trajectory
    for cam in cameras:
        fast = render.render_camera(sc, cam, traj, t_frame, LAMPS, waveforms, frame_index)
        ref = render_camera_reference(sc, cam, traj, t_frame, LAMPS, waveforms, frame_index)
        diff = np.abs(fast.astype(int) - ref.astype(int))
        assert (diff <= 1).mean() >= 0.999, f"{cam.name}: {(diff > 1).sum()} pixels differ by more than 1"
        cf, cr = _centroids(fast), _centroids(ref)
        assert len(cf) == len(cr) >= 1
        cf, cr = cf[np.lexsort(cf.T)], cr[np.lexsort(cr.T)]
        np.testing.assert_allclose(cf, cr, atol=0.01)


@pytest.mark.parametrize("speed_kmh", [0.0, 50.0, 100.0])
@pytest.mark.parametrize("exposure_s", [1 / 2000, 1 / 15])
@pytest.mark.parametrize("resolution_px, noise_fraction, cameras", [((360, 240), 0.1, 2), ((900, 600), 0.05, 1)])
def test_fast_equals_reference(speed_kmh, exposure_s, resolution_px, noise_fraction, cameras):
    """The issue's grid: 360x240 and 900x600 (both cameras at the small size, camera 1 at
    the larger to keep the literal renderer's time down), 0/50/100 km/h, 1/2000 and 1/15 s."""
    sc = scenario_mod.Scenario.paper().replace(
        camera__resolution_px=resolution_px, camera__exposure_s=exposure_s, drive__speed_kmh=speed_kmh,
        effects__noise_fraction=noise_fraction, **PAPER_CAMERA)
    _compare(sc, sc.rig_model().cameras[:cameras])


def test_fast_equals_reference_with_blooming_background_noise_and_waveforms():
    sc = scenario_mod.Scenario.paper().replace(
        camera__resolution_px=(360, 240), camera__exposure_s=1 / 500, effects__blooming_level=3.0,
        effects__noise_fraction=0.1, effects__background_luminance_cd_m2=300.0, **PAPER_CAMERA)
    square = {1: lambda t: 0.5 * (1 + np.sign(np.sin(2 * np.pi * 2000 * t))), 21: lambda t: 0.3 + 0 * t}
    _compare(sc, sc.rig_model(), waveforms=square)


def test_fast_equals_reference_turning_with_lamps_cut_by_the_image_border():
    """A 0.5 rad/s turn at 100 km/h (rotation during the frame) and a lamp grid dense
    enough that some faces are cut by the image border, with blooming spilling over it."""
    from drive_sim.world.trajectory import ConstantTurn

    sc = scenario_mod.Scenario.paper().replace(camera__resolution_px=(360, 240), camera__exposure_s=1 / 250,
                                         effects__noise_fraction=0.1, effects__blooming_level=2.0, **PAPER_CAMERA)
    lamps = LampMap.rows((-9.0, -6.0, -3.0, 0.0, 3.0, 6.0, 9.0), 6.0, 7.0, 10.0, 6, size_m=0.6)
    traj = ConstantTurn(speed_mps=100 / 3.6, yaw_rate_rps=0.5)
    for cam in sc.rig_model():
        fast = render.render_camera(sc, cam, traj, 0.3, lamps, frame_index=2)
        ref = render_camera_reference(sc, cam, traj, 0.3, lamps, frame_index=2)
        diff = np.abs(fast.astype(int) - ref.astype(int))
        assert (diff <= 1).mean() >= 0.999
        lit = ref > np.median(ref) + 20
        edge = np.concatenate([lit[0], lit[-1], lit[:, 0], lit[:, -1]])
        assert edge.any()  # the case is real: something lit touches the border
