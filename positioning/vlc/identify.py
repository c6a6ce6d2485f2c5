"""Which lamp is each blob: decoded from its stripes, associated through the map, or both.

Per frame and camera (``Identifier.identify``):

1. Blob tracking. Every blob is matched to a track of the previous frames of its camera
   (``scipy.optimize.linear_sum_assignment`` on the pixel distance to each track's
   predicted position, gated at ``TRACK_GATE_PX`` plus half the blob's size plus
   ``TRACK_GATE_FRACTION`` of the predicted motion). A track whose lamp is known is
   predicted from the tracker's pose (the lamp's projection, rolling shutter included);
   any other track by the car's motion since it was last seen (the tracker's speed and
   yaw rate, or the speedometer before the first fix): its pixel's ray meets the plane of
   the map's lamp height, that point moves with the car and is projected again
   (``flow_predict``). On a map of several lamp heights the ray is met at the lowest and
   the highest lamps' heights and the blob gated on its distance to the stretch between
   the two predictions (a track that decoded a mapped lamp: at that lamp's height). The track keeps what its scheme samples of its blob, so partial
   packets combine over frames.
2. Decoding, by the scheme the receiver listens for (one interface, ``TrackScheme``):
   - ``StripeScheme`` (Manchester stripes): a track keeps its blobs' stripe samples
     (``positioning.vlc.stripes.row_samples``), and the same lamp in the other camera
     (``_pairs``: stereo on the lamp-height plane, or on the stretch of the ray between the
     map's lowest and highest lamps) folds in too; they are folded and
     decoded (``stripes.decode``) every ``MIN_NEW_SAMPLES`` new rows until it decodes.
     Once there is a pose, a track the map names is decoded only through its lamp's
     two-camera samples (``LAMP_DECODES_PER_FRAME`` of them per frame: the cross-check).
   - ``FrameRateScheme`` (``positioning.vlc.frames``): a track keeps one flux sample per
     frame instead: at its blob, or at its predicted pixel when no blob was found (the
     lamp dark); a blob within ``CROWD_PX`` of another starts its samples afresh (near
     the vanishing point two lamps share a window or swap tracks). Each track decodes on
     its own every ``FRAME_DECODE_EVERY`` frames (one bit) until it decodes, also with a
     pose (the cross-check is then decoded vs associated).
   A code names a lamp through the map (its listed ``codes``, else code = lamp id mod
   2**id_bits); a code that several lamps share is resolved by the pose (the candidate
   predicted nearest the blob) or not at all.
3. Association (with a pose): every lamp's projection is predicted from the tracker's
   pose, its covariance propagated to pixels (numerical Jacobian in x, y, z and heading,
   plus ``PIXEL_SIGMA_PX`` of centroid noise and 5 % of the blob's size for the stripes),
   blobs assigned to lamps by ``linear_sum_assignment`` on the squared Mahalanobis
   distance, gated at ``GATE_CHI2`` (chi^2, 2 dof, 99.9 %). An assignment is *confident*
   when no second lamp is inside the blob's gate and no second blob inside the lamp's.
4. The ID a blob gets: decoded and confidently associated agree -> used
   ("decoded+associated"); confident association alone -> used ("associated");
   decoded alone -> used ("decoded": the bootstrap before the first fix, or a lamp the
   pose does not predict); a decoded ID that contradicts a confident association ->
   flagged ("rejected"), counted, and the blob not used this frame (its track decodes
   afresh); nothing -> not used ("unknown"). Two blobs of one camera with one ID: neither.
   With the frame scheme a blob caught partly lit (its flux below ``FULL_ON_FRACTION`` of
   the lamp's on level: some of its rows dark, its centroid off) keeps its ID on its
   track but is not used this frame ("partial").

Bootstrapping (``_bootstrap``): the first pose comes from the decoded lamps (two, or one
and the map's other lamps) and the association it allows. A decoded blob's ray meets its
own lamp's mapped height; on a map of several heights an undecoded blob's ray is met at
each nearby lamp's own height and matched to that lamp (``_anchored_heights``). That needs no prior while
every code is unique on the map (6-bit codes, the default road's 60 lamps). On a longer
road the codes repeat every 2**id_bits lamps, and a code several lamps share names none
of them until something tells them apart: with a pose, the candidate predicted nearest
the blob; before one, a coarse pose (``positioning.records.CoarsePose``: a GNSS fix and
course, say +-5 m and +-5 deg at 2 sigma). The blob's ray then meets each candidate's
own height at a world point, and the one candidate within ``COARSE_GATE_SIGMAS`` of it (its
std from the coarse pose's at the blob's range, plus ``COARSE_RANGE_FRACTION`` of the
range for the lamp-height plane) is the lamp; none or several: not used (counted
``ambiguous``). Lamps that share a code stand 64 lamps apart along a row (800 m at
25 m) or, between two rows numbered one after the other, the row length minus a
multiple of 64 lamps (hundreds of metres on a long road), far outside that gate.
Without a coarse pose such codes are never used before the first fix: on a road whose
codes repeat periodically (every map numbered so) no lamp is told apart and the car
gets no first fix at all, however long it drives -- the map itself looks the same a
period further on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from scipy.optimize import linear_sum_assignment

from positioning import compensation, geometry
from positioning.camera import Rig, RigCamera, pinhole
from positioning.lamps import LampMap
from positioning.records import CoarsePose, Detection
from positioning.vlc import frames, stripes
from positioning.vlc.packet import ManchesterPacket

TRACK_GATE_PX = 12.0  # a blob this far from a track's prediction (plus half its size) is another lamp [px]
TRACK_GATE_FRACTION = 0.2  # ... plus this fraction of the predicted motion (a 10 % speed error, a lamp off its height)
TRACK_MAX_AGE_S = 0.35  # a track unseen this long is dropped [s]
# ... with the frame scheme: a lamp sampled in its off half is not detected, and its
# track is sampled at its predicted pixel meanwhile (five dark frames in a row at 10 Hz)
FRAME_TRACK_MAX_AGE_S = 0.55
CROWD_PX = 12.0  # frame scheme: a blob this close (edge to edge) to another one is not sampled, its track starts afresh [px]
FRAME_DECODE_EVERY = 2  # frame scheme: a track is decoded again after this many new frames (one bit)
GATE_CHI2 = 13.82  # chi^2 (2 dof) at 99.9 %: the association gate
PIXEL_SIGMA_PX = 0.5  # centroid noise and stripe shift, added to the predicted pixel covariance [px]
MIN_CONFIDENCE = 0.2  # decodes below this confidence are not used
MIN_NEW_SAMPLES = 8  # a track or lamp is decoded again once it has this many new samples (rows)
LAMP_DECODES_PER_FRAME = 1  # two-camera cross-check decodes per frame (the real-time budget)
MAX_POSITION_STD_M = 2.0  # the pose is used for association only below this position std [m]
PREDICT_RANGE_M = 1000.0  # lamps farther than this are not predicted (a 30 cm face: a third of a pixel at 35 mm) [m]
# Bootstrap (no prior): two decoded lamps this far apart at least fix a flat-road pose [m]
BOOTSTRAP_MIN_BASELINE_M = 5.0
BOOTSTRAP_MAX_RESIDUAL_M = 1.0  # a decoded lamp this far from the fitted pose means a wrong ID [m]
BOOTSTRAP_HEADING_STEP_RAD = math.radians(0.25)  # heading search step with one decoded lamp [rad]
BOOTSTRAP_MATCH_M = 0.5  # an undecoded blob this close (+ 3 % of its range) to a mapped lamp matches [m]
BOOTSTRAP_MIN_MATCHES = 3  # undecoded blobs a one-lamp bootstrap heading must match
BOOTSTRAP_STD = (0.5, 0.1, math.radians(0.5))  # (x, y [m]; z [m]; heading [rad]) std of that pose
# A coarse pose names a lamp of a shared code if it is the only candidate within this many
# sigmas of the blob's point on the lamp-height plane (sigma: the coarse pose's position
# std and its heading std times the range) ...
COARSE_GATE_SIGMAS = 4.0
COARSE_RANGE_FRACTION = 0.1  # ... plus this fraction of the range (lamp height and road slope off the plane)
COARSE_GATE_FLOOR_M = 1.0  # ... plus this [m]
# the frame scheme: a blob whose flux is below this fraction of its lamp's on level was
# caught while its rows' exposures straddled an on/off edge: part of the face dark, its
# centroid off (by up to half the face), so it is not handed to the solvers this frame
FULL_ON_FRACTION = 0.9
STATES = ("decoded+associated", "associated", "decoded", "rejected", "partial", "unknown")


@dataclass(frozen=True)
class BlobId:
    """What the identifier made of one blob.

    camera, index : the blob's camera and its index in that camera's blob list
    pixel : (u, v) centroid [px]
    lamp_id : the ID handed to the solvers (None: not used)
    state : one of ``STATES``
    decoded_id, associated_id : what decoding and association said (None: nothing)
    track : the track's number (stable from frame to frame)
    confidence : the decode's confidence (0 without one)
    """

    camera: str
    index: int
    pixel: tuple[float, float]
    lamp_id: int | None
    state: str
    decoded_id: int | None = None
    associated_id: int | None = None
    track: int = -1
    confidence: float = 0.0


@dataclass(frozen=True)
class NamesNoLamp:
    """A decode whose code names no lamp: no lamp of the map broadcasts ``code``, or
    several do (``candidates``, lamp IDs) and nothing tells them apart."""

    code: int
    candidates: tuple[int, ...] = ()


@dataclass(frozen=True)
class _Prior:
    """A pose prior in the shape of ``positioning.tracking.TrackState`` (what ``_predict``
    reads): the bootstrap pose before a first fix."""

    position_m: np.ndarray
    heading_rad: float
    velocity_mps: np.ndarray
    speed_mps: float
    yaw_rate_rps: float
    covariance: np.ndarray


@dataclass(eq=False)
class _Track:
    """A blob followed from frame to frame in one camera.

    number : stable over the drive; pixel : its blob's last centroid [px]; t_s : when last seen [s]
    samples : what its scheme sampled of the blob (``TrackScheme.new_samples``)
    """

    number: int
    pixel: np.ndarray
    t_s: float
    samples: stripes.StripeTrack | frames.FrameTrack
    decoded_id: int | None = None
    confidence: float = 0.0
    lamp_id: int | None = None  # the lamp last given to this track (decoded or associated)
    pending: bool = True  # enough new samples since the last decode attempt
    new: int = 0  # samples added since the last decode attempt
    half_px: int = frames.MIN_WINDOW_PX  # frame scheme: the flux window's half size [px]
    guess: np.ndarray | None = None  # this frame's predicted pixel (``_match``)


@dataclass(frozen=True, eq=False)
class _CameraFrame:
    """One camera's part of the rig frame ``Identifier.identify`` works on.

    blobs : the camera's blobs; pixels : their centroids (N, 2) [px]; sizes : their
        boxes' larger side (N,) [px]
    tracks : each blob's track (``_match``)
    samples : what the scheme read of each blob this frame (``TrackScheme.sample``)
    predicted : every lamp's predicted pixels (L, 2) [px] and covariances (L, 2, 2)
        [px^2] (``_predict``), or None without a usable pose
    lamp_index, confident : each blob's associated lamp (index into the map, None: none)
        and whether the assignment is confident (``_associate``; empty before pass 3)
    """

    camera: RigCamera
    blobs: list
    pixels: np.ndarray
    sizes: np.ndarray
    tracks: list[_Track]
    samples: list
    predicted: tuple[np.ndarray, np.ndarray] | None
    lamp_index: list[int | None] = field(default_factory=list)
    confident: list[bool] = field(default_factory=list)


def project_rolling(camera: RigCamera, p, psi, vel, w, X: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Pixels (N, 2) of world points X (N, 3) [m] seen by a rolling shutter: the vehicle
    at position p (3,) or one per point (N, 3) [m], heading psi [rad] (scalar or (N,)),
    velocity vel (3,) [m/s] and yaw rate w [rad/s] at the frame's t_s; each point is seen
    at its row's time (``positioning.compensation.row_times_s``), when it looks to the
    t_s pose like its Lemma 1 shift (``compensation.shift_lamps``). The row is a fixed
    point: 3 passes, converged to ~1e-4 px at 100 km/h. Points behind the camera give NaN.

    start : ``rolling_start(p, psi, vel, w, X)`` where it is known already (one pose, every
    camera of the rig: the first pass is the same for all).

    The identifier calls this for every lamp, camera and frame: it uses compensation's
    unchecked forms (``shift_lamps_unchecked``, ``unrotate_cos_sin``) and masks what
    ``CameraIntrinsics.project`` would (the same doubles)."""
    intr = camera.intrinsics
    Rvc, tvc = camera.vehicle_from_camera[:3, :3], camera.vehicle_from_camera[:3, 3]
    d, v, w, rot0 = start if start is not None else rolling_start(p, psi, vel, w, X)
    ca, sa = compensation.cos_sin(psi)
    fl, pp = np.asarray(intr.focal_length_px, float), np.asarray(intr.principal_point_px, float)
    row_time = float(intr.row_time_s)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            if k == 0:  # dt = 0: the vehicle frame at t_s itself, the same for every camera
                pv = rot0 - tvc
            else:
                shifted = compensation.shift_lamps_unchecked(d, dt, v, w)  # noqa: F821 (dt: the previous pass's)
                pv = compensation.unrotate_cos_sin(shifted, ca, sa) - tvc
            P = pv @ Rvc  # camera frame: Rvc^T (pv)
            uv = pinhole(P[:, :2], P[:, 2:], fl, pp)
            uv[P[:, 2] <= 0] = np.nan
            rows = uv[:, 1]
            nan = np.isnan(rows)
            if nan.any():  # np.nan_to_num: NaN (behind the camera) -> 0
                rows = np.where(nan, 0.0, rows)
            if np.isinf(rows).any():
                rows = np.nan_to_num(rows)
            dt = rows * row_time
    return uv


def rolling_start(p, psi, vel, w, X: np.ndarray) -> tuple:
    """What ``project_rolling`` computes before it looks at a camera: the points from the
    vehicle origin (N, 3), the velocity (3,), the yaw rate, and the points in the vehicle
    frame at t_s (its first pass, every row's time 0)."""
    d = X - np.asarray(p, float).reshape(-1, 3)  # world axes, from the vehicle origin [m]
    v = np.asarray(vel, dtype=float).reshape(3)
    w = w if w else 0.0
    rot0 = compensation.unrotate_cos_sin(compensation.shift_lamps_unchecked(d, np.zeros(len(X)), v, w),
                                         *compensation.cos_sin(psi))
    return d, v, w, rot0


def _heading_window(psi: np.ndarray, coarse: CoarsePose | None) -> np.ndarray:
    """The searched headings ``psi`` [rad] a coarse pose allows: within COARSE_GATE_SIGMAS
    of its heading std plus 5 deg of its heading (every one without a coarse pose)."""
    if coarse is None:
        return np.ones(len(psi), dtype=bool)
    off = np.abs((psi - coarse.heading_rad + math.pi) % (2 * math.pi) - math.pi)
    return off <= COARSE_GATE_SIGMAS * coarse.heading_std_rad + math.radians(5.0)


def on_lamp_plane(camera: RigCamera, pixels: np.ndarray, height_m: float) -> np.ndarray:
    """Where the rays of pixels (N, 2) [px] meet the horizontal plane z = ``height_m``
    (vehicle frame) [m], (N, 3); NaN rows for rays that do not rise to it."""
    R, o = camera.vehicle_from_camera[:3, :3], camera.vehicle_from_camera[:3, 3]
    d = camera.intrinsics.rays(np.asarray(pixels, float).reshape(-1, 2)) @ R.T  # ray directions in the vehicle frame
    up = d[:, 2] > 1e-6
    s = np.where(up, (height_m - o[2]) / np.where(up, d[:, 2], 1.0), np.nan)
    return o + s[:, None] * d


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (N, M) [px] from points (M, 2) to the segments a[n] -> b[n] (N, 2 each)."""
    ab = b - a
    ap = points[None, :, :] - a[:, None, :]
    L2 = (ab**2).sum(axis=1)[:, None]
    t = np.clip((ap * ab[:, None, :]).sum(axis=2) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[:, None, :], axis=2)


def flow_predict(camera: RigCamera, pixels: np.ndarray, dt_s: float, speed_mps: float, yaw_rate_rps: float,
                 lamp_height_m: float) -> np.ndarray:
    """Where pixels (N, 2) [px] of lamps at ``lamp_height_m`` (vehicle frame z [m]) move
    after the car drives ``speed_mps`` [m/s] along its heading for ``dt_s`` [s] turning at
    ``yaw_rate_rps``: each pixel's ray meets the plane z = lamp height, the point moves
    into the later vehicle frame and is projected again. Rays that do not rise to the
    plane keep their pixel."""
    px = np.asarray(pixels, float).reshape(-1, 2)
    R, o = camera.vehicle_from_camera[:3, :3], camera.vehicle_from_camera[:3, 3]
    P = on_lamp_plane(camera, px, lamp_height_m)
    P[:, 1] -= speed_mps * dt_s  # the car moved forward (vehicle +y)
    P = compensation.unrotate_yaw(P, yaw_rate_rps * dt_s)  # and turned: points rotate the other way
    uv = camera.intrinsics.project((P - o) @ R)
    return np.where(np.isfinite(uv), uv, px)


_NO_SAMPLES = (np.zeros(0), np.zeros(0), np.zeros(0))


class TrackScheme(Protocol):
    """How the identifier reads the IDs of one broadcast scheme: what a track keeps of
    its blobs, when it is decoded, and how a lamp the pose names is cross-checked."""

    max_age_s: float  # a track unseen this long is dropped [s]

    def new_samples(self) -> stripes.StripeTrack | frames.FrameTrack:
        """An empty store of one track's samples."""

    def sample(self, identifier: "Identifier", camera: RigCamera, image: np.ndarray, t_s: float, blobs: list,
               sizes: np.ndarray, tracks: list[_Track], posed: bool) -> list:
        """Sample the blobs of ``camera`` into their tracks (``posed``: a pose predicts the
        lamps) and mark the tracks due for a decode; what was read of each blob."""

    def due(self, track: _Track, partner: _Track | None) -> stripes.StripeTrack | frames.FrameTrack | None:
        """The samples to decode ``track`` from this frame (``partner``: the same lamp in
        the other camera, or None); None: not this frame."""

    def decode(self, samples) -> stripes.Decoded:
        """Decode a track's samples."""

    def cross_check(self, identifier: "Identifier", views: list[_CameraFrame], t_s: float) -> None:
        """After association: decode the lamps the pose names from their own samples."""

    def lamp_named(self, lamp_id: int) -> int | None:
        """The lamp the cross-check decoded ``lamp_id``'s samples as (None: not decoded,
        or naming no lamp)."""

    def fully_lit(self, track: _Track) -> bool:
        """Whether the track's blob was lit over all its rows this frame (its centroid true)."""


class StripeScheme:
    """Manchester stripes (``positioning.vlc.stripes``): a track keeps its blobs' row
    samples while its ID is to be read, decoded with its partner's in the other camera
    every ``MIN_NEW_SAMPLES`` new rows; with a pose, a track the map names is decoded
    only through its lamp's two-camera samples (``cross_check``).

    packet : the broadcast format
    per_frame : each frame's packet phase searched on its own (``stripes.decode_per_frame``:
        frame stamps worse than the fold's bin)
    """

    max_age_s = TRACK_MAX_AGE_S

    def __init__(self, packet: ManchesterPacket, per_frame: bool = False):
        self.packet, self.per_frame = packet, per_frame
        self.lamp_samples: dict[int, stripes.StripeTrack] = {}  # lamp -> its two-camera samples
        self.lamp_decoded: dict[int, int | NamesNoLamp] = {}  # lamp -> the lamp they decoded as
        self._lamp_tried: dict[int, int] = {}  # lamp -> its sample count at the last decode attempt

    def new_samples(self) -> stripes.StripeTrack:
        return stripes.StripeTrack()

    def sample(self, identifier, camera, image, t_s, blobs, sizes, tracks, posed) -> list:
        """Each blob's row samples (``stripes.blob_samples``; none where its track or its
        lamp has an ID already), added to its track."""
        out = []
        for b, tr in zip(blobs, tracks):
            smp = (stripes.blob_samples(image, b, t_s, camera.intrinsics.row_time_s, camera.intrinsics.gamma)
                   if tr.decoded_id is None and self.lamp_decoded.get(tr.lamp_id) is None else _NO_SAMPLES)
            tr.samples.add(*smp, t_s)
            tr.new += len(smp[0])
            # with a pose, a track the map names is decoded with its lamp's two-camera
            # samples (the cross-check), not on its own
            tr.pending = tr.new >= MIN_NEW_SAMPLES and not (posed and tr.lamp_id is not None)
            out.append(smp)
        return out

    def due(self, track, partner):
        if track.decoded_id is None and (track.pending or (partner is not None and partner.pending)) \
                and len(track.samples):
            return track.samples if partner is None else track.samples.merged(partner.samples)
        return None

    def decode(self, samples: stripes.StripeTrack) -> stripes.Decoded:
        return samples.decode(self.packet, self.per_frame)

    def cross_check(self, identifier, views, t_s) -> None:
        """The two-camera samples of every confidently associated lamp; the
        ``LAMP_DECODES_PER_FRAME`` lamps with the most new samples decoded. A code that is
        not the lamp's names the one lamp that broadcasts it (a contradiction), or none."""
        lamps, codes = identifier.lamps, identifier.codes
        for view in views:
            for smp, a, conf in zip(view.samples, view.lamp_index, view.confident):
                if a is not None and conf:
                    self.lamp_samples.setdefault(int(lamps.ids[a]), stripes.StripeTrack()).add(*smp, t_s)
        due = sorted(((len(acc) - self._lamp_tried.get(lamp, 0), lamp) for lamp, acc in self.lamp_samples.items()
                      if self.lamp_decoded.get(lamp) is None and len(acc) >= self._lamp_tried.get(lamp, 0) + MIN_NEW_SAMPLES
                      and len(acc) >= self.packet.n_chips), reverse=True)
        for _, lamp in due[:LAMP_DECODES_PER_FRAME]:  # the lamps with the most new samples first
            acc = self.lamp_samples[lamp]
            self._lamp_tried[lamp] = len(acc)
            code, _ = identifier._decode(acc)
            if code is None:
                continue
            if codes[lamps.index_of([lamp])[0]] == code:
                self.lamp_decoded[lamp] = lamp
                continue
            cand = tuple(int(i) for i in lamps.ids[codes == code])
            self.lamp_decoded[lamp] = cand[0] if len(cand) == 1 else NamesNoLamp(int(code), cand)

    def lamp_named(self, lamp_id):
        named = self.lamp_decoded.get(lamp_id)
        return None if isinstance(named, NamesNoLamp) else named

    def fully_lit(self, track) -> bool:
        return True  # a stripe is part of the blob: its centroid is demodulated (``stripes.demodulate_blobs``)


class FrameRateScheme:
    """The frame-rate scheme (``positioning.vlc.frames``): a track keeps one flux sample
    per frame (``frames.window_flux``), at its blob or, for a track without a blob this
    frame (its lamp dark), at its predicted pixel; it decodes on its own every
    ``FRAME_DECODE_EVERY`` frames until it decodes, with a pose too (no two-camera
    cross-check: decoded against associated is the check). A blob caught partly lit is
    not used (``fully_lit``).

    frame : the scheme's parameters (``frames.FrameScheme``)
    """

    max_age_s = FRAME_TRACK_MAX_AGE_S

    def __init__(self, frame: frames.FrameScheme):
        self.frame = frame

    def new_samples(self) -> frames.FrameTrack:
        return frames.FrameTrack(self.frame)

    def sample(self, identifier, camera, image, t_s, blobs, sizes, tracks, posed) -> list:
        """One flux sample of every live track of ``camera`` at ``t_s``; nothing is read
        per blob."""
        gamma = camera.intrinsics.gamma
        matched = {id(tr) for tr in tracks}
        pixels = np.array([b.pixel for b in blobs], float).reshape(-1, 2)

        def crowded(px, size, skip=-1) -> bool:
            """Another blob near enough to share the window or the track (lamps near the
            vanishing point): that lamp's light would be read as this one's."""
            d = np.linalg.norm(pixels - px, axis=1) - 0.5 * (sizes + size)
            if 0 <= skip < len(d):
                d[skip] = np.inf
            return bool((d < CROWD_PX).any())

        for i, (b, size, tr) in enumerate(zip(blobs, sizes, tracks)):
            tr.half_px = max(tr.half_px, int(math.ceil(0.5 * size)) + 2)
            if crowded(pixels[i], size, i):  # start afresh from this sample: its history may be another lamp's
                tr.samples, tr.new = self.new_samples(), 0
            tr.samples.add(t_s, frames.window_flux(image, b.pixel, tr.half_px, gamma))
            tr.new += 1
        for tr in identifier.tracks[camera.name]:
            if id(tr) not in matched and tr.guess is not None:
                if crowded(tr.guess, 2.0 * tr.half_px - 4):
                    tr.samples, tr.new = self.new_samples(), 0
                else:
                    tr.samples.add(t_s, frames.window_flux(image, tr.guess, tr.half_px, gamma))
                    tr.new += 1
                tr.guess = None
        for tr in tracks:  # decoded on its own, every bit, also as the cross-check with a pose
            tr.pending = tr.decoded_id is None and tr.new >= FRAME_DECODE_EVERY and len(tr.samples) >= self.frame.n_frames
        return [None] * len(blobs)

    def due(self, track, partner):
        return track.samples if track.pending else None

    def decode(self, samples: frames.FrameTrack) -> stripes.Decoded:
        return samples.decode()

    def cross_check(self, identifier, views, t_s) -> None:
        pass  # every track decodes on its own, with a pose too

    def lamp_named(self, lamp_id):
        return None

    def fully_lit(self, track) -> bool:
        return track.samples.fully_on(FULL_ON_FRACTION)


class Identifier:
    """Blob IDs over a drive (one per receiver; frames in time order).

    rig, lamps : the car's cameras and lamp map; packet : the broadcast format
    frame : the frame-rate scheme's parameters (None: Manchester stripes)
    timestamp_std_s : the camera clock's stamp error (std) [s]
    """

    def __init__(self, rig: Rig, lamps: LampMap, packet: ManchesterPacket, frame: frames.FrameScheme | None = None,
                 timestamp_std_s: float = 0.0):
        self.rig, self.lamps, self.packet = rig, lamps, packet
        # frame stamps worse than the fold's bin (an eighth of a chip): each frame's
        # packet phase is searched on its own (``stripes.decode_per_frame``)
        self.scheme: TrackScheme = (StripeScheme(packet, per_frame=timestamp_std_s > packet.chip_s / stripes.SUBBINS)
                                    if frame is None else FrameRateScheme(frame))
        self.codes = np.asarray(lamps.broadcast_codes(packet.id_bits), dtype=np.int64)  # the map's, or id mod 2**bits
        self.lamp_height_m = float(np.median(lamps.positions_m[:, 2])) if len(lamps) else 0.0
        # the lowest and highest lamp [m]: equal on a map of one height (its code paths are
        # then the one-height ones, unchanged); a surveyed street's differ
        z = lamps.positions_m[:, 2]
        self.height_span_m = (float(z.min()), float(z.max())) if len(lamps) else (0.0, 0.0)
        self.tracks: dict[str, list[_Track]] = {cam.name: [] for cam in rig}
        self._next = 0
        self._start: tuple | None = None  # (pred, _predict_start(pred)) of the last prediction
        self._lamp_row = {int(i): k for k, i in enumerate(lamps.ids)}  # lamp id -> its row (LampMap.index_of, no array)
        # ambiguous: decodes whose code several lamps share and nothing told apart
        self.counts = {"decoded": 0, "associated": 0, "rejected": 0, "decode_attempts": 0, "ambiguous": 0}

    # --- decoding ----------------------------------------------------------------
    def _lamp_of_code(self, code: int, near: np.ndarray | None, coarse_at=None) -> int | None:
        """The lamp broadcasting ``code``; several: the one whose predicted pixel is
        nearest ``near`` (lamp index -> distance [px], NaN: not predicted), or without
        that the only one within ``coarse_at(height_m)`` (world (x, y) [m], gate [m] of the
        blob's ray met at that candidate's height: ``_coarse_at``; or one (point, gate) for
        every candidate); else None (counted ``ambiguous``)."""
        cand = np.flatnonzero(self.codes == code)
        if len(cand) == 1:
            return int(self.lamps.ids[cand[0]])
        if len(cand) == 0:
            return None
        if near is not None and np.isfinite(near[cand]).any():
            return int(self.lamps.ids[cand[int(np.nanargmin(near[cand]))]])
        if near is None and coarse_at is not None:
            at = {z: coarse_at(z) if callable(coarse_at) else coarse_at  # one (point, gate) for all: as given
                  for z in np.unique(self.lamps.positions_m[cand, 2]).tolist()}
            inside = np.array([k for k in cand.tolist() if at[self.lamps.positions_m[k, 2]] is not None
                               and np.linalg.norm(self.lamps.positions_m[k, :2] - at[self.lamps.positions_m[k, 2]][0])
                               <= at[self.lamps.positions_m[k, 2]][1]], dtype=np.int64)
            if len(inside) == 1:
                return int(self.lamps.ids[inside[0]])
        self.counts["ambiguous"] += 1
        return None

    def _name(self, code: int, cam: RigCamera, pixel: np.ndarray, predicted, coarse: CoarsePose | None,
              speed_mps: float) -> int | None:
        """The lamp a blob at ``pixel`` decoded as ``code`` is: by the lamps' predicted
        pixels (``_predict``) when there is a pose, else by the coarse pose."""
        if predicted is not None:
            return self._lamp_of_code(code, np.linalg.norm(predicted[0] - pixel, axis=1))
        if coarse is None:
            return self._lamp_of_code(code, None)
        return self._lamp_of_code(code, None, lambda z: self._coarse_at(cam, pixel, coarse, speed_mps, z))

    def _on_plane(self, cam: RigCamera, pixel, height_m: float, speed_mps: float) -> np.ndarray | None:
        """``on_lamp_plane`` of one pixel, in the vehicle frame at the frame's time (moved
        on by ``speed_mps`` over the pixel's row time: seen later, further ahead) [m], (3,);
        None for a ray that does not rise."""
        Pv = on_lamp_plane(cam, pixel, height_m)[0]
        if not np.isfinite(Pv).all():
            return None
        Pv[1] += speed_mps * float(compensation.row_times_s(pixel[1], cam.intrinsics.row_time_s))  # seen that much later
        return Pv

    def _coarse_at(self, cam: RigCamera, pixel, coarse: CoarsePose | None, speed_mps: float,
                   height_m: float | None = None):
        """(world (x, y) of the blob on the plane z = ``height_m`` (None: the map's lamp
        height) by the coarse pose [m], the gate around it [m]) or None."""
        if coarse is None:
            return None
        Pv = self._on_plane(cam, pixel, self.lamp_height_m if height_m is None else height_m, speed_mps)
        if Pv is None:
            return None
        pose = geometry.world_from_vehicle((*coarse.position_m, 0.0), coarse.heading_rad)
        point = geometry.apply(pose, Pv)[:2]
        r = math.hypot(Pv[0], Pv[1])
        gate = (COARSE_GATE_SIGMAS * math.hypot(coarse.position_std_m, r * coarse.heading_std_rad)
                + COARSE_RANGE_FRACTION * r + COARSE_GATE_FLOOR_M)
        return point, gate

    def _decode(self, samples) -> tuple[int | None, float]:
        """Decode a track's or a lamp's samples by the scheme: (code, confidence) or (None, 0)."""
        self.counts["decode_attempts"] += 1
        res = self.scheme.decode(samples)
        if res.code is None or res.confidence < MIN_CONFIDENCE:
            return None, 0.0
        return res.code, res.confidence

    # --- association -----------------------------------------------------------------
    def _predict(self, camera: RigCamera, pred) -> tuple[np.ndarray, np.ndarray] | None:
        """Predicted pixels (N, 2) of every lamp and their covariances (N, 2, 2) from the
        tracker's state ``pred`` (None: no usable pose)."""
        if pred is None:
            return None
        from positioning.tracking import IPSI, IX, IZ

        P = np.asarray(pred.covariance)
        idx = [IX, IX + 1, IZ, IPSI]
        S = P[np.ix_(idx, idx)]
        if not np.all(np.isfinite(S)) or math.sqrt(max(S[0, 0] + S[1, 1], 0.0)) > MAX_POSITION_STD_M:
            return None
        near, n, X, steps, start = self._predict_start(pred)
        uv5 = project_rolling(camera, None, start[0], None, None, None, start[1]).reshape(5, n, 2)
        uv = uv5[0]
        J = ((uv5[1:] - uv[None]) / steps[:, None, None]).transpose(1, 2, 0)  # (n, 2, 4)
        cov = J @ S @ J.transpose(0, 2, 1) + PIXEL_SIGMA_PX**2 * np.eye(2)
        uv_all = np.full((len(self.lamps), 2), np.nan)  # NaN: not predicted (beyond range)
        cov_all = np.full((len(self.lamps), 2, 2), np.nan)
        uv_all[near], cov_all[near] = uv, cov
        return uv_all, cov_all

    def _predict_start(self, pred) -> tuple:
        """What ``_predict`` projects, the same for every camera of the frame (kept for
        the last ``pred``): the lamps within ``PREDICT_RANGE_M`` (indices, count, positions),
        the perturbation steps, and the heading of each of the five poses (the pose and its
        x, y, z, heading perturbations, one row per lamp each) with ``rolling_start``."""
        if self._start is not None and self._start[0] is pred:
            return self._start[1]
        p = np.asarray(pred.position_m, float)
        args = (pred.heading_rad, np.asarray(pred.velocity_mps, float), float(pred.yaw_rate_rps))
        # only the lamps within PREDICT_RANGE_M (a long road's thousands are not projected)
        near = np.flatnonzero(np.hypot(*(self.lamps.positions_m[:, :2] - p[:2]).T) < PREDICT_RANGE_M)
        X = self.lamps.positions_m[near]
        n = len(X)
        # the pose and its four perturbations (x, y, z, heading) in one projection
        steps = np.array([0.01, 0.01, 0.01, 1e-4])
        dp = np.zeros((5, 4))
        dp[1:] = np.diag(steps)
        P5 = (p[None, :] + dp[:, :3]).repeat(n, axis=0)
        psi5 = (args[0] + dp[:, 3]).repeat(n)
        out = (near, n, X, steps, (psi5, rolling_start(P5, psi5, args[1], args[2], np.tile(X, (5, 1)))))
        self._start = (pred, out)
        return out

    def _associate(self, pixels: np.ndarray, sizes: np.ndarray, predicted) -> tuple[list, list]:
        """(lamp index or None per blob, confident per blob) by Mahalanobis assignment."""
        n = len(pixels)
        if predicted is None or n == 0:
            return [None] * n, [False] * n
        uv, cov = predicted
        inside = np.isfinite(uv).all(axis=1) & (uv[:, 0] > -50) & (uv[:, 1] > -50) & (uv[:, 0] < 1e5) & (uv[:, 1] < 1e5)
        lamps = np.flatnonzero(inside)
        if len(lamps) == 0:
            return [None] * n, [False] * n
        # the blob's own extent widens its pixel noise: a stripe moves a centroid by a fraction of it
        blob_var = (0.05 * sizes) ** 2
        cl = cov[lamps]
        a = cl[None, :, 0, 0] + blob_var[:, None]  # (blobs, lamps): the 2 x 2 [[a, b], [b, c]], inverted in closed form
        b = 0.5 * (cl[None, :, 0, 1] + cl[None, :, 1, 0])
        c = cl[None, :, 1, 1] + blob_var[:, None]
        d = pixels[:, None, :] - uv[lamps][None, :, :]
        d2 = (c * d[..., 0] ** 2 - 2.0 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / (a * c - b * b)
        big = GATE_CHI2 * 1e3
        gated = d2 < GATE_CHI2
        rows, cols = linear_sum_assignment(np.where(gated, d2, big))
        per_blob, per_lamp = gated.sum(axis=1), gated.sum(axis=0)  # lamps inside each blob's gate, blobs inside each lamp's
        out, confident = [None] * n, [False] * n
        for r, c in zip(rows.tolist(), cols.tolist()):
            if gated[r, c]:
                out[r] = int(lamps[c])
                confident[r] = bool(per_blob[r] == 1 and per_lamp[c] == 1)
        return out, confident

    def _pairs(self, a: _CameraFrame, b: _CameraFrame) -> list[tuple[int, int]]:
        """(i, j): blob i of camera a and blob j of camera b that show one lamp: a's pixel,
        its ray met with the plane of the map's lamp height, projected into b, lands within
        ``TRACK_GATE_PX`` / 2 + a fifth of the blob's size of b's (mutually nearest). On a
        map of several heights: b's blob within that of the stretch of a's ray between the
        lowest and the highest lamps' heights, projected into b (a stereo epipolar segment;
        at the median height alone a 10 m lamp 30 m off misses by ~25 px on the default rig)."""
        if len(a.pixels) == 0 or len(b.pixels) == 0:
            return []
        P = on_lamp_plane(a.camera, a.pixels, self.lamp_height_m)
        Rb, ob = b.camera.vehicle_from_camera[:3, :3], b.camera.vehicle_from_camera[:3, 3]
        uv = b.camera.intrinsics.project((P - ob) @ Rb)
        dist = np.linalg.norm(uv[:, None, :] - b.pixels[None, :, :], axis=2)
        lo, hi = self.height_span_m
        if lo < hi:
            ends = [b.camera.intrinsics.project((on_lamp_plane(a.camera, a.pixels, z) - ob) @ Rb) for z in (lo, hi)]
            both = np.isfinite(ends[0]).all(axis=1) & np.isfinite(ends[1]).all(axis=1)
            if both.any():
                dist[both] = segment_distance(b.pixels, ends[0][both], ends[1][both])
        dist = np.where(np.isfinite(dist), dist, np.inf)
        gate = 0.5 * TRACK_GATE_PX + 0.2 * np.maximum(a.sizes[:, None], b.sizes[None, :])
        out = []
        for i in range(len(a.pixels)):
            j = int(np.argmin(dist[i]))
            if dist[i, j] < gate[i, j] and int(np.argmin(dist[:, j])) == i:
                out.append((i, j))
        return out

    def _bootstrap(self, t_s: float, views: list[_CameraFrame], motion: tuple[float, float],
                   coarse: CoarsePose | None = None) -> _Prior | None:
        """A pose from the decoded blobs alone (no pose prior). Each blob's ray meets the
        horizontal plane of its lamp's mapped height (an undecoded blob: the map's median
        height; on a map of several heights, each candidate lamp's: ``_anchored_heights``),
        giving the lamp in the vehicle frame at t_s (moved on by the speedometer's
        speed over the blob's row time). On a flat road (vehicle origin on the ground, z = 0):

        - two decoded lamps at least ``BOOTSTRAP_MIN_BASELINE_M`` apart: a 2D rigid fit
          (Kabsch; Arun et al. 1987) of their vehicle-frame points to their map positions
          gives x, y and heading;
        - one decoded lamp: it anchors the position, and the heading is the one (searched
          in ``BOOTSTRAP_HEADING_STEP_RAD`` steps all round) that puts the most undecoded
          blobs within ``BOOTSTRAP_MATCH_M`` (+ 3 % of their range) of a mapped lamp, if at
          least ``BOOTSTRAP_MIN_MATCHES`` and no heading 5 deg away does as well; then the
          rigid fit of the anchor and those matches. With a coarse pose (a GNSS course)
          only the headings within ``COARSE_GATE_SIGMAS`` of its heading std (plus 5 deg)
          are searched: on one row of lamps (a median-lit freeway, every lamp the same
          height and spacing) the heading 180 deg round matches as many blobs (the car on
          the other carriageway, facing the other way), and only the course tells them apart.

        None otherwise. Returned as a prediction with ``BOOTSTRAP_STD`` for the association
        gate, which then names the blobs and cross-checks the decoded ones."""
        P, X, Q, rng_m, rays = [], [], [], [], []
        seen: set[int] = set()
        for view in views:
            for b, tr in zip(view.blobs, view.tracks):
                decoded = tr.decoded_id is not None and self.lamps.has(tr.decoded_id)
                Xw = self.lamps.position_of([tr.decoded_id])[0] if decoded else None
                Pv = self._on_plane(view.camera, b.pixel, Xw[2] if decoded else self.lamp_height_m, motion[0])
                if Pv is None:
                    continue
                if decoded:
                    P.append(Pv[:2])
                    X.append(Xw[:2])
                    seen.add(int(tr.decoded_id))
                elif self._placeable(view.camera, Pv):  # its ray meets the plane precisely enough
                    Q.append(Pv[:2])
                    rng_m.append(float(np.hypot(*Pv[:2])))
                    rays.append((view.camera, np.asarray(b.pixel, float)))
        if not seen:
            return None
        P, X = np.array(P), np.array(X)
        if len(seen) == 1:
            if len(Q) < BOOTSTRAP_MIN_MATCHES:
                return None
            if self.height_span_m[0] < self.height_span_m[1]:
                P, X = self._anchored_heights(P.mean(axis=0), X.mean(axis=0), rays, motion[0], coarse)
            else:
                P, X = self._anchored(P.mean(axis=0), X.mean(axis=0), np.array(Q), np.array(rng_m), coarse)
            if P is None:
                return None
        if np.ptp(X, axis=0).max() < BOOTSTRAP_MIN_BASELINE_M:
            return None
        pc, xc = P.mean(axis=0), X.mean(axis=0)
        H = (P - pc).T @ (X - xc)  # X = R P + t
        U, _, Vt = np.linalg.svd(H)
        D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
        Rz = Vt.T @ D @ U.T
        heading = math.atan2(Rz[1, 0], Rz[0, 0])
        t = xc - Rz @ pc
        if np.max(np.linalg.norm((P @ Rz.T + t) - X, axis=1)) > BOOTSTRAP_MAX_RESIDUAL_M:
            return None  # the decoded lamps do not fit one flat-road pose: a wrong ID among them
        from positioning.tracking import DIM_X, IPSI, IX, IY, IZ

        cov = np.eye(DIM_X)
        sx, sz, sh = BOOTSTRAP_STD
        cov[IX, IX] = cov[IY, IY] = sx**2
        cov[IZ, IZ] = sz**2
        cov[IPSI, IPSI] = sh**2
        return _Prior(np.array([t[0], t[1], 0.0]), heading, motion[0] * geometry.forward(heading), motion[0],
                      motion[1], cov)

    def _placeable(self, cam: RigCamera, Pv: np.ndarray) -> bool:
        """Whether an undecoded blob whose ray met the lamps' height plane at ``Pv``
        (vehicle frame [m]) is placed there well enough to be matched to a mapped lamp
        (``_anchored``): the range error of one pixel of elevation, r^2 / (dz f) (dz: the
        lamps above the camera), within the match tolerance at that range: on the shipped
        streets every blob within ~700 m (8 m lamps) to ~1.3 km (14 m). (A blob's rows were
        the test before, 3 or more: the freeway's lamps 14 m up are placed to 0.2 m at 140 m,
        where they are one or two rows tall.)"""
        r = math.hypot(Pv[0], Pv[1])
        dz = self.lamp_height_m - float(cam.vehicle_from_camera[2, 3])
        if dz <= 0:
            return False
        return r * r / (dz * float(cam.intrinsics.focal_length_px[1])) < BOOTSTRAP_MATCH_M + 0.03 * r

    def _anchored(self, p0: np.ndarray, x0: np.ndarray, Q: np.ndarray, rng_m: np.ndarray,
                  coarse: CoarsePose | None = None):
        """The heading search of ``_bootstrap`` around one decoded lamp (vehicle-frame
        point p0, map point x0): (vehicle points, map points) of the anchor and the blobs
        the best heading matches, or (None, None)."""
        from scipy.spatial import cKDTree

        tree = cKDTree(self.lamps.positions_m[:, :2])
        psi = np.arange(0.0, 2 * math.pi, BOOTSTRAP_HEADING_STEP_RAD)
        c, s_ = np.cos(psi), np.sin(psi)
        d = Q - p0  # (M, 2)
        wx = x0[0] + c[:, None] * d[None, :, 0] - s_[:, None] * d[None, :, 1]  # (K, M): x0 + Rz(psi) d
        wy = x0[1] + s_[:, None] * d[None, :, 0] + c[:, None] * d[None, :, 1]
        dist, idx = tree.query(np.stack([wx.ravel(), wy.ravel()], axis=1))
        tol = BOOTSTRAP_MATCH_M + 0.03 * rng_m
        ok = (dist.reshape(wx.shape) < tol[None, :])
        counts = np.where(_heading_window(psi, coarse), ok.sum(axis=1), 0)
        best = int(np.argmax(counts))
        far = np.abs((psi - psi[best] + math.pi) % (2 * math.pi) - math.pi) > math.radians(5.0)
        if counts[best] < BOOTSTRAP_MIN_MATCHES or counts[far].max(initial=0) >= counts[best]:
            return None, None
        m = ok[best]
        lamps_xy = self.lamps.positions_m[idx.reshape(wx.shape)[best][m], :2]
        return np.vstack([p0, Q[m]]), np.vstack([x0, lamps_xy])

    def _anchored_heights(self, p0: np.ndarray, x0: np.ndarray, rays: list, speed_mps: float,
                          coarse: CoarsePose | None = None):
        """``_anchored`` on a map of several lamp heights: each undecoded blob's ray (camera,
        pixel) is met at the height of every lamp within reach of the anchor, and at each
        searched heading the blob matches the lamp its own-height point lands nearest
        (relative to ``BOOTSTRAP_MATCH_M`` + 3 % of that point's range), if within that.
        The same counts, ambiguity test and result as ``_anchored``."""
        lo, hi = self.height_span_m
        far = [self._on_plane(cam, px, hi, speed_mps) for cam, px in rays]
        if not rays or any(p is None for p in far):
            return None, None
        reach = max(float(np.hypot(*(p[:2] - p0))) for p in far) + 10.0  # the highest lamps are seen farthest
        cand = np.flatnonzero(np.hypot(*(self.lamps.positions_m[:, :2] - x0).T) <= reach)
        if len(cand) == 0:
            return None, None
        Xc = self.lamps.positions_m[cand]
        M, C = len(rays), len(cand)
        Q = np.empty((M, C, 2))
        for i, (cam, px) in enumerate(rays):
            Pv = on_lamp_plane(cam, np.repeat(px[None], C, axis=0), Xc[:, 2])  # (C, 3): at each lamp's height
            Pv[:, 1] += speed_mps * float(compensation.row_times_s(px[1], cam.intrinsics.row_time_s))
            Q[i] = Pv[:, :2]
        tol = BOOTSTRAP_MATCH_M + 0.03 * np.hypot(Q[..., 0], Q[..., 1])  # (M, C)
        psi = np.arange(0.0, 2 * math.pi, BOOTSTRAP_HEADING_STEP_RAD)
        c, s_ = np.cos(psi)[:, None, None], np.sin(psi)[:, None, None]
        d = Q - p0
        ex = c * d[None, ..., 0] - s_ * d[None, ..., 1] - (Xc[:, 0] - x0[0])  # (K, M, C): x0 + Rz(psi) d - X
        ey = s_ * d[None, ..., 0] + c * d[None, ..., 1] - (Xc[:, 1] - x0[1])
        ratio = np.hypot(ex, ey) / tol[None]
        j = np.argmin(ratio, axis=2)  # (K, M): each blob's best lamp at each heading
        ok = np.take_along_axis(ratio, j[..., None], axis=2)[..., 0] < 1.0
        counts = np.where(_heading_window(psi, coarse), ok.sum(axis=1), 0)
        best = int(np.argmax(counts))
        away = np.abs((psi - psi[best] + math.pi) % (2 * math.pi) - math.pi) > math.radians(5.0)
        if counts[best] < BOOTSTRAP_MIN_MATCHES or counts[away].max(initial=0) >= counts[best]:
            return None, None
        m = np.flatnonzero(ok[best])
        jj = j[best, m]
        return np.vstack([p0, Q[m, jj]]), np.vstack([x0, Xc[jj, :2]])

    # --- one frame -------------------------------------------------------------------
    def identify(self, t_s: float, images: dict, blobs: dict, pred=None, speed_mps: float | None = None,
                 yaw_rate_rps: float | None = None, coarse: CoarsePose | None = None, readable: set | None = None
                 ) -> tuple[list[Detection], list[BlobId]]:
        """Label the blobs of one rig frame.

        t_s : the frame's time (middle of row 0's exposure) [s]
        images : camera name -> uint8 frame; blobs : camera name -> blobs (``positioning.detect.Blob``)
        pred : the tracker's prediction at t_s (``TrackState``, initialised) or None
        speed_mps, yaw_rate_rps : the speedometer and gyro readings (image motion before a
            first fix; None: none)
        coarse : a coarse pose at t_s (a GNSS fix) or None: before a pose, it tells apart
            the lamps of a code several lamps share
        readable : the cameras whose frames can show the IDs at their exposure (None:
            every camera); the others' blobs are tracked and associated, not sampled (a
            long exposure averages the stripes away), and keep the IDs their tracks decoded
        Returns the detections for the solvers and what became of every blob.
        """
        if pred is not None:
            motion = (float(pred.speed_mps), float(pred.yaw_rate_rps))
        else:
            motion = (float(speed_mps or 0.0), float(yaw_rate_rps or 0.0))
        # pass 1: track the blobs, sample them, decode the tracks
        views = [self._track(cam, t_s, images[cam.name], list(blobs.get(cam.name, ())), pred, motion,
                             readable is None or cam.name in readable) for cam in self.rig]
        self._decode_tracks(views, coarse, motion[0])
        # pass 2, before a first fix: a pose from the decoded lamps alone, for the association
        if pred is None:
            pred = self._bootstrap(t_s, views, motion, coarse)
            if pred is not None:
                views = [replace(v, predicted=self._predict(v.camera, pred)) for v in views]
        # pass 3: associate; the scheme's cross-check of the lamps the pose names
        for k, v in enumerate(views):
            lamp_index, confident = self._associate(v.pixels, v.sizes, v.predicted)
            views[k] = replace(v, lamp_index=lamp_index, confident=confident)
        self.scheme.cross_check(self, views, t_s)
        # pass 4: the ID of every blob
        detections: list[Detection] = []
        report: list[BlobId] = []
        for view in views:
            used: set[int] = set()  # the camera's lamps given to a blob this frame
            for i, (b, tr, a, conf) in enumerate(zip(view.blobs, view.tracks, view.lamp_index, view.confident)):
                associated = int(self.lamps.ids[a]) if (a is not None and conf) else None
                lamp_id, state = self._label(tr, associated)
                if lamp_id is not None and lamp_id in used:  # two blobs, one lamp: neither is sure
                    lamp_id, state = None, "unknown"
                if lamp_id is not None and not self.scheme.fully_lit(tr):
                    tr.lamp_id = lamp_id  # the track keeps its lamp; the solvers do not get this centroid
                    lamp_id, state = None, "partial"
                tr.lamp_id = lamp_id if lamp_id is not None else tr.lamp_id
                pixel = (float(b.pixel[0]), float(b.pixel[1]))
                if lamp_id is not None:
                    used.add(lamp_id)
                    detections.append(Detection(view.camera.name, int(lamp_id), pixel))
                report.append(BlobId(view.camera.name, i, pixel, lamp_id, state, tr.decoded_id, associated, tr.number,
                                     tr.confidence))
        return detections, report

    def _track(self, cam: RigCamera, t_s: float, image: np.ndarray, blobs: list, pred, motion: tuple[float, float],
               readable: bool = True) -> _CameraFrame:
        """Pass 1 for one camera: its blobs' tracks (``_match``), sampled by the scheme
        where the frame can show the IDs (``readable``)."""
        pixels = np.array([b.pixel for b in blobs], float).reshape(-1, 2)
        sizes = np.array([max(b.rows[1] - b.rows[0], b.cols[1] - b.cols[0]) + 1 for b in blobs], float)
        predicted = self._predict(cam, pred)
        tracks = self._match(cam, t_s, pixels, sizes, predicted, motion)
        if readable:
            samples = self.scheme.sample(self, cam, image, t_s, blobs, sizes, tracks, pred is not None)
        else:
            samples = [_NO_SAMPLES] * len(blobs)
            for tr in tracks:
                tr.pending = False
        return _CameraFrame(cam, blobs, pixels, sizes, tracks, samples, predicted)

    def _decode_tracks(self, views: list[_CameraFrame], coarse: CoarsePose | None, speed_mps: float) -> None:
        """Pass 1's decodes: every track due (``TrackScheme.due``), or its ID taken from the
        same lamp's track in the other camera (``_pairs``) where that one decoded already."""
        partner: dict[int, _Track] = {}
        for a, b in zip(views[:-1], views[1:]):
            for i, j in self._pairs(a, b):
                partner[id(a.tracks[i])], partner[id(b.tracks[j])] = b.tracks[j], a.tracks[i]
        for view in views:
            for i, tr in enumerate(view.tracks):
                other = partner.get(id(tr))
                if tr.decoded_id is None and other is not None and other.decoded_id is not None and not other.pending:
                    tr.decoded_id, tr.confidence = other.decoded_id, other.confidence  # the pair decoded already
                pool = self.scheme.due(tr, other)
                if pool is None:
                    continue
                code, c = self._decode(pool)
                tr.pending, tr.new = False, 0
                if code is not None:
                    tr.decoded_id = self._name(code, view.camera, view.pixels[i], view.predicted, coarse, speed_mps)
                    tr.confidence = c

    def _label(self, tr: _Track, associated: int | None) -> tuple[int | None, str]:
        """(the ID a blob on track ``tr`` gets, its state) from its decode (its track's,
        else the scheme's cross-check of its lamp) and its confident association
        (``associated``, None: none); module docstring, step 4."""
        decoded = tr.decoded_id
        if associated is not None and decoded is None:
            decoded = self.scheme.lamp_named(associated)
        if decoded is not None and associated is not None:
            if decoded != associated:
                self.counts["rejected"] += 1
                tr.decoded_id, tr.samples = None, self.scheme.new_samples()  # let the track decode afresh
                return None, "rejected"
            lamp_id, state = decoded, "decoded+associated"
        elif associated is not None:
            lamp_id, state = associated, "associated"
        elif decoded is not None:
            lamp_id, state = decoded, "decoded"
        else:
            return None, "unknown"
        if state in ("decoded", "decoded+associated"):
            self.counts["decoded"] += 1
        if state in ("associated", "decoded+associated"):
            self.counts["associated"] += 1
        return lamp_id, state

    def _match(self, camera: RigCamera, t_s: float, pixels: np.ndarray, sizes: np.ndarray, predicted,
               motion: tuple[float, float]) -> list[_Track]:
        """The track of every blob (new tracks for blobs that match none)."""
        tracks = [t for t in self.tracks[camera.name] if t_s - t.t_s <= self.scheme.max_age_s]
        for t in tracks:
            t.guess = None
        out: list[_Track | None] = [None] * len(pixels)
        if tracks and len(pixels):
            last = np.array([t.pixel for t in tracks])
            guess = last.copy()
            by_dt: dict[float, list[int]] = {}  # tracks moved by the car's motion, grouped by their age
            for k, t in enumerate(tracks):
                row = self._lamp_row.get(int(t.lamp_id)) if t.lamp_id is not None and predicted is not None else None
                if row is not None:
                    guess[k] = predicted[0][row]  # from the tracker's pose
                else:  # from the car's motion
                    by_dt.setdefault(t_s - t.t_s, []).append(k)
            lo, hi = self.height_span_m
            ends = {}  # several heights: track -> the predictions at the lowest and highest lamps
            for dt, ks in by_dt.items():
                guess[ks] = flow_predict(camera, last[ks], dt, motion[0], motion[1], self.lamp_height_m)
                if lo < hi:
                    a = flow_predict(camera, last[ks], dt, motion[0], motion[1], lo)
                    b = flow_predict(camera, last[ks], dt, motion[0], motion[1], hi)
                    for n, k in enumerate(ks):
                        lamp = tracks[k].decoded_id
                        if lamp is not None and self.lamps.has(lamp):  # moves at its own lamp's height
                            z = float(self.lamps.position_of([lamp])[0][2])
                            guess[k] = flow_predict(camera, last[[k]], dt, motion[0], motion[1], z)[0]
                        elif np.isfinite(a[n]).all() and np.isfinite(b[n]).all():
                            ends[k] = (a[n], b[n])
            bad = ~np.isfinite(guess).all(axis=1)
            guess[bad] = last[bad]
            moved = np.linalg.norm(guess - last, axis=1)
            for t, g in zip(tracks, guess):
                t.guess = g
            dist = np.linalg.norm(pixels[:, None, :] - guess[None, :, :], axis=2)
            if ends:
                ks = list(ends)
                dist[:, ks] = segment_distance(pixels, np.array([ends[k][0] for k in ks]),
                                               np.array([ends[k][1] for k in ks])).T
            gate = TRACK_GATE_PX + 0.5 * sizes[:, None] + TRACK_GATE_FRACTION * moved[None, :]
            big = 1e9
            rows, cols = linear_sum_assignment(np.where(dist < gate, dist, big))
            for r, c in zip(rows, cols):
                if dist[r, c] < gate[r, c]:
                    t = tracks[c]
                    t.pixel, t.t_s = pixels[r].copy(), t_s
                    out[r] = t
        for r in range(len(pixels)):
            if out[r] is None:
                out[r] = _Track(self._next, pixels[r].copy(), t_s, self.scheme.new_samples())
                self._next += 1
                tracks.append(out[r])
        self.tracks[camera.name] = tracks
        return out  # type: ignore[return-value]
