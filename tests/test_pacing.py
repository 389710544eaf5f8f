"""Setpoint pacing: the ATTITUDE rate limiter (mavlink.setpoint_rate_hz), the camera's
answer budget, and the forecast of the next tick."""

import random

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.core.pacing import AnswerBudget, SetpointClock, TickForecast


@given(st.sampled_from([30.0, 50.0, 100.0, 250.0]), st.sampled_from([10.0, 25.0, 50.0, 100.0]),
       st.floats(0.0, 0.2), st.integers(0, 1000))
def test_rate_is_the_lower_of_attitude_and_setpoint_rates(att_hz, sp_hz, jitter, seed):
    """Over 20 s of ATTITUDE with timestamp jitter (a fraction of its period), the answers
    come at min(att_hz, sp_hz); when ATTITUDE is a multiple of the setpoint rate they are
    never closer than 3/4 of a setpoint period."""
    rng = random.Random(seed)
    clock = SetpointClock(sp_hz)
    times = [k / att_hz + rng.uniform(-jitter, jitter) / att_hz for k in range(int(20 * att_hz))]
    answered = [t for t in sorted(times) if clock.due(t)]
    rate = len(answered) / 20.0
    expect = min(att_hz, sp_hz)
    assert abs(rate - expect) <= 0.03 * expect + 0.1
    if att_hz > sp_hz and att_hz % sp_hz == 0:
        gaps = [b - a for a, b in zip(answered, answered[1:], strict=False)]
        assert min(gaps) >= 0.75 / sp_hz - 1e-9


def test_repeated_or_old_samples_are_not_answered_and_a_gap_restarts_the_phase():
    clock = SetpointClock(50.0)
    assert clock.due(1.00)
    assert not clock.due(1.00) and not clock.due(0.99)
    assert not clock.due(1.01) and clock.due(1.02)
    assert clock.due(3.0)                      # after a gap: at once
    assert not clock.due(3.01) and clock.due(3.02)


@given(st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 0.05)), min_size=1,
                max_size=200))
def test_the_budget_never_exceeds_rate_times_time_plus_burst(steps):
    """Any arrivals, any two clocks (each stepping forward or not): over any run of calls,
    the answers are at most rate x (the longer clock's elapsed time) + burst."""
    b = AnswerBudget(100.0)
    t = w = 0.0
    taken = []
    for dt, dw in steps:
        t, w = t + dt, w + dw
        taken.append(b.take(t, w))
    for i in range(len(steps)):
        for j in range(i, len(steps)):
            elapsed = sum(max(a, c) for a, c in steps[i + 1:j + 1])
            assert sum(taken[i:j + 1]) <= 100.0 * elapsed + 2.0 + 1e-9


@given(st.floats(0.005, 0.1), st.floats(0.0, 0.2), st.integers(5, 40), st.floats(0.0, 1.0),
       st.lists(st.floats(-1.0, 1.0), min_size=40, max_size=40))
def test_forecast_is_the_next_periodic_tick_despite_jitter_and_one_late_tick(
        period_s, jitter, n, late_at, noise):
    """Ticks every period_s with jitter (a fraction of the period), one of them very late:
    the forecast stays within the jitter of the next periodic tick."""
    f = TickForecast()
    late = int(late_at * (n - 1))
    t = 0.0
    for k in range(n):
        t = k * period_s + jitter * period_s * noise[k] * 0.5
        if k == late and 0 < k < n - 1:
            continue                         # this one is dropped: the next interval doubles
        f.observe(t)
    nxt = f.next_s()
    assert nxt is not None
    assert abs(nxt - (t + period_s)) <= 2 * jitter * period_s + 1e-9


def test_forecast_starts_afresh_after_a_gap_and_spins_around_the_tick():
    f = TickForecast()
    assert f.next_s() is None and f.spin_window(0.0, 0.002) == (0.0, 0.0)
    for k in range(5):
        f.observe(0.02 * k)
    assert f.next_s() == pytest.approx(0.10)
    in_s, for_s = f.spin_window(0.085, 0.002)
    assert in_s == pytest.approx(0.013) and for_s == pytest.approx(0.004)
    in_s, for_s = f.spin_window(0.099, 0.002)          # already inside the window
    assert in_s == 0.0 and for_s == pytest.approx(0.003)
    assert f.spin_window(0.103, 0.002) == (0.0, 0.0)    # the window is past
    assert f.spin_window(0.085, 0.0) == (0.0, 0.0)      # spinning off
    f.observe(5.0)                                       # a gap: no interval to trust
    assert f.next_s() is None
    f.observe(5.03)
    assert f.next_s() == pytest.approx(5.06)
