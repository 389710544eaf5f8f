"""`montecarlo` (issue 11, parts 2 and 4): statistics that are right, that come from the
same flights whatever runs them, and that meet the closed form and `simulate` when nothing
is dispersed."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import flight_model, load_scenario, parse_scenario
from companion.core.batch import fly_batch
from companion.core.flight_model import SampleDraws, draw_flights
from companion.core.plan import plan_scenario
from companion.core.reference import as_arrays, fly_references
from companion.core.summary import Stat
from companion.flight.montecarlo import BLOCK, Study, block_rng, run_study
from tests.helpers import ROOT, case1, run_cli, simulate, write_yaml

NOISY = {"bearing_noise_deg": 0.5, "dropout": 0.05, "velocity_tau_s": [0.05, 0.3],
         "start_position_m": 0.05, "wind_m_s": 0.2, "beacon_failure_probability": 0.02}


def study(doc, runs: int, seed: int = 0) -> Study:
    sc = parse_scenario(doc)
    return Study(flight_model(sc), sc.dispersion, runs, seed)


@pytest.mark.parametrize("case", ["paper_case1", "paper_case3", "paper_case4_fov50",
                                  "paper_case2_d4"])
def test_with_nothing_dispersed_every_flight_is_the_plan_and_simulate(case):
    """Every flight the same, and the closed form's final clearance to 1e-3 m (measured:
    0.00-0.17 mm at 50 Hz): each switch found up to a tick late starts its segment where
    the look angle got to sigma_max (interpolated), and the held course is the law's half a
    tick ahead (guidance.held_course_rad). Without those two the four cases ended -9 to +1
    mm from the plan, by the phase of the ticks against the switches."""
    to_plan_m = 1e-3
    path = ROOT / "config" / f"{case}.yaml"
    sc = load_scenario(path)
    summary, _ = run_study(Study(flight_model(sc), sc.dispersion, 5, 1), workers=1)
    out = summary.to_json(1)
    assert out["completed_fraction"] == 1.0
    clearance = out["final_clearance_m"]
    assert clearance["std"] < 1e-12 and clearance["p01"] == clearance["p99"]
    plan = plan_scenario(sc, frozenset(sc.sim.get("failed_beacons", ())))
    assert abs(clearance["mean"] - plan.final_clearance_m) < to_plan_m
    # the switches of one flight against the stub's, within a tick
    model = flight_model(sc)
    rng = np.random.default_rng(0)
    params = draw_flights(model, sc.dispersion, rng, 1)
    res = fly_batch(model, sc.dispersion, params, SampleDraws([rng], [1], model.window,
                                                              False, False), record=True)
    _r, sim = simulate(path)
    assert sim["outcome"] == "completed"
    ids = [b.id for b in sc.beacons]
    mine = [(t, ids[a], None if b is None else ids[b]) for t, a, b, *_ in res.switches[0]]
    theirs = [(s["t_s"], s["from_beacon"], s["to_beacon"]) for s in sim["switches"]]
    assert [m[1:] for m in mine] == [s[1:] for s in theirs]
    for (t_a, *_), (t_b, *_) in zip(mine, theirs, strict=True):
        assert abs(t_a - t_b) <= model.tick_s + 1e-6, (mine, theirs)
    assert abs(res.final_clearance_m[0] - sim["final_clearance_m"]) < 1e-5    # float32 on the wire


def test_the_spread_is_the_scalar_loops_over_the_same_flights():
    """Bearing noise only: the batch's statistics are those of the companion's own core
    flown one flight at a time through the same numbers."""
    doc = case1(dispersion={"bearing_noise_deg": 1.0})
    s = study(doc, 40, seed=5)
    summary, _ = run_study(s, workers=1)
    rng = block_rng(5, 0)
    params = draw_flights(s.model, s.disp, rng, 40)
    refs = as_arrays(fly_references(s.model, s.disp, params,
                                    SampleDraws([rng], [40], s.model.window, True, False)))
    assert (refs["outcome"] == 0).all()
    got = summary.stats["final_clearance_m"]
    assert got.mean == pytest.approx(refs["final_clearance_m"].mean(), rel=1e-12)
    assert got.std() == pytest.approx(refs["final_clearance_m"].std(ddof=1), rel=1e-9)
    assert got.percentile(50.0) == pytest.approx(np.percentile(refs["final_clearance_m"], 50),
                                                 rel=1e-5)


def _fly_noise(noise_deg: float, seed: int, n: int):
    """n flights of Case 1 with bearing noise only, block 0 of the seed's stream (the same
    standard normals at every noise level: only their scale differs)."""
    sc = parse_scenario(case1(dispersion={"bearing_noise_deg": noise_deg}))
    model = flight_model(sc)
    rng = block_rng(seed, 0)
    params = draw_flights(model, sc.dispersion, rng, n)
    res = fly_batch(model, sc.dispersion, params,
                    SampleDraws([rng], [n], model.window, noise_deg > 0, False), record=True)
    ticks = np.array([[round(sw[0] / model.tick_s) for sw in f] for f in res.switches])
    return res.final_clearance_m, ticks


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_a_doubled_dispersion_doubles_the_spread(seed):
    """Twice the bearing noise, the same draws: twice the spread of final clearance, over
    the whole sample, for small noise and for noise ten times larger.

    A switch is taken at the first tick where the look angle is found past sigma_max, so
    noise near a switch can move it a whole tick (4 cm at 2 m/s); the segment after it
    starts where the look angle got there, interpolated between the two samples
    (SequentialPN._crossing), so the moved tick no longer moves the flight. Before the
    interpolation the whole sample's ratio was 1.58-1.76 from 0.2 to 0.4 deg (512 flights,
    seeds 0-5), and only the flights that kept every switch tick doubled; now 256 flights,
    seeds 0-7: 1.997-2.004 from 0.02 to 0.04 deg, 1.967-2.015 from 0.2 to 0.4. (Flight by
    flight the response is linear to 3-7 % of the largest deviation at 0.02 deg: the
    interpolation's fraction has the noise in its denominator.)"""
    nominal, _ticks = _fly_noise(0.0, seed, 256)
    for low, tol in ((0.02, 0.01), (0.2, 0.05)):
        (a, _ta), (b, _tb) = _fly_noise(low, seed, 256), _fly_noise(2.0 * low, seed, 256)
        ratio = (b - nominal).std() / (a - nominal).std()
        assert 2.0 - tol < ratio < 2.0 + tol, (low, ratio)


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        yield client


def test_the_same_seed_gives_the_same_bits_on_any_executor(dask_client):
    s = study(case1(dispersion=NOISY), 2 * BLOCK + 17, seed=9)
    runs = [run_study(s, workers=1)[0],
            run_study(s, workers=1, chunk_blocks=1)[0],
            run_study(s, workers=2, chunk_blocks=1)[0],
            run_study(s, workers=2, chunk_blocks=3)[0],
            run_study(s, client=dask_client, chunk_blocks=1)[0],
            run_study(s, client=dask_client, chunk_blocks=2)[0]]
    texts = {json.dumps(r.to_json(9)) for r in runs}
    assert len(texts) == 1
    out = json.loads(texts.pop())
    assert out["runs"] == 2 * BLOCK + 17 and 0.5 < out["completed_fraction"] < 1.0
    assert sum(out["failures"].values()) == round((1 - out["completed_fraction"]) * out["runs"])


def test_the_command(tmp_path):
    path = write_yaml(tmp_path, case1(dispersion=NOISY))
    png = tmp_path / "mc.png"
    a = run_cli("montecarlo", str(path), "--runs", "300", "--seed", "4", "--json",
                "--workers", "2", "--chunk-size", "256", "--plot", str(png))
    assert a.returncode == 0, a.stderr
    b = run_cli("montecarlo", str(path), "--runs", "300", "--seed", "4", "--json",
                "--workers", "1")
    assert a.stdout == b.stdout
    out = json.loads(a.stdout)
    assert list(out) == ["runs", "seed", "completed_fraction", "final_clearance_m",
                         "final_heading_deg", "min_clearance_m", "time_s", "segments",
                         "failures"]
    assert list(out["time_s"]) == ["mean", "std", "p01", "p50", "p99"]
    assert png.stat().st_size > 10_000
    text = run_cli("montecarlo", str(path), "--runs", "100")
    assert text.returncode == 0 and "final clearance m" in text.stdout


@pytest.mark.parametrize(("dispersion", "args", "key"), [
    ({"dropout": 1.5}, (), "dispersion.dropout"),
    ({"wind": 1.0}, (), "dispersion.wind"),
    ({"velocity_tau_s": [0.3, 0.1]}, (), "dispersion.velocity_tau_s"),
    ({"bearing_noise_deg": "a lot"}, (), "dispersion.bearing_noise_deg"),
    ({}, ("--runs", "0"), "--runs"),
    ({}, ("--seed", "x"), "--seed"),
    ({}, ("--workers", "0"), "--workers"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, dispersion, args, key):
    path = write_yaml(tmp_path, case1(dispersion=dispersion))
    r = run_cli("montecarlo", str(path), *args)
    assert r.returncode == 2
    lines = [x for x in r.stderr.splitlines() if x.startswith("beacon-companion:")]
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=300),
       cuts=st.lists(st.integers(0, 300), max_size=5))
def test_merged_statistics_are_numpys(values, cuts):
    x = np.array(values)
    edges = sorted({0, len(x), *(c for c in cuts if c < len(x))})
    merged = Stat()
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        merged.merge(Stat.of(x[a:b]))
    assert merged.n == len(x)
    scale = max(1.0, float(np.abs(x).max()))
    assert merged.mean == pytest.approx(x.mean(), abs=1e-12 * scale)
    if len(x) > 1:
        assert merged.std() == pytest.approx(x.std(ddof=1), rel=1e-9, abs=1e-12 * scale)
    for p in (1.0, 50.0, 99.0):
        assert math.isclose(merged.percentile(p), np.percentile(x, p), rel_tol=2e-5,
                            abs_tol=1e-12 * scale), p


def test_the_plot_draws_the_plan_of_the_flights_flown(tmp_path, monkeypatch):
    """Case 3: the fan's closed form is the plan without the failed beacon (switch points
    after beacons 1, 2, 4, 5), the failed beacon drawn apart from the others."""
    from companion.commands import cli, plot

    drawn = {}
    real = plot.plot_montecarlo

    def spy(*args, **kw):
        drawn.update(real(*args, **kw))
        return drawn

    monkeypatch.setattr(plot, "plot_montecarlo", spy)
    png = tmp_path / "mc.png"
    path = ROOT / "config" / "paper_case3.yaml"
    assert cli.main(["montecarlo", str(path), "--runs", "20", "--workers", "1",
                     "--plot", str(png)]) == 0
    assert png.stat().st_size > 10_000
    sc = load_scenario(path)
    plan = plan_scenario(sc, frozenset({3}))
    assert drawn["closed_form_final_clearance_m"] == pytest.approx(plan.final_clearance_m,
                                                                   abs=1e-12)
    assert plan.final_clearance_m == pytest.approx(3.2891, abs=1e-4)
    assert [x for x, _ in drawn["beacons"]] == pytest.approx([0.0, 5.0, 15.0, 20.0])
    assert [x for x, _ in drawn["failed"]] == pytest.approx([10.0])
    ends = drawn["closed_form"][1:]                  # the start, then each segment's end
    assert len(ends) == len(plan.segments) == 4
    assert ends[-1][1] == pytest.approx(plan.final_clearance_m, abs=1e-9)
    for (_, y), s in zip(ends, plan.segments, strict=True):
        assert y == pytest.approx(s.clearance_m, abs=1e-9)


@pytest.mark.parametrize(("sim", "named"), [
    ({"misread_probability": 0.3}, "misread_probability"),
    ({"vehicle": "px4_sih", "start_offset_ne_m": [1.0, 0.0]}, "vehicle, start_offset_ne_m"),
    ({"misread_probability": 0, "bearing_noise_deg": 0.5}, None),
])
def test_sim_keys_the_flights_do_not_model_are_named(tmp_path, sim, named):
    """The stub flies sim.misread_probability, the vehicle presets, a start offset...;
    the Monte Carlo flights do not: one warning line names them (not an error)."""
    path = write_yaml(tmp_path, case1(sim=sim))
    for args in (("montecarlo", str(path), "--runs", "4"),
                 ("sweep", str(path), "--param", "vehicle.speed_m_s=2:3:1", "--runs", "4")):
        r = run_cli(*args, "--workers", "1", "--json")
        assert r.returncode == 0, r.stderr
        warnings = [x for x in r.stderr.splitlines() if "warning" in x]
        if named is None:
            assert warnings == []
        else:
            assert len(warnings) == 1 and warnings[0].endswith(f"docs/montecarlo.md): {named}")
