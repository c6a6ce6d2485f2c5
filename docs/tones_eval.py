"""Decode rate and frequency error of the tone decoder on seeded synthetic phone photos.

    python docs/tones_eval.py [--photos 50] [--full 2] [--out docs/tones_eval.json]

Each photo (``drive_sim.tone_photos.random_photo``, seeds 0..photos-1) is 1600 x 1200
px with 4 round lamps 100-250 px across, tones from ``DEFAULT_TONES_HZ`` (1-10 kHz),
duty 0.25-0.75, exposure 15-60 us, a line every 21 us, blur, noise, blooming, JPEG,
half of them rotated (scan along the columns), half colour JPEGs, half with a lamp
cut by an edge;
``--full`` more at Luxapose's 7712 x 4352 (timed: read from JPEG and decode). A lamp
is matched to the blob whose pixel is nearest its centre (within its radius).

Also measured on the same seeds: ``stress`` (peak 1-3 x full well, blur 0.6-1.6 px:
stripes blurred and clipped away), ``between`` (every lamp halfway between two listed
tones: any ID is wrong), ``steady`` (unmodulated lamps: any ID is wrong) and
``manchester`` (every lamp repeating a Manchester packet of a random 6-bit code, chips
of 4 lines, exposure half a chip: ``--scheme manchester``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive_sim import tone_photos as tp  # noqa: E402
from positioning.vlc import photo  # noqa: E402
from positioning.vlc.packet import ManchesterPacket  # noqa: E402

# The Manchester set's chip [rows]: a chip must outlast the blur (1.3 rows, the drive's, does not).
MANCHESTER_CHIP_ROWS = 4


def evaluate(rp: tp.RandomPhoto, grey: np.ndarray) -> list[dict]:
    """One row per lamp: truth, the matched blob's frequency, ID and confidence."""
    spec = rp.spec
    blobs = photo.decode_photo(grey, spec.row_time_s, scan="cols" if spec.rotate else "rows", tones_hz=rp.tones_hz)
    rows = []
    matched = set()
    for lamp, tone_id in zip(spec.lamps, rp.tone_ids):
        u, v = tp.stored_pixel(spec, lamp)
        near = [b for b in blobs if np.hypot(b.pixel[0] - u, b.pixel[1] - v) < lamp.radius_px]
        b = min(near, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v)) if near else None
        if b is not None:
            matched.add(id(b))
        visible = min(min(c + lamp.radius_px, size) - max(c - lamp.radius_px, 0)
                      for c, size in ((lamp.u, spec.width_px), (lamp.v, spec.height_px)))
        rows.append({
            "seed": spec.seed, "frequency_hz": lamp.frequency_hz, "duty": round(lamp.duty, 3),
            "diameter_px": round(2 * lamp.radius_px, 1), "visible_fraction": round(visible / (2 * lamp.radius_px), 3),
            "rotated": spec.rotate, "colour": spec.tint_bgr is not None, "exposure_us": round(spec.exposure_s * 1e6, 1), "jpeg": spec.jpeg_quality,
            "detected": b is not None,
            "decoded_hz": None if b is None else b.frequency_hz,
            "error_hz": None if b is None or b.frequency_hz is None else b.frequency_hz - lamp.frequency_hz,
            "id": None if b is None else b.id, "true_id": tone_id,
            "confidence": None if b is None else b.confidence,
            "extra_blobs": 0,
        })
    rows[-1]["extra_blobs"] = sum(id(b) not in matched for b in blobs)  # spurious or duplicate blobs of the photo
    return rows


def summarise(rows: list[dict]) -> dict:
    n = len(rows)
    right = sum(r["id"] == r["true_id"] for r in rows)
    wrong = sum(r["id"] is not None and r["id"] != r["true_id"] for r in rows)
    rel = [abs(r["error_hz"]) / r["frequency_hz"] for r in rows if r["error_hz"] is not None]
    ab = [abs(r["error_hz"]) for r in rows if r["error_hz"] is not None]
    return {"lamps": n, "detected": sum(r["detected"] for r in rows), "extra_blobs": sum(r["extra_blobs"] for r in rows),
            "frequency_decoded": len(rel), "id_right": right, "id_wrong": wrong, "id_none": n - right - wrong,
            "decode_rate": right / n if n else None,
            "max_rel_error": max(rel) if rel else None, "p95_rel_error": float(np.percentile(rel, 95)) if rel else None,
            "median_rel_error": float(np.median(rel)) if rel else None, "max_abs_error_hz": max(ab) if ab else None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--photos", type=int, default=50)
    ap.add_argument("--full", type=int, default=2, help="full-size 7712 x 4352 photos (seeds 1000...)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    rows, stress, between, steady = [], [], [], []
    packet = ManchesterPacket(chip_s=MANCHESTER_CHIP_ROWS * tp.ROW_TIME_S)
    manchester = {"lamps": 0, "id_right": 0, "id_wrong": 0}
    for seed in range(args.photos):
        rp = tp.random_photo(seed)
        rows += evaluate(rp, tp.render(rp.spec))
        spec, codes = tp.with_packets(rp, packet)
        blobs = photo.decode_photo(tp.render(spec), spec.row_time_s, scheme="manchester",
                                   scan="cols" if spec.rotate else "rows", packet=packet)
        for lamp, code in zip(spec.lamps, codes):
            u, v = tp.stored_pixel(spec, lamp)
            got = min(blobs, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v)).id
            manchester["lamps"] += 1
            manchester["id_right"] += got == code
            manchester["id_wrong"] += got is not None and got != code
        rs = tp.random_photo(seed, peak=(1.0, 3.0), blur_px=(0.6, 1.6))
        stress += evaluate(rs, tp.render(rs.spec))
        for out, f_of in ((between, lambda k: (rp.tones_hz[k] * rp.tones_hz[k + 1]) ** 0.5), (steady, lambda k: 0.0)):
            lamps = tuple(dataclasses.replace(lamp, frequency_hz=f_of(min(k, len(rp.tones_hz) - 2)))
                          for lamp, k in zip(rp.spec.lamps, rp.tone_ids))
            spec = dataclasses.replace(rp.spec, lamps=lamps)
            out += evaluate(dataclasses.replace(rp, spec=spec, tone_ids=(-1,) * len(lamps)), tp.render(spec))
    small = summarise(rows)
    full_rows, timings = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(1000, 1000 + args.full):
            rp = tp.random_photo(seed, *tp.FULL_SIZE_PX, lamps=8)
            path = Path(tmp) / f"photo{seed}.jpg"
            cv2.imwrite(str(path), tp.render(rp.spec))
            t0 = time.perf_counter()
            grey = photo.read_grey(path)
            t1 = time.perf_counter()
            full_rows += evaluate(rp, grey)
            timings.append({"read_s": round(t1 - t0, 3), "decode_s": round(time.perf_counter() - t1, 3)})
    negatives = {name: {"lamps": len(x), "id_given": sum(r["id"] is not None for r in x),
                        "frequency_given": sum(r["decoded_hz"] is not None for r in x)}
                 for name, x in (("between", between), ("steady", steady))}
    result = {"small_1600x1200": small, "stress_1600x1200": summarise(stress), **negatives,
              "manchester_1600x1200": manchester,
              "full_7712x4352": summarise(full_rows), "full_timings": timings,
              "worst": sorted((r for r in rows + full_rows if r["error_hz"] is not None),
                              key=lambda r: -abs(r["error_hz"]) / r["frequency_hz"])[:5],
              "missed": [r for r in rows + full_rows if r["id"] != r["true_id"]],
              "stress_missed": [r for r in stress if r["id"] != r["true_id"]]}
    print(json.dumps({k: result[k] for k in ("small_1600x1200", "stress_1600x1200", "between", "steady", "manchester_1600x1200",
                                             "full_7712x4352", "full_timings")}, indent=1))
    print("worst:", *result["worst"], sep="\n ")
    print("not decoded right:", *result["missed"], sep="\n ")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
