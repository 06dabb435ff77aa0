"""Latency histograms a load worker keeps: bounded memory for any run, percentiles within a bin.

A worker cannot ship every latency sample of thousands of viewers to its parent; it counts them
in :data:`HIST_BINS` log-spaced bins from 10 µs to 100 s (each bin 3.9 % wide), which add up
across workers, and :func:`percentile_from_histogram` reads any percentile back within a bin.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

HIST_MIN: Final = 1e-5
"""Smallest latency bin edge, seconds (anything below lands in bin 0)."""
HIST_BINS_PER_DECADE: Final = 60
HIST_DECADES: Final = 7
HIST_BINS: Final = HIST_BINS_PER_DECADE * HIST_DECADES
"""1e-5 .. 100 s on a log scale: each bin is 3.9 % wide."""


class LatencyHistogram:
    """Log-binned latency counts: bounded memory for any run, percentiles within one bin."""

    def __init__(self) -> None:
        self.counts = np.zeros(HIST_BINS, dtype=np.int64)
        self._scale = HIST_BINS_PER_DECADE / math.log(10.0)
        self._log_min = math.log(HIST_MIN)

    def add(self, seconds: float) -> None:
        if seconds <= HIST_MIN:
            self.counts[0] += 1
            return
        i = int((math.log(seconds) - self._log_min) * self._scale)
        self.counts[min(i, HIST_BINS - 1)] += 1


def percentile_from_histogram(counts: np.typing.ArrayLike, q: float) -> float | None:
    """The ``q``-th percentile (0..100) in seconds (geometric bin centre), None when empty."""
    c = np.asarray(counts, dtype=np.int64)
    total = int(c.sum())
    if total == 0:
        return None
    rank = max(1, math.ceil(q / 100.0 * total))
    i = int(np.searchsorted(np.cumsum(c), rank))
    return float(HIST_MIN * 10.0 ** ((i + 0.5) / HIST_BINS_PER_DECADE))
