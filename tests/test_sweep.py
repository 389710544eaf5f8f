"""`sweep` (issue 11, part 3): the closed form over a grid of one or two keys, point for
point what `plan` says of that scenario, infeasible points marked and kept, and Monte
Carlo at every point with --runs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.config import parse_scenario
from companion.core.plan import plan_scenario
from companion.core.sweep import Axis, closed_form_grid
from tests.helpers import ROOT, case1, run_cli, write_yaml


def sweep(tmp_path, doc, *args):
    path = write_yaml(tmp_path, doc)
    r = run_cli("sweep", str(path), "--json", *args)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_one_key_is_plan_at_every_point(tmp_path):
    out = sweep(tmp_path, case1(), "--param", "guidance.initial_heading_deg=-10:60:2.5")
    assert [p["values"]["guidance.initial_heading_deg"] for p in out["points"]] == \
        pytest.approx(np.arange(-10, 60.01, 2.5))
    for p in out["points"]:
        a = p["values"]["guidance.initial_heading_deg"]
        doc = case1(guidance={"fov_deg": 70, "initial_heading_deg": a})
        try:
            sc = parse_scenario(doc)
        except Exception:                       # eq. 1: the config refuses it too
            assert not p["feasible"] and "eq. 1" in p["reason"]
            assert p["final_clearance_m"] is None
            continue
        plan = plan_scenario(sc)
        if not math.isfinite(plan.final_clearance_m):   # the chain breaks down
            assert not p["feasible"] and "breaks down" in p["reason"]
            continue
        assert p["feasible"]
        assert p["final_clearance_m"] == pytest.approx(plan.final_clearance_m, abs=1e-9)
        assert p["n_min"] == plan.n_min
    marks = [p["n_min_jump"] for p in out["points"]]
    nm = [p["n_min"] for p in out["points"]]
    feas = [p["feasible"] for p in out["points"]]
    for k in range(1, len(nm)):
        assert marks[k] == (feas[k] and feas[k - 1] and nm[k] != nm[k - 1])
    assert any(marks) and not all(feas)


def test_two_keys_and_the_spacing(tmp_path):
    sc = parse_scenario(case1())
    axes = (Axis("guidance.fov_deg", tuple(np.arange(30.0, 89.0, 1.0))),
            Axis("beacons.spacing_m", tuple(np.arange(2.0, 12.0, 0.5))))
    grid = closed_form_grid(sc.layout, sc.guidance.initial_heading_rad, axes, 0.01, 5.0)
    assert grid.final_clearance_m.shape == (59, 20)
    for i, j in [(0, 0), (40, 6), (58, 19), (20, 10), (5, 3)]:
        fov, spacing = axes[0].values[i], axes[1].values[j]
        doc = case1(guidance={"fov_deg": float(fov), "initial_heading_deg": 20})
        doc["beacons"] = [{"id": k + 1, "north_m": 7.0 + spacing * k, "east_m": 0.0}
                          for k in range(5)]
        try:
            plan = plan_scenario(parse_scenario(doc))
        except Exception:
            assert not grid.feasible[i, j]
            continue
        if grid.feasible[i, j]:
            assert grid.final_clearance_m[i, j] == pytest.approx(plan.final_clearance_m,
                                                                 abs=1e-9)
        else:
            assert not math.isfinite(plan.final_clearance_m)
    out = sweep(tmp_path, case1(), "--param", "guidance.fov_deg=20:88:2", "--param",
                "beacons.spacing_m=2:12:1")
    assert len(out["points"]) == 35 * 11                 # infeasible ones are kept
    assert any(not p["feasible"] for p in out["points"])


def test_monte_carlo_at_every_point_is_montecarlo(tmp_path):
    doc = case1(dispersion={"bearing_noise_deg": 0.5, "dropout": 0.05})
    out = sweep(tmp_path, doc, "--param", "dispersion.bearing_noise_deg=0.5:1.5:0.5",
                "--runs", "200", "--seed", "3", "--workers", "1")
    assert len(out["points"]) == 3
    # the closed form does not see a dispersion; Monte Carlo does
    assert len({p["final_clearance_m"] for p in out["points"]}) == 1
    spreads = [p["montecarlo"]["final_clearance_m"]["std"] for p in out["points"]]
    assert spreads == sorted(spreads)
    doc["dispersion"]["bearing_noise_deg"] = 1.0
    path = write_yaml(tmp_path, doc, "one.yaml")
    r = run_cli("montecarlo", str(path), "--runs", "200", "--seed", "3", "--json",
                "--workers", "1")
    assert json.loads(r.stdout) == out["points"][1]["montecarlo"]


def test_plots_and_bad_input(tmp_path):
    path = write_yaml(tmp_path, case1())
    for params in (["--param", "guidance.fov_deg=40:85:5"],
                   ["--param", "guidance.fov_deg=40:85:5", "--param",
                    "guidance.initial_heading_deg=0:40:5"]):
        png = tmp_path / f"s{len(params)}.png"
        r = run_cli("sweep", str(path), *params, "--plot", str(png))
        assert r.returncode == 0, r.stderr
        assert png.stat().st_size > 10_000
    for bad in ("guidance.fov=1:2:1", "guidance.fov_deg=1:2", "guidance.fov_deg=5:1:1",
                "guidance.fov_deg=0:10:0", "nonsense"):
        r = run_cli("sweep", str(path), "--param", bad)
        assert r.returncode == 2
        lines = [x for x in r.stderr.splitlines() if x.startswith("beacon-companion:")]
        assert len(lines) == 1 and "--param" in lines[0], r.stderr
    bent = case1()
    bent["beacons"][2]["north_m"] = 18.0                  # not evenly spaced
    r = run_cli("sweep", str(write_yaml(tmp_path, bent, "b.yaml")), "--param",
                "beacons.spacing_m=2:5:1")
    assert r.returncode == 2 and "evenly spaced" in r.stderr


@pytest.mark.parametrize(("param", "key"), [
    ("guidance.fov_deg=80:140:30", "guidance.fov_deg=110"),
    ("vehicle.speed_m_s=-2:0:2", "vehicle.speed_m_s=-2"),
    ("dispersion.dropout=1:3:2", "dispersion.dropout=3"),
    ("beacons.spacing_m=0:5:5", "beacons.spacing_m=0"),
])
@pytest.mark.parametrize("runs", [(), ("--runs", "2", "--workers", "1")])
def test_a_value_the_yaml_refuses_is_bad_input(tmp_path, param, key, runs):
    """Every swept value goes through the YAML's own parser before any work: one it refuses
    is one line naming the key and the value, exit 2 (not a feasible point, nor a reason)."""
    path = write_yaml(tmp_path, case1(dispersion={"bearing_noise_deg": 0.1}))
    r = run_cli("sweep", str(path), "--param", param, "--json", *runs)
    assert r.returncode == 2, r.stdout
    assert r.stdout == ""
    lines = [x for x in r.stderr.splitlines() if x.startswith("beacon-companion:")]
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_a_value_the_geometry_cannot_fly_is_a_point(tmp_path):
    """eq. 1 and a clearance out of Algorithm 1's reach are refused by `plan`, but to a
    sweep they are points marked infeasible."""
    out = sweep(tmp_path, case1(), "--param", "guidance.initial_heading_deg=-20:80:20")
    assert [p["feasible"] for p in out["points"]] == [False, True, True, True, True, False]
    assert all("eq. 1" in p["reason"] for p in out["points"] if not p["feasible"])
    doc = case1(guidance={"fov_deg": 70, "desired_clearance_m": 4.0})
    out = sweep(tmp_path, doc, "--param", "guidance.fov_deg=20:80:30")
    assert [p["feasible"] for p in out["points"]] == [False, True, True]
    assert "Algorithm 1" in out["points"][0]["reason"]


@pytest.mark.parametrize(("config", "param"), [
    ("paper_case2_d4", "guidance.fov_deg=50:80:10"),      # Algorithm 1 at every fov
    ("paper_case3", "guidance.fov_deg=60:70:10"),         # beacon 3 failed
    ("paper_case3", "beacons.spacing_m=4:6:1"),
])
def test_the_closed_form_is_the_plan_of_the_scenario_monte_carlo_flies(config, param):
    """At every point the closed form is plan_scenario of that point's scenario, with its
    failed beacons left out and its alpha_1i designed again for a desired clearance, and
    the Monte Carlo (nothing dispersed) ends within a centimetre and a half of it (a switch
    up to a tick late; more segments at fov 60, 7)."""
    from companion.commands.cli import _with_value
    from companion.config import load_document

    path = ROOT / "config" / f"{config}.yaml"
    r = run_cli("sweep", str(path), "--param", param, "--runs", "1", "--workers", "1",
                "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    doc = load_document(path)
    base = parse_scenario(doc)
    key = out["params"][0]["key"]
    for p in out["points"]:
        sc = parse_scenario(_with_value(doc, key, p["values"][key], base))
        plan = plan_scenario(sc, frozenset(sc.sim.get("failed_beacons", ())))
        assert p["feasible"]
        assert p["final_clearance_m"] == pytest.approx(plan.final_clearance_m, abs=1e-9)
        assert p["n_min"] == plan.n_min
        mc = p["montecarlo"]["final_clearance_m"]["mean"]
        assert abs(mc - p["final_clearance_m"]) < 0.015


def test_the_design_sweep_is_algorithm_1_at_every_point():
    """design_initial_headings is design_initial_heading, point for point (the grid sweep's
    alpha_1i where the scenario gives a clearance), out of range and gaps included."""
    import dataclasses

    from companion.core.analysis import (
        ClearanceOutOfRange,
        design_initial_heading,
        design_initial_headings,
    )

    layout = parse_scenario(case1()).layout
    fovs = np.radians(np.arange(20.0, 89.0, 3.0))
    for clearance in (2.5, 4.0, 6.0):
        alpha, *_ = design_initial_headings(layout, clearance, fovs)
        for f, a in zip(fovs, alpha, strict=True):
            try:
                want = design_initial_heading(dataclasses.replace(layout, sigma_max_rad=f),
                                              clearance).alpha1_rad
            except ClearanceOutOfRange:
                want = math.nan
            assert a == pytest.approx(want, abs=1e-12, nan_ok=True), (clearance, f)
