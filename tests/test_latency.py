"""Answer-latency bookkeeping and the kernel arrival stamps it is built on."""

import socket
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.adapters.link import enable_rx_stamps, recv_stamped
from companion.core.latency import LatencyLog


def _resolution_s(x: float) -> float:
    """Half a bin of the histogram at ``x`` (1 us bins to 0.1 s, then 100 us to 10 s)."""
    return 0.5e-6 + 1e-12 if x < 0.1 else 0.5e-4 + 1e-12


@given(st.lists(st.one_of(st.integers(0, 10**6), st.integers(0, 2 * 10**10)), min_size=1,
                max_size=300))
def test_summary_is_the_median_nearest_rank_p99_and_max(latencies_ns):
    """To the histogram's resolution (the run summary prints microseconds); the maximum is
    exact, also past the last bin (10 s)."""
    log = LatencyLog()
    for ns in latencies_ns:
        log.add_ns(1_000, 1_000 + ns)
    s = log.summary()
    x = np.sort(np.array(latencies_ns) / 1e9)
    n = len(x)
    assert s.n == n == len(log)
    lo, hi = x[(n - 1) // 2], x[n // 2]            # the median's two middle values
    assert s.median_s == pytest.approx(0.5 * (lo + hi), abs=_resolution_s(hi))
    p99 = np.percentile(x, 99, method="inverted_cdf")
    if p99 < 10.0:
        assert s.p99_s == pytest.approx(p99, abs=_resolution_s(p99))
    assert s.max_s == pytest.approx(x.max(), abs=1e-12)


def test_its_size_does_not_grow_with_the_flight():
    log = LatencyLog()
    size = log._counts.buffer_info()[1]
    for k in range(200_000):                       # over an hour at 50 Hz
        log.add_ns(0, 300_000 + k % 1000)
    assert log._counts.buffer_info()[1] == size and log.summary().n == 200_000


def test_no_answers_no_summary():
    assert LatencyLog().summary() is None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_TIMESTAMPNS is Linux's")
def test_the_arrival_stamp_is_when_the_datagram_came_not_when_it_was_read():
    """Each datagram waits 50 ms in the socket before it is read: its stamp follows the
    send and, in the median over five (the kernel may stamp late, or not at all, on a busy
    machine), comes about 50 ms before the read."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    waits_s = []
    try:
        rx.bind(("127.0.0.1", 0))
        assert enable_rx_stamps(rx)
        for k in range(5):
            before = time.time_ns()
            tx.sendto(b"tick%d" % k, rx.getsockname())
            time.sleep(0.05)
            data, addr, stamp = recv_stamped(rx, 64)
            read = time.time_ns()
            assert data == b"tick%d" % k and addr[1] == tx.getsockname()[1]
            assert stamp is not None and before <= stamp <= read
            waits_s.append((read - stamp) / 1e9)
    finally:
        rx.close()
        tx.close()
    assert sorted(waits_s)[2] > 0.04
