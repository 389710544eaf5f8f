"""Benchmarks of the pure core (issue: guidance step <= 10 us median; 10k sweep <= 50 ms).

Run: ``.venv/bin/python -m tests.benchmarks.bench_core``
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from companion.core.analysis import Layout, clearance_after_n_min
from companion.core.geometry import WallFrame, relative_bearing
from companion.core.guidance import BearingSample, SequentialPN


def bench_guidance_step(n: int = 200_000) -> dict:
    beacons = {i + 1: (7.0 + 5.0 * i, 0.0) for i in range(5)}
    frame = WallFrame.from_line(beacons[1], beacons[5], (0.0, -1.0))
    yaw = frame.wall2ned_angle(math.radians(20))
    # Pre-build samples along a straight line (the cost of the step does not depend on
    # where the vehicle is, as long as no switch happens).
    samples = []
    for k in range(1000):
        p = (0.001 * k, -1.0)
        samples.append(BearingSample(k * 0.02, yaw, {i: relative_bearing(p, yaw, b)
                                                     for i, b in beacons.items()}))
    times = []
    perf = time.perf_counter_ns
    for rep in range(n // 1000):
        core = SequentialPN(frame, list(beacons), math.radians(70))
        for s in samples:
            t0 = perf()
            core.step(s)
            times.append(perf() - t0)
        del rep
    times.sort()
    return {"median_us": statistics.median(times) / 1e3,
            "p99_us": times[int(0.99 * len(times))] / 1e3, "n": len(times)}


def bench_sweep(n: int = 10_000, repeats: int = 20) -> dict:
    lay = Layout((1, 2, 3, 4, 5), (7.0, 12.0, 17.0, 22.0, 27.0), 0.0, 1.0, math.radians(70))
    grid = np.linspace(0.0, lay.alpha1_max_rad, n)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        clearance_after_n_min(lay, grid)
        best = min(best, time.perf_counter() - t0)
    return {"best_ms": best * 1e3, "n": n}


def main() -> None:
    g = bench_guidance_step()
    print(f"guidance step: median {g['median_us']:.2f} us, p99 {g['p99_us']:.2f} us "
          f"over {g['n']} steps (target: median <= 10 us)")
    s = bench_sweep()
    print(f"closed-form sweep of {s['n']} alpha_1i values: best {s['best_ms']:.2f} ms "
          f"(target <= 50 ms)")


if __name__ == "__main__":
    main()
