"""The truth-ID stand-in: a blob takes the ID of the lamp projected onto it."""

from __future__ import annotations

from dataclasses import dataclass

from drive_sim.run.ids import truth_ids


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
