"""Seeded Gaussian noise, drawn in blocks so that the 1 kHz path pays a list pop."""

from __future__ import annotations

import numpy as np


class NoiseSource:
    """Standard-normal samples from one seeded generator, scaled by ``sigma``."""

    __slots__ = ("_block", "_buf", "_rng", "sigma")

    def __init__(self, seed: np.random.SeedSequence | int, sigma: float, block: int = 4096) -> None:
        self._rng = np.random.default_rng(seed)
        self.sigma = float(sigma)
        self._block = block
        self._buf: list[float] = []

    def __call__(self) -> float:
        if self.sigma == 0.0:
            return 0.0
        if not self._buf:
            self._buf = (self._rng.standard_normal(self._block) * self.sigma).tolist()
            self._buf.reverse()
        return self._buf.pop()
