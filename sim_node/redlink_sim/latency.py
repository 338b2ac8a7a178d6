"""Latency statistics of a run in fixed memory, however long the run.

The simulator measures, every period, the time from publishing a state to receiving the
command that answers it. A real-time run at 1 kHz makes 3.6 million of these an hour: kept
as a Python list they would take about 100 MB (locked in memory, in real time) and a final
``numpy.percentile`` over them a noticeable pause. :class:`LatencyStats` keeps instead

* every value in a histogram of logarithmic bins 0.1 % wide (from 0.1 µs to 1000 s), so a
  percentile of the whole run is within 0.05 % of the exact one (0.1 µs at 0.2 ms), plus
  the exact largest value;
* the most recent ``window`` values exactly, for the periodic statuses ("the last second").

numpy's histogram functions rebuild a histogram from a whole array; this one is filled one
value at a time, which is what a control loop has, so it is written here (a few lines).
"""

from __future__ import annotations

import math

import numpy as np

SMALLEST = 1e-7      # s: the lower edge of the second bin; the first holds everything below
LARGEST = 1e3        # s: the upper edge of the last regular bin; the overflow bin holds the rest
RATIO = 1.001        # ratio of a bin's upper to its lower edge
_INV_LOG_RATIO = 1.0 / math.log(RATIO)
N_BINS = int(math.ceil(math.log(LARGEST / SMALLEST) * _INV_LOG_RATIO)) + 2


class LatencyStats:
    """Latencies in seconds: :meth:`add` one per period, then :meth:`percentile`."""

    def __init__(self, window: int = 1000):
        if window < 1:
            raise ValueError(f"window = {window!r}: must be a positive number of values")
        self.counts = np.zeros(N_BINS, dtype=np.int64)
        self.recent = np.zeros(window)
        self.count = 0
        self.largest = 0.0

    def __len__(self) -> int:
        return self.count

    def add(self, seconds: float) -> None:
        if seconds <= SMALLEST:
            index = 0
        elif seconds < LARGEST:
            index = min(int(math.log(seconds / SMALLEST) * _INV_LOG_RATIO) + 1, N_BINS - 1)
        else:                   # beyond the last bin, or not a number: the overflow bin
            index = N_BINS - 1
        self.counts[index] += 1
        self.recent[self.count % len(self.recent)] = seconds
        self.count += 1
        if seconds > self.largest:
            self.largest = seconds

    def percentile(self, q: float, recent: bool = False) -> float:
        """The ``q``-th percentile (0–100) of every value, or of the last ``window`` ones.

        Of the last ones it is numpy's (linear interpolation between the order statistics
        around rank q/100·(n − 1)). Of every value it is the same interpolation with each
        order statistic taken as the geometric middle of its bin (the exact largest for the
        largest value and for the overflow bin).
        """
        if not 0.0 <= q <= 100.0:
            raise ValueError(f"q = {q!r}: must be between 0 and 100")
        if self.count == 0:
            raise ValueError("no latencies recorded yet")
        if recent:
            return float(np.percentile(self.recent[:min(self.count, len(self.recent))], q))
        rank = q / 100.0 * (self.count - 1)
        below = math.floor(rank)
        cumulative = np.cumsum(self.counts)
        low, high = (self._order_statistic(cumulative, i) for i in (below, min(below + 1, self.count - 1)))
        return low + (rank - below) * (high - low)

    def _order_statistic(self, cumulative: np.ndarray, i: int) -> float:
        """The i-th smallest value (0-based), to the resolution of its bin."""
        if i == self.count - 1:
            return self.largest
        index = int(np.searchsorted(cumulative, i, side="right"))
        if index == 0:
            return SMALLEST / 2
        if index == N_BINS - 1:
            return self.largest
        return min(SMALLEST * RATIO ** (index - 0.5), self.largest)
