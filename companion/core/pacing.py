# Charter: when the companion answers. SetpointClock picks the ATTITUDEs to answer at the
# setpoint rate, AnswerBudget caps the answers to a camera on its own socket, TickForecast
# says when the next tick should come so the loop can be awake for it. Pure: every time is
# passed in.
"""Setpoint pacing."""

from __future__ import annotations

import math
from collections import deque


class SetpointClock:
    """When a setpoint is due, in autopilot time (``mavlink.setpoint_rate_hz``).

    Setpoints answer ATTITUDE samples, phase-locked to the rate: with ATTITUDE at 100 Hz and
    50 Hz setpoints every other sample is answered. A sample a little early still counts
    (by up to half the ATTITUDE interval, at most a quarter period), so that timestamp jitter
    does not halve the rate; after a gap the phase restarts. ATTITUDE slower than the rate
    is answered every time.
    """

    def __init__(self, rate_hz: float):
        self.period_s = 1.0 / rate_hz
        self._last_t = -math.inf        # last sample seen
        self._next_t = -math.inf        # when the next answer is due
        self._sample_dt = 0.0           # ATTITUDE interval, smoothed (0: not known yet)

    def due(self, t_s: float) -> bool:
        """Is a setpoint due for the ATTITUDE stamped ``t_s`` (s)? Counts it if so."""
        if t_s <= self._last_t:
            return False
        dt = t_s - self._last_t
        if dt < 2.0 * self.period_s:
            self._sample_dt = dt if not self._sample_dt else self._sample_dt + 0.1 * (
                dt - self._sample_dt)
        self._last_t = t_s
        period = self.period_s
        if t_s < self._next_t - min(0.25 * period, 0.5 * self._sample_dt):
            return False
        self._next_t = self._next_t + period if t_s - self._next_t < period else t_s + period
        return True


class AnswerBudget:
    """A token bucket for camera-driven setpoints: ``rate_hz`` on average, ``burst`` at
    once, so an answer that came late (the computer paused) does not hold back the next
    sample, while a camera faster than the rate is thinned. Time passes by the longer of
    two clocks since the last call: extrapolated autopilot time (which shrinks when an
    ATTITUDE comes late) and the wall clock (which hardly moves in lockstep)."""

    def __init__(self, rate_hz: float, burst: float = 2.0):
        self.rate_hz = rate_hz
        self.burst = burst
        self._tokens = burst
        self._last: tuple[float, float] | None = None      # (autopilot s, wall s)

    def take(self, t_s: float, wall_s: float) -> bool:
        """May a setpoint go out now? Spends a token if so."""
        if self._last is not None:
            dt = max(t_s - self._last[0], wall_s - self._last[1], 0.0)
            self._tokens = min(self.burst, self._tokens + dt * self.rate_hz)
        self._last = (t_s, wall_s)
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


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
