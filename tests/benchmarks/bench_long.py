"""Long paths (issue 14): the cost per tick against the layout's length, `simulate` of 200
beacons, and the LANDING_TARGET traffic of the stub's camera.

Targets: the same flight with 5 and with 500 beacons ahead costs the same per tick within
20 %, the companion's and the stub's; `simulate` of 200 beacons >= 100 x real time; the
camera's LANDING_TARGETs at 50 Hz within a 921,600-baud link (about 92 KB/s), any layout.
Also `plan` of 1,000 beacons (target: well under a second). Run:
``.venv/bin/python -m tests.benchmarks.bench_long [RUNS]`` (``... bench_long plan``: the
plans alone)
"""

from __future__ import annotations

import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from pymavlink.dialects.v20 import common as M

from companion.config import parse_scenario
from companion.core.gate import BearingGate
from companion.core.guidance import BearingSample, SequentialPN
from sitl_stub.sensor import BeaconSensor
from sitl_stub.wire import FrameEncoder
from tests.benchmarks import bench_simulate
from tests.helpers import ROOT, curved_case, long_case, winding_case

#: what a 921,600-baud serial link carries: 10 bits a byte on the wire
LINK_BYTES_S = 921_600 / 10


def _ticks(n_beacons: int, ticks: int):
    """The companion's and the stub's bearing work over the first ``ticks`` of case 1's
    geometry with ``n_beacons`` (the first 5 are the same in every layout): per tick, the
    stub's camera sample and the companion's id placing, gate and guidance step, in ns."""
    sc = parse_scenario(long_case(n_beacons, id_cycle=50))
    index = sc.beacon_index()
    gate = BearingGate(dict(enumerate(index.ne_m)), sc.sensor.gate_rad, sc.vehicle.speed_m_s,
                       sc.guidance.min_clearance_m)
    core = SequentialPN(sc.frame, range(len(index)), sc.guidance.fov_rad,
                        initial_alpha_rad=sc.guidance.initial_heading_rad)
    cam = BeaconSensor([(b.id, b.north_m, b.east_m) for b in sc.beacons],
                       sc.guidance.fov_rad + math.radians(10.0), range_m=sc.sensor.range_m)
    yaw = sc.frame.wall2ned_angle(sc.guidance.initial_heading_rad)
    stub_ns, comp_ns = [], []
    perf = time.perf_counter_ns
    for k in range(ticks):
        t = 0.02 * (k + 1)
        n, e = 5.0 * t, -1.0                      # along the wall, 5 m/s
        t0 = perf()
        cam.measure(t, (n, e, -2.0), yaw)
        readings = cam.due(t)
        t1 = perf()
        bearings = {r.beacon_id: r.bearing_rad for r in readings}
        places = index.places(bearings, core.active_beacon or 0)
        view = gate.check(t, places, yaw, 0.0, (t, (n, e), (0.0, 0.0)))
        core.step(BearingSample(t, yaw, view))
        t2 = perf()
        stub_ns.append(t1 - t0)
        comp_ns.append(t2 - t1)
    return stub_ns, comp_ns


def bench_tick_cost(short: int = 5, long: int = 505, ticks: int = 100, repeats: int = 30) -> dict:
    """Median per-tick cost (us), companion and stub, with ``short`` and ``long`` beacons:
    the same 2 s of flight (the first segment), many times over, the two layouts taking
    turns (this machine's speed changes by tens of percent from one minute to the next: a
    layout measured after the other would be measured on another machine)."""
    got: dict = {n: ([], []) for n in (short, long)}
    for _ in range(repeats):
        for n in (short, long):
            s, c = _ticks(n, ticks)
            got[n][0].extend(s)
            got[n][1].extend(c)
    return {n: {"stub_us": statistics.median(stub) / 1e3,
                "companion_us": statistics.median(comp) / 1e3}
            for n, (stub, comp) in got.items()}


def landing_target_bytes_s(max_targets: int = 16, rate_hz: float = 50.0) -> float:
    """Bytes a second of the stub camera's LANDING_TARGETs at its cap (any layout)."""
    enc = FrameEncoder(M.MAVLink(None, srcSystem=1, srcComponent=100))
    frame = enc.landing_target_beacon(123_456_789, 200, 0.5, 0.1)
    return len(frame) * max_targets * rate_hz


def simulate_long(n: int = 200, runs: int = 5) -> None:
    """`simulate` of ``n`` beacons (bench_simulate's figure, on a generated layout)."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"long_{n}.yaml"
        path.write_text(yaml.safe_dump(long_case(n), sort_keys=False))
        bench_simulate.main(str(path), runs)


def plan_long(n: int = 1000) -> float:
    """Seconds for `plan` of ``n`` beacons, the whole command (Python's start-up in it)."""
    return plan_command(long_case(n, id_cycle=200))


def plan_command(doc, repeats: int = 1) -> float:
    """Seconds for `plan` of a scenario, the whole command (Python's start-up in it), the
    best of ``repeats``."""
    best = math.inf
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "plan.yaml"
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "companion", "plan", str(path)], cwd=ROOT,
                           check=True, capture_output=True)
            best = min(best, time.perf_counter() - t0)
    return best


def plans() -> None:
    """`plan` of 1,000 beacons: straight, a gentle curve, and winding paths (the wall bends
    away and back, toward and back, every 5 beacons: 199 corners, half of them away, where
    "auto" searches a split from about 6 deg of bend on)."""
    print(f"plan of 1,000 beacons, the whole command: {plan_long():.2f} s (target well under 1 s)")
    print(f"plan of a 1,000-beacon curve (1.5 deg every 5 beacons), in-process: "
          f"{plan_curve():.2f} s")
    for bend in (1.5, 5.0, 8.0, 15.0):
        print(f"plan of a 1,000-beacon winding path ({bend:g} deg bends every 5 beacons), the "
              f"whole command: {plan_command(winding_case(1000, bend), 3):.2f} s (best of 3)")


def plan_curve(n: int = 1000, bend_deg: float = 1.5) -> float:
    """Seconds for the closed form of a curve of ``n`` beacons turning ``bend_deg`` every
    fifth (``plan_scenario`` in this process, each corner's share solved), best of three."""
    from companion import config
    from companion.core.plan import plan_scenario
    sc = parse_scenario(curved_case(n, bend_deg))
    best = math.inf
    for _ in range(3):
        config._corner_schedule.cache_clear()       # solved each time, not served
        t0 = time.perf_counter()
        plan_scenario(sc)
        best = min(best, time.perf_counter() - t0)
    return best


def nearest_piece_us(pieces_every: int, bend_deg: float, n: int = 200) -> tuple[float, float]:
    """Microseconds (median) of the safety floor's nearest piece (the companion's
    ``BrokenLine.nearest``) and the stub truth's (``StubScenario.wall``), for a point 3 m
    beside the middle of a curve of ``n`` beacons turning ``bend_deg`` every
    ``pieces_every`` beacons (``pieces_every`` 0: a straight line)."""
    import timeit

    from companion.core.geometry import BrokenLine
    from sitl_stub.config import load as load_stub
    doc = curved_case(n, bend_deg, every=pieces_every) if pieces_every else long_case(n)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "curve.yaml"
        path.write_text(yaml.safe_dump(doc, sort_keys=False))
        line, stub = BrokenLine.of(parse_scenario(doc).frames), load_stub(str(path))
    mid = line.frames[len(line.frames) // 2]
    n_m, e_m = mid.wall2ned(1.0, 3.0)
    out = []
    for fn in (lambda: line.nearest(n_m, e_m), lambda: stub.wall(n_m, e_m, 0.1)):
        out.append(statistics.median(timeit.repeat(fn, number=200, repeat=15)) / 200 * 1e6)
    return out[0], out[1]


def main(runs: int = 5) -> None:
    for every, bend, what in ((0, 0.0, "a straight line"), (5, 1.0, "40 pieces"),
                              (2, 0.2, "100 pieces")):
        comp, stub = nearest_piece_us(every, bend)
        print(f"nearest piece, 200 beacons, {what}: companion {comp:.1f} us, stub {stub:.1f} us"
              " (target: flat in the layout)")
    cost = bench_tick_cost()
    for who in ("companion", "stub"):
        a, b = cost[5][f"{who}_us"], cost[505][f"{who}_us"]
        print(f"{who} per tick: {a:.1f} us with 5 beacons, {b:.1f} us with 505 "
              f"({(b / a - 1) * 100:+.0f} %, target within 20 %)")
    bps = landing_target_bytes_s()
    print(f"stub camera at its cap (16 targets, 50 Hz): {bps / 1e3:.1f} KB/s of LANDING_TARGET,"
          f" {100 * bps / LINK_BYTES_S:.0f} % of a 921,600-baud link")
    plans()
    simulate_long(200, runs)


if __name__ == "__main__":
    if sys.argv[1:2] == ["plan"]:
        plans()
    else:
        main(*(int(a) for a in sys.argv[1:2]))
