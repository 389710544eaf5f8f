# Charter: the companion's answer latency, from the kernel's arrival stamp of the datagram
# that prompted a setpoint to the moment that setpoint was sent. Pure bookkeeping: the
# adapters (companion.link, companion.bearings) take the stamps.
"""Answer-latency statistics."""

from __future__ import annotations

import statistics
from array import array
from dataclasses import dataclass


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


class LatencyLog:
    """Every answer latency of a flight (8 bytes each: about 1.4 MB an hour at 50 Hz)."""

    def __init__(self):
        self._s = array("d")

    def __len__(self) -> int:
        return len(self._s)

    def add_ns(self, rx_ns: int, tx_ns: int) -> None:
        """One answer: the trigger's arrival and the setpoint's departure, both
        CLOCK_REALTIME nanoseconds."""
        self._s.append((tx_ns - rx_ns) / 1e9)

    def summary(self) -> LatencySummary | None:
        """See :meth:`LatencySummary.of`; None with no samples."""
        return LatencySummary.of(self._s)
