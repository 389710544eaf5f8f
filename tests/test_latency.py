"""Answer-latency bookkeeping and the kernel arrival stamps it is built on."""

import socket
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.latency import LatencyLog, TickForecast
from companion.link import enable_rx_stamps, rx_stamp_ns


@given(st.lists(st.integers(0, 10**9), min_size=1, max_size=300))
def test_summary_is_the_median_nearest_rank_p99_and_max(latencies_ns):
    log = LatencyLog()
    for ns in latencies_ns:
        log.add_ns(1_000, 1_000 + ns)
    s = log.summary()
    x = np.array(latencies_ns) / 1e9
    assert s.n == len(latencies_ns) == len(log)
    assert s.median_s == pytest.approx(np.median(x), abs=1e-12)
    assert s.p99_s == pytest.approx(np.percentile(x, 99, method="inverted_cdf"), abs=1e-12)
    assert s.max_s == pytest.approx(x.max(), abs=1e-12)


def test_no_answers_no_summary():
    assert LatencyLog().summary() is None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SIOCGSTAMPNS is Linux's")
def test_the_arrival_stamp_is_when_the_datagram_came_not_when_it_was_read():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        assert enable_rx_stamps(rx.fileno())
        before = time.time_ns()
        tx.sendto(b"tick", rx.getsockname())
        after = time.time_ns()
        time.sleep(0.05)
        rx.recv(64)
        stamp = rx_stamp_ns(rx.fileno())
        assert stamp is not None and before <= stamp <= after
    finally:
        rx.close()
        tx.close()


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
