"""Latency: a tick carrying LANDING_TARGETs reaches the companion -> its setpoint leaves.

Target: median <= 0.5 ms, 99th percentile <= 2 ms. The companion is the real
``beacon-companion run`` process. Two figures per condition:

- *own*: the companion's run summary, from the kernel's arrival stamp (SO_TIMESTAMPNS) of the
  datagram that prompted each setpoint to just after that setpoint's ``sendto``; this is
  the target's definition, and what a flight on real hardware prints too;
- *relay* (where a relay in this process forwards every datagram): from just before the
  relay's ``sendto`` of the tick to the kernel's arrival stamp (SO_TIMESTAMPNS) of the
  answering setpoint back at the relay, an outside bound that includes two loopback hops.

Conditions:

- direct, real time: the stub flies case 1 at 50 Hz straight to the companion (two
  processes, as beside a real autopilot), with the default ``mavlink.spin_ahead_s``
  (2 ms: awake from 2 ms before each expected tick) and with 0 (asleep until it comes);
  ``RUNS`` flights each, alternating;
- relay, real time: the same through the relay (three busy threads on this machine);
- lockstep: ticks follow each other at once; the code path's cost on a warm CPU;
- separate camera: the bearings come as LANDING_TARGETs on ``sensor.url`` 5 ms ahead of
  their tick (as a camera process beside the companion would send them); the relay figure
  is bearing datagram sent -> the next setpoint arrived, for every sample;
- baseline: a trivial echo process at 50 Hz, what waking a sleeping process costs here;
- platform pauses: a loop that only reads the clock, for 10 s; every gap over 0.5 ms in
  its readings is time the machine (here: the hypervisor) took away from a running
  process; /proc/stat's steal counter, printed beside it, hardly shows these here.

Run: ``.venv/bin/python -m tests.benchmarks.bench_latency [RUNS [SPIN_AHEAD_S ...]]``
(default 3 runs of 0.002 and 0; with values given, only those direct runs).
"""

from __future__ import annotations

import os
import resource
import select
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from companion.core.latency import LatencySummary
from tests.helpers import ROOT, case1, free_udp_port, write_yaml
from tests.mavclient import StubProcess
from tests.relay import Relay, answer_latency, fly_through


@dataclass
class Measured:
    own: dict | None                 # the companion's own summary (ms), see tests.relay
    relay_s: list[float]             # the relay's bound per tick (s); empty when direct
    cpu_s: float | None = None       # the companion's CPU time (user + system), direct only
    wall_s: float | None = None      # its wall time, start-up included


def measure(*stub_args: str, camera: bool = False) -> Measured:
    """One case-1 flight through the relay."""
    port = free_udp_port()
    side = {"bearings_to": port, "bearings_as": "mavlink", "hold_tick_s": 0.005} if camera else {}
    with tempfile.TemporaryDirectory() as d, Relay(**side) as relay:
        doc = (case1(sensor={"source": "mavlink", "url": f"udpin:127.0.0.1:{port}"}) if camera
               else case1())
        path = write_yaml(Path(d), doc)
        stub_path = write_yaml(Path(d), case1(), "stub.yaml")    # camera on the link
        flown = fly_through(relay, path, stub_path, *stub_args, timeout_s=120.0)
        _check(flown)
        lat = relay.rec.bearing_answers_s()[0] if camera else relay.rec.latencies_s()
    return Measured(answer_latency(flown.stdout), lat)


def measure_direct(spin_ahead_s: float, beacons: int = 5) -> Measured:
    """One real-time case-1 flight (its first ``beacons``), the stub sending straight to
    the companion."""
    port = free_udp_port()
    with tempfile.TemporaryDirectory() as d:
        doc = case1(mavlink={"spin_ahead_s": spin_ahead_s})
        doc["beacons"] = doc["beacons"][:beacons]
        path = write_yaml(Path(d), doc)
        args = [sys.executable, "-m", "companion", "run", str(path), "--connect",
                f"udpin:127.0.0.1:{port}"]
        usage0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall0 = time.monotonic()
        comp = subprocess.Popen(args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                                text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        stub = StubProcess(path, port)
        try:
            out, err = comp.communicate(timeout=120.0)
            usage = resource.getrusage(resource.RUSAGE_CHILDREN)     # the stub still runs
            wall_s = time.monotonic() - wall0
        finally:
            if comp.poll() is None:
                comp.kill()
                comp.communicate()
            stub.stop()
        _check(subprocess.CompletedProcess(args, comp.returncode, out, err))
    cpu_s = (usage.ru_utime - usage0.ru_utime) + (usage.ru_stime - usage0.ru_stime)
    return Measured(answer_latency(out), [], cpu_s, wall_s)


def _check(flown: subprocess.CompletedProcess) -> None:
    if flown.returncode != 0:
        raise RuntimeError(f"flight failed: {flown.stderr.strip().splitlines()[-1:]}")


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
    s = LatencySummary.of(lat_s)
    return (f"median {s.median_s * 1e3:.3f} ms, p99 {s.p99_s * 1e3:.3f} ms, max "
            f"{s.max_s * 1e3:.3f} ms ({s.n} samples)")


def steal_ms() -> float | None:
    """CPU time the hypervisor says it took, all CPUs, so far (ms); None where unknown."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    return int(fields[8]) * 1e3 / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else None


def platform_pauses(seconds: float = 10.0) -> str:
    """Gaps over 0.5 ms seen by a loop that does nothing but read the clock, and what
    /proc/stat's steal counter said meanwhile."""
    steal0 = steal_ms()
    gaps, end = [], time.perf_counter() + seconds
    last = time.perf_counter()
    while last < end:
        now = time.perf_counter()
        if now - last > 0.0005:
            gaps.append(now - last)
        last = now
    over_2ms = sum(g > 0.002 for g in gaps)
    steal1 = steal_ms()
    steal = "unknown" if steal0 is None or steal1 is None else f"{steal1 - steal0:.0f} ms"
    return (f"{len(gaps) / seconds:.1f} gaps/s over 0.5 ms, {over_2ms / seconds:.1f}/s over "
            f"2 ms, {100 * sum(gaps) / seconds:.1f} % of the time lost ("
            f"{sum(gaps) * 1e3:.0f} ms), longest {max(gaps, default=0.0) * 1e3:.1f} ms; "
            f"/proc/stat steal meanwhile: {steal}")


def _report(name: str, m: Measured) -> None:
    own = m.own
    print(f"{name}:")
    if own is not None:
        print(f"  own:   median {own['median_ms']:.3f} ms, p99 {own['p99_ms']:.3f} ms, "
              f"max {own['max_ms']:.3f} ms ({own['n']} setpoints)")
    if m.relay_s:
        print(f"  relay: {_summary(m.relay_s)}")
    if m.cpu_s is not None:
        print(f"  companion CPU time {m.cpu_s:.2f} s in {m.wall_s:.1f} s wall")


def main(runs: int = 3, spins_s: tuple[float, ...] | None = None) -> None:
    """Every condition; or, with ``spins_s``, only direct runs with those spin-aheads."""
    for k in range(runs):
        for spin_s in spins_s or (0.002, 0.0):
            _report(f"direct, real time, 50 Hz, spin_ahead_s {spin_s:g} (run {k + 1})",
                    measure_direct(spin_s))
    if spins_s:
        return
    _report("relay, real time, 50 Hz", measure())
    _report("lockstep, warm CPU", measure("--lockstep"))
    _report("separate camera, real time", measure(camera=True))
    print(f"baseline, echo process at 50 Hz (round trip): {_summary(echo_baseline())}")
    print(f"platform pauses (10 s): {platform_pauses()}")
    print("target: median <= 0.5 ms, p99 <= 2 ms")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3,
         tuple(float(a) for a in sys.argv[2:]) or None)
