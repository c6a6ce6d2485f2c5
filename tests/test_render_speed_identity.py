"""The speed shortcuts of the fast renderer give the same numbers as the plain formulas.

``exposure.noise_offsets`` must equal ``default_rng([seed, crc32(name), frame]).integers(...)``
(and keep the LED draw off the background's cell).
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from drive_sim.camera import exposure as ex


def _numpy_offsets(seed, name, frame, height, width):
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode()), int(frame)])
    dy_bg, dx_bg, dy_led, dx_led = (int(x) for x in rng.integers(0, [height, width, height, width]))
    bg, led = (dy_bg, dx_bg), (dy_led, dx_led)
    if led == bg:
        led = ((led[0] + height // 2) % height, (led[1] + width // 2 + 1) % width)
    return bg, led


@pytest.mark.parametrize("seed, name", [(1, "cam1"), (1, "cam2"), (0, "x"), (2**32 - 1, ""), (7, "ü")])
def test_noise_offsets_equal_numpy_default_rng(seed, name):
    for frame in list(range(200)) + [2**31, 2**32 - 1]:
        for height, width in ((240, 360), (600, 900), (2400, 3600), (1, 1), (2, 3), (2**32, 5)):
            assert ex.noise_offsets(seed, name, frame, height, width) == _numpy_offsets(seed, name, frame, height, width)


def test_noise_offsets_of_words_above_32_bits_equal_numpy():
    for args in ((2**32, "cam1", 3, 600, 900), (2**70 + 3, "cam1", 3, 600, 900), (1, "cam1", 2**40, 600, 900),
                 (1, "cam1", 3, 2**32 + 1, 900)):
        assert ex.noise_offsets(*args) == _numpy_offsets(*args)
    with pytest.raises(ValueError):
        ex.noise_offsets(-1, "cam1", 3, 600, 900)
