"""The frame-rate scheme's receiver (issue 9): one brightness sample of a lamp per frame,
demodulated over frames where the stripes are gone (far lamps, the paper's 1/2000 s)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_sim.camera import render
from drive_sim.world import vlc
from drive_sim.world import scenario as scenario_mod
from drive_sim.world.road import build_world
from positioning.vlc.scheme import IdScheme
from positioning.detect import detect_leds_fast
from positioning.vlc import frames, stripes

ROW_S = 0.05 / 2400  # Table 1 row time [s]
RATE_HZ = 10.0


def _scheme(cfg: IdScheme) -> frames.FrameScheme:
    return frames.FrameScheme(RATE_HZ, cfg.carrier_hz, cfg.packet)


def _far_lamp(distance_m: float, frames_n: int, exposure_s: float = 0.0005, speed_kmh: float = 18.0):
    """A 400 x 400 Table 1 camera (10 um pixels, 35 mm, 20.8 us rows, 1/2000 s) pitched up
    10 deg at lamp 37 ``distance_m`` ahead along its axis (at mid-drive), broadcasting the
    frame scheme; per frame the detected blob's flux sample and its stripe samples."""
    th = math.radians(10.0)
    travel_m = speed_kmh / 3.6 * frames_n / RATE_HZ
    lamp = (0.5, distance_m * math.cos(th) + 1.0 + travel_m / 2, 1.3 + distance_m * math.sin(th))
    sc = scenario_mod.from_dict({
        "name": "far_lamp", "seed": 3,
        "drive": {"source": "straight", "speed_kmh": speed_kmh, "frames": frames_n, "frame_rate_hz": RATE_HZ},
        "lights": {"lamp": [{"id": 37, "position_m": list(lamp)}]},
        "camera": {"sensor_mm": [4.0, 4.0], "resolution_px": [400, 400], "readout_time_s": 400 * ROW_S,
                   "exposure_s": exposure_s, "iso": 100.0, "pose_deg": [10.0, 0.0, 0.0]},
        "rig": [{"name": "cam1", "offset_m": [0.5, 1.0, 1.3]}],
        "vlc": {"scheme": "frame"},
        "positioning": {"ids": "truth"},  # a render fixture: the decoders are called on its frames below
    })
    world, renderer = build_world(sc), render.RigRenderer(sc)
    waveforms = vlc.waveforms(sc.vlc, sc.lamp_map(), sc.seed, RATE_HZ)
    track, stripe = frames.FrameTrack(_scheme(sc.vlc)), stripes.StripeTrack(span_s=10.0)
    last, rows, half = None, [], 4
    for k in range(frames_n):
        t_frame = k * sc.drive.frame_interval_s
        t_s = t_frame + exposure_s / 2
        img = renderer.render(world.trajectory, t_frame, k, waveforms)["cam1"]
        blobs = detect_leds_fast(img).blobs
        assert len(blobs) <= 1
        if blobs:  # the lamp lit at this frame's sample
            b = blobs[0]
            last = b.pixel
            rows.append(b.rows[1] - b.rows[0] + 1)
            stripe.add(*stripes.row_samples(img, b.rows, b.cols, t_s, ROW_S))
        if last is not None:  # dark: no blob; sampled where it was (it moves < 1 px a frame)
            track.add(t_s, frames.window_flux(img, last, half))
    return sc, track, stripe, rows


def test_far_lamp_at_the_paper_exposure_decodes_over_frames():
    # 120 m at 1/2000 s: a blob of a few rows, its exposure 24 rows: no stripes to read
    sc, track, stripe, rows = _far_lamp(120.0, 46)
    assert max(rows) <= 6  # far: a stripe decoder would need 8 rows or more
    assert stripe.decode(sc.vlc.packet).code is None  # and it does not answer (never a wrong ID)
    assert len(track) >= 40  # sampled in (almost) every frame, lit or dark
    res = track.decode()
    assert res.code == sc.vlc.packet.code_of(37), res  # 37 mod 64: the lamp's own code
    assert res.confidence > 0.2  # above the identifier's MIN_CONFIDENCE


def test_too_few_frames_is_incomplete_not_wrong():
    sc, track, _, _ = _far_lamp(120.0, 30)
    res = track.decode()
    assert res.code is None and res.reason.startswith("incomplete")  # 30 < 36 frames: not one whole packet


def _samples(bits, n, exposure_s=0.0005, seed=0, t0=0.037):
    """Flux samples (frame times, flux) of a frame-scheme lamp sending ``bits``, one a frame
    at row 300 (moving 2 rows a frame), with 2 % noise and the flux rising 20 % (approach)."""
    rng = np.random.default_rng(seed)
    wf = vlc.FrameWaveform(bits, 400.0, RATE_HZ, t0, 3e-6)
    t_s = np.arange(n) / RATE_HZ + exposure_s / 2
    t_row = t_s + (300 + 2 * np.arange(n)) * ROW_S
    level = wf(t_row[:, None] + np.linspace(-0.5, 0.5, 101)[None, :] * exposure_s).mean(axis=1)
    flux = 100.0 * np.linspace(1.0, 1.2, n) * level + rng.normal(0.0, 2.0, n)
    return t_s, np.clip(flux, 0.0, None)


def test_corrupt_sequence_is_rejected_by_the_crc():
    cfg = IdScheme(scheme="frame")
    p, sch = cfg.packet, _scheme(cfg)
    bits = list(vlc.FRAME_SOF_BITS) + p.payload_bits(37)
    good = frames.decode(sch, *_samples(bits, 60))
    assert good.code == 37, good  # the intact sequence decodes
    bad = list(bits)
    bad[4 + 2] ^= 1  # one ID bit flipped at the transmitter: CRC-8 (distance 4) catches it
    res = frames.decode(sch, *_samples(bad, 60))
    assert res.code is None and res.reason.startswith("crc"), res


def test_noise_and_constant_lamps_are_never_decoded():
    sch = _scheme(IdScheme(scheme="frame"))
    rng = np.random.default_rng(5)
    t = np.arange(60) / RATE_HZ
    # 300 sequences of random flux: none may pass (start of frame, consistency, one erasure, CRC)
    assert all(frames.decode(sch, t, rng.uniform(0, 100, 60)).code is None for _ in range(300))
    res = frames.decode(sch, t, 50.0 + rng.normal(0, 0.5, 60))  # an unmodulated lamp
    assert res.code is None and res.reason.startswith("no modulation"), res


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def frame_street(frames_n: int) -> scenario_mod.Scenario:
    """scenarios/frame_street.toml (60 km/h, lamps 8 m high every 30 m, a 1200 x 800 pair
    of 16 mm lenses, 20 Hz, the paper's 1/2000 s, the frame scheme), its first frames."""
    return scenario_mod.load(ROOT / "scenarios" / "frame_street.toml").replace(drive__frames=frames_n)


def test_frame_street_positions_with_decoded_ids_at_the_paper_exposure():
    from drive_sim.run import loop

    d = loop.Drive(frame_street(60))
    steps = [d.step(k) for k in range(60)]
    m = d.metrics()
    partial = [b for st in steps for b in st.blob_ids if b.state == "partial"]
    assert partial and all(b.lamp_id is None for b in partial)  # partly lit blobs: seen, never used
    ids, rig = m["ids"], m["solvers"]["rig"]
    assert ids["mode"] == "decode"
    # a packet is 18 bits of two frames: 36 frames, 1.75 s at 20 Hz is the earliest (measured 1.9 s)
    assert 1.7 <= ids["time_to_first_fix_s"] <= 2.0
    assert ids["fix_rate_after_first_fix"] == 1.0  # association carries every frame after it
    # measured 4 lamps decoded (the bootstrap needs one and the map, or two), none wrong
    assert ids["decoded_lamps"] >= 2 and ids["decode_wrong"] == 0
    assert ids["rejected"] == 0  # no decode contradicted a confident association (crowded lamps are not sampled)
    assert ids["used_wrong_fraction"] <= 0.001  # measured 0 of 561
    # measured 1.3 cm: partly lit blobs (rows across an on/off edge, centroid off) are not
    # used ("partial"); with truth IDs, which use them, 5.7 cm. Below 1 mm would mean truth
    # leaked into the receiver
    assert 0.001 < rig["error_m"]["p95"] <= 0.04


def test_frame_scheme_exposure_is_validated():
    table = {"drive": {"frames": 2}, "positioning": {"ids": "decode"}, "vlc": {"scheme": "frame"},
             "camera": {"exposure_s": 0.002}}  # 0.8 carrier periods: every sample averages to 1/2
    with pytest.raises(scenario_mod.ScenarioError) as exc:
        scenario_mod.from_dict(table, "bad.toml")
    assert "at most 0.35 carrier periods" in str(exc.value)
