"""Tone decoding on photos (positioning.vlc): estimator, glow profile, confidence,
classification, the photo pipeline on synthetic phone photos of LED tags
(drive_sim.studies.tone_photos: the old round-lamp class and the realistic class), the one real
Luxapose photo (skipped when ../shared/real is absent), the CLI.

The figures the bounds come from: ``python docs/tones_eval.py`` (docs/tones_eval.json):
over 50 seeded 1600 x 1200 photos (200 lamps) 98 % decoded to the right ID, none wrong,
worst frequency error 1.7 %; over 200 realistic 1200 x 900 photos (800 lamps) 74 %
right, none wrong, no reflection named, wrong tones (> 3 % off) at confidence 0.35 at
most; two 7712 x 4352 JPEGs 16/16; the real photo 4/4 right, none wrong.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from drive_sim import cli
from drive_sim.studies import tone_photos as tp
from positioning.vlc import photo, tones

ROOT = Path(__file__).resolve().parents[1]
T = tp.ROW_TIME_S
REAL = ROOT.parent / "shared" / "real" / "luxapose"  # not in the repository: its licence is unknown


# --- the waveform the renderer integrates (hand-computable) -----------------------------

def test_row_levels_integrate_the_square_wave_over_the_exposure():
    lamp = tp.Lamp(0, 0, 10, frequency_hz=1000.0, duty=0.5)  # on for [0, 0.5) ms of each 1 ms
    rows = np.array([0, 10, 23, 47])
    # row r starts at r * 21 us; a 42 us exposure: row 0 all on, row 10 (210-252 us) all on,
    # row 23 (483-525 us) on for 17 of 42 us, row 47 (987-1029 us) on for 29 of 42 us
    got = tp.row_levels(lamp, rows, T, 42e-6)
    np.testing.assert_allclose(got, [1.0, 1.0, 17 / 42, 29 / 42], atol=1e-9)
    assert np.all(tp.row_levels(dataclasses.replace(lamp, frequency_hz=0.0), rows, T, 42e-6) == 1.0)


# --- the estimator on profiles -----------------------------------------------------------

def _sine_profile(rng, f, rows=100, amp=10.0, noise=1.0):
    r = np.arange(rows)
    grey = 100 + 5 * (r / rows) ** 2 + amp * np.cos(2 * np.pi * f * r * T + rng.uniform(0, 2 * np.pi))
    return tones.RowProfile(grey + noise * rng.standard_normal(rows), np.ones(rows), T)


def test_estimate_tone_reaches_the_cramer_rao_bound_on_a_sinusoid():
    rng = np.random.default_rng(0)
    f, rows, amp, noise = 4000.0, 100, 10.0, 1.0
    err = np.array([tones.estimate_tone(_sine_profile(rng, f, rows, amp, noise), 800).frequency_hz - f
                    for _ in range(200)])
    # CRLB of a sinusoid's frequency in white noise: var(w) >= 12 s^2 / (A^2 N (N^2 - 1)) [rad/row]
    crlb_hz = np.sqrt(12 * noise ** 2 / (amp ** 2 * rows * (rows ** 2 - 1))) / (2 * np.pi * T)  # 2.6 Hz
    rms = float(np.sqrt(np.mean(err ** 2)))
    # the fit carries 6 harmonic and 3 trend terms, so it sits a little above the bound, never below
    assert 0.8 * crlb_hz < rms < 1.6 * crlb_hz, (rms, crlb_hz)
    assert abs(err.mean()) < 0.3 * crlb_hz  # unbiased


def test_noise_alone_is_no_tone():
    rng = np.random.default_rng(1)
    confs = []
    for _ in range(50):
        est = tones.estimate_tone(_sine_profile(rng, 4000.0, amp=0.0), 800)
        assert est.frequency_hz is None
        confs.append(est.confidence)
    # the best of ~150 trial frequencies explains 5-25 % of 100 rows of noise
    assert 0.02 < np.median(confs) < tones.MIN_CONFIDENCE_TONE


def test_too_few_rows_or_cycles_is_undecodable():
    rng = np.random.default_rng(2)
    assert "rows" in tones.estimate_tone(_sine_profile(rng, 4000.0, rows=6), 800).reason
    # 30 rows of 21 us show 1.5 cycles only above 2.4 kHz: a 1 kHz band is not searched
    est = tones.estimate_tone(_sine_profile(rng, 1000.0, rows=30), 800, max_hz=2000.0)
    assert est.frequency_hz is None and "cycles" in est.reason


def test_classify_gives_an_id_only_when_one_listed_tone_fits():
    listed = (1000.0, 2000.0, 2050.0, 4000.0)
    tone = lambda f, sigma=5.0, c=0.9: tones.ToneEstimate(f, sigma, c, 10.0)  # noqa: E731
    assert tones.classify(tone(1010.0), listed) == 0
    assert tones.classify(tone(3990.0), listed) == 3
    assert tones.classify(tone(2020.0), listed) is None  # 2000 and 2050 both within 3 %: ambiguous
    assert tones.classify(tone(3000.0), listed) is None  # no listed tone near
    assert tones.classify(tone(1010.0, c=0.3), listed) is None  # low confidence
    assert tones.classify(tone(1010.0, sigma=20.0), listed) is None  # 3 sigma = 6 % > 3 %: too uncertain
    assert tones.classify(tones.ToneEstimate(None, None, 0.1, 0.0, "no tone"), listed) is None
    assert tones.classify(tone(1010.0), ()) is None


def test_glow_bars_scale_each_bar_to_one_and_stop_where_the_glow_does():
    # a core bar of 200 (rows 40-48) and glow bars of 40, 10, 3 every 16 rows either side,
    # dark gaps of 0 between; a noise bump of 0.8 after the last bar
    y = np.zeros(140)
    for centre, height in ((44, 200), (28, 40), (60, 40), (12, 10), (76, 10), (92, 3)):
        y[centre - 4:centre + 5] = height
    y[108:111] = [0.4, 0.8, 0.4]
    profile = tones.RowProfile(y, np.full(y.size, 20.0), T)
    out = tones.glow_bars(profile, slice(38, 51), floor=1.0, max_gap_rows=20)
    assert out.glow
    kept = out.weight > 0
    # the bars of 200, 40, 10 and 3 all read 1 and the gaps 0, whatever their heights
    np.testing.assert_allclose(out.grey[[12, 28, 44, 60, 76, 92]], 1.0)
    assert np.all(out.grey[kept & (y == 0)] == 0)
    # the profile runs from the outermost bars' outer flanks (as long as their inner
    # halves: 8 rows past the top, to the dip 8 rows in) and leaves the bump out
    assert np.flatnonzero(kept)[[0, -1]].tolist() == [4, 100]
    # a bar further than max_gap_rows from the last one is no part of the lamp
    cut = tones.glow_bars(profile, slice(38, 51), floor=1.0, max_gap_rows=15)
    assert cut is None  # 16 rows apart: only the core's own bar is left


def test_glow_bars_none_without_a_bar_beyond_the_core():
    y = np.zeros(60)
    y[20:40] = np.hanning(20) * 100  # one lamp, unstriped glow: no bar of its own beyond the core
    assert tones.glow_bars(tones.RowProfile(y, np.full(60, 10.0), T), slice(18, 42), floor=1.0,
                           max_gap_rows=20) is None


def _blob(size, bright, ident=3, u=100.0):
    return photo.PhotoBlob((u, 50.0), size, 3000.0, ident, 0.9, bright_grey=bright)


def test_resolve_duplicates_keeps_an_id_only_on_the_one_clearly_the_lamp():
    lamp, streak, fragment = _blob((30, 30), 250), _blob((80, 15), 250, u=300), _blob((12, 12), 40, u=500)
    other = _blob((30, 30), 250, ident=4, u=700)
    got = photo.resolve_duplicates([lamp, streak, fragment, other])
    # the round lamp over a saturated streak and a dim glow fragment: the lamp keeps it
    assert [b.id for b in got] == [3, None, None, 4]
    assert [b.conflict for b in got] == [True, True, True, False]
    # two round lamps alike (a saturated round reflection is one): neither is the lamp
    twin = _blob((31, 29), 240, u=900)
    assert [b.id for b in photo.resolve_duplicates([lamp, twin])] == [None, None]
    # brighter by DUPLICATE_DIMMER (1.5x) is the lamp, whatever the shapes
    dim = _blob((29, 30), 250 / photo.DUPLICATE_DIMMER, u=900)
    assert [b.id for b in photo.resolve_duplicates([lamp, dim])] == [3, None]


# --- whole photos ---------------------------------------------------------------------------

def _match(rp, blobs):
    """Per lamp of the photo: the nearest blob within its radius (or None)."""
    out = []
    for lamp in rp.spec.lamps:
        u, v = tp.stored_pixel(rp.spec, lamp)
        near = [b for b in blobs if np.hypot(b.pixel[0] - u, b.pixel[1] - v) < lamp.radius_px]
        out.append(min(near, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v)) if near else None)
    return out


def _decode(rp, grey=None):
    s = rp.spec
    grey = tp.render(s) if grey is None else grey
    return photo.decode_photo(grey, s.row_time_s, scan="cols" if s.rotate else "rows", tones_hz=rp.tones_hz)


def test_decode_rate_and_frequency_error_on_synthetic_phone_photos():
    right = wrong = lamps = 0
    rel = []
    for seed in range(30):  # 120 lamps: JPEG 75-95, blur, noise, clipped stripe tops, edge lamps, rotated
        rp = tp.random_photo(seed)
        for lamp, tone_id, blob in zip(rp.spec.lamps, rp.tone_ids, _match(rp, _decode(rp))):
            lamps += 1
            assert blob is not None, f"seed {seed}: lamp at {tp.stored_pixel(rp.spec, lamp)} not detected"
            right += blob.id == tone_id
            wrong += blob.id is not None and blob.id != tone_id
            if blob.frequency_hz is not None:
                rel.append(abs(blob.frequency_hz - lamp.frequency_hz) / lamp.frequency_hz)
    # never a wrong ID: classify answers None when unsure
    assert wrong == 0
    # measured 118/120 here, 196/200 over seeds 0-49: one miss is saturated in every row
    # (no stripes left), three are tones too fragile for an ID's confidence (2.3-3 cycles
    # that move 0.8-1.6 % with half a period trimmed off, or a glow profile of r2 0.58)
    assert right / lamps >= 0.95
    # worst measured 1.7 % over seeds 0-49 (a lamp cut by the frame to 3 cycles, clipped
    # stripes), 0.4 % over these; an ID's tolerance is 3 %. The median is ~0.03 % (many cycles)
    assert max(rel) < 0.02
    assert np.median(rel) < 0.002


def test_unlisted_tones_and_steady_lamps_get_no_id():
    for seed in range(8):
        rp = tp.random_photo(seed)
        between = tuple(dataclasses.replace(lamp, frequency_hz=(rp.tones_hz[k] * rp.tones_hz[k + 1]) ** 0.5)
                        for lamp, k in zip(rp.spec.lamps, (min(i, len(rp.tones_hz) - 2) for i in rp.tone_ids)))
        steady = tuple(dataclasses.replace(lamp, frequency_hz=0.0) for lamp in rp.spec.lamps)
        for lamps, what in ((between, "between two listed tones"), (steady, "steady")):
            spec = dataclasses.replace(rp.spec, lamps=lamps)
            blobs = _decode(dataclasses.replace(rp, spec=spec))
            assert len(blobs) == len(lamps)
            assert all(b.id is None for b in blobs), f"seed {seed}: a lamp {what} got an ID"
            if what == "steady":
                assert all(b.frequency_hz is None for b in blobs)  # no stripes: no tone


def test_scan_cols_decodes_a_rotated_photo_and_maps_pixels_back():
    rp = tp.random_photo(3, rotate=True, edge_lamp=False)
    grey = tp.render(rp.spec)
    assert grey.shape == (rp.spec.width_px, rp.spec.height_px)  # portrait: stored rotated
    for lamp, tone_id, blob in zip(rp.spec.lamps, rp.tone_ids, _match(rp, _decode(rp, grey))):
        assert blob is not None and blob.id == tone_id
        # a round lamp's mask is its fitted disc: the centre within a pixel, the box its
        # diameter less the 1-px inset on each side (and whole pixels)
        assert np.hypot(*(np.array(blob.pixel) - tp.stored_pixel(rp.spec, lamp))) < 1.0
        for size in blob.size_px:
            assert -4 < size - 2 * lamp.radius_px < 1
    # read along the wrong axis the stripes are columns: no lamp gets the right ID by chance of a wrong axis
    wrong_axis = photo.decode_photo(grey, T, scan="rows", tones_hz=rp.tones_hz)
    assert all(b.id is None for b in wrong_axis)


def test_a_full_size_jpeg_decodes_in_well_under_a_few_seconds(tmp_path):
    rp = tp.random_photo(1000, *tp.FULL_SIZE_PX, lamps=8)
    path = tmp_path / "photo.jpg"
    cv2.imwrite(str(path), tp.render(rp.spec))
    t0 = time.perf_counter()
    blobs = _decode(rp, photo.read_grey(path))
    seconds = time.perf_counter() - t0
    matched = _match(rp, blobs)
    assert all(b is not None and b.id == k for b, k in zip(matched, rp.tone_ids))
    # measured ~0.35 s for read + decode on a loaded 2-core machine; "a few seconds" is the goal
    assert seconds < 3.0


# --- the realistic class and the real photo -------------------------------------------------

@functools.lru_cache(maxsize=None)
def _realistic(seed):
    """A realistic photo and its decoded blobs (two tests read the same seeds)."""
    rp = tp.realistic_photo(seed)
    return rp, _decode(rp)


def _nearest(spec, lamp, blobs):
    u, v = tp.stored_pixel(spec, lamp)
    b = min(blobs, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v))
    return b if np.hypot(b.pixel[0] - u, b.pixel[1] - v) < lamp.radius_px * max(lamp.aspect, 1.0) else None


def test_realistic_photos_have_what_real_photos_have():
    rp = tp.realistic_photo(3, rotate=False, reflection=False, edge_lamp=False)
    grey = tp.render(rp.spec)
    assert np.median(grey) == 0  # a black background (the real photo's median is 0)
    for lamp in rp.spec.lamps:
        u, v, r = int(round(lamp.u)), int(round(lamp.v)), lamp.radius_px
        line = grey[:, u - 3:u + 4].mean(axis=1)  # along the scan through the lamp
        core = line[int(v - 0.5 * r):int(v + 0.5 * r)]
        # beyond the face and its edge's ramp (up to 0.25 r of it saturates)
        glow = np.concatenate([line[int(v - 3 * r):int(v - 1.5 * r)], line[int(v + 1.5 * r):int(v + 3 * r)]])
        assert core.max() > 230  # the core's bars saturate
        # the glow is striped out to 3 radii: bars of 2-50 % of white (the real lamps':
        # 10-45 % next to the core, 2 % 1.3-3 radii out) with fully dark gaps between
        assert 0.02 * 255 < glow.max() < 0.5 * 255
        assert glow.min() < 2
    # a lamp's saturated core is a bar, not a disc: 0.8 of its radius along the scan from
    # its centre it saturates across the scan over more than 0.8 of its width at the
    # centre (measured 0.84-0.97 on these lamps; the same lamps as discs 0.62-0.70)
    for lamp in rp.spec.lamps:
        steady = dataclasses.replace(lamp, frequency_hz=0.0)  # the face without its stripes
        u, v, r = int(round(lamp.u)), lamp.v, lamp.radius_px
        cols = np.arange(u - 3 * int(r), u + 3 * int(r))
        width = [np.count_nonzero(tp.lamp_grey(steady, np.array([round(v + dy)]), cols, rp.spec) > rp.spec.full_well_grey)
                 for dy in (0.0, -0.8 * r)]
        assert width[1] > 0.8 * width[0]


def test_realistic_photos_decode_right_and_never_name_a_reflection():
    right = wrong = lamps = reflections = named = 0
    for seed in range(24):  # 96 lamps and 12 reflections of a lamp, in phase with it
        rp, blobs = _realistic(seed)
        for k, lamp in enumerate(rp.spec.lamps):
            blob = _nearest(rp.spec, lamp, blobs)
            if lamp.reflection_of is not None:
                reflections += 1
                named += blob is not None and blob.id is not None
                continue
            lamps += 1
            right += blob is not None and blob.id == rp.tone_ids[k]
            wrong += blob is not None and blob.id is not None and blob.id != rp.tone_ids[k]
    assert reflections == 12
    assert wrong == 0 and named == 0
    # measured 69/96 here (docs/tones_eval.py: 595/800): the rest show too few cycles of
    # their glow (small lamps, low tones) and get no ID, not a wrong one
    assert right / lamps >= 0.65


def test_a_wrong_tone_has_a_confidence_below_the_id_threshold():
    right, wrong = [], []
    for rp, blobs in (_realistic(seed) for seed in range(30)):
        for lamp in rp.spec.lamps[:len(rp.tone_ids)]:
            blob = _nearest(rp.spec, lamp, blobs)
            if blob is not None and blob.frequency_hz is not None:
                off = abs(blob.frequency_hz / lamp.frequency_hz - 1) > tones.REL_TOL
                (wrong if off else right).append(blob.confidence)
    assert len(wrong) >= 3  # realistic seeds 14, 19 and 29 hold lamps decoded > 3 % off
    # measured 0.0 on each (docs/tones_eval.py: 0.35 at most over 28 wrong tones of 800
    # lamps); before the confidence counted cycles and the trimmed fit, 0.59-0.98
    assert max(wrong) < tones.MIN_CONFIDENCE_ID
    # while most right tones reach it: measured 0.77 here (90/117; 0.77 of the realistic set's)
    assert np.mean(np.array(right) >= tones.MIN_CONFIDENCE_ID) > 0.65


def test_the_real_luxapose_photo_four_lamps_right_none_wrong():
    path = REAL / "2014-02-27--18-16-34-97.jpg"
    if not path.exists():
        pytest.skip("the real photo (../shared/real/luxapose) is not here")
    blobs = photo.decode_photo(photo.read_grey(path), 2.1035e-05, scan="cols",
                               tones_hz=(2000, 2500, 3000, 3500, 4000))
    peer = {0: (3055, 3196), 2: (3259, 5631), 3: (1937, 4527), 4: (3161, 4403)}  # its README
    named = []
    for ident, (u, v) in peer.items():
        blob = min(blobs, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v))
        named.append(blob)
        assert np.hypot(blob.pixel[0] - u, blob.pixel[1] - v) < 3  # measured 0.5-1.7 px from the peer's pixel
        assert blob.id == ident
        # measured +0.3 ... +0.6 % (the stripe edges time the tags within 0.5 % of nominal;
        # the peer's FFT: +0.3 ... +2.9 %); the core alone gave +32 % and -3.7 %
        assert abs(blob.frequency_hz / (2000 + 500 * ident) - 1) < 0.01
        assert tones.MIN_CONFIDENCE_ID <= blob.confidence  # measured 0.70-0.88
    assert all(b.id is None for b in blobs if all(b is not n for n in named))  # nothing else named


# --- the command ---------------------------------------------------------------------------------

def _photo_file(tmp_path, rotate=False):
    rp = tp.random_photo(5, rotate=rotate, edge_lamp=True)
    path = tmp_path / "tags.png"
    cv2.imwrite(str(path), tp.render(rp.spec))
    return rp, path


def test_decode_command_prints_and_writes_the_json_schema(tmp_path, capsys):
    rp, path = _photo_file(tmp_path)
    out = tmp_path / "sub" / "blobs.json"
    tones_arg = ",".join(f"{f:g}" for f in rp.tones_hz)
    assert cli.main(["decode", str(path), "--row-time-s", "21e-6", "--tones-hz", tones_arg, "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert set(printed) == {"blobs"} and len(printed["blobs"]) == len(rp.spec.lamps)
    for b in printed["blobs"]:
        assert set(b) == {"pixel", "size_px", "frequency_hz", "id", "confidence"}
        assert len(b["pixel"]) == 2 and all(isinstance(x, float) for x in b["pixel"])
        assert len(b["size_px"]) == 2 and all(isinstance(x, int) and x > 0 for x in b["size_px"])
        assert b["frequency_hz"] is None or b["frequency_hz"] > 0
        assert b["id"] is None or 0 <= b["id"] < len(rp.tones_hz)
        assert 0.0 <= b["confidence"] <= 1.0
    assert sorted(b["id"] for b in printed["blobs"]) == sorted(rp.tone_ids)
    # without --tones-hz: frequencies, no IDs
    assert cli.main(["decode", str(path), "--row-time-s", "21e-6"]) == 0
    assert all(b["id"] is None and b["frequency_hz"] for b in json.loads(capsys.readouterr().out)["blobs"])


def test_decode_command_scan_cols_on_a_rotated_photo(tmp_path, capsys):
    rp, path = _photo_file(tmp_path, rotate=True)
    tones_arg = ",".join(f"{f:g}" for f in rp.tones_hz)
    assert cli.main(["decode", str(path), "--row-time-s", "21e-6", "--scan", "cols", "--tones-hz", tones_arg]) == 0
    assert sorted(b["id"] for b in json.loads(capsys.readouterr().out)["blobs"]) == sorted(rp.tone_ids)


@pytest.mark.parametrize("args, message", [
    (["{missing}", "--row-time-s", "21e-6"], "cannot read"),
    (["{text}", "--row-time-s", "21e-6"], "not a readable image"),
    (["{photo}", "--row-time-s", "0"], "--row-time-s"),
    (["{photo}", "--row-time-s=-2e-5"], "--row-time-s"),
    (["{photo}", "--row-time-s", "nan"], "--row-time-s"),
    (["{photo}", "--row-time-s", "21e-6", "--tones-hz", "1000,abc"], "--tones-hz"),
    (["{photo}", "--row-time-s", "21e-6", "--tones-hz", "1000,-5"], "--tones-hz"),
    (["{photo}", "--row-time-s", "21e-6", "--tones-hz", "1000,2000,1000"], "--tones-hz"),
    (["{photo}", "--row-time-s", "21e-6", "--tones-hz", ""], "--tones-hz"),
    (["{photo}", "--row-time-s", "21e-6", "--scheme", "morse"], "unknown scheme"),
    (["{photo}", "--row-time-s", "21e-6", "--scheme", "manchester", "--chip-s", "0"], "--chip-s"),
    (["{photo}", "--row-time-s", "21e-6", "--scheme", "manchester", "--id-bits", "40"], "--id-bits"),
])
def test_decode_command_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    photo_path = tmp_path / "ok.png"
    cv2.imwrite(str(photo_path), np.zeros((40, 60), np.uint8))
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    out = tmp_path / "blobs.json"
    argv = [a.format(missing=tmp_path / "nope.jpg", text=text, photo=photo_path) for a in args]
    assert cli.main(["decode", *argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("drive-sim: error:") and message in lines[0], captured.err
    assert captured.out == ""
    assert not out.exists()  # nothing half-written


def test_decode_command_in_a_process_unreadable_image_prints_one_line_only(tmp_path):
    # OpenCV's own warnings must not leak to stderr beside the error line
    proc = subprocess.run([sys.executable, "-m", "drive_sim.cli", "decode", str(tmp_path / "nope.jpg"),
                           "--row-time-s", "21e-6"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"drive-sim: error: {tmp_path / 'nope.jpg'}: cannot read: "
                                                "No such file or directory"]


def test_decode_command_manchester_scheme_reads_packets_in_one_photo(tmp_path, capsys):
    from positioning.vlc.packet import ManchesterPacket

    packet = ManchesterPacket(chip_s=4 * T)  # 4 lines a chip: the drive's 1.3 lines are blurred away
    spec, codes = tp.with_packets(tp.random_photo(3, radius_px=(90.0, 125.0)), packet)
    path = tmp_path / "packets.png"
    cv2.imwrite(str(path), tp.render(spec))
    assert cli.main(["decode", str(path), "--row-time-s", "21e-6", "--scheme", "manchester", "--chip-s", str(4 * T),
                     "--scan", "cols" if spec.rotate else "rows"]) == 0
    blobs = json.loads(capsys.readouterr().out)["blobs"]
    assert len(blobs) == len(codes) and all(b["frequency_hz"] is None for b in blobs)
    got = []
    for lamp in spec.lamps:  # the blob at each lamp
        u, v = tp.stored_pixel(spec, lamp)
        got.append(min(blobs, key=lambda b: np.hypot(b["pixel"][0] - u, b["pixel"][1] - v))["id"])
    # docs/tones_eval.py: 151 of 200 lamps over 50 photos, none wrong (a lamp must show a whole
    # 34-chip packet, 136 lines); the CRC refuses the rest
    assert all(i is None or i == code for i, code in zip(got, codes))
    assert sum(i is not None for i in got) >= 2


def test_photo_decoder_never_imports_the_simulator():
    code = ("import sys, positioning.vlc.photo, positioning.vlc.tones\n"
            "print(any(k == 'drive_sim' or k.startswith('drive_sim.') for k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"
