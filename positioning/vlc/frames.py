"""The frame-rate decoder (``[vlc] scheme = "frame"``): one brightness sample of a lamp
per camera frame, in the spirit of IEEE 802.15.7's UFSOOK, for far lamps and long
exposures where a blob shows no stripes (the transmitter: ``drive_sim.world.vlc.FrameWaveform``).

What a lamp sends (the standard both ends share, ``FrameScheme``): bits of two nominal
frame intervals each, the start of frame 1 1 1 1 then the Manchester packet's ID and
CRC-8 bits (``positioning.vlc.packet``), repeated without gaps (18 bits, 36 frames, 3.6 s
at 10 Hz). Within a bit a square wave of ``carrier_hz`` (a multiple of the frame rate:
two frames one interval apart sample the same level: bit 0) or ``carrier_hz + rate / 2``
(they sample opposite levels: bit 1), restarted at each bit.

1. ``window_flux`` -- per frame and lamp, the background-subtracted *linear* light
   (grey^gamma) summed over a window of fixed size around the lamp's pixel: the detected
   blob's, or the track's predicted pixel when the lamp is dark and no blob was found
   (a lamp sampled in its off half is not detected at all). The identifier starts
   the samples of a blob crowded by another afresh (``positioning.vlc.identify.CROWD_PX``).
2. ``FrameTrack`` -- the (frame time, flux) samples of one lamp. Flux changes with
   distance; it is *size-normalised* by the local "on" level: the largest flux within
   ``NORM_HALF_FRAMES`` frames (an exposure of 1/5 carrier period samples the full-on
   plateau in 3 frames of 10). y = flux / on - 1/2 lies in [-1/2, 1/2]; a square wave
   of 50 % duty sampled by any box exposure is point-symmetric about 1/2, so a bit 1 pair
   gives y2 = -y1 and a bit 0 pair y2 = y1.
3. ``decode`` -- frame number k = round(t rate); the bit boundaries fall between frames
   of one parity (unknown: both are tried). Each pair (k, k + 1) of that parity gives a
   statistic 4 y1 y2 (+ bit 0, - bit 1) when it is *consistent* (both |y| at least
   ``MIN_LEVEL``, their magnitudes within ``MAX_MISMATCH``: pairs across a bit boundary,
   noise or a lamp moving fast in the image fail it); pair m of the parity is bit
   m mod 18 of the packet, summed over repeats. Then, per rotation of the 18 bits: the
   four start-of-frame bits known and 1, at most ``MAX_ERASURES`` unknown payload bits
   (filled by the CRC, which must accept exactly one filling), the CRC. Exactly one code
   over both parities and all rotations, or no answer (with the reason: "incomplete",
   "no modulation", "no start of frame", "crc", "ambiguous"). Its confidence: the mean
   over the packet's known bits of |statistic| (1 = both samples fully on or off).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from positioning.vlc.packet import ManchesterPacket
from positioning.vlc.stripes import Decoded, _linear_lut

SOF_BITS = (1, 1, 1, 1)  # the start of frame (drive_sim.world.vlc.FRAME_SOF_BITS)
NORM_HALF_FRAMES = 5  # the "on" level: the largest flux within this many frames either side
MIN_LEVEL = 0.05  # |y| of both samples of a pair at least this (0.5 = fully on or off)
MAX_MISMATCH = 0.2  # | |y1| - |y2| | at most this in a consistent pair
MAX_ERASURES = 1  # unknown payload bits the CRC may fill (one: garbage passes 1 in ~10^4 rotations)
SPAN_FRAMES_PACKETS = 2.0  # samples older than this many packets are dropped
MIN_DARK_FRACTION = 0.2  # a 50 % duty square wave samples below half its on level in half of the frames
MIN_WINDOW_PX = 3  # half size of the flux window at least [px]


@dataclass(frozen=True)
class FrameScheme:
    """The frame-rate scheme's parameters (what the car knows of the standard).

    rate_hz : nominal frame rate [Hz] (two frames per bit); carrier_hz : bit-0 square wave [Hz]
    packet : the ID and CRC format (its ``id_bits``)
    """

    rate_hz: float
    carrier_hz: float = 400.0
    packet: ManchesterPacket = field(default_factory=ManchesterPacket)

    @property
    def n_bits(self) -> int:
        """Bits per packet: start of frame, ID, CRC (18 by default)."""
        return len(SOF_BITS) + self.packet.n_bits

    @property
    def n_frames(self) -> int:
        """Frames per packet (36 by default: 3.6 s at 10 Hz)."""
        return 2 * self.n_bits


def window_flux(image: np.ndarray, pixel, half_px: int, gamma: float = 2.2) -> float:
    """Background-subtracted linear light (grey^gamma / 255^gamma, summed) in the square
    window of half size ``half_px`` around ``pixel`` (u, v) [px]; the background is the
    median of the window's border. NaN when the window leaves the frame."""
    H, W = image.shape
    u, v = int(round(float(pixel[0]))), int(round(float(pixel[1])))
    a0, a1, b0, b1 = v - half_px, v + half_px + 1, u - half_px, u + half_px + 1
    if not (math.isfinite(pixel[0]) and math.isfinite(pixel[1])) or a0 < 0 or b0 < 0 or a1 > H or b1 > W:
        return float("nan")
    win = _linear_lut(gamma)[image[a0:a1, b0:b1]]
    ring = np.sort(np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]]))
    m = len(ring) // 2
    median = ring[m] if len(ring) % 2 else 0.5 * (ring[m - 1] + ring[m])
    return float(np.clip(win[1:-1, 1:-1] - median, 0.0, None).sum())


class FrameTrack:
    """The per-frame flux samples of one lamp (frame times must grow)."""

    def __init__(self, scheme: FrameScheme):
        self.scheme = scheme
        self.t: list[float] = []
        self.x: list[float] = []

    def add(self, t_s: float, flux: float) -> None:
        if not math.isfinite(flux):
            return
        if self.t and t_s <= self.t[-1]:
            return
        self.t.append(float(t_s))
        self.x.append(float(flux))
        keep_s = SPAN_FRAMES_PACKETS * self.scheme.n_frames / self.scheme.rate_hz
        while self.t[0] < self.t[-1] - keep_s:
            self.t.pop(0)
            self.x.pop(0)

    def __len__(self) -> int:
        return len(self.t)

    def fully_on(self, fraction: float = 0.9) -> bool:
        """Whether the last sample is at least ``fraction`` of the on level (the largest
        flux of the last ``2 NORM_HALF_FRAMES + 1`` samples): the lamp lit over all its rows."""
        if not self.x:
            return False
        recent = self.x[-(2 * NORM_HALF_FRAMES + 1):]
        return self.x[-1] >= fraction * max(recent) > 0

    def decode(self) -> Decoded:
        return decode(self.scheme, np.array(self.t), np.array(self.x))


@functools.cache
def _valid_words(packet: ManchesterPacket) -> dict[int, int]:
    """Every payload (ID and CRC bits as one integer, MSB first) the CRC accepts -> its
    code (2**id_bits of them; cached per packet format): the CRC check as one look-up."""
    return {int("".join(map(str, packet.payload_bits(c))), 2): c for c in range(1 << packet.id_bits)}


def decode(scheme: FrameScheme, times_s: np.ndarray, flux: np.ndarray) -> Decoded:
    """Decode one lamp's samples (frame times (n,) [s], flux (n,)): module docstring, step 3."""
    t, x = np.asarray(times_s, float), np.asarray(flux, float)
    L = scheme.n_bits
    if len(t) < scheme.n_frames:
        return Decoded(None, 0.0, f"incomplete: {len(t)} of {scheme.n_frames} frames")
    k = np.round(t * scheme.rate_hz).astype(np.int64)
    # the local on level: the largest flux within NORM_HALF_FRAMES frames
    near = np.abs(k[:, None] - k[None, :]) <= NORM_HALF_FRAMES
    on = np.max(np.where(near, x[None, :], 0.0), axis=1)
    if not np.all(on > 0):
        return Decoded(None, 0.0, "no modulation: a lamp without light")
    y = np.clip(x / on - 0.5, -0.5, 0.5)
    if np.median(np.abs(y)) < MIN_LEVEL:  # an exposure of a whole carrier period: every sample near 1/2
        return Decoded(None, 0.0, f"no modulation: median |level - 1/2| {np.median(np.abs(y)):.2f} < {MIN_LEVEL}")
    dark = float(np.mean(y < 0))
    if dark < MIN_DARK_FRACTION:  # a constant lamp: every sample near its on level
        return Decoded(None, 0.0, f"no modulation: {dark:.0%} of the samples below half the on level")
    nxt = np.flatnonzero(k[1:] == k[:-1] + 1)  # consecutive frames (i, i + 1)
    y1, y2 = y[nxt], y[nxt + 1]
    ok = (np.minimum(np.abs(y1), np.abs(y2)) >= MIN_LEVEL) & (np.abs(np.abs(y1) - np.abs(y2)) <= MAX_MISMATCH)
    stat = 4.0 * y1 * y2
    codes: dict[int, float] = {}
    reasons = []
    for parity in (0, 1):
        sel = ok & ((k[nxt] - parity) % 2 == 0)
        m = ((k[nxt][sel] - parity) // 2) % L
        S = np.bincount(m, stat[sel], L)
        n = np.bincount(m, None, L)
        known = (n > 0) & (S != 0)
        bits = (S < 0).astype(int)  # negative: opposite levels, bit 1
        strength = np.abs(S) / np.maximum(n, 1)
        if known.sum() < L - MAX_ERASURES:
            reasons.append(f"incomplete: {int(known.sum())} of {L} bits seen")
            continue
        rot = (np.arange(L)[:, None] + np.arange(L)[None, :]) % L  # rotation r: bits r, r + 1, ... (mod L)
        n_sof = len(SOF_BITS)
        sof_ok = (known[rot[:, :n_sof]] & (bits[rot[:, :n_sof]] == 1)).all(axis=1)
        if not sof_ok.any():
            reasons.append("no start of frame")
        for r in np.flatnonzero(sof_ok):
            pos = rot[r]
            pay = pos[n_sof:]
            holes = pay[~known[pay]]
            if len(holes) > MAX_ERASURES:
                reasons.append("incomplete: too many unknown bits")
                continue
            found = set()
            b = bits.copy()
            valid = _valid_words(scheme.packet)
            for fill in range(1 << len(holes)):
                b[holes] = [(fill >> j) & 1 for j in range(len(holes))]
                code = valid.get(int(b[pay] @ (1 << np.arange(len(pay) - 1, -1, -1))))
                if code is not None:
                    found.add(code)
            if len(found) != 1:
                reasons.append("crc: the bits do not check" if not found else "crc: erasures fit several codes")
                continue
            code = found.pop()
            conf = float(np.minimum(1.0, strength[pos][known[pos]] / 0.25).mean())
            codes[code] = max(codes.get(code, 0.0), conf)
    if len(codes) == 1:
        code, conf = next(iter(codes.items()))
        return Decoded(code, conf, "ok", conf, len(t))
    if len(codes) > 1:
        return Decoded(None, 0.0, f"ambiguous: {len(codes)} codes check", chips_seen=len(t))
    order = ("crc", "incomplete", "no start")  # the most telling refusal first
    for prefix in order:
        for why in reasons:
            if why.startswith(prefix):
                return Decoded(None, 0.0, why, chips_seen=len(t))
    return Decoded(None, 0.0, "no start of frame", chips_seen=len(t))
