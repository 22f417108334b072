"""Seeded noise that is a function of the context alone.

Every noisy system draws a fixed table of standard normals at construction from
(scenario seed, system name) and reads it with a counter kept in its state.  So
a rerun from the same context gives the same samples, whatever the order in
which systems are built or evaluated, and no generator object lives in state.
"""

from __future__ import annotations

import zlib

import numpy as np

TABLE_SIZE = 1 << 14


def rng_for(seed: int, name: str) -> np.random.Generator:
    """The generator of system `name` under scenario seed `seed`."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())])


class NormalTable:
    """A table of standard normal samples read by an integer counter."""

    def __init__(self, seed: int, name: str, size: int = TABLE_SIZE):
        self.samples = rng_for(seed, name).standard_normal(size)
        self.size = size

    def draw(self, counter: int, n: int) -> np.ndarray:
        """n samples starting at `counter` (wrapping around the table)."""
        idx = (int(counter) + np.arange(n)) % self.size
        return self.samples[idx]
