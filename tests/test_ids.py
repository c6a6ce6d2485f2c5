"""The truth-ID stand-in: a blob takes the ID of the lamp projected onto it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drive_sim.run.ids import blob_lamps, lamps_on, truth_ids


@dataclass
class FakeBlob:
    centroid_px: tuple[float, float]
    rows: tuple[int, int]
    cols: tuple[int, int]

    @property
    def pixel(self):
        return self.centroid_px


def test_blob_gets_the_lamp_projected_on_it():
    blobs = [FakeBlob((10.0, 20.0), (18, 22), (5, 15)), FakeBlob((100.0, 50.0), (49, 51), (99, 101))]
    truth = {7: (10.4, 20.1), 8: (300.0, 300.0), 9: (100.2, 50.3)}
    dets, notes = truth_ids("cam1", blobs, truth)
    assert [(d.camera, d.lamp_id) for d in dets] == [("cam1", 7), ("cam1", 9)]
    assert dets[0].pixel == (10.0, 20.0)  # the measured centroid, not the truth
    assert notes == []


def test_unmatched_and_merged_blobs_are_reported():
    blobs = [FakeBlob((10.0, 20.0), (18, 22), (5, 15)), FakeBlob((60.0, 60.0), (59, 61), (59, 61))]
    truth = {1: (9.0, 20.0), 2: (13.0, 21.0)}
    dets, notes = truth_ids("cam2", blobs, truth)
    assert [d.lamp_id for d in dets] == [1]  # nearest of the two merged lamps
    assert len(notes) == 2 and "covers lamps" in notes[0].text and "matches no lamp" in notes[1].text
    assert {n.level for n in notes} == {"INFO"} and notes[1].key == "cam2/blob_without_lamp"


def _lamps_on_loop(blob, truth, margin_px=2.0):
    """The definition, one lamp at a time (the implementation before blob_lamps)."""
    (r0, r1), (c0, c1) = blob.rows, blob.cols
    u, v = blob.pixel
    inside = [(i, (pu - u) ** 2 + (pv - v) ** 2) for i, (pu, pv) in truth.items()
              if c0 - margin_px <= pu <= c1 + margin_px and r0 - margin_px <= pv <= r1 + margin_px]
    return sorted(inside, key=lambda item: item[1])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 12), st.integers(0, 30))
def test_blob_lamps_is_the_definition_one_lamp_at_a_time(seed, n_blobs, n_lamps):
    """The vectorised matching gives each blob the same lamps, in the same order and
    with the same squared distances, as the loop over lamps it replaced."""
    rng = np.random.default_rng(seed)
    blobs = []
    for _ in range(n_blobs):
        r0, c0 = (int(x) for x in rng.integers(0, 60, 2))
        r1, c1 = r0 + int(rng.integers(0, 8)), c0 + int(rng.integers(0, 8))
        blobs.append(FakeBlob((float(rng.uniform(c0, c1)), float(rng.uniform(r0, r1))), (np.int64(r0), r1), (c0, c1)))
    truth = {int(i): (float(rng.uniform(-5, 70)), float(rng.uniform(-5, 70))) for i in rng.choice(1000, n_lamps, replace=False)}
    got = blob_lamps(blobs, truth)
    assert got == [_lamps_on_loop(b, truth) for b in blobs]
    assert [lamps_on(b, truth) for b in blobs] == got
