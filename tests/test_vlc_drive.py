"""Decoded lamp IDs on a drive the shipped scenarios do not use (issue 9): another
street, lens, exposure, frame rate and rig; a small sensor and few frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_sim.run import loop
from drive_sim.world import scenario as sc
from drive_sim.output.record import entity_paths, read_scalars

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
    idf.scheme.lamp_decoded.clear()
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
    loop.run_scenario(other_street(8, gnss__enabled=True), out_rrd=out, progress=False)
    paths = entity_paths(out)
    assert {"metrics/ids/associated", "metrics/ids/unknown", "metrics/ids/decoded_associated", "world/gnss"} <= paths
    frames, counts = read_scalars(out, "metrics/ids/associated")
    assert counts[0] == 0 and counts[-1] > 0  # nothing named before the first fix, the map names blobs after


# What the identifier made of the first 10 frames of other_street (blobs, the lamp IDs
# used, the IDs decoded), recorded before the identify stage was optimised for the 3 ms
# budget (issue 9): vectorised decoding and row profiles must not change a single ID.
# (A change to the renderer or the street changes this too: regenerate it then, after
# checking the IDs against the truth. Regenerated for the background noise's SplitMix64
# bytes: one dim blob more or less in frames 3, 8 and 9, every ID used still right.)
FIRST_FRAMES = [
    (18, [], []),
    (18, [], []),
    (18, [], []),
    (19, [], []),
    (20, [], []),
    (21, [3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 23, 23, 24, 24, 25, 25, 26, 26, 27, 27, 28], [23]),
    (19, [3, 4, 4, 5, 5, 6, 6, 7, 8, 23, 23, 24, 24, 25, 25, 26, 27, 27, 28], [23]),
    (17, [3, 4, 4, 5, 5, 6, 7, 23, 23, 24, 24, 25, 25, 26, 26, 27, 28], [23]),
    (20, [3, 4, 4, 5, 5, 6, 6, 7, 8, 9, 23, 23, 24, 24, 25, 25, 26, 27, 27, 28], [23]),
    (17, [4, 4, 5, 5, 6, 6, 7, 7, 23, 23, 24, 24, 25, 25, 26, 27, 28], [23]),
]


def test_identified_blobs_of_the_first_frames_are_unchanged():
    d = loop.Drive(other_street(len(FIRST_FRAMES)))
    for k, expected in enumerate(FIRST_FRAMES):
        st = d.step(k)
        used = sorted(b.lamp_id for b in st.blob_ids if b.lamp_id is not None)
        dec = sorted({b.decoded_id for b in st.blob_ids if b.decoded_id is not None})
        assert (len(st.blob_ids), used, dec) == expected, f"frame {k}"


# --- a road longer than the codes: lamps that share a code (the coarse GNSS prior) ------

LONG_ROAD = {"lights__count_per_row": 200}  # 6 km of two rows: each 6-bit code is 6 or 7 lamps'


def test_a_shared_code_is_named_by_a_coarse_pose_within_its_accuracy():
    """Lamp 203 (row 1, third lamp) shares code 11 with lamps 11, 75, 139, 267, 331, 395
    (at least 234 m away). Its blob is named by a coarse pose 5 m and 5 deg off (2 sigma of
    the pose's reported 2.5 m and 2.5 deg); not by one 300 m off (no candidate in its gate),
    nor without one; the misses are counted as ambiguous."""
    from positioning.records import CoarsePose
    from positioning.vlc.identify import Identifier, project_rolling

    s = other_street(1, **LONG_ROAD)
    lamps, rig = s.lamp_map(), s.rig_model()
    idf = Identifier(rig, lamps, s.vlc.packet)
    code = s.vlc.packet.code_of(203)
    assert code == 11 and (idf.codes == code).sum() == 7
    cam = rig.cameras[0]
    p, speed = np.array([2.0, 0.0, 0.0]), 60 / 3.6
    pixel = project_rolling(cam, p, 0.0, np.array([0.0, speed, 0.0]), 0.0, lamps.position_of([203]))[0]
    assert np.isfinite(pixel).all()

    def named(coarse):
        return idf._lamp_of_code(code, None, idf._coarse_at(cam, pixel, coarse, speed))

    sd, sh = 2.5, math.radians(2.5)
    for dx, dy, dpsi in [(5.0, 0.0, 0.0), (0.0, -5.0, 0.0), (3.5, 3.5, math.radians(5.0)), (0.0, 0.0, -math.radians(5.0))]:
        assert named(CoarsePose((2.0 + dx, dy), dpsi, sd, sh)) == 203
    assert idf.counts["ambiguous"] == 0
    assert named(CoarsePose((2.0, 300.0), 0.0, sd, sh)) is None
    assert named(None) is None
    assert idf.counts["ambiguous"] == 2
    with pytest.raises(ValueError, match="stds must be > 0"):
        CoarsePose((0.0, 0.0), 0.0, 0.0, sh)


def test_a_long_road_needs_the_coarse_prior_and_positions_with_it():
    """On 6 km of lamps every code repeats, periodically: without a coarse pose no decoded
    code names a lamp and the car never gets a first fix (the map looks the same a period
    further on); with a GNSS of 2.5 m and 2.5 deg std it positions as on the short street."""
    without = loop.run_scenario(other_street(40, **LONG_ROAD), record=False, progress=False)
    assert without["ids"]["time_to_first_fix_s"] is None and without["solvers"]["rig"]["fixes"] == 0
    assert without["ids"]["ambiguous"] > 0 and without["ids"]["coarse_prior"] is None  # 24 measured
    with_gnss = loop.run_scenario(other_street(40, gnss__enabled=True, **LONG_ROAD), record=False, progress=False)
    ids, rig = with_gnss["ids"], with_gnss["solvers"]["rig"]
    assert ids["coarse_prior"] == "gnss" and ids["ambiguous"] == 0
    # the first code (lamp 203's) decodes at frame 9: 0.67 s measured (the short street's
    # lamp 23 sends another code, decoded at frame 5)
    assert ids["time_to_first_fix_s"] <= 1.0
    assert ids["fix_rate_after_first_fix"] >= 0.99 and ids["used_wrong_fraction"] <= 0.001
    assert 0.001 < rig["error_m"]["p95"] <= 0.04  # 1.6 cm measured


def test_a_jittery_frame_clock_decodes_frame_by_frame_when_its_spec_is_known():
    """Frames stamped 1 ms (std) off: folded by their stamps no lamp ever decodes (no fix
    in 40 frames); told the clock's spec, the identifier searches each frame's packet
    phase on its own (``stripes.decode_per_frame``) and the drive positions."""
    jitter = sc.FaultsConfig(timestamp_jitter_s=0.001)
    blind = loop.run_scenario(other_street(40, faults=jitter), record=False, progress=False)
    assert blind["ids"]["time_to_first_fix_s"] is None and blind["solvers"]["rig"]["fixes"] == 0
    m = loop.run_scenario(other_street(40, faults=jitter, camera__timestamp_std_s=0.001), record=False, progress=False)
    ids, rig = m["ids"], m["solvers"]["rig"]
    assert ids["time_to_first_fix_s"] <= 1.0  # 0.87 s measured (13 frames)
    assert ids["fix_rate_after_first_fix"] >= 0.99 and ids["used_wrong_fraction"] <= 0.001
    assert 0.001 < rig["error_m"]["p95"] <= 0.04  # the fixes are of the rows' instants: 1.4 cm measured


def test_identify_and_process_get_the_same_stamp_of_a_jittered_frame(monkeypatch):
    """One stamp per frame: the identifier and the solvers see the same (jittered) time
    (each drew its own once, and the tracker's prediction for the association was for
    another instant than the fix: the filter lagged, Kalman p95 4.0 against 2.4 cm)."""
    d = loop.Drive(other_street(6, faults=sc.FaultsConfig(timestamp_jitter_s=0.001), camera__timestamp_std_s=0.001))
    seen = {"identify": [], "process": []}
    for owner, name in ((d.receiver.identifier, "identify"), (d.receiver, "process")):
        real = getattr(owner, name)
        monkeypatch.setattr(owner, name, lambda t, *a, _real=real, _name=name, **kw: seen[_name].append(t) or _real(t, *a, **kw))
    for k in range(6):
        d.step(k)
    assert len(seen["process"]) == 6 and seen["identify"] == seen["process"]
    assert np.ptp(np.array(seen["process"]) - d.times[:6]) > 1e-4  # jittered: the stamps are not the frame times
