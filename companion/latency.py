# Charter: the companion's answer latency, from the kernel's arrival stamp of the datagram
# that prompted a setpoint to the moment that setpoint was sent: measuring it (LatencyLog)
# and forecasting the next tick (TickForecast) so the loop can be awake when it comes.
# Pure bookkeeping: the adapters (companion.link, companion.bearings) take the stamps.
"""Answer-latency statistics and the next tick's forecast."""

from __future__ import annotations

from array import array
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class LatencySummary:
    """Order statistics of the answer latency, seconds."""

    n: int
    median_s: float
    p99_s: float
    max_s: float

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
        """Median, 99th percentile (nearest rank) and maximum; None with no samples."""
        if not self._s:
            return None
        s = sorted(self._s)
        n = len(s)
        median = s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
        p99 = s[min(n - 1, max(0, -(-99 * n // 100) - 1))]
        return LatencySummary(n, median, p99, s[-1])


class TickForecast:
    """When the next tick should arrive: the last arrival plus the median of the last
    ``WINDOW`` intervals (a late, early or doubled tick does not move it). Any clock in
    seconds; intervals over ``MAX_INTERVAL_S`` (a gap in the stream) start afresh."""

    WINDOW = 9
    MAX_INTERVAL_S = 0.5

    def __init__(self):
        self._last_s: float | None = None
        self._intervals: deque[float] = deque(maxlen=self.WINDOW)

    def observe(self, t_s: float) -> None:
        """A tick arrived at ``t_s``."""
        if self._last_s is not None:
            dt = t_s - self._last_s
            if dt > self.MAX_INTERVAL_S:
                self._intervals.clear()
            elif dt > 0.0:
                self._intervals.append(dt)
        self._last_s = t_s

    def next_s(self) -> float | None:
        """The expected arrival of the next tick, or None before two ticks in a row."""
        if not self._intervals:
            return None
        ordered = sorted(self._intervals)
        return self._last_s + ordered[len(ordered) // 2]

    def spin_window(self, now_s: float, ahead_s: float) -> tuple[float, float]:
        """``(in_s, for_s)``: start busy-waiting ``in_s`` from now, for ``for_s``, to be
        awake from ``ahead_s`` before the expected tick to ``ahead_s`` after it. (0, 0):
        do not spin (no forecast, ``ahead_s`` 0, or the window is past)."""
        nxt = self.next_s() if ahead_s > 0.0 else None
        if nxt is None:
            return 0.0, 0.0
        start, end = max(now_s, nxt - ahead_s), nxt + ahead_s
        if end <= start:
            return 0.0, 0.0
        return start - now_s, end - start
