"""The setpoint rate limiter: answers ATTITUDE samples at mavlink.setpoint_rate_hz."""

import random

from hypothesis import given
from hypothesis import strategies as st

from companion.runner import SetpointClock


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
