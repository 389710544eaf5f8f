"""The stub's vehicle presets (`sim.vehicle`) against the recorded real flights: the same
metrics (tests/recordings.py) on the stub's own output reproduce what PX4 SIH and ArduCopter
SITL did, within 30 %. The flights are flown as the recordings were: the shipped SITL
scenarios, with the companion of then (no track hold, no velocity-error feed-forward, the
course loop off), so that the comparison is of the vehicles, not of the companions."""

from __future__ import annotations

import csv
import math
import statistics

import numpy as np
import pytest
import yaml

from sitl_stub.estimator import IDEAL, PRESETS, Estimator, model_from
from tests.helpers import ROOT, simulate, write_yaml
from tests.recordings import (
    FLIGHTS_DIR,
    FlightTrace,
    course_tracking_rms_deg,
    guide_window_from_log,
    load_flight,
    velocity_error_rms_m_s,
    velocity_vs_track_bias_m_s,
)

THEN = {"track_gain_1_s": 0, "track_ki_1_s2": 0, "bias_window_s": 0, "course_ki_1_s": 0}
#: the recorded flights each figure comes from (1 m/s, the shipped scenarios)
PX4_COURSE = ("e_ki0", "e_ki0_2")                 # the course loop off, as flown here
PX4_VELOCITY = ("a_body", "b_posctl", "base3", "c_stop", "c_stop2", "e_ki0", "e_ki0_2")
ARDUPILOT = ("run1", "run2", "run3", "run_ki0_1", "run_ki0_2")

needs_recordings = pytest.mark.skipif(not FLIGHTS_DIR.is_dir(),
                                      reason=f"no recordings at {FLIGHTS_DIR}")


def stub_trace(truth_csv, log: str) -> FlightTrace:
    """A stub flight (its ``--truth`` CSV and the companion's log) as a FlightTrace."""
    with open(truth_csv, newline="") as f:
        rows = list(csv.DictReader(f))

    def col(*names):
        return np.array([[float(r[n]) if r[n] not in ("", "nan") else math.nan for n in names]
                         for r in rows])

    return FlightTrace("stub", col("t_s")[:, 0], col("est_north_m", "est_east_m"),
                       col("est_vn_m_s", "est_ve_m_s"), col("sp_vx_m_s", "sp_vy_m_s"),
                       col("north_m", "east_m"), col("vn_m_s", "ve_m_s"),
                       guide_window_from_log(log))


def _fly_preset(tmp_path, preset: str, config: str, seed: int) -> FlightTrace:
    doc = yaml.safe_load((ROOT / "config" / config).read_text())
    doc["sim"].update(vehicle=preset, seed=seed)
    doc["guidance"].update(THEN)
    path = write_yaml(tmp_path, doc, f"{preset}_{seed}.yaml")
    truth = tmp_path / f"{preset}_{seed}.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    return stub_trace(truth, r.stderr)


def _recorded(kind: str, names, metric) -> float:
    return statistics.mean(metric(load_flight(FLIGHTS_DIR / kind / n)) for n in names)


@needs_recordings
def test_the_px4_sih_preset_reproduces_the_recorded_tracking_and_velocity_error(tmp_path):
    """PX4 SIH flew its estimated velocity, 0.26 m/s RMS off the truth, and its course over
    ground (estimated) was 5 deg RMS off its setpoint's course at 1 m/s: so does the stub."""
    flights = [_fly_preset(tmp_path, "px4_sih", "px4_sih.yaml", seed) for seed in (1, 2, 3, 4)]
    for metric, names in ((course_tracking_rms_deg, PX4_COURSE),
                          (velocity_error_rms_m_s, PX4_VELOCITY)):
        real = _recorded("px4_sih", names, metric)
        stub = statistics.mean(metric(tr) for tr in flights)
        assert stub == pytest.approx(real, rel=0.30), (metric.__name__, stub, real)


@needs_recordings
def test_the_arducopter_preset_reproduces_the_recorded_velocity_bias(tmp_path):
    """ArduCopter SITL's velocity estimate sat 0.024 m/s off its own position track in every
    flight: so does the stub's."""
    flights = [_fly_preset(tmp_path, "arducopter", "ardupilot_sitl.yaml", seed) for seed in (1, 2)]
    real = _recorded("ardupilot", ARDUPILOT, lambda tr: velocity_vs_track_bias_m_s(tr)[1])
    stub = statistics.mean(velocity_vs_track_bias_m_s(tr)[1] for tr in flights)
    assert stub == pytest.approx(real, rel=0.30), (stub, real)


def test_the_ideal_vehicle_reports_the_truth():
    est = Estimator(IDEAL, seed=3)
    for _ in range(100):
        est.step(0.005)
        est.sample_noise()
    assert est.position((1.0, 2.0, -3.0)) == (1.0, 2.0, -3.0)
    assert est.velocity((0.5, -0.5, 0.1)) == (0.5, -0.5, 0.1)
    assert est.yaw(0.25) == 0.25
    assert IDEAL.ideal and not PRESETS["px4_sih"].ideal


def test_the_estimate_errors_have_the_preset_statistics():
    """The Gauss-Markov velocity error: its standard deviation and e-folding time are the
    preset's (a long draw, two axes); the same seed gives the same flight."""
    model = PRESETS["px4_sih"]
    dt = 0.02
    est, again = Estimator(model, seed=7), Estimator(model, seed=7)
    xs = []
    for _ in range(60_000):                     # 1200 s
        est.step(dt)
        again.step(dt)
        xs.append(est.velocity_error_ne())
    assert xs[-1] == again.velocity_error_ne()
    x = np.array(xs)
    assert np.std(x) == pytest.approx(model.vel_error_sigma_m_s, rel=0.15)
    lag = int(model.vel_error_tau_s / dt)
    a = x[:, 0] - x[:, 0].mean()
    rho = float(np.dot(a[:-lag], a[lag:]) / np.dot(a, a))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.1)


@pytest.mark.parametrize("node,where", [
    ({"preset": "px5"}, "sim.vehicle.preset"), ({"preset": "ideal", "wind": 3}, "sim.vehicle.wind"),
    ({"preset": "ideal", "vel_bias_ne_m_s": [1, "x"]}, "sim.vehicle.vel_bias_ne_m_s"),
    ({"preset": "ideal", "vel_error_tau_s": 0}, "sim.vehicle.vel_error_tau_s"), (3, "sim.vehicle")])
def test_a_bad_vehicle_says_which_key(node, where):
    with pytest.raises(ValueError) as exc:
        model_from(node)
    assert exc.value.args[0] == where


def test_a_preset_with_a_field_changed():
    model = model_from({"preset": "px4_sih", "vel_error_sigma_m_s": 0.1})
    assert model.vel_error_sigma_m_s == 0.1 and model.velocity_tau_s == PRESETS["px4_sih"].velocity_tau_s


def test_a_dead_time_delays_the_vehicles_answer(tmp_path):
    """``dead_time_s``: the vehicle answers a command that late. From rest, the first
    velocity setpoint of a flight moves the true vehicle ``dead_time_s`` after it is set,
    not at once (the ideal vehicle with only the dead time added)."""
    firsts = {}
    for dead in (0.0, 0.2):
        doc = yaml.safe_load((ROOT / "config" / "paper_case1.yaml").read_text())
        doc.setdefault("sim", {})["vehicle"] = {"preset": "ideal", "dead_time_s": dead}
        truth = tmp_path / f"dead_{dead}.csv"
        r, d = simulate(write_yaml(tmp_path, doc, f"dead_{dead}.yaml"), "--truth", str(truth))
        assert d["outcome"] == "completed", r.stderr
        with open(truth, newline="") as f:
            rows = list(csv.DictReader(f))
        t_sp = next(float(x["t_s"]) for x in rows if x["sp_vx_m_s"] not in ("", "nan")
                    and math.hypot(float(x["sp_vx_m_s"]), float(x["sp_vy_m_s"])) > 0.5)
        t_move = next(float(x["t_s"]) for x in rows
                      if math.hypot(float(x["vn_m_s"]), float(x["ve_m_s"])) > 0.5)
        firsts[dead] = t_move - t_sp
    assert firsts[0.0] == pytest.approx(0.0, abs=0.021)
    assert firsts[0.2] == pytest.approx(0.2, abs=0.021)


def test_the_arducopter_preset_rounds_a_large_course_step_as_arducopter_sitl_did(tmp_path):
    """At a 35 deg corner toward the vehicle the course steps by 34 deg at one switch;
    ArduCopter SITL answered 0.2 s late and came 0.152 and 0.155 m nearer the line than the
    closed form (session 13, tests/sitl::test_a_corner_holds_the_plan, docs/long-paths.md).
    The arducopter preset, with its dead time, does the same within 0.05 m (without it: 0.02
    m)."""
    from companion.config import load_scenario
    from companion.core.geometry import BrokenLine
    from companion.core.plan import plan_scenario
    from tests.helpers import closed_form_least_m, extend_wall

    doc = yaml.safe_load((ROOT / "config" / "ardupilot_sitl.yaml").read_text())
    doc["sim"]["vehicle"] = "arducopter"
    path = write_yaml(tmp_path, extend_wall(doc, -35.0, 0.0, 0.0, 0.0, 0.0))   # as in tests/sitl
    sc = load_scenario(path)
    (corner,) = sc.corner_schedule()
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert d["outcome"] == "completed", r.stderr
    t_corner = next(s["t_s"] for s in d["switches"]
                    if s["to_beacon"] == sc.beacons[corner.place].id)
    line = BrokenLine.of(sc.frames)
    with open(truth, newline="") as f:
        across = min(line.clearance_m(float(x["est_north_m"]), float(x["est_east_m"]))
                     for x in csv.DictReader(f) if float(x["t_s"]) >= t_corner
                     and x["mode"] == "GUIDED")
    under = closed_form_least_m(sc, plan_scenario(sc), corner.place + 1) - across
    assert under == pytest.approx(0.153, abs=0.05)
