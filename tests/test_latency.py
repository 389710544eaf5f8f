"""Answer-latency bookkeeping and the kernel arrival stamps it is built on."""

import socket
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.latency import LatencyLog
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
    """Each datagram waits 50 ms in the socket before it is read: its stamp follows the
    send and, in the median over five (the kernel may stamp late, or not at all, on a busy
    machine), comes about 50 ms before the read."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    waits_s = []
    try:
        rx.bind(("127.0.0.1", 0))
        assert enable_rx_stamps(rx.fileno())
        for _ in range(5):
            before = time.time_ns()
            tx.sendto(b"tick", rx.getsockname())
            time.sleep(0.05)
            rx.recv(64)
            read = time.time_ns()
            stamp = rx_stamp_ns(rx.fileno())
            # a datagram the kernel did not stamp (it may miss the first ones after
            # stamping is switched on) reads as the time of the call
            assert stamp is not None and before <= stamp <= time.time_ns()
            waits_s.append((read - stamp) / 1e9)
    finally:
        rx.close()
        tx.close()
    assert sorted(waits_s)[2] > 0.04
