# Charter: issue 11's speed targets, measured: the batch simulator against the scalar loop
# on the same flights, a million flights on two workers with flat memory, a 100 x 100
# closed-form sweep. Prints what it measured; asserts nothing.
"""Monte Carlo benchmarks.

    python -m tests.benchmarks.bench_montecarlo batch [FLIGHTS] [SCALAR_FLIGHTS]
    python -m tests.benchmarks.bench_montecarlo million [FLIGHTS] [WORKERS]
    python -m tests.benchmarks.bench_montecarlo sweep

``batch``: Case 1 with bearing noise (0.5 deg), dropout (5 %) and a velocity lag (0.05-0.3
s), 50 Hz: FLIGHTS (10,000) through ``fly_batch`` on this process (numpy on one core), and
the first SCALAR_FLIGHTS (200) of the same flights, same draws, through the scalar loop
(the companion's SequentialPN in Python); the ratio is per flight.
"""

from __future__ import annotations

import resource
import sys
import time

import numpy as np

from companion.config import flight_model, parse_scenario
from companion.core.batch import fly_batch
from companion.core.flight_model import SampleDraws, draw_flights
from companion.core.reference import fly_references
from companion.core.sweep import Axis, closed_form_grid
from companion.flight.montecarlo import Study, block_rng, run_study

CASE1 = {
    "beacons": [{"id": i + 1, "north_m": 7.0 + 5.0 * i, "east_m": 0.0} for i in range(5)],
    "vehicle": {"start": {"north_m": 0.0, "east_m": -1.0, "altitude_m": 2.0}, "speed_m_s": 2.0},
    "guidance": {"fov_deg": 70, "initial_heading_deg": 20},
    "dispersion": {"bearing_noise_deg": 0.5, "dropout": 0.05, "velocity_tau_s": [0.05, 0.3]},
}


def _flights(sc, n: int, seed: int = 0):
    model = flight_model(sc)
    rng = block_rng(seed, 0)
    params = draw_flights(model, sc.dispersion, rng, n)
    return model, params, SampleDraws([rng], [n], model.window, True, True)


def bench_batch(n: int = 10_000, n_scalar: int = 200) -> dict:
    sc = parse_scenario(CASE1)
    model, params, draws = _flights(sc, n)
    t0 = time.process_time()
    res = fly_batch(model, sc.dispersion, params, draws)
    batch_s = time.process_time() - t0
    model, params, draws = _flights(sc, n)          # the same flights again, the first few
    t0 = time.process_time()
    refs = fly_references(model, sc.dispersion, params.take(slice(0, n_scalar)), draws)
    scalar_s = time.process_time() - t0
    same = all(abs(r.final_clearance_m - res.final_clearance_m[i]) < 1e-9
               for i, r in enumerate(refs))
    return {"flights": n, "batch_cpu_s": batch_s, "scalar_flights": n_scalar,
            "scalar_cpu_s": scalar_s, "batch_us_per_flight": 1e6 * batch_s / n,
            "scalar_us_per_flight": 1e6 * scalar_s / n_scalar,
            "ratio": (scalar_s / n_scalar) / (batch_s / n), "same_flights": same}


def bench_million(n: int = 1_000_000, workers: int = 2) -> dict:
    sc = parse_scenario(CASE1)
    study = Study(flight_model(sc), sc.dispersion, n, 0)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.monotonic()
    summary, _ = run_study(study, workers=workers)
    wall = time.monotonic() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"flights": n, "workers": workers, "wall_s": wall,
            "parent_max_rss_mb": rss1 / 1024, "parent_rss_growth_mb": (rss1 - rss0) / 1024,
            "largest_worker_max_rss_mb": kids / 1024,
            "completed_fraction": summary.completed / summary.runs}


def bench_sweep(repeats: int = 5) -> dict:
    sc = parse_scenario(CASE1)
    axes = (Axis("guidance.fov_deg", tuple(np.linspace(40.0, 85.0, 100))),
            Axis("guidance.initial_heading_deg", tuple(np.linspace(0.0, 40.0, 100))))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        grid = closed_form_grid(sc.layout, sc.guidance.initial_heading_rad, axes, 0.01)
        best = min(best, time.perf_counter() - t0)
    return {"points": grid.final_clearance_m.size, "best_s": best,
            "feasible": int(grid.feasible.sum())}


def main(argv: list[str]) -> None:
    what = argv[0] if argv else "batch"
    if what == "batch":
        r = bench_batch(*(int(a) for a in argv[1:3]))
        print(f"batch: {r['flights']} flights in {r['batch_cpu_s']:.2f} s CPU "
              f"({r['batch_us_per_flight']:.0f} us a flight); scalar loop: "
              f"{r['scalar_flights']} of the same flights in {r['scalar_cpu_s']:.2f} s "
              f"({r['scalar_us_per_flight']:.0f} us a flight); ratio {r['ratio']:.0f} x; "
              f"same flights: {r['same_flights']}")
    elif what == "million":
        r = bench_million(*(int(a) for a in argv[1:3]))
        print(f"million: {r['flights']} flights on {r['workers']} workers in "
              f"{r['wall_s']:.1f} s; parent max RSS {r['parent_max_rss_mb']:.0f} MB (grew "
              f"{r['parent_rss_growth_mb']:.0f} MB), largest worker {r['largest_worker_max_rss_mb']:.0f} MB; "
              f"completed {100 * r['completed_fraction']:.2f} %")
    elif what == "sweep":
        r = bench_sweep()
        print(f"sweep: {r['points']} closed-form points in {r['best_s'] * 1e3:.1f} ms (best of "
              f"5; {r['feasible']} feasible)")
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
