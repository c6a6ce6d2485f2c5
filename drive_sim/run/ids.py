"""Lamp IDs for detected blobs from truth -- THE ONE PLACE where the receiver can be
handed truth.

With ``[positioning] ids = "truth"`` (a labelled oracle for experiments, and the paper's
own assumption in its scenarios) the drive hands the receiver a ``TruthIds``: an object
with the identifier's interface (``positioning.receiver.BlobIdentifier``) that labels
each detected blob with the ID of the lamp whose rolling-shutter projection falls on it
(perfect VLC decoding), from the truth pixels the drive gives it before each frame.
With ``ids = "decode"`` (the default) the receiver decodes the IDs itself
(``positioning.vlc``) and this module only *scores* them (``truth_label``), in the
metrics. Nothing else of the truth reaches the receiver.
"""

from __future__ import annotations

import numpy as np

from drive_sim.run.messages import Message
from positioning.records import Detection


def truth_ids(
    camera: str,
    blobs,
    truth_pixels: dict[int, tuple[float, float]],
    margin_px: float = 2.0,
) -> tuple[list[Detection], list[Message]]:
    """Label blobs of one camera with the lamp whose projected centre lies on them.

    blobs : detected blobs (``positioning.detect.Blob``: pixel, rows, cols)
    truth_pixels : lamp id -> projected centre (u, v) [px] at the time its row saw it
    margin_px : a centre this close outside a blob's bounding box still counts [px]

    Returns the labelled detections (pixel = the blob's recommended centroid,
    ``Blob.pixel``) and INFO messages for
    blobs that match no lamp or several (merged far lamps: the nearest is kept),
    keyed per camera: a far lamp can stay unmatched for many frames.
    """
    detections: list[Detection] = []
    messages: list[Message] = []
    for blob, inside in zip(blobs, blob_lamps(blobs, truth_pixels, margin_px)):
        u, v = blob.pixel
        if not inside:
            messages.append(Message.info(f"{camera}: blob at ({u:.1f}, {v:.1f}) px matches no lamp; not used",
                                         key=f"{camera}/blob_without_lamp"))
            continue
        if len(inside) > 1:
            messages.append(Message.info(
                f"{camera}: blob at ({u:.1f}, {v:.1f}) px covers lamps {[i for i, _ in inside]}; labelled {inside[0][0]}",
                key=f"{camera}/merged_blob",
            ))
        detections.append(Detection(camera, int(inside[0][0]), (float(u), float(v))))
    return detections, messages


class TruthIds:
    """The labelled oracle, with the identifier's interface: ``see`` the frame's truth
    pixels (camera -> {lamp id: (u, v)}), then ``identify`` labels every blob by
    ``truth_ids``. It reports no ``BlobId`` (nothing is decoded); what it noticed (a
    blob on no lamp, merged lamps) waits in ``messages`` for the drive to log."""

    def __init__(self):
        self.truth_pixels: dict[str, dict[int, tuple[float, float]]] = {}
        self.messages: list[Message] = []
        self.counts = {"ambiguous": 0}

    def see(self, truth_pixels: dict[str, dict[int, tuple[float, float]]]) -> None:
        self.truth_pixels = truth_pixels

    def identify(self, t_s, images, blobs, pred=None, speed_mps=None, yaw_rate_rps=None, coarse=None, readable=None):
        detections: list[Detection] = []
        for camera, camera_blobs in blobs.items():
            labelled, notes = truth_ids(camera, camera_blobs, self.truth_pixels.get(camera, {}))
            detections += labelled
            self.messages += notes
        return detections, []


def blob_lamps(blobs, truth_pixels: dict[int, tuple[float, float]], margin_px: float = 2.0) -> list[list[tuple[int, float]]]:
    """``lamps_on`` of every blob of one camera, in one pass over the lamps (numpy: a
    drive scores ~25 blobs against ~50 lamps per frame, 4 ms a frame as Python loops)."""
    blobs = list(blobs)
    if not blobs or not truth_pixels:
        return [[] for _ in blobs]
    lamp_ids = np.fromiter(truth_pixels.keys(), dtype=np.int64, count=len(truth_pixels))
    puv = np.array(list(truth_pixels.values()), dtype=float).reshape(-1, 2)
    box = np.array([(b.cols[0], b.cols[1], b.rows[0], b.rows[1]) for b in blobs], dtype=float)
    uv = np.array([b.pixel for b in blobs], dtype=float).reshape(-1, 2)
    pu, pv = puv[None, :, 0], puv[None, :, 1]
    inside = ((box[:, 0:1] - margin_px <= pu) & (pu <= box[:, 1:2] + margin_px)
              & (box[:, 2:3] - margin_px <= pv) & (pv <= box[:, 3:4] + margin_px))
    d2 = (pu - uv[:, 0:1]) ** 2 + (pv - uv[:, 1:2]) ** 2
    out = []
    for row, dist in zip(inside, d2):
        j = np.flatnonzero(row)
        j = j[np.argsort(dist[j], kind="stable")]
        out.append([(int(lamp_ids[i]), float(dist[i])) for i in j])
    return out


def lamps_on(blob, truth_pixels: dict[int, tuple[float, float]], margin_px: float = 2.0) -> list[tuple[int, float]]:
    """(lamp id, squared distance [px^2] from the blob's centroid) of every lamp whose
    projected centre lies on the blob's box (within ``margin_px``), nearest first."""
    return blob_lamps([blob], truth_pixels, margin_px)[0]


def truth_label(blob, truth_pixels: dict[int, tuple[float, float]], margin_px: float = 2.0) -> int | None:
    """The lamp a blob shows (the nearest of ``lamps_on``), None for none: how the drive
    loop SCORES decoded IDs (never handed to the receiver with ids = "decode")."""
    return truth_labels([blob], truth_pixels, margin_px)[0]


def truth_labels(blobs, truth_pixels: dict[int, tuple[float, float]], margin_px: float = 2.0) -> list[int | None]:
    """``truth_label`` of every blob of one camera."""
    return [int(inside[0][0]) if inside else None for inside in blob_lamps(blobs, truth_pixels, margin_px)]
