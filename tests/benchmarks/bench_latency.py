"""Latency: a tick carrying LANDING_TARGETs reaches the companion -> its setpoint leaves.

Target: median <= 0.5 ms, 99th percentile <= 2 ms. The companion is the real
``beacon-companion run`` process (no spinning, as in flight); a relay in this process
forwards every datagram between it and the stub. For every tick with bearings the figure
is the time from just before the relay's ``sendto`` of the tick to the kernel's arrival
stamp (SO_TIMESTAMPNS) of the answering setpoint back at the relay: the companion's own
latency plus two loopback hops, so an upper bound. Four conditions:

- real time: the stub flies case 1 at 50 Hz ticks, as a PX4 would; the companion sleeps
  between ticks, so each tick pays the machine's wake-up cost;
- lockstep: ticks follow each other at once; the code path's cost on a warm CPU;
- separate camera: the bearings come as LANDING_TARGETs on ``sensor.url`` 5 ms ahead of
  their tick (as a camera process beside the companion would send them), and the figure
  is bearing datagram sent -> the next setpoint arrived, for every sample;
- baseline: a trivial echo process at 50 Hz on the same machine, to show what waking a
  sleeping process costs here regardless of the companion.

Run: ``.venv/bin/python -m tests.benchmarks.bench_latency``
"""

from __future__ import annotations

import select
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.helpers import case1, free_udp_port, write_yaml
from tests.relay import Relay, fly_through


def measure(*stub_args: str, camera: bool = False) -> tuple[list[float], bool]:
    """Latencies (s) of one case-1 flight through the relay."""
    port = free_udp_port()
    side = {"bearings_to": port, "bearings_as": "mavlink", "hold_tick_s": 0.005} if camera else {}
    with tempfile.TemporaryDirectory() as d, Relay(**side) as relay:
        doc = (case1(sensor={"source": "mavlink", "url": f"udpin:127.0.0.1:{port}"}) if camera
               else case1())
        path = write_yaml(Path(d), doc)
        stub_path = write_yaml(Path(d), case1(), "stub.yaml")    # camera on the link
        rc, err = fly_through(relay, path, stub_path, *stub_args, timeout_s=120.0)
        if rc != 0:
            raise RuntimeError(f"flight failed: {err.strip().splitlines()[-1:]}")
        if camera:
            return relay.rec.bearing_answers_s()[0], relay.kernel_timestamps
        return relay.rec.latencies_s(), relay.kernel_timestamps


_ECHO = """
import select, socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    select.select([s], [], [], 5.0)
    data, addr = s.recvfrom(2048)
    if data == b"stop":
        break
    s.sendto(data, addr)
"""


def echo_baseline(n: int = 500, period_s: float = 0.02) -> list[float]:
    """Round trips (s) to a trivial echo process that sleeps between datagrams."""
    proc = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    port = int(proc.stdout.readline())
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out = []
    try:
        for _ in range(n):
            time.sleep(period_s)
            t0 = time.perf_counter()
            s.sendto(b"x" * 300, ("127.0.0.1", port))
            if select.select([s], [], [], 1.0)[0]:
                s.recvfrom(2048)
                out.append(time.perf_counter() - t0)
        s.sendto(b"stop", ("127.0.0.1", port))
        proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
        s.close()
    return out


def _summary(lat_s: list[float]) -> str:
    ms = sorted(x * 1e3 for x in lat_s)
    p99 = ms[min(len(ms) - 1, int(0.99 * len(ms)))]
    return (f"median {statistics.median(ms):.3f} ms, p99 {p99:.3f} ms, max {ms[-1]:.3f} ms "
            f"({len(ms)} samples)")


def main() -> None:
    rt, kernel = measure()
    stamps = "kernel" if kernel else "user-space"
    print(f"real time, 50 Hz ({stamps} arrival stamps): {_summary(rt)}")
    ls, _ = measure("--lockstep")
    print(f"lockstep, warm CPU ({stamps} arrival stamps): {_summary(ls)}")
    cam, _ = measure(camera=True)
    print(f"separate camera, real time ({stamps} arrival stamps): {_summary(cam)}")
    print(f"baseline, echo process at 50 Hz (round trip): {_summary(echo_baseline())}")
    print("target: median <= 0.5 ms, p99 <= 2 ms")


if __name__ == "__main__":
    main()
