"""Decode rate, frequency error and confidence of the tone decoder on seeded synthetic phone photos.

    python docs/tones_eval.py [--photos 50] [--realistic 200] [--full 2] [--out docs/tones_eval.json]

Each photo (``drive_sim.studies.tone_photos.random_photo``, seeds 0..photos-1) is 1600 x 1200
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

``realistic`` (``tone_photos.realistic_photo``, seeds 0..realistic-1): 1200 x 900 px
photos like Luxapose's real ones, 4 lamps 20-40 px along the scan with bar-shaped
saturated cores and a striped glow, tones 2-5 kHz, half with a reflection streak of
one lamp (in phase with it: any ID on it is wrong, counted in ``reflections_named``).

Every set reports the confidence of its decoded tones: right (within 3 %, ``REL_TOL``)
against wrong (further off): a wrong tone must stay below ``MIN_CONFIDENCE_ID``.
``real`` is the one real photo (``../shared/real/luxapose``, when present): each of
its four lamps' tone, confidence and ID, and the IDs given to any other blob.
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

from drive_sim.studies import tone_photos as tp  # noqa: E402
from positioning.vlc import photo, tones  # noqa: E402
from positioning.vlc.packet import ManchesterPacket  # noqa: E402

# The Manchester set's chip [rows]: a chip must outlast the blur (1.3 rows, the drive's, does not).
MANCHESTER_CHIP_ROWS = 4

# The real photo (its README): a line every 21.035 us along the stored columns, five tones,
# and the peer's pixel of each of the four lamps in it (lamp 1, 2500 Hz, is not).
REAL = Path(__file__).resolve().parents[2] / "shared" / "real" / "luxapose"
REAL_ROW_TIME_S = 2.1035e-05
REAL_TONES_HZ = (2000.0, 2500.0, 3000.0, 3500.0, 4000.0)
REAL_LAMPS = {0: (3055, 3196), 2: (3259, 5631), 3: (1937, 4527), 4: (3161, 4403)}


def evaluate(rp: tp.RandomPhoto, grey: np.ndarray) -> list[dict]:
    """One row per lamp or reflection: truth, the matched blob's frequency, ID and confidence."""
    spec = rp.spec
    blobs = photo.decode_photo(grey, spec.row_time_s, scan="cols" if spec.rotate else "rows", tones_hz=rp.tones_hz)
    rows = []
    matched = set()
    for k, lamp in enumerate(spec.lamps):
        u, v = tp.stored_pixel(spec, lamp)
        reach = lamp.radius_px * max(lamp.aspect, 1.0)
        near = [b for b in blobs if np.hypot(b.pixel[0] - u, b.pixel[1] - v) < reach]
        b = min(near, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v)) if near else None
        if b is not None:
            matched.add(id(b))
        visible = min(min(c + lamp.radius_px, size) - max(c - lamp.radius_px, 0)
                      for c, size in ((lamp.u, spec.width_px), (lamp.v, spec.height_px)))
        rows.append({
            "seed": spec.seed, "frequency_hz": lamp.frequency_hz, "duty": round(lamp.duty, 3),
            "diameter_px": round(2 * lamp.radius_px, 1), "visible_fraction": round(visible / (2 * lamp.radius_px), 3),
            "rotated": spec.rotate, "colour": spec.tint_bgr is not None, "exposure_us": round(spec.exposure_s * 1e6, 1), "jpeg": spec.jpeg_quality,
            "reflection": lamp.reflection_of is not None,
            "detected": b is not None,
            "decoded_hz": None if b is None else b.frequency_hz,
            "error_hz": None if b is None or b.frequency_hz is None else b.frequency_hz - lamp.frequency_hz,
            "id": None if b is None else b.id, "true_id": rp.tone_ids[k] if k < len(rp.tone_ids) else None,
            "confidence": None if b is None else b.confidence,
            "conflict": None if b is None else b.conflict,
            "extra_blobs": 0,
        })
    rows[-1]["extra_blobs"] = sum(id(b) not in matched for b in blobs)  # spurious or duplicate blobs of the photo
    return rows


def confidences(rows: list[dict]) -> dict:
    """The confidence of the decoded tones: right (within ``REL_TOL``) against wrong."""
    right = [r["confidence"] for r in rows if r["error_hz"] is not None
             and abs(r["error_hz"]) <= tones.REL_TOL * r["frequency_hz"]]
    wrong = [r["confidence"] for r in rows if r["error_hz"] is not None
             and abs(r["error_hz"]) > tones.REL_TOL * r["frequency_hz"]]
    return {"right_tones": len(right), "wrong_tones": len(wrong),
            "right_tone_confidence_p5": float(np.percentile(right, 5)) if right else None,
            "right_tone_confidence_median": float(np.median(right)) if right else None,
            "right_tones_at_id_confidence": sum(c >= tones.MIN_CONFIDENCE_ID for c in right),
            "wrong_tone_confidence_max": max(wrong) if wrong else None,
            "wrong_tones_at_id_confidence": sum(c >= tones.MIN_CONFIDENCE_ID for c in wrong)}


def summarise(rows: list[dict]) -> dict:
    lamps = [r for r in rows if not r["reflection"]]
    n = len(lamps)
    right = sum(r["id"] == r["true_id"] for r in lamps)
    wrong = sum(r["id"] is not None and r["id"] != r["true_id"] for r in lamps)
    rel = [abs(r["error_hz"]) / r["frequency_hz"] for r in lamps if r["error_hz"] is not None]
    ab = [abs(r["error_hz"]) for r in lamps if r["error_hz"] is not None]
    out = {"lamps": n, "detected": sum(r["detected"] for r in lamps), "extra_blobs": sum(r["extra_blobs"] for r in rows),
           "frequency_decoded": len(rel), "id_right": right, "id_wrong": wrong, "id_none": n - right - wrong,
           "decode_rate": right / n if n else None,
           "max_rel_error": max(rel) if rel else None, "p95_rel_error": float(np.percentile(rel, 95)) if rel else None,
           "median_rel_error": float(np.median(rel)) if rel else None, "max_abs_error_hz": max(ab) if ab else None,
           "max_rel_error_at_id_confidence": max((abs(r["error_hz"]) / r["frequency_hz"] for r in lamps
                                                  if r["error_hz"] is not None
                                                  and r["confidence"] >= tones.MIN_CONFIDENCE_ID), default=None),
           **confidences(lamps)}
    reflections = [r for r in rows if r["reflection"]]
    if reflections:
        out.update(reflections=len(reflections), reflections_named=sum(r["id"] is not None for r in reflections))
    return out


def real_photo() -> dict | None:
    """The real Luxapose photo's four lamps (README of ``../shared/real/luxapose``), or None when absent."""
    path = REAL / "2014-02-27--18-16-34-97.jpg"
    if not path.exists():
        return None
    t0 = time.perf_counter()
    blobs = photo.decode_photo(photo.read_grey(path), REAL_ROW_TIME_S, scan="cols", tones_hz=REAL_TONES_HZ)
    seconds = time.perf_counter() - t0
    lamps, used = [], set()
    for ident, (u, v) in REAL_LAMPS.items():
        b = min(blobs, key=lambda b: np.hypot(b.pixel[0] - u, b.pixel[1] - v))
        used.add(id(b))
        lamps.append({"lamp": ident, "true_hz": REAL_TONES_HZ[ident], "peer_pixel": [u, v],
                      "pixel": [round(b.pixel[0], 1), round(b.pixel[1], 1)], "decoded_hz": b.frequency_hz,
                      "confidence": b.confidence, "id": b.id, "right": b.id == ident})
    others = [b for b in blobs if id(b) not in used]
    return {"lamps": lamps, "right": sum(x["right"] for x in lamps),
            "wrong": sum(x["id"] is not None and not x["right"] for x in lamps) + sum(b.id is not None for b in others),
            "other_blobs": len(others), "read_decode_s": round(seconds, 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--photos", type=int, default=50)
    ap.add_argument("--realistic", type=int, default=200, help="realistic 1200 x 900 photos (seeds 0...)")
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
    realistic = []
    for seed in range(args.realistic):
        rp = tp.realistic_photo(seed)
        realistic += evaluate(rp, tp.render(rp.spec))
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
              "manchester_1600x1200": manchester, "realistic_1200x900": summarise(realistic),
              "full_7712x4352": summarise(full_rows), "full_timings": timings, "real": real_photo(),
              "worst": sorted((r for r in rows + full_rows if r["error_hz"] is not None),
                              key=lambda r: -abs(r["error_hz"]) / r["frequency_hz"])[:5],
              "missed": [r for r in rows + full_rows if r["id"] != r["true_id"]],
              "stress_missed": [r for r in stress if r["id"] != r["true_id"]],
              "realistic_wrong_tones": [r for r in realistic if r["error_hz"] is not None
                                        and abs(r["error_hz"]) > tones.REL_TOL * r["frequency_hz"]]}
    print(json.dumps({k: result[k] for k in ("small_1600x1200", "stress_1600x1200", "between", "steady", "manchester_1600x1200",
                                             "realistic_1200x900", "full_7712x4352", "full_timings", "real")}, indent=1))
    print("worst:", *result["worst"], sep="\n ")
    print("not decoded right:", *result["missed"], sep="\n ")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
