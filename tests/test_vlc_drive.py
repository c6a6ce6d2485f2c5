"""Decoded lamp IDs on a drive the shipped scenarios do not use (issue 9): another
street, lens, exposure, frame rate and rig; a small sensor and few frames."""

from __future__ import annotations

import numpy as np
import pytest

from drive_sim import loop
from drive_sim import scenario as sc
from drive_sim.record import entity_paths, read_scalars

RATE_HZ = 15.0
ROWS = 800
ROW_S = 25e-6  # a 20 ms readout of 800 rows


def other_street(frames: int, **changes) -> sc.Scenario:
    """60 km/h past lamps 8 m high, 30 m apart in rows 12 m apart (40 cm faces), seen by a
    1200 x 800 camera pair with 16 mm f/2.8 lenses pitched up 15 deg, 15 Hz, exposure one
    row (25 us), chips 4/3 of a row off the frame rate by half a chip."""
    period = 1.0 / RATE_HZ
    table = {
        "name": "other_street", "seed": 7,
        "drive": {"source": "straight", "speed_kmh": 60.0, "frames": frames, "frame_rate_hz": RATE_HZ, "start_x_m": 2.0},
        "lights": {"rows_x_m": [-6.0, 6.0], "spacing_m": 30.0, "height_m": 8.0, "size_m": 0.4,
                   "luminance_cd_m2": 6000.0, "first_y_m": -30.0, "count_per_row": 20},
        "camera": {"sensor_mm": [12.0, 8.0], "resolution_px": [1200, 800], "focal_length_mm": 16.0,
                   "readout_time_s": ROWS * ROW_S, "exposure_s": ROWS * ROW_S / ROWS, "iso": 3200.0, "f_number": 2.8,
                   "pose_deg": [15.0, 0.0, 0.0]},
        "rig": [{"name": "left", "offset_m": [-0.6, 1.5, 1.4]}, {"name": "right", "offset_m": [0.6, 0.5, 1.7]}],
        "positioning": {"ids": "decode", "solvers": ["rig"], "velocity": "tracker"},
        "tracking": {"enabled": True},
        "vlc": {"scheme": "manchester", "chip_s": period / (round(period / (ROW_S * 4 / 3)) + 0.5)},
    }
    return sc.from_dict(table).replace(**changes) if changes else sc.from_dict(table)


def test_other_street_positions_with_decoded_ids():
    m = loop.run_scenario(other_street(40), record=False, progress=False)
    ids, rig = m["ids"], m["solvers"]["rig"]
    assert ids["mode"] == "decode"
    # the first lamp pair decodes after 5 frames (0.33 s, measured), one lamp's ID and the
    # map bootstrap the first fix; then association names every blob
    assert ids["time_to_first_fix_s"] <= 0.5
    assert ids["fix_rate_after_first_fix"] == 1.0
    assert rig["fix_rate"] >= 0.85  # the bar: 35 of 40 frames (measured 87.5 %)
    assert ids["decoded_lamps"] >= 1 and ids["decode_wrong"] == 0
    assert ids["used_wrong_fraction"] <= 0.001  # at most one wrong ID in 1000 used
    # 1.4 cm p95 measured; below 1 mm would mean truth leaked into the receiver
    assert 0.001 < rig["error_m"]["p95"] <= 0.04


def test_a_decoded_id_that_contradicts_the_map_is_rejected(monkeypatch):
    """Every decode after the first fix answers a far-away lamp's code: association is
    confident, so each such ID is flagged, counted and not used -- no wrong ID reaches the
    solvers and the drive keeps its fixes."""
    s = other_street(16)
    d = loop.Drive(s)
    idf = d.receiver.identifier
    far_code = idf.packet.code_of(int(s.lamp_map().ids[-1]))  # the last lamp of a row, 570 m ahead
    for k in range(8):
        d.step(k)
    assert d.receiver.tracker.initialised  # fixed by now (first fix at frame 5)
    idf.lamp_decoded.clear()
    for row in idf.tracks.values():
        for tr in row:
            tr.decoded_id, tr.pending = None, True
    monkeypatch.setattr(idf, "_decode", lambda samples: (far_code, 1.0))
    steps = [d.step(k) for k in range(8, 16)]
    rejected = [b for st in steps for b in st.blob_ids if b.state == "rejected"]
    assert rejected and all(b.lamp_id is None for b in rejected)
    assert d.metrics()["ids"]["rejected"] == len(rejected)
    used = [det for st in steps for det in st.detections]
    assert used and all(det.lamp_id != int(s.lamp_map().ids[-1]) for det in used)
    assert all("rig" in st.errors_m for st in steps)  # still fixed on the associated blobs


def test_recording_draws_ids_and_counts(tmp_path):
    out = tmp_path / "ids.rrd"
    loop.run_scenario(other_street(8), out_rrd=out, progress=False)
    paths = entity_paths(out)
    assert {"metrics/ids/associated", "metrics/ids/unknown", "metrics/ids/decoded_associated"} <= paths
    frames, counts = read_scalars(out, "metrics/ids/associated")
    assert counts[0] == 0 and counts[-1] > 0  # nothing named before the first fix, the map names blobs after
