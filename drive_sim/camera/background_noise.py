"""The sensor noise of the background, drawn in one compiled pass (numba).

Every pixel without LED light takes the grey level ``lut[u]`` of one uniform byte u
(``ExposureModel.background_lut``, the 1/256 quantiles of its exact grey distribution).
The bytes come from SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom
number generators", OOPSLA 2014; the generator of java.util.SplittableRandom): word i
of a frame is mix(key + (i + 1) gamma), a pure function of (key, i), and pixel 8 i + b
takes its byte b (b = 0 the lowest). Each 16 bits of a word index a table of the grey
levels of two pixels at once (``ExposureModel._background_pairs``).

Why compiled: numpy hands out one 64-bit word per call through a function pointer and
OpenCV's LUT is a second pass over the frame: 8.7 ms for 3600 x 2400 pixels against
3.2 ms here (CPU time, the loaded 2-core machine; numba costs ~0.7 s to load and
compiles this once into __pycache__). numpy's PCG64 stepped from compiled code costs
the same function pointer per word, hence a generator compiled into the pass.
"""

from __future__ import annotations

import numba
import numpy as np

_GAMMA = np.uint64(0x9E3779B97F4A7C15)  # SplitMix64's increment (2^64 / golden ratio, odd)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)  # its finaliser's multipliers (Stafford's "Mix13")
_MIX2 = np.uint64(0x94D049BB133111EB)


@numba.njit(inline="always")
def _word(key, i):
    """SplitMix64's word i after ``key``: mix(key + (i + 1) gamma)."""
    z = key + np.uint64(i + 1) * _GAMMA
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@numba.njit(numba.void(numba.uint8[::1], numba.types.Array(numba.uint16, 1, "C", readonly=True), numba.uint64),
            nogil=True, cache=True)
def fill(out, pairs, key):
    """out (N,) uint8 <- the grey level of each pixel's byte: pixel 8 i + b from byte b of
    SplitMix64 word i after ``key``; pairs (65536,) uint16: entry v holds the grey of
    byte v & 255 in its low byte and of byte v >> 8 in its high byte."""
    n_words = out.size // 8
    for i in range(n_words):
        z = _word(key, i)
        for j in range(4):
            g = pairs[(z >> np.uint64(16 * j)) & np.uint64(0xFFFF)]
            out[8 * i + 2 * j] = g & 0xFF
            out[8 * i + 2 * j + 1] = g >> 8
    if 8 * n_words < out.size:  # the last N mod 8 pixels
        z = _word(key, n_words)
        for p in range(8 * n_words, out.size):
            out[p] = pairs[(z >> np.uint64(8 * (p - 8 * n_words))) & np.uint64(0xFF)] & 0xFF
