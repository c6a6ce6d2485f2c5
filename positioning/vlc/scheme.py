"""The lamp-ID broadcast standard as one record: what the lamps send and what a
receiver listens for (``IdScheme``).

The simulator's lamps broadcast by a scenario's ``[vlc]`` table and the receiver
listens by its own ``[positioning.vlc]`` table; both are this type, so a key means one
thing at both ends and every default lives once, here. A receiver that listens for
another scheme than the lamps send decodes nothing (it never names a lamp wrong).

Schemes (``SCHEMES``): ``"manchester"`` (``positioning.vlc.packet``, read as rolling-shutter
stripes by ``positioning.vlc.stripes``), ``"frame"`` (one bit per two frames,
``positioning.vlc.frames``), ``"none"`` (constant lamps: nothing to decode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from positioning.vlc.frames import FrameScheme
from positioning.vlc.packet import ManchesterPacket

SCHEMES = ("none", "manchester", "frame")


@dataclass(frozen=True)
class IdScheme:
    """A lamp-ID broadcast standard (units in brackets).

    scheme : one of ``SCHEMES``
    chip_s : Manchester chip [s] (0.1 s / 3600.5 = 27.8 us: 4/3 of a Table 1 row, and half
        a chip of phase shift from one 10 Hz frame to the next)
    id_bits : bits of each lamp's broadcast code (code = lamp id mod 2**id_bits, unless
        the lamp map lists each lamp's code)
    off_level : relative intensity of an off chip, in [0, 1)
    clock_ppm : bound of each lamp's clock frequency error [ppm]
    carrier_hz : frame scheme: bit-0 square wave [Hz]; a multiple of the frame rate
    frame_rate_hz : frame scheme: the nominal camera frame rate [Hz]; 0 = the drive's
        (a scenario fills it in; a receiver on its own needs it given)

    >>> IdScheme("manchester").packet.n_chips
    34
    """

    scheme: str = "none"
    chip_s: float = ManchesterPacket.chip_s
    id_bits: int = ManchesterPacket.id_bits
    off_level: float = ManchesterPacket.off_level
    clock_ppm: float = ManchesterPacket.clock_ppm
    carrier_hz: float = 400.0
    frame_rate_hz: float = 0.0

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme: must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")
        if not 1e-6 <= self.chip_s <= 1e-2:
            raise ValueError(f"chip_s: must be in [1e-6, 1e-2] s, got {self.chip_s}")
        if not (self.carrier_hz > 0 and math.isfinite(self.carrier_hz)):
            raise ValueError(f"carrier_hz: must be > 0, got {self.carrier_hz}")
        if not (self.frame_rate_hz >= 0 and math.isfinite(self.frame_rate_hz)):
            raise ValueError(f"frame_rate_hz: must be >= 0 (0 = the drive's), got {self.frame_rate_hz}")
        self.packet  # id_bits, off_level, clock_ppm: the packet validates them  # noqa: B018

    @property
    def packet(self) -> ManchesterPacket:
        """The Manchester packet both schemes carry (the frame scheme sends its bits)."""
        return ManchesterPacket(self.chip_s, self.id_bits, self.off_level, self.clock_ppm)

    @property
    def decodes(self) -> bool:
        """Whether lamps of this scheme broadcast an ID at all."""
        return self.scheme != "none"

    def unreadable(self, exposure_s: float) -> str | None:
        """Why a frame of this exposure [s] cannot show this scheme's IDs (None: it can):
        Manchester stripes need an exposure of at most one chip (an exposure of about 3/4
        chip shows them; a longer one averages the chips away); the frame scheme's square
        wave needs at most 0.35 carrier periods (a whole period averages it to 1/2). A
        receiver decodes only the frames that can show IDs and positions from all."""
        if self.scheme == "frame":
            if exposure_s * (self.carrier_hz + 0.5 * self.frame_rate_hz) > 0.35:
                return (f"the frame scheme needs an exposure of at most 0.35 carrier periods: "
                        f"{exposure_s * 1e6:.3g} us against {self.carrier_hz:g} Hz")
            return None
        if self.scheme == "manchester" and exposure_s > self.chip_s:
            return (f"an exposure of {exposure_s * 1e6:.3g} us averages chips of {self.chip_s * 1e6:.3g} us away "
                    "(an exposure of about 3/4 chip shows them)")
        return None

    def frame_scheme(self) -> FrameScheme | None:
        """The frame-rate scheme's parameters, None unless ``scheme == "frame"``;
        ValueError without a frame rate."""
        if self.scheme != "frame":
            return None
        if not self.frame_rate_hz > 0:
            raise ValueError("frame_rate_hz: the frame scheme needs the cameras' nominal frame rate [Hz]")
        return FrameScheme(self.frame_rate_hz, self.carrier_hz, self.packet)
