"""Random draws of the four-room engines: a numpy Generator rebuilt from its saved state, and
``Generator.integers(k)`` without its per-call overhead (the native engine's resets)."""
from __future__ import annotations

import functools
from typing import Any

import numpy as np


def generator(state: dict[str, Any]) -> np.random.Generator:
    """A numpy Generator whose ``bit_generator.state`` is ``state`` (e.g. ``{"bit_generator": "PCG64", ...}``)."""
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def integers(integers, k: int) -> int:
    return int(integers(k))


def bounded(next32, state, k: int) -> int:
    """What ``Generator.integers(k)`` returns for ``1 <= k < 2**32``, drawn through the bit generator's
    own C ``next_uint32`` (``bit_generator.ctypes``): numpy's Lemire rejection
    (``buffered_bounded_lemire_uint32``), one 32-bit draw per try; k == 1 draws nothing. A reset
    makes five or six draws, and ``integers`` costs a few microseconds a call, ``next_uint32`` one:
    this is most of the time of a reset."""
    if k == 1:
        return 0
    m = next32(state) * k
    low = m & 0xFFFFFFFF
    if low < k:
        threshold = (0x100000000 - k) % k
        while low < threshold:
            m = next32(state) * k
            low = m & 0xFFFFFFFF
    return m >> 32


@functools.lru_cache(maxsize=None)
def fast_draws_exact() -> bool:
    """Whether :func:`bounded` reproduces ``Generator.integers`` in this numpy (values and the
    generator's state afterwards), checked once per process on random ranges, on a range of 1 and on
    a forced rejection; if not, the engine calls ``integers`` itself."""
    try:
        for seed in range(3):
            a, b = np.random.default_rng(seed), np.random.default_rng(seed)
            c = b.bit_generator.ctypes
            ks = [1, 2, 3, 4, 9, 16, 17, 64, 127, 128, 1000, 2**31 + 7] + list(range(2, 40))
            if [int(a.integers(k)) for k in ks] != [bounded(c.next_uint32, c.state, k) for k in ks]:
                return False
            if a.bit_generator.state != b.bit_generator.state:
                return False
        for g in (a, b):  # a buffered 32-bit value of 0 is rejected for k = 3
            st = g.bit_generator.state
            st["has_uint32"], st["uinteger"] = 1, 0
            g.bit_generator.state = st
        return int(a.integers(3)) == bounded(c.next_uint32, c.state, 3) and a.bit_generator.state == b.bit_generator.state
    except Exception:  # no ctypes interface, another bit generator layout: use integers
        return False
