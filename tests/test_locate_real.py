"""positioning.locate on the real Luxapose photo (../shared/real/luxapose; skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from positioning import locate
from positioning.calibration import read_camera
from positioning.lamps import read_lamps_csv

REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "luxapose"
PHOTO = REAL / "2014-02-27--18-16-34-97.jpg"
# OpenCV's solvePnP (SQPnP, then Levenberg-Marquardt) on the peer's four pixels (README)
PNP_POSITION_M = np.array([0.39, -0.22, 0.10])
PEER_PX = {0: (3055.0, 3196.0), 2: (3259.0, 5631.0), 3: (1937.0, 4527.0), 4: (3161.0, 4403.0)}

pytestmark = pytest.mark.skipif(not PHOTO.is_file(), reason="../shared/real is absent")


def test_the_real_photo_is_located_within_10_cm_of_the_peers_pnp():
    res = locate.locate_files(PHOTO, REAL / "lumia1020_portrait.yaml", REAL / "lamps.csv", "tones")
    assert res.status == "ok", res.reason
    assert sorted(u.lamp_id for u in res.lamps_used) == [0, 2, 3, 4]  # the four lamps of the photo, named right
    # measured 1.4 cm from the README's position (the decoder's pixels are not the
    # peer's), 6.0 px RMS (the peer's pixels: 5.5 px)
    assert np.linalg.norm(res.pose.position_m - PNP_POSITION_M) < 0.10
    assert 1.0 < res.pose.reprojection_rms_px < 15.0  # blooming real lamps: pixels, not tenths


def test_the_solver_on_the_peers_pixels_gives_the_readmes_pnp_position():
    cam = read_camera(REAL / "lumia1020_portrait.yaml")
    lamps = read_lamps_csv(REAL / "lamps.csv")
    found = [locate.Sighting(px, (lamp_id,)) for lamp_id, px in PEER_PX.items()]
    res = locate.solve_pose(found, cam.intrinsics, lamps, cam.scan)
    assert res.status == "ok", res.reason
    # the same least squares as OpenCV's LM: (0.391, -0.221, 0.095) m, 5.5 px RMS
    assert np.linalg.norm(res.pose.position_m - PNP_POSITION_M) < 0.01
    assert res.pose.reprojection_rms_px == pytest.approx(5.5, abs=0.2)
    # the phone lay face up under the lamps: its optical axis points up
    assert res.pose.rotation[2, 2] > 0.95
