"""End to end against the stub, over real UDP: what a real vehicle needs and the ideal one
never showed. Guidance begins at the configured start (a transit there first), the flight
holds the plan's path against a biased velocity estimate, a vehicle drifting toward the
wall is stopped at the safety floor, and a stalled companion never resumes a flight."""

from __future__ import annotations

import csv
import math
import re
import signal
import time

import pytest

from companion.config import load_scenario
from companion.core.plan import plan_scenario
from tests.helpers import ROOT, case1, companion_and_stub, simulate, stop, wait_for_line, write_yaml

#: the scenario's beacon line is east = 0 with the vehicle at east -1: clearance = -east
TOWARD_WALL = [0.0, -0.6]      # an estimate 0.6 m/s too far west flies the vehicle east


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _times(stderr: str, word: str) -> list[float]:
    return [float(m) for m in re.findall(rf"\[t=\s*([\d.]+) s\] {word}", stderr)]


def test_guidance_begins_at_the_configured_start_after_a_transit(tmp_path):
    """The vehicle starts 1.8 m from the configured start: it climbs, flies there at no more
    than the guidance speed holding position targets, aligns there, and guidance begins
    within 0.1 m of it; the flight then matches the plan as if it had started there."""
    path = write_yaml(tmp_path, case1(sim={"start_offset_ne_m": [-1.5, -1.0]}))
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    assert "transit: in OFFBOARD, armed; to the start (1.80 m away) at 2 m/s" in r.stderr
    off_m = float(re.search(r"guide: .* ([\d.]+) m from the start", r.stderr).group(1))
    assert off_m < 0.1
    (t_transit,), (t_guide,) = _times(r.stderr, "transit"), _times(r.stderr, "guide")
    before = [row for row in _rows(truth) if t_transit <= float(row["t_s"]) < t_guide]
    assert max(math.hypot(float(row["vn_m_s"]), float(row["ve_m_s"])) for row in before) < 2.05
    assert {row["sp_type_mask"] for row in before} == {"1528"}       # position targets
    plan = plan_scenario(load_scenario(path))
    assert d["final_clearance_m"] == pytest.approx(plan.final_clearance_m, rel=0.02)


def test_a_biased_velocity_estimate_is_flown_along_the_plan(tmp_path):
    """The stub's autopilot flies an estimate 0.6 m/s off toward the wall: the companion
    measures the offset against the position track and holds the plan's path."""
    doc = case1(sim={"vehicle": {"preset": "ideal", "vel_bias_ne_m_s": TOWARD_WALL}})
    path = write_yaml(tmp_path, doc)
    r, d = simulate(path)
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    plan = plan_scenario(load_scenario(path))
    for sw, seg in zip(d["switches"], plan.segments, strict=True):
        assert sw["clearance_m"] == pytest.approx(seg.clearance_m, rel=0.03)


def test_a_vehicle_drifting_toward_the_wall_is_stopped_at_the_floor(tmp_path):
    """The same vehicle with the track hold and the velocity-error estimate off drifts
    toward the wall; at half the start clearance (the default floor) it is held at once and
    the flight ends as a fault, exit 5, with one line saying so."""
    doc = case1(sim={"vehicle": {"preset": "ideal", "vel_bias_ne_m_s": TOWARD_WALL}},
                guidance={"fov_deg": 70, "initial_heading_deg": 20, "track_gain_1_s": 0,
                          "track_ki_1_s2": 0, "bias_window_s": 0})
    path = write_yaml(tmp_path, doc)
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert r.returncode == 5 and d["outcome"] == "too_close", r.stderr
    line = re.search(r"end: too_close \(([\d.]+) m from the beacon line, under "
                     r"guidance.min_clearance_m 0.5 m\); handing over to LOITER", r.stderr)
    assert line and 0.45 < float(line.group(1)) <= 0.5, r.stderr
    rows = _rows(truth)
    (t_end,) = _times(r.stderr, "end")
    after = [float(row["clearance_m"]) for row in rows if float(row["t_s"]) >= t_end]
    assert min(after) > 0.4            # held where it was stopped, not flown on


def _stall(tmp_path, doc):
    """Fly in real time, SIGSTOP the companion for 2 s after the first switch, go on."""
    truth = tmp_path / "truth.csv"
    comp, stub = companion_and_stub(tmp_path, doc, "--truth", str(truth))
    try:
        seen = wait_for_line(comp, "segment_switch: beacon 1 -> 2", timeout=30.0)
        comp.send_signal(signal.SIGSTOP)
        time.sleep(2.0)
        comp.send_signal(signal.SIGCONT)
        out, err = comp.communicate(timeout=20)
        stub.send_signal(signal.SIGINT)
        stub.communicate(timeout=10)
    finally:
        stop(comp, stub)
    return comp.returncode, seen + err, _rows(truth)


def test_a_stalled_companion_never_resumes_a_px4_flight(tmp_path):
    """PX4 fails safe 1 s after the last setpoint (COM_OF_LOSS_T) and, like PX4, would go
    back to OFFBOARD if setpoints came again; the companion drops the stall's backlog, sees
    the failsafe in a fresh HEARTBEAT before sending anything, and exits 4. (On a loaded
    machine the stub may run behind and not have failed safe yet when the companion
    wakes: then the fresh HEARTBEAT still says OFFBOARD and the companion hands over to
    LOITER itself, exit 4 all the same.)"""
    rc, err, rows = _stall(tmp_path, case1())
    assert rc == 4, err
    assert "the companion's loop was stopped for 2." in err
    failsafe = re.search(r"autopilot left OFFBOARD \(now \w+\) at t=[\d.]+ s after the "
                         r"companion stalled for 2\.\d\d s; stopped commanding", err)
    assert failsafe or ("end: offboard_lost (still in OFFBOARD after the companion stalled "
                        "for 2." in err and "done: autopilot in LOITER" in err), err
    modes = [row["mode"] for row in rows]
    first_out = next(i for i, m in enumerate(modes) if m != "OFFBOARD" and i > 100)
    assert "OFFBOARD" not in modes[first_out:]         # never resumed
    assert "Traceback" not in err


def test_a_stalled_companion_hands_an_arducopter_to_brake(tmp_path):
    """ArduCopter has no offboard-loss failsafe (its GUIDED velocity target times out after
    3 s, and it stays in GUIDED): the companion hands it to BRAKE itself and exits 4."""
    rc, err, rows = _stall(tmp_path, case1(sim={"autopilot": "ardupilot"}))
    assert rc == 4, err
    assert "end: offboard_lost (still in GUIDED after the companion stalled for 2." in err
    assert "done: autopilot in BRAKE" in err
    assert rows[-1]["mode"] == "BRAKE"


@pytest.mark.parametrize("preset,config,tolerance", [
    ("px4_sih", "px4_sih.yaml", 0.10), ("arducopter", "ardupilot_sitl.yaml", 0.05)])
def test_the_shipped_sitl_scenarios_hold_the_plan_on_the_stub_presets(tmp_path, preset, config,
                                                                     tolerance):
    """The real-autopilot issue's outcomes, in CI: the shipped SITL scenarios from the ground
    on the stub's calibrated vehicle (`sim.vehicle`), five seeds each. In the autopilot's
    own estimate, as the SITL tests measure it: guidance begins within 0.2 m of the start,
    the final clearance is within the tolerance of `plan`, and the vehicle never comes
    closer to the beacon line than 0.1 m inside where it started."""
    import yaml

    doc = yaml.safe_load((ROOT / "config" / config).read_text())
    plan = plan_scenario(load_scenario(ROOT / "config" / config))
    finals = []
    for seed in range(1, 6):
        doc["sim"].update(vehicle=preset, seed=seed)
        path = write_yaml(tmp_path, doc, f"{preset}_{seed}.yaml")
        truth = tmp_path / f"truth_{seed}.csv"
        r, d = simulate(path, "--truth", str(truth))
        assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
        (t_guide,), t_end = _times(r.stderr, "guide"), _times(r.stderr, "complete")[0]
        rows = [row for row in _rows(truth) if t_guide <= float(row["t_s"]) <= t_end]
        clearance = [1.0 - float(row["est_east_m"]) for row in rows]   # the line: east 1 m
        start = (float(rows[0]["est_north_m"]), float(rows[0]["est_east_m"]))
        assert math.hypot(*start) < 0.2
        assert min(clearance) > clearance[0] - 0.1
        finals.append(clearance[-1])
    for final in finals:
        assert final == pytest.approx(plan.final_clearance_m, rel=tolerance), finals
