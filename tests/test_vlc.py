"""VLC: the packet, the transmitters, the stripe decoder (issue 9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_sim.camera import render
from drive_sim.world import vlc
from drive_sim.world import scenario as scenario_mod
from drive_sim.world.road import build_world
from positioning.vlc.scheme import IdScheme
from positioning.detect import DetectOptions, detect_leds_fast
from positioning.vlc import stripes
from positioning.vlc.packet import PREAMBLE, ManchesterPacket, crc8

ROW_S = 0.05 / 2400  # Table 1 row time [s]


def test_crc8_check_value():
    assert crc8(b"123456789") == 0xF4  # CRC-8/SMBUS catalogue check value


def test_every_one_and_two_bit_error_is_rejected():
    # the CRC's Hamming distance is 4 at these lengths: no 1- or 2-bit error passes
    p = ManchesterPacket()
    for code in (0, 1, 37, 63):
        bits = p.payload_bits(code)
        assert p.check(bits) == code
        n = len(bits)
        for i in range(n):
            for j in range(i, n):
                flipped = list(bits)
                flipped[i] ^= 1
                if j != i:
                    flipped[j] ^= 1
                assert p.check(flipped) is None, (code, i, j)


def test_packet_is_balanced_and_flicker_free():
    cfg = IdScheme(scheme="manchester")
    p = cfg.packet
    assert p.n_chips == 6 + 2 * (6 + 8)  # preamble, 6-bit code, CRC-8
    for lamp_id in range(64):
        levels = vlc.manchester_levels(cfg, lamp_id)
        assert levels.mean() == pytest.approx(p.mean_level, abs=1e-12)  # the same mean for every lamp
    # spectrum of lamp 5 over 100 packets: every line below 1.25 kHz (where IEEE 1789 sets
    # limits) must be far inside its low-risk region (modulation < 0.08 % per Hz); the packet
    # repeats at 1.06 kHz and its line is what a slow eye could see
    wf = vlc.ChipWaveform(vlc.manchester_levels(cfg, 5), cfg.chip_s)
    dt = cfg.chip_s / 8
    t = np.arange(int(100 * p.period_s / dt)) * dt
    x = wf(t)
    spec = np.abs(np.fft.rfft(x)) / len(x) * 2
    f = np.fft.rfftfreq(len(x), dt)
    low = (f > 0) & (f < 1250)
    modulation_percent = 100 * spec[low] / x.mean()
    assert np.all(modulation_percent < 0.08 * f[low])


def test_chip_waveform_mean_over_is_the_exact_integral():
    rng = np.random.default_rng(0)
    wf = vlc.ChipWaveform(rng.uniform(0, 1, 34), 27.7e-6, t0_s=3e-4, drift=7e-6)
    t = rng.uniform(0, 0.01, 50)
    width = 20.8e-6
    fine = np.linspace(-0.5, 0.5, 20001)[:, None] * width + t[None, :]
    numeric = wf(fine).mean(axis=0)
    # 20,001 samples resolve a chip edge to 1/20,000 of the window
    assert np.allclose(wf.mean_over(t, width), numeric, atol=2e-4)


def _one_lamp(distance_m: float, exposure_s: float, chip_s: float, frames: int, speed_kmh: float = 0.0):
    """A 400 x 400 Table 1 camera (10 um pixels, 35 mm, 20.8 us rows) pitched up 20 deg
    at one lamp ``distance_m`` away along its axis (at mid-drive); the rendered frames'
    stripe samples."""
    th = math.radians(20.0)
    travel_m = speed_kmh / 3.6 * frames * 0.1
    lamp = (0.5, distance_m * math.cos(th) + 1.0 + travel_m / 2, 1.3 + distance_m * math.sin(th))
    sc = scenario_mod.from_dict({
        "name": "one_lamp",
        "drive": {"source": "straight", "speed_kmh": speed_kmh, "frames": frames, "frame_rate_hz": 10.0},
        "lights": {"lamp": [{"id": 37, "position_m": list(lamp)}]},
        "camera": {"sensor_mm": [4.0, 4.0], "resolution_px": [400, 400], "readout_time_s": 400 * ROW_S,
                   "exposure_s": exposure_s, "iso": 100.0 * 0.0005 / exposure_s, "pose_deg": [20.0, 0.0, 0.0]},
        "rig": [{"name": "cam1", "offset_m": [0.5, 1.0, 1.3]}],
        "vlc": {"scheme": "manchester", "chip_s": chip_s},
        "positioning": {"ids": "truth"},  # a render fixture: the decoders are called on its frames below
    })
    world, renderer = build_world(sc), render.RigRenderer(sc)
    waveforms = vlc.waveforms(sc.vlc, sc.lamp_map(), sc.seed, 10.0)
    cam = sc.rig_model().cameras[0]
    track = stripes.StripeTrack()
    rows = []
    for k in range(frames):
        t_frame = k * sc.drive.frame_interval_s
        img = renderer.render(world.trajectory, t_frame, k, waveforms)["cam1"]
        blobs = detect_leds_fast(img, DetectOptions(kernel_px=81)).blobs  # a kernel wider than the 30-row face
        assert len(blobs) == 1  # the stripes never split the face (off chips at 0.2)
        b = blobs[0]
        rows.append(b.rows[1] - b.rows[0] + 1)
        track.add(*stripes.row_samples(img, b.rows, b.cols, t_frame + exposure_s / 2, ROW_S))
    return sc, track, rows


@pytest.mark.parametrize("distance_m, exposure_rows", [(12.0, 1), (22.0, 1), (12.0, 2)])
def test_one_lamp_decodes_to_its_id(distance_m, exposure_rows):
    exposure_s = exposure_rows * ROW_S
    chip_s = exposure_s * 4 / 3 * 1.0001  # exposure 3/4 of a chip, as the default; not commensurate with the frame
    sc, track, rows = _one_lamp(distance_m, exposure_s, chip_s, frames=10, speed_kmh=5.0)
    assert min(rows) >= 12  # tall enough to be a stripe decoder's case
    res = track.decode(sc.vlc.packet)
    assert res.code == sc.vlc.packet.code_of(37), res
    assert res.confidence > 0.2  # above the identifier's MIN_CONFIDENCE


def test_paper_exposure_is_undecodable_never_wrong():
    # 1/2000 s is 24 rows, 18 chips of the default packet: every row averages the stripes away
    sc, track, _ = _one_lamp(15.0, 0.0005, IdScheme().chip_s, frames=10, speed_kmh=5.0)
    res = track.decode(sc.vlc.packet)
    assert res.code is None
    assert res.reason.startswith("no stripes")


def test_corrupt_packet_is_rejected_by_the_crc():
    # samples of a lamp whose packet has one bit flipped (both chips swapped): decodable
    # stripes, but the CRC refuses them
    cfg = IdScheme(scheme="manchester")
    p = cfg.packet
    levels = vlc.manchester_levels(cfg, 37).copy()
    levels[6 + 2 * 3], levels[6 + 2 * 3 + 1] = levels[6 + 2 * 3 + 1], levels[6 + 2 * 3]  # bit 3 flipped
    wf = vlc.ChipWaveform(levels, cfg.chip_s)
    t = np.sort(np.random.default_rng(1).uniform(0, 0.3, 400))
    res = stripes.decode(p, t, wf.mean_over(t, ROW_S), np.ones(len(t)))
    assert res.code is None and res.reason.startswith("crc"), res
    good = stripes.decode(p, t, vlc.ChipWaveform(vlc.manchester_levels(cfg, 37), cfg.chip_s).mean_over(t, ROW_S),
                          np.ones(len(t)))
    assert good.code == 37  # the same samples of the intact packet decode


def _jittered_frames(lamp_id: int, rng, frames: int, rows: int, exposure_s: float = ROW_S, jitter_s: float = 1e-3,
                     noise: float = 0.05):
    """Stripe samples (times, values, weights, frame stamps) of one lamp over ``frames``
    10 Hz frames of ``rows`` rows each, every frame stamped ``jitter_s`` (std) off; the
    lamp's level differs per frame (distance), ``noise`` is relative per row."""
    cfg = IdScheme(scheme="manchester")
    wf = vlc.ChipWaveform(vlc.manchester_levels(cfg, lamp_id), cfg.chip_s, rng.uniform(0, 1), rng.uniform(-1e-5, 1e-5))
    out = []
    for k in range(frames):
        stamp, r = 0.1 * k + rng.normal(0.0, jitter_s), np.arange(rows)
        v = rng.uniform(0.5, 2.0) * wf.mean_over(0.1 * k + r * ROW_S, exposure_s) * (1 + rng.normal(0.0, noise, rows))
        out.append((stamp + r * ROW_S, v, np.full(rows, 10.0), np.full(rows, stamp)))
    return [np.concatenate(a) for a in zip(*out)]


def test_jittered_frame_stamps_decode_per_frame_and_never_wrong():
    """A frame clock off by 1 ms (36 chips) leaves the fold by absolute time nothing to fold;
    searched frame by frame the packet decodes, and over 600 random lamps, row counts
    (12-30), frame counts (3-8) and 5 % noise it never names a wrong code (measured: 0
    wrong in 3000 such trials, 72-75 % decoded; the fold decoded 3 of 1200 right, 1 wrong)."""
    p = IdScheme(scheme="manchester").packet
    rng = np.random.default_rng(5)
    right = wrong = 0
    for _ in range(600):
        lamp = int(rng.integers(1, 400))
        res = stripes.decode_per_frame(p, *_jittered_frames(lamp, rng, int(rng.integers(3, 9)), int(rng.integers(12, 31))))
        right += res.code == lamp % 64
        wrong += res.code is not None and res.code != lamp % 64
    assert wrong == 0
    assert 0.6 < right / 600 < 0.9  # 20+ rows over 5+ frames decode every time (measured); 12 rows over 3 frames never
    t, v, w, f = _jittered_frames(37, rng, 8, 20)
    assert stripes.decode_per_frame(p, t, v, w, f).code == 37
    assert stripes.decode(p, t, v, w).code != 37  # the fold by the stamps cannot
    track = stripes.StripeTrack()
    for stamp in np.unique(f):  # through a track (frame by frame, as the identifier adds them)
        m = f == stamp
        track.add(t[m], v[m], w[m], stamp)
    assert track.decode(p, per_frame=True).code == 37


def test_per_frame_decode_refuses_the_paper_exposure_and_too_little():
    p = IdScheme(scheme="manchester").packet
    rng = np.random.default_rng(6)
    for _ in range(50):  # 1/2000 s: 24 rows of exposure average every chip away
        res = stripes.decode_per_frame(p, *_jittered_frames(int(rng.integers(1, 400)), rng, 8, 20, exposure_s=0.0005))
        assert res.code is None and res.reason.startswith("no stripes"), res
    res = stripes.decode_per_frame(p, *_jittered_frames(37, rng, 2, 30))
    assert res.code is None and res.reason.startswith("incomplete: 2 of 3 frames")
    res = stripes.decode_per_frame(p, *_jittered_frames(37, rng, 8, 11))  # 11 rows: 8 chips a frame, too few
    assert res.code is None and res.reason.startswith("incomplete: 0 of 3 frames")


@pytest.mark.parametrize("table, message", [
    ({"vlc": {"scheme": "morse"}}, "vlc.scheme: must be one of none, manchester, frame, got 'morse'"),
    ({"vlc": {"off_level": 1.0}}, "vlc.off_level: must be in [0, 1)"),
    ({"positioning": {"ids": "decode"}, "vlc": {"scheme": "none"}},
     "positioning.ids: 'decode' (the default) reads the IDs the lamps broadcast"),
    # the default is 'decode': constant lamps are refused until the oracle is asked for by name
    ({"vlc": {"scheme": "none"}}, "or ids = 'truth' (the labelled oracle)"),
    # the paper's 1/2000 s against 28 us chips: nothing to decode, refused before the drive
    ({"positioning": {"ids": "decode"}, "camera": {"exposure_s": 0.0005}}, "averages chips of 27.8 us away"),
    ({"vlc": {"scheme": "frame", "carrier_hz": 405.0}, "positioning": {"ids": "truth"}}, "vlc.carrier_hz: must be a multiple of the frame rate 10 Hz"),
])
def test_vlc_table_is_validated_in_one_line(table, message):
    with pytest.raises(scenario_mod.ScenarioError) as exc:
        scenario_mod.from_dict({"drive": {"frames": 2}, **table}, "bad.toml")
    text = str(exc.value)
    assert message in text and "\n" not in text and text.startswith("bad.toml")


def test_frame_scheme_is_balanced_and_two_frames_tell_a_bit():
    # the frame-rate transmitter: a 400 Hz square wave (bit 0) shows one level in two frames
    # 0.1 s apart; 405 Hz (bit 1) shows opposite levels; every period averages to 1/2
    wf = vlc.FrameWaveform([0, 1], 400.0, 10.0)
    t0 = np.array([0.0101, 0.0101 + 0.1])  # two samples inside bit 0 (0 .. 0.2 s)
    assert wf(t0)[0] == wf(t0)[1]
    t1 = t0 + 0.2  # inside bit 1
    assert wf(t1)[0] != wf(t1)[1]
    t = np.arange(0, 0.4, 1e-6)
    assert wf(t).mean() == pytest.approx(0.5, abs=0.01)


def _square_face(centre_px, side_px: float, angle_deg: float, level_of_row, shape=(100, 120), gamma: float = 2.2,
                 supersampling: int = 8):
    """A uniformly lit square face turned by ``angle_deg`` in the image, each row scaled
    by ``level_of_row(rows)`` (the stripes), as a uint8 frame with the tone curve; and its
    pixel coverage (H, W) in [0, 1], supersampled."""
    H, W = shape
    ss = supersampling
    y, x = np.mgrid[0:H * ss, 0:W * ss]
    x, y = (x + 0.5) / ss - 0.5, (y + 0.5) / ss - 0.5  # pixel centres at integers
    a = math.radians(angle_deg)
    dx, dy = x - centre_px[0], y - centre_px[1]
    u, v = math.cos(a) * dx + math.sin(a) * dy, -math.sin(a) * dx + math.cos(a) * dy
    cover = ((np.abs(u) <= side_px / 2) & (np.abs(v) <= side_px / 2)).reshape(H, ss, W, ss).mean(axis=(1, 3))
    lin = cover * level_of_row(np.arange(H))[:, None] * (200 / 255) ** gamma
    return np.round(255 * lin ** (1 / gamma)).astype(np.uint8), cover


@pytest.mark.parametrize("angle_deg", [0.0, 20.0, 30.0, 45.0])
def test_demodulated_centroid_of_a_turned_face(angle_deg):
    """A face seen turned (a roundabout, a curve) is a quadrilateral with a corner at its
    top and bottom: its rows' widths rise, then fall. The demodulated centroid must still
    be the uniformly lit face's area centroid. Chips of 3 rows between a top and a bottom
    pair of rows at one level, so that the partly covered first and last rows share
    their neighbour's level: a row's partial coverage and its level cannot be told apart
    (the decoder's own limit, not tested here). Measured: <= 0.03 px at 20 deg; one line
    through all the rows' widths (the model before) was 0.15 px off there, and 0.08 px
    at 30 deg."""
    centre = (60.3, 50.6)
    _, cover = _square_face(centre, 30.0, angle_deg, lambda r: np.ones(len(r)))
    lit = np.flatnonzero(cover.sum(axis=1) > 0)
    r0, r1 = lit[0], lit[-1]

    def levels(r):
        chips = np.where(((r - r0 - 2) // 3) % 2 == 0, 0.25, 1.0)
        return np.where((r <= r0 + 1) | (r >= r1 - 1), 1.0, chips)

    img, _ = _square_face(centre, 30.0, angle_deg, levels)
    rows, cols = np.nonzero(img > 0)
    truth = (cover.sum(axis=0) @ np.arange(cover.shape[1]) / cover.sum(),
             cover.sum(axis=1) @ np.arange(cover.shape[0]) / cover.sum())
    u, v = stripes.demodulated_centroid(img, (rows.min(), rows.max()), (cols.min(), cols.max()))
    # 0.04 px: the 8-bit quantisation of the dim rows and of the partly covered pixels
    assert abs(u - truth[0]) < 0.04 and abs(v - truth[1]) < 0.04


def _fold_samples(lamp_id: int, rng, missing_bits=(), weak_bits=(), n: int = 600, noise: float = 0.03):
    """Stripe samples of one lamp over 0.3 s (one-row exposures, 5 frames' worth of rows)
    with the chips of ``missing_bits`` (payload bit numbers) never sampled and those of
    ``weak_bits`` read at the mid level (a bit seen only through its chips' edges)."""
    cfg = IdScheme(scheme="manchester")
    p = cfg.packet
    wf = vlc.ChipWaveform(vlc.manchester_levels(cfg, lamp_id), cfg.chip_s, rng.uniform(0, p.period_s))
    t = np.sort(rng.uniform(0.0, 0.3, 4 * n))
    chip = np.floor((t - wf.t0_s) / p.chip_s).astype(np.int64) % p.n_chips
    bit = np.where(chip >= len(PREAMBLE), (chip - len(PREAMBLE)) // 2, -1)
    t = t[~np.isin(bit, missing_bits)][:n]
    v = wf.mean_over(t, ROW_S)
    b = bit[~np.isin(bit, missing_bits)][:n]
    v = np.where(np.isin(b, weak_bits), (1 + cfg.off_level) / 2, v) * (1 + rng.normal(0.0, noise, len(t)))
    return p, t, v, np.ones(len(t))


def test_three_bits_unseen_or_too_weak_are_filled_by_the_crc():
    """The CRC-8's Hamming distance 4 fills 3 erased bits uniquely: a lamp whose rows
    missed 3 bits, or saw 2 of them only weakly (their chips' edges), decodes (and 4
    missing never decodes wrong: ``test_erasures_never_decode_a_wrong_code``)."""
    rng = np.random.default_rng(7)
    p, t, v, w = _fold_samples(37, rng, missing_bits=(2, 5, 9))
    assert stripes.decode(p, t, v, w).code == 37
    p, t, v, w = _fold_samples(37, rng, missing_bits=(4,), weak_bits=(1, 10))
    res = stripes.decode(p, t, v, w)
    assert res.code == 37 and res.contrast >= stripes.MIN_CONTRAST  # the contrast of the bits it read


def test_erasures_never_decode_a_wrong_code():
    """Over 400 random lamps, 0-4 bits unseen, 0-2 more read weakly, 3 % noise: never a
    wrong code (the erasures are at most 3, and a preamble weaker than its bits is no
    preamble: ``MAX_BIT_STRENGTH``). Measured: 278 of 400 right, 0 wrong; with at most 2
    erasures and every seen bit strong, as before 2026-12-22: 88 right."""
    rng = np.random.default_rng(11)
    right = wrong = 0
    for _ in range(400):
        lamp = int(rng.integers(0, 64))
        bits = rng.permutation(14)
        n_miss, n_weak = int(rng.integers(0, 5)), int(rng.integers(0, 3))
        res = stripes.decode(*_fold_samples(lamp, rng, tuple(bits[:n_miss]), tuple(bits[n_miss:n_miss + n_weak]),
                                            n=int(rng.integers(60, 400))))
        right += res.code == lamp
        wrong += res.code is not None and res.code != lamp
    assert wrong == 0
    assert right > 200  # 234 of the draws have at most 3 erasures: those decode


def test_a_preamble_weaker_than_the_bits_is_no_preamble():
    """The preamble's runs read at half their contrast against full-contrast bits: the
    alignment is not the packet's (a bit's chips are an on and an off, as the preamble's
    runs are), refused before the CRC is asked."""
    cfg = IdScheme(scheme="manchester")
    p = cfg.packet
    levels = vlc.manchester_levels(cfg, 37).copy()
    mid = (1 + cfg.off_level) / 2
    levels[:len(PREAMBLE)] = mid + (levels[:len(PREAMBLE)] - mid) * 0.3
    wf = vlc.ChipWaveform(levels, cfg.chip_s)
    t = np.sort(np.random.default_rng(2).uniform(0, 0.3, 400))
    res = stripes.decode(p, t, wf.mean_over(t, ROW_S), np.ones(len(t)))
    assert res.code is None and res.reason.startswith("no preamble"), res


def test_a_track_of_two_lamps_never_decodes_a_third():
    """The samples of a track that swapped lamps every frame (two lamps, 3-6 frames of
    10-30 rows, levels 0.6-1.4, 3 % noise): over 400 such tracks no decode the identifier
    would use (confidence >= its MIN_CONFIDENCE) names a lamp that is neither, and every
    code given follows its samples (``MIN_FIT``). Measured: 0 such of 400 (15 name one of
    the two); with weak bits as erasures and no fit test: 1."""
    from positioning.vlc.identify import MIN_CONFIDENCE

    cfg = IdScheme(scheme="manchester")
    p = cfg.packet
    rng = np.random.default_rng(3)
    third = 0
    for _ in range(400):
        a, b = (int(x) for x in rng.choice(64, 2, replace=False))
        waves = [vlc.ChipWaveform(vlc.manchester_levels(cfg, i), cfg.chip_s, rng.uniform(0, p.period_s)) for i in (a, b)]
        frames, rows = int(rng.integers(3, 7)), int(rng.integers(10, 30))
        t, v = [], []
        for k in range(frames):
            tt = 0.1 * k + rng.uniform(0, 0.02) + np.arange(rows) * ROW_S
            t.append(tt)
            v.append(waves[k % 2].mean_over(tt, ROW_S) * rng.uniform(0.6, 1.4) * (1 + rng.normal(0, 0.03, rows)))
        res = stripes.decode(p, np.concatenate(t), np.concatenate(v), np.ones(frames * rows))
        if res.code is not None:
            assert res.fit >= stripes.MIN_FIT
            third += res.confidence >= MIN_CONFIDENCE and res.code not in (a, b)
    assert third == 0
