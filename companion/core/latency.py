# Charter: the companion's answer latency, from the kernel's arrival stamp of the datagram
# that prompted a setpoint to the moment that setpoint was sent. Pure bookkeeping: the
# adapters (companion.adapters.link, companion.adapters.bearings) take the stamps.
"""Answer-latency statistics."""

from __future__ import annotations

import math
import statistics
from array import array
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class LatencySummary:
    """Order statistics of the answer latency, seconds."""

    n: int
    median_s: float
    p99_s: float
    max_s: float

    @classmethod
    def of(cls, values_s) -> LatencySummary | None:
        """Median, 99th percentile (nearest rank) and maximum of latencies in seconds; None
        for none."""
        s = sorted(values_s)
        if not s:
            return None
        n = len(s)
        return cls(n, statistics.median(s), s[-(-99 * n // 100) - 1], s[-1])

    def describe(self) -> str:
        """One line for the run summary (milliseconds)."""
        return (f"answer latency median {self.median_s * 1e3:.3f} ms, p99 "
                f"{self.p99_s * 1e3:.3f} ms, max {self.max_s * 1e3:.3f} ms over {self.n} "
                f"setpoints (kernel arrival stamp to setpoint sent)")


#: the histogram's bins: 1 us up to 0.1 s, then 100 us up to 10 s, then one overflow bin
FINE_S, FINE_BINS = 1e-6, 100_000
COARSE_S, COARSE_BINS = 1e-4, 99_000
_TOP_S = FINE_S * FINE_BINS + COARSE_S * COARSE_BINS


class LatencyLog:
    """A flight's answer latencies as a histogram of fixed size (800 KB, however long the
    flight): 1 us resolution up to 0.1 s (the run summary prints microseconds), 100 us up to
    10 s; the maximum is kept exactly."""

    def __init__(self):
        self._counts = array("I", bytes(4 * (FINE_BINS + COARSE_BINS + 1)))   # uint32
        self._n = 0
        self._max_s = -math.inf

    def __len__(self) -> int:
        return self._n

    def add_ns(self, rx_ns: int, tx_ns: int) -> None:
        """One answer: the trigger's arrival and the setpoint's departure, both
        CLOCK_REALTIME nanoseconds."""
        x = max(0.0, (tx_ns - rx_ns) / 1e9)
        if x < FINE_S * (FINE_BINS - 0.5):
            b = int(x / FINE_S + 0.5)
        elif x < _TOP_S:
            b = FINE_BINS + int((x - FINE_S * FINE_BINS) / COARSE_S + 0.5)
        else:
            b = FINE_BINS + COARSE_BINS
        self._counts[min(b, FINE_BINS + COARSE_BINS)] += 1
        self._n += 1
        if x > self._max_s:
            self._max_s = x

    def summary(self) -> LatencySummary | None:
        """Median, 99th percentile (nearest rank) and maximum, to the bins' resolution (the
        maximum exact); None with no samples."""
        n = self._n
        if not n:
            return None
        cum = np.cumsum(np.frombuffer(self._counts, dtype=np.uint32), dtype=np.int64)

        def value(rank: int) -> float:          # the rank-th smallest (1-based)
            b = int(np.searchsorted(cum, rank))
            if b < FINE_BINS:
                return b * FINE_S
            if b < FINE_BINS + COARSE_BINS:
                return FINE_S * FINE_BINS + (b - FINE_BINS) * COARSE_S
            return self._max_s

        median = value((n + 1) // 2) if n % 2 else 0.5 * (value(n // 2) + value(n // 2 + 1))
        return LatencySummary(n, median, value(-(-99 * n // 100)), self._max_s)
