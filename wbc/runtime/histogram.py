"""Quantiles of a long stream of durations in constant memory: a fixed log-spaced histogram.

Bins grow geometrically by ``1 + resolution`` from ``low`` to ``high``, so any quantile is known to
within that relative resolution (and values outside are clamped into the end bins, ``max`` kept
exactly). Adding a value is one logarithm and one increment; nothing grows with the run's length.
"""

from __future__ import annotations

import math

import numpy as np


class LogHistogram:
    """Counts of values in log-spaced bins over [low, high] (module docstring)."""

    def __init__(self, low: float = 0.1, high: float = 1e6, resolution: float = 0.01) -> None:
        if not (0.0 < low < high and math.isfinite(high) and 0.0 < resolution < 1.0):
            raise ValueError(
                f"LogHistogram: need 0 < low < high < inf, 0 < resolution < 1; got {low, high, resolution}"
            )
        self.low = low
        self._log_low = math.log(low)
        self._scale = 1.0 / math.log1p(resolution)
        self._counts = np.zeros(
            int(math.ceil((math.log(high) - self._log_low) * self._scale)) + 1, dtype=np.int64
        )
        self._last = len(self._counts) - 1
        self.count = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        """Count ``value`` (NaN is ignored)."""
        if not value >= 0.0:
            return
        self.count += 1
        if value > self.max:
            self.max = value
        index = 0 if value <= self.low else int((math.log(value) - self._log_low) * self._scale)
        self._counts[min(index, self._last)] += 1

    def quantile(self, q: float) -> float:
        """The q-quantile (0 ≤ q ≤ 1) at the geometric centre of its bin; NaN when empty."""
        if self.count == 0:
            return math.nan
        rank = min(self.count, max(1, math.ceil(q * self.count)))
        index = int(np.searchsorted(np.cumsum(self._counts), rank))
        return min(self.max, math.exp(self._log_low + (index + 0.5) / self._scale))
