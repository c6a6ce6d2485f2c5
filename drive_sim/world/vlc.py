"""The lamps' transmitters: each lamp's intensity waveform from its ID and the
scenario's ``[vlc]`` scheme, fed to the renderer's time-varying intensity hook
(``waveforms``: lamp id -> callable(times [s]) -> relative intensity in [0, 1]).

Schemes (``[vlc] scheme``; the numbers behind the defaults are in scenarios/README.md):

- ``"manchester"``: the Manchester OOK packet of ``positioning.vlc.packet`` repeated
  without gaps (preamble, local ID code, CRC-8), chips of ``chip_s``, "off" chips at
  ``off_level``. Seen as stripes by a rolling shutter whose exposure is a few rows.
- ``"frame"``: a frame-rate scheme in the spirit of IEEE 802.15.7's UFSOOK, for far
  lamps and long exposures: one bit per two camera frames (at the nominal
  ``frame_rate_hz``), sent as a square wave of ``carrier_hz`` (a multiple of the frame
  rate: two frames sample the same level: bit 0) or ``carrier_hz + frame_rate_hz / 2``
  (they sample opposite levels: bit 1), over the same bits as the Manchester packet
  (a start-of-frame run of four 1s is its preamble). Square waves of a few hundred Hz
  are flicker-free, and their mean is 1/2 at any exposure. The receiver reads it from
  each tracked lamp's brightness over frames (``positioning.vlc.frames``).
- ``"none"``: constant lamps (the default of scenarios without a [vlc] table).

Each lamp's clock has its own phase (uniform over a packet) and frequency error
(uniform within +-``clock_ppm``), drawn from the scenario seed: the receiver knows
neither (it folds by its own clock; scenarios/README.md says what the drift costs).

Waveforms have ``mean_over(times, width)``: the exact mean over [t - w/2, t + w/2], so
the renderer's sub-periods (one row time by default, 20.8 us, a quarter of a chip)
integrate every chip edge exactly wherever it falls (``exposure.waveform_values``).
"""

from __future__ import annotations

import math
import numpy as np

from positioning.lamps import LampMap
from positioning.vlc.packet import ManchesterPacket

SCHEMES = ("none", "manchester", "frame")
VLC_STREAM = 0x71C  # second seed word of the transmitters' clock draws (apart from every other draw)
FRAME_SOF_BITS = (1, 1, 1, 1)  # the frame-rate scheme's start of frame


class ChipWaveform:
    """A periodic sequence of equal-length chips as a waveform: level(t) =
    levels[floor(x) mod n], x = ((t - t0) (1 + drift)) / chip_s.

    levels : (n,) relative intensities in [0, 1]; chip_s [s]; t0_s : lamp clock offset [s];
    drift : fractional clock frequency error (10 ppm = 1e-5)
    """

    def __init__(self, levels: np.ndarray, chip_s: float, t0_s: float = 0.0, drift: float = 0.0):
        self.levels = np.asarray(levels, dtype=float)
        self.chip_s, self.t0_s, self.drift = float(chip_s), float(t0_s), float(drift)
        self._prefix = np.concatenate([[0.0], np.cumsum(self.levels)])  # chips' cumulative sum

    def _x(self, times_s):
        return (np.asarray(times_s, float) - self.t0_s) * (1.0 + self.drift) / self.chip_s

    def __call__(self, times_s: np.ndarray) -> np.ndarray:
        return self.levels[np.floor(self._x(times_s)).astype(np.int64) % len(self.levels)]

    def mean_over(self, times_s: np.ndarray, width_s: float) -> np.ndarray:
        """Exact mean level over [t - w/2, t + w/2] for every t (w = ``width_s`` [s])."""
        times = np.asarray(times_s, float)
        return ChipWaveform.mean_over_many([self], np.zeros(times.shape, np.int64), times, width_s)

    @staticmethod
    def mean_over_many(waves: list["ChipWaveform"], which: np.ndarray, times_s: np.ndarray, width_s: float) -> np.ndarray:
        """``waves[which[i]].mean_over(times_s[i], width_s)`` for every i, in one pass over
        all the lamps' chips (laid back to back): what the renderer asks for a frame.

        The mean over [x - h, x + h] is (I(x + h) - I(x - h)) / 2h in chips, x = (t - t0)
        (1 + drift) / chip_s, h = w (1 + drift) / (2 chip_s), I(x) the integral of the level
        over chips [0, x]: whole packets times a packet's sum, the chips before floor(x),
        and the part of chip floor(x).
        """
        n = np.array([len(w.levels) for w in waves])
        first = n.cumsum() - n  # each lamp's first chip in ``levels``
        levels = np.concatenate([w.levels for w in waves])
        prefix = np.concatenate([w._prefix for w in waves])  # n + 1 cumulative sums per lamp
        first_sum = first + np.arange(len(waves))  # each lamp's first entry in ``prefix``
        t0 = np.array([w.t0_s for w in waves])
        gain = np.array([1.0 + w.drift for w in waves])
        chip = np.array([w.chip_s for w in waves])
        x = (np.asarray(times_s, float) - t0[which]) * gain[which] / chip[which]
        half = (0.5 * width_s * gain / chip)[which]
        n_i, first_i, sum_i, packet_i = n[which], first[which], first_sum[which], prefix[first_sum + n][which]

        def integral(y):
            k = np.floor(y)
            whole, i = np.divmod(k.astype(np.int64), n_i)
            return whole * packet_i + prefix[sum_i + i] + (y - k) * levels[first_i + i]

        return np.clip((integral(x + half) - integral(x - half)) / (2.0 * half), 0.0, 1.0)


def manchester_levels(config, lamp_id: int) -> np.ndarray:
    """One packet of lamp ``lamp_id`` as chip levels (1 on, ``off_level`` off)."""
    chips = config.packet.chips(config.packet.code_of(lamp_id))
    return np.where(chips == 1, 1.0, config.off_level)


def frame_waveform(config, frame_rate_hz: float, lamp_id: int, t0_s: float, drift: float) -> "FrameWaveform":
    """The frame scheme of lamp ``lamp_id``: start of frame, ID and CRC bits."""
    packet = config.packet
    bits = list(FRAME_SOF_BITS) + packet.payload_bits(packet.code_of(lamp_id))
    return FrameWaveform(bits, config.carrier_hz, frame_rate_hz, t0_s, drift)


class FrameWaveform:
    """The frame-rate scheme of one lamp: bit j occupies [2j, 2j + 2) frame intervals of
    its own clock; within it a square wave (level 1 in the first half of each period,
    0 in the second) of ``carrier_hz`` (bit 0) or ``carrier_hz + rate / 2`` (bit 1),
    restarted at each bit start. Mean 1/2 over every period."""

    def __init__(self, bits, carrier_hz: float, frame_rate_hz: float, t0_s: float = 0.0, drift: float = 0.0):
        self.bits = np.asarray(bits, dtype=np.int64)
        self.carrier_hz, self.rate_hz = float(carrier_hz), float(frame_rate_hz)
        self.t0_s, self.drift = float(t0_s), float(drift)
        self.bit_s = 2.0 / self.rate_hz

    def __call__(self, times_s: np.ndarray) -> np.ndarray:
        t = (np.asarray(times_s, float) - self.t0_s) * (1.0 + self.drift)
        j = np.floor(t / self.bit_s)
        bit = self.bits[j.astype(np.int64) % len(self.bits)]
        f = self.carrier_hz + 0.5 * self.rate_hz * bit
        phase = ((t - j * self.bit_s) * f) % 1.0
        return (phase < 0.5).astype(float)


def clocks(lamps: LampMap, seed: int, period_s: float, ppm: float) -> tuple[np.ndarray, np.ndarray]:
    """Each lamp's clock offset (N,) uniform in [0, period) [s] and fractional frequency
    error (N,) uniform in [-ppm, ppm] 1e-6, from ``default_rng([seed, VLC_STREAM])``."""
    rng = np.random.default_rng([int(seed), VLC_STREAM])
    t0 = rng.uniform(0.0, period_s, len(lamps))
    drift = rng.uniform(-ppm, ppm, len(lamps)) * 1e-6
    return t0, drift


def waveforms(config, lamps: LampMap, seed: int, frame_rate_hz: float) -> dict | None:
    """Lamp id -> waveform of every lamp under ``config`` (the scenario's ``[vlc]``,
    ``positioning.vlc.scheme.IdScheme``; None for scheme "none")."""
    if config.scheme == "none":
        return None
    if config.scheme == "manchester":
        t0, drift = clocks(lamps, seed, config.packet.period_s, config.clock_ppm)
        return {int(i): ChipWaveform(manchester_levels(config, int(i)), config.chip_s, t0[k], drift[k])
                for k, i in enumerate(lamps.ids)}
    rate = config.frame_rate_hz or frame_rate_hz
    t0, drift = clocks(lamps, seed, 2.0 / rate, config.clock_ppm)
    return {int(i): frame_waveform(config, rate, int(i), t0[k], drift[k]) for k, i in enumerate(lamps.ids)}
