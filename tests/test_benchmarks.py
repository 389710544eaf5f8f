# Charter: the benchmark scripts still run and still measure what they say (small sizes).
# The figures themselves are not asserted here: speed targets live in the benchmarks.
"""Smoke tests of tests/benchmarks (the README's figures come from them)."""

from __future__ import annotations

import re
import subprocess

from tests.benchmarks import alternate, bench_core, bench_latency, bench_stub
from tests.helpers import ROOT


def test_core_benchmarks_measure_something():
    g = bench_core.bench_guidance_step(n=2000)
    assert g["n"] == 2000 and 0.0 < g["median_us"] <= g["p99_us"]
    s = bench_core.bench_sweep(n=100, repeats=2)
    assert s["n"] == 100 and s["best_ms"] > 0.0


def test_stub_benchmark_reports_a_rate(capsys):
    bench_stub.main(sim_s=2.0)
    out = capsys.readouterr().out
    assert float(re.search(r"= (\d+) ticks/s", out).group(1)) > 0


def test_latency_benchmark_pairs_every_bearing_tick_with_its_setpoint():
    m = bench_latency.measure("--lockstep")
    # case 1 flies about 14 s at 50 Hz with beacons in view on every tick
    assert len(m.relay_s) > 500
    assert all(0.0 < x < 1.0 for x in m.relay_s)
    assert m.own is not None and m.own["n"] >= len(m.relay_s)


def test_direct_latency_benchmark_reads_the_companions_own_figure_and_cpu_time():
    m = bench_latency.measure_direct(0.002, beacons=2)     # real time: a short flight
    assert m.own is not None and m.own["n"] > 100
    assert 0.0 < m.own["median_ms"] <= m.own["p99_ms"] <= m.own["max_ms"]
    assert 0.0 < m.cpu_s < m.wall_s


def test_platform_pause_meter_reports():
    line = bench_latency.platform_pauses(0.2)
    assert "gaps/s over 0.5 ms" in line and "% of the time lost" in line


def test_security_benchmark_measures_the_checks_the_gate_and_signing():
    from tests.benchmarks import bench_security

    c = bench_security.bench_checks(n=500)
    assert c["checked_us"] > 0.0 and c["bare_us"] > 0.0 and 0.0 < c["gate_us"] <= c["gate_all_us"]
    s = bench_security.bench_signing(n=500)
    assert s["signed_setpoint_us"] > 0.0 and s["bad_signature"] == 0   # every frame checked good
    g = bench_security.bench_garbage(repeats=1)
    assert set(g) == {"0xFE", "0xFD"} and all(v > 0.0 for v in g.values())


def test_corner_sweep_flies_a_gentle_bend_and_reports_a_sharp_one(tmp_path):
    from tests.benchmarks import sweep_corners

    gentle = sweep_corners.fly(15.0, 70.0, tmp_path)
    assert gentle["flies"] and gentle["converged"] and gentle["plan"] == "closed form"
    sharp = sweep_corners.fly(90.0, 70.0, tmp_path)
    assert not sharp["flies"] and sharp["plan"] == "not in closed form"


def test_montecarlo_benchmarks_measure_the_same_flights():
    from tests.benchmarks import bench_montecarlo

    r = bench_montecarlo.bench_batch(n=64, n_scalar=4)
    assert r["same_flights"] and r["ratio"] > 1.0
    s = bench_montecarlo.bench_sweep(repeats=1)
    assert s["points"] == 10_000 and s["best_s"] > 0.0
    m = bench_montecarlo.bench_million(n=600, workers=2)
    assert m["flights"] == 600 and 0.5 < m["completed_fraction"] <= 1.0


def test_records_benchmarks_measure_the_log_and_both_lenses():
    from tests.benchmarks import bench_records

    t = bench_records.bench_tlog(ticks=200, repeats=1)
    assert t["median_us"] > 0.0
    c = bench_records.bench_camera(frames=3)
    assert c["pinhole_markers"] >= 4 and c["fisheye_markers"] == 5   # one pinhole marker hides
    assert c["pinhole_fps"] > 0.0 and c["fisheye_fps"] > 0.0


def test_long_path_benchmarks_time_the_nearest_piece_and_plot_the_curves(capsys):
    from tests.benchmarks import bench_long, sweep_curves
    straight = bench_long.nearest_piece_us(0, 0.0, n=20)
    curve = bench_long.nearest_piece_us(2, 0.2, n=40)
    assert all(0.0 < us < 5e3 for us in (*straight, *curve))
    assert 0.0 < bench_long.plan_curve(30, 4.0) < 30.0
    sweep_curves.main(30)
    out = capsys.readouterr().out
    assert "corner_turn_fraction 0.75" in out and "corner_turn_fraction auto" in out
    assert out.count("per degree of turn") == 18


def test_alternate_runs_a_benchmark_in_both_checkouts_by_turns(capsys):
    assert alternate.main(["HEAD", "--runs", "2", "--figure", r"in ([0-9.]+) ms", "--",
                           "bench_montecarlo", "sweep"]) == 0
    out = capsys.readouterr().out
    sides = re.findall(r"^\d (ref|tree): sweep:", out, re.M)
    assert sides == ["ref", "tree", "ref", "tree"]
    assert re.search(r"ref \(HEAD\): lowest [0-9.]+, median [0-9.]+, highest [0-9.]+ over 2 runs",
                     out) and re.search(r"tree \(this tree\): lowest .* over 2 runs", out)
    trees = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout
    assert "/ref " not in trees                      # its checkout is gone
