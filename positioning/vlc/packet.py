"""The Manchester on-off-keying packet a lamp repeats forever: the protocol both ends
share (the transmitter in ``drive_sim.world.vlc`` renders it, ``positioning.vlc.stripes``
reads it).

One packet, in chips of ``chip_s`` seconds (MSB first)::

    preamble 1 1 1 0 0 0 | ID (id_bits bits) | CRC-8 of the ID (8 bits)
    Manchester: bit 1 -> chips (1, 0), bit 0 -> chips (0, 1)

The preamble's run of three equal chips never occurs inside Manchester data (runs of at
most two), so it marks the packet start; every Manchester bit and the preamble are
balanced, so the mean intensity is the same over every packet, every bit and every
preamble: (1 + off_level) / 2 of full on. Chip levels are 1 (on) and ``off_level``
(a lamp that never goes fully dark keeps its whole face above the detector's threshold,
so one lamp stays one blob and its centroid is not cut in pieces by the stripes).

CRC-8: polynomial x^8 + x^2 + x + 1 (0x07), initial value 0, no reflection (CRC-8/SMBUS),
over the ID's bytes, big-endian, ``ceil(id_bits / 8)`` of them. It detects every error
of up to 3 bits (Hamming distance 4 at these lengths) and every burst of up to 8 bits; of
random garbage it accepts 1 in 256 (the decoder's contrast and coverage tests come first).

IDs: a lamp broadcasts ``code = lamp_id mod 2**id_bits`` (its local code; with 6 bits
codes repeat every 64 lamps: the map and a pose prior tell them apart, see
``positioning.vlc.identify``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PREAMBLE = (1, 1, 1, 0, 0, 0)
CRC_BITS = 8
CRC_POLY = 0x07


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS of ``data`` (poly 0x07, init 0).

    >>> hex(crc8(b"123456789"))  # the catalogue's check value
    '0xf4'
    """
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def _id_bytes(code: int, id_bits: int) -> bytes:
    return int(code).to_bytes(math.ceil(id_bits / 8), "big")


def _bits(value: int, n: int) -> list[int]:
    return [(int(value) >> (n - 1 - i)) & 1 for i in range(n)]


@dataclass(frozen=True)
class ManchesterPacket:
    """The packet format ([vlc] of a scenario; defaults in scenarios/README.md).

    chip_s : one chip [s] (27.8 us, 4/3 of a Table 1 row; scenarios/README.md)
    id_bits : bits of the broadcast code (6: unique among 64 consecutive lamps)
    off_level : relative intensity of an "off" chip, in [0, 1) (on = 1)
    clock_ppm : the lamps' clock tolerance [ppm]: the receiver searches their drift within it
    """

    chip_s: float = 0.1 / 3600.5
    id_bits: int = 6
    off_level: float = 0.2
    clock_ppm: float = 10.0

    def __post_init__(self) -> None:
        if not (self.chip_s > 0 and math.isfinite(self.chip_s)):
            raise ValueError(f"chip_s: must be > 0, got {self.chip_s}")
        if not 1 <= self.id_bits <= 32:
            raise ValueError(f"id_bits: must be in [1, 32], got {self.id_bits}")
        if not 0 <= self.clock_ppm <= 1000:
            raise ValueError(f"clock_ppm: must be in [0, 1000], got {self.clock_ppm}")
        if not 0 <= self.off_level < 1:
            raise ValueError(f"off_level: must be in [0, 1), got {self.off_level}")

    @property
    def n_bits(self) -> int:
        """Manchester bits per packet: ID and CRC."""
        return self.id_bits + CRC_BITS

    @property
    def n_chips(self) -> int:
        """Chips per packet (54 by default)."""
        return len(PREAMBLE) + 2 * self.n_bits

    @property
    def period_s(self) -> float:
        """Packet duration [s] (4.5 ms by default)."""
        return self.n_chips * self.chip_s

    @property
    def mean_level(self) -> float:
        """Mean relative intensity over every packet (and every bit)."""
        return 0.5 * (1.0 + self.off_level)

    def code_of(self, lamp_id: int) -> int:
        """The code lamp ``lamp_id`` broadcasts: lamp_id mod 2**id_bits."""
        return int(lamp_id) % (1 << self.id_bits)

    def payload_bits(self, code: int) -> list[int]:
        """The ID and CRC bits of ``code`` (MSB first)."""
        if not 0 <= int(code) < (1 << self.id_bits):
            raise ValueError(f"code {code} does not fit in {self.id_bits} bits")
        return _bits(code, self.id_bits) + _bits(crc8(_id_bytes(code, self.id_bits)), CRC_BITS)

    def chips(self, code: int) -> np.ndarray:
        """The packet's chips (n_chips,) of 0 / 1 (1 = on).

        >>> ManchesterPacket(id_bits=8).chips(0b10000000)[:10].tolist()
        [1, 1, 1, 0, 0, 0, 1, 0, 0, 1]
        """
        out = list(PREAMBLE)
        for b in self.payload_bits(code):
            out += [1, 0] if b else [0, 1]
        return np.array(out, dtype=np.int8)

    def check(self, bits) -> int | None:
        """The code carried by ``bits`` (n_bits,) of 0/1, or None when the CRC fails."""
        bits = [int(b) for b in bits]
        if len(bits) != self.n_bits:
            raise ValueError(f"need {self.n_bits} bits, got {len(bits)}")
        code = int("".join(map(str, bits[: self.id_bits])), 2)
        crc = int("".join(map(str, bits[self.id_bits:])), 2)
        return code if crc8(_id_bytes(code, self.id_bits)) == crc else None
