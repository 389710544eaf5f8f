"""Soak (issues: links that trust no one; long paths): an hour of flight in lockstep, 241
beacons 15 m apart at 1 m/s and 10 Hz, `run` against the stub: both processes' resident
memory, sampled from when guidance begins to the end, grows by under 5 MB."""

from __future__ import annotations

import threading
import time

from tests.helpers import companion_and_stub, stop, wait_for_line

#: an hour of flight: 3,600 m of beacon line at 1 m/s, at 10 Hz (the least setpoint rate)
LONG = {
    "beacons": [{"id": i + 1, "north_m": 7.0 + 15.0 * i, "east_m": 0.0} for i in range(241)],
    "vehicle": {"start": {"north_m": 0.0, "east_m": -1.0, "altitude_m": 2.0}, "speed_m_s": 1.0},
    "guidance": {"fov_deg": 70, "initial_heading_deg": 20},
    "mavlink": {"setpoint_rate_hz": 10},
    "sim": {"telemetry_rate_hz": 10, "sensor_rate_hz": 10},
}
MAX_GROWTH_KB = 5 * 1024


def _rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def test_an_hour_of_flight_in_flat_memory(tmp_path):
    comp, stub = companion_and_stub(tmp_path, LONG, "--lockstep")
    samples: dict[int, list[int]] = {comp.pid: [], stub.pid: []}
    halt = threading.Event()

    def sample():
        while not halt.is_set():
            for pid, got in samples.items():
                kb = _rss_kb(pid)
                if kb is not None:
                    got.append(kb)
            time.sleep(0.25)

    try:
        wait_for_line(comp, "] guide:", 60.0)
        thread = threading.Thread(target=sample, daemon=True)
        thread.start()
        out, err = comp.communicate(timeout=600)
        halt.set()
        thread.join(timeout=5)
    finally:
        halt.set()
        stop(comp, stub)
    assert comp.returncode == 0, err[-2000:]
    assert "outcome completed: 241 segment ends" in out, out
    for pid, got in samples.items():
        assert len(got) > 20, got
        # the start: a few seconds into guidance (imports and first allocations done)
        start, end = min(got[:8]), got[-1]
        print(f"SOAK {'companion' if pid == comp.pid else 'stub'}: {start} kB -> {end} kB")
        assert end - start < MAX_GROWTH_KB, (pid == comp.pid and "companion" or "stub",
                                             start, end, got[::20])
