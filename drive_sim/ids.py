"""Lamp IDs for detected blobs -- THE ONE PLACE where the receiver is handed truth.

Until lamps broadcast their IDs by visible light (the next capability), the drive
loop labels each detected blob with the ID of the lamp whose rolling-shutter
projection falls on it: a stand-in for perfect VLC decoding, selected by the
scenario key ``[positioning] ids = "truth"``. Nothing else of the truth reaches the
receiver; a VLC decoder replaces this module without touching the solvers.
"""

from __future__ import annotations

from drive_sim.messages import Message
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
    for blob in blobs:
        (r0, r1), (c0, c1) = blob.rows, blob.cols
        u, v = blob.pixel
        inside = [
            (lamp_id, (pu - u) ** 2 + (pv - v) ** 2)
            for lamp_id, (pu, pv) in truth_pixels.items()
            if c0 - margin_px <= pu <= c1 + margin_px and r0 - margin_px <= pv <= r1 + margin_px
        ]
        if not inside:
            messages.append(Message.info(f"{camera}: blob at ({u:.1f}, {v:.1f}) px matches no lamp; not used",
                                         key=f"{camera}/blob_without_lamp"))
            continue
        inside.sort(key=lambda item: item[1])
        if len(inside) > 1:
            messages.append(Message.info(
                f"{camera}: blob at ({u:.1f}, {v:.1f}) px covers lamps {[i for i, _ in inside]}; labelled {inside[0][0]}",
                key=f"{camera}/merged_blob",
            ))
        detections.append(Detection(camera, int(inside[0][0]), (float(u), float(v))))
    return detections, messages
