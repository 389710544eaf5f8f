"""Curved and broken beacon lines (issue 14, part 4): each beacon with its piece's wall
direction; the law per piece, in that piece's wall frame; a corner is a switch where the
new piece's frame takes over."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion import config
from companion.config import load_scenario, parse_scenario, pieces
from companion.core import corners
from companion.core.corners import switch_heading_rad
from companion.core.geometry import BrokenLine, WallFrame
from companion.core.guidance import (
    BearingSample,
    EventKind,
    Phase,
    SequentialPN,
    held_course_rad,
)
from companion.core.plan import plan_scenario
from companion.errors import ConfigError
from tests.helpers import (
    bent_case,
    closed_form_least_m,
    curved_case,
    long_case,
    run_cli,
    simulate,
    write_yaml,
)


@pytest.fixture(autouse=True)
def _fresh_corner_schedules():
    """Scenarios cache their corner schedules; a test that patches the solver must not
    leave its schedules behind for the next."""
    config._corner_schedule.cache_clear()
    yield
    config._corner_schedule.cache_clear()


def test_pieces_and_their_frames():
    sc = parse_scenario(bent_case(45.0))
    assert pieces(sc.beacons) == ((0, 5), (5, 10))
    a, b = sc.frames
    assert a.azimuth_rad == 0.0 and b.azimuth_rad == pytest.approx(math.radians(45.0))
    assert a.side == b.side == 1                           # the wall stays on the right
    assert sc.place_frames()[4] == a and sc.place_frames()[5] == b


def test_wall_deg_for_every_beacon_or_none_and_each_piece_straight():
    doc = bent_case(15.0)
    del doc["beacons"][3]["wall_deg"]
    with pytest.raises(ConfigError, match=r"beacons\[3\]\.wall_deg: give wall_deg for every "):
        parse_scenario(doc)
    doc = bent_case(15.0)
    doc["beacons"][7]["east_m"] += 0.5                      # off its piece's line
    with pytest.raises(ConfigError, match=r"beacons\[7\]: beacons must lie on one straight "
                                          r"line \(this one is 0.483 m off its piece's"):
        parse_scenario(doc)


def test_the_distance_from_a_broken_line_is_to_its_nearest_piece():
    """A 90 deg corner at (10, 0): north along east = 0, then east along north = 10, the
    wall on the right of a vehicle coming from the south-west."""
    a = WallFrame((0.0, 0.0), 0.0, 1)
    b = WallFrame((10.0, 0.0), math.pi / 2, 1)
    line = BrokenLine.of((a, b))
    assert line.bounds[0][1] == pytest.approx(10.0) and line.bounds[1][0] == pytest.approx(0.0)
    assert line.clearance_m(5.0, -2.0) == pytest.approx(2.0)      # beside the first piece
    assert line.clearance_m(12.0, 5.0) == pytest.approx(2.0)      # beside the second
    assert line.clearance_m(8.0, 5.0) == pytest.approx(-2.0)      # behind the wall
    assert line.clearance_m(13.0, -4.0) == pytest.approx(5.0)     # off the outer corner
    assert BrokenLine.of((a,)).clearance_m(50.0, -3.0) == pytest.approx(3.0)


def test_across_a_corner_the_heading_is_carried_into_the_new_frame():
    """Flying north (course 0) on a wall along north, the next beacon on a piece turned 30
    deg clockwise: in its frame the heading is 30 deg (the course is unchanged), and that
    segment's gain is eq. 9 there."""
    a = WallFrame((0.0, 0.0), 0.0, 1)
    b = WallFrame((10.0, 0.0), math.radians(30.0), 1)
    core = SequentialPN(a, [0, 1], math.radians(70.0), initial_alpha_rad=0.0,
                        frames=(a, b))
    # beacon 1 first seen at the switch: the segment starts at this sample (see the next
    # test for one whose start is interpolated back to where the look angle crossed)
    c = core.step(BearingSample(0.0, 0.0, {0: math.radians(10.0)}))
    assert c.active_beacon == 0
    c = core.step(BearingSample(0.02, 0.0, {0: math.radians(71.0), 1: math.radians(40.0)}))
    kinds = [e.kind for e in c.events]
    assert kinds == [EventKind.SEGMENT_SWITCH, EventKind.CORNER] and c.active_beacon == 1
    assert c.alpha_rad == pytest.approx(math.radians(30.0))
    assert c.course_rad == pytest.approx(0.0, abs=1e-12)
    theta = math.radians(30.0) - 0.0 - math.radians(40.0)      # s (A - yaw - b)
    assert c.gain == pytest.approx(-math.radians(30.0) / (-math.pi / 2 - theta))


@pytest.mark.parametrize("step_deg", [0.0, 22.5])
def test_across_a_corner_the_segment_starts_where_the_look_angle_crossed(step_deg):
    """A switch found a tick late starts its segment where the look angle reached sigma_max
    (linear between the two samples), across a corner too, and with a step of the course:
    the heading there carried into the new frame (the old frame's change over that part of
    the tick, the step at both ends), the new beacon's line of sight there in its frame."""
    a = WallFrame((0.0, 0.0), 0.0, 1)
    b = WallFrame((10.0, 0.0), math.radians(30.0), 1)
    r = math.radians
    core = SequentialPN(a, [0, 1], r(70.0), initial_alpha_rad=r(20.0), frames=(a, b),
                        course_steps_rad=(0.0, r(step_deg)))
    c0 = core.step(BearingSample(0.0, 0.0, {0: r(10.0), 1: r(20.0)}))
    c1 = core.step(BearingSample(0.02, 0.0, {0: r(66.0), 1: r(40.0)}))
    assert c1.active_beacon == 1
    alpha0 = c0.alpha_rad                       # the old law's heading at the sample before
    theta_old = -r(66.0)                        # beacon 0 now: s (A - yaw - b), A = 0
    alpha1 = r(20.0) + c0.gain * (theta_old - (-r(10.0)))      # the old law's heading now
    look0, look1 = alpha0 + r(10.0), alpha1 + r(66.0)          # alpha - theta
    assert look0 < r(70.0) <= look1
    f = (look1 - r(70.0)) / (look1 - look0)
    carried = r(30.0) - r(step_deg)            # + s (A' - A) - step
    alpha_ki = alpha1 + carried - f * (alpha1 - alpha0)
    theta_now, theta_before = r(30.0) - r(40.0), r(30.0) - r(20.0)
    theta_ki = theta_now - f * (theta_now - theta_before)
    gain = -alpha_ki / (-math.pi / 2 - theta_ki)                # eq. 9 at the crossing
    assert c1.gain == pytest.approx(gain, abs=1e-12)
    assert c1.alpha_rad == pytest.approx(alpha_ki + gain * (theta_now - theta_ki), abs=1e-12)
    # the old course was flown for f of the tick where the law's had stepped (side * step):
    # the next held setpoint makes that up
    assert c1.course_step_rad == pytest.approx(r(step_deg), abs=1e-12)
    assert c1.step_late_s == pytest.approx(f * 0.02 if step_deg else 0.0, abs=1e-12)
    period = 0.02
    assert held_course_rad(c1.course_rad, 0.0, period, c1.course_step_rad, c1.step_late_s) == (
        pytest.approx(c1.course_rad + r(step_deg) * f if step_deg else c1.course_rad))
    c2 = core.step(BearingSample(0.04, 0.0, {1: r(41.0)}))
    assert c2.course_step_rad == 0.0 and c2.step_late_s == 0.0      # once


def test_a_beacon_behind_the_vehicle_in_its_pieces_frame_halts_the_core():
    """Past a corner of 120 deg the next beacon is behind the vehicle in its piece's frame
    (theta under -90 deg): the law cannot fly to it; the core halts and holds the course."""
    a = WallFrame((0.0, 0.0), 0.0, 1)
    b = WallFrame((10.0, 0.0), math.radians(120.0), 1)
    core = SequentialPN(a, [0, 1], math.radians(70.0), initial_alpha_rad=0.0,
                        frames=(a, b))
    core.step(BearingSample(0.0, 0.0, {0: math.radians(10.0)}))
    c = core.step(BearingSample(0.02, 0.0, {0: math.radians(71.0), 1: math.radians(20.0)}))
    assert c.phase is Phase.HALTED and [e.kind for e in c.events] == [EventKind.UNFLYABLE]
    assert c.course_rad == pytest.approx(0.0, abs=1e-12) and not c.done
    c = core.step(BearingSample(0.04, 0.0, {1: math.radians(20.0)}))
    assert c.phase is Phase.HALTED and c.yaw_rate_rad_s == pytest.approx(0.0)


@pytest.mark.parametrize(("bend_deg", "heading_tol_deg"), [(15.0, 0.2), (45.0, 1.5)])
def test_a_bend_and_a_corner_fly_against_the_stub(tmp_path, bend_deg, heading_tol_deg):
    """A gentle 15 deg bend and a 45 deg corner away from the vehicle, five beacons on each
    side: every beacon in order, the corner logged, the heading converging to the new wall
    (45 deg: five segments leave 1.2 deg of it), the vehicle never nearer the line than at
    the start."""
    doc = bent_case(bend_deg)
    r, d = simulate(write_yaml(tmp_path, doc), "--truth", str(tmp_path / "truth.csv"))
    assert d["outcome"] == "completed", r.stderr
    ids = [b["id"] for b in doc["beacons"]]
    assert [s["from_beacon"] for s in d["switches"]] == ids
    assert "corner: beacon 5 -> 6" in r.stderr
    # the share of the turn the course took, and where, as `plan` says it chose them:
    # away from the vehicle, at the switch after the corner's, and a small step at the
    # corner's switch too (carried whole, the path would dip 0.046 m at 45 deg)
    (corner,) = parse_scenario(doc).corner_schedule()
    assert corner.deferred and corner.at_place == 6 and -0.1 < corner.early_share < 0.0
    f, e = corner.share, corner.early_share
    now = f"taking {e:+.3f} of the turn" if e else "carried on"
    assert f"the course {now}; {f:.3f} of the turn at the next switch" in r.stderr
    assert ("switch: beacon 6 -> 7, segment 7, N=" in r.stderr and f"the course taking "
            f"{f:.3f} of the turn of the corner onto beacon 6" in r.stderr)
    p = run_cli("plan", str(tmp_path / "scenario.yaml"))
    when = (f"takes {e:+.3f} of it at the switch and {f:.3f} at the next" if e else
            f"carried across the switch, then takes {f:.3f} of it at the next")
    assert (f"corner onto beacon 6: the wall turns {bend_deg:+.1f} deg (+: away from the "
            f"vehicle); the course {when} (onto beacon 7) (auto") in p.stdout
    assert abs(d["final_heading_deg"]) < heading_tol_deg
    rows = (tmp_path / "truth.csv").read_text().splitlines()
    head = rows[0].split(",")
    col, mode, north = head.index("clearance_m"), head.index("mode"), head.index("north_m")
    guided = [x.split(",") for x in rows[1:] if x.split(",")[mode] == "OFFBOARD"]
    assert min(float(x[col]) for x in guided) > 0.99
    # no cutting toward the corner: from beacon 4 on, never more than 0.05 m nearer the
    # line than at the switch onto the corner's beacon (a share taken at that switch dipped
    # 1.0 m at 45 deg)
    at_switch = next(s["clearance_m"] for s in d["switches"] if s["to_beacon"] == 6)
    across = min(float(x[col]) for x in guided if float(x[north]) >= doc["beacons"][3]["north_m"])
    assert across > at_switch - 0.05, (across, at_switch)


@pytest.mark.parametrize(("bend_deg", "outcome", "why"), [
    (-45.0, "corner_too_sharp", "beacon 6 across the corner is behind the vehicle, past the "
                                "wall or on the far side of the nose"),
    (120.0, "sensor_lost", "no bearings for 3 s; the plan: beacon 6 is behind the vehicle "
                           "or past the wall in its piece's frame at the corner"),
    (70.0, "sensor_lost", "no bearings for 3 s; the plan: beacon 6 is behind the vehicle "
                          "or past the wall in its piece's frame at the corner")])
def test_a_corner_too_sharp_ends_held_with_the_reason(tmp_path, bend_deg, outcome, why):
    """45 deg toward the vehicle: at the switch the next beacon is on the far side of the
    nose (look angle -4.5 deg; eq. 1 fails, the law would turn the vehicle into the wall):
    the core halts. 70 and 120 deg away: the next beacon never comes into view (it is
    behind the vehicle in its piece's frame): the companion holds, then gives up, and its
    reason adds the plan's (the flight ended where the closed form stops). Either way the
    flight ends held, as a fault, saying why, and `plan` says where the closed form stops."""
    path = write_yaml(tmp_path, bent_case(bend_deg))
    r, d = simulate(path)
    assert d["outcome"] == outcome and r.returncode == 5, r.stderr
    assert why in r.stderr and "Traceback" not in r.stderr
    p = run_cli("plan", str(path))
    assert "segments 6-10 (from beacon 6, across the corner): not in closed form" in p.stdout
    # auto had nothing to solve there: the corner's share is said to be the fallback
    assert "the fallback share" in p.stdout, p.stdout


@pytest.mark.parametrize("bend_deg", [15.0, 45.0, -15.0])
def test_plan_chains_across_a_corner_and_the_stub_agrees(tmp_path, bend_deg):
    """The closed form per piece, from where the last segment before the corner ends,
    against the stub's flight: every switch's clearance within 2 %."""
    path = write_yaml(tmp_path, bent_case(bend_deg))
    plan = plan_scenario(load_scenario(path))
    assert len(plan.segments) == 10 and not plan.open_reason
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    got = [s["clearance_m"] for s in d["switches"]]
    want = [s.clearance_m for s in plan.segments]
    assert got == pytest.approx(want, rel=0.02)


def test_a_course_step_turns_that_share_of_the_corner_at_the_switch():
    """A share of a corner's turn is a step of the course at a switch: onto a piece turned
    30 deg, a step of f * 30 deg turns the course by it at once (the heading in the new
    frame keeps the rest); 0 is the course carried on, as above."""
    a = WallFrame((0.0, 0.0), 0.0, 1)
    b = WallFrame((10.0, 0.0), math.radians(30.0), 1)
    for fraction in (0.0, 0.75, 1.0):
        core = SequentialPN(a, [0, 1], math.radians(70.0), initial_alpha_rad=0.0,
                            frames=(a, b),
                            course_steps_rad=(0.0, fraction * math.radians(30.0)))
        core.step(BearingSample(0.0, 0.0, {0: math.radians(10.0)}))   # (as above)
        c = core.step(BearingSample(0.02, 0.0, {0: math.radians(71.0), 1: math.radians(40.0)}))
        assert c.active_beacon == 1
        assert c.alpha_rad == pytest.approx(math.radians(30.0) * (1.0 - fraction), abs=1e-12)
        assert c.course_rad == pytest.approx(math.radians(30.0) * fraction, abs=1e-12)
    with pytest.raises(ValueError, match="course_steps_rad"):
        SequentialPN(a, [0, 1], math.radians(70.0), course_steps_rad=(0.0,))


def test_on_a_curve_a_corner_turn_fraction_holds_the_clearance(tmp_path):
    """A wall curving toward the vehicle by 2 deg every 25 m (six bends): with the course
    carried on (0), the clearance falls by about 0.08 m a degree; turning 0.75 of each
    corner at the switch holds it within 3 % of the straight wall's, each corner's own share
    (the default, "auto") within 0.2 %, and the stub agrees with the closed form at every
    switch."""
    straight = plan_scenario(parse_scenario(long_case(35))).final_clearance_m

    def curve(fraction):
        return curved_case(35, -2.0, guidance={"fov_deg": 70, "initial_heading_deg": 20,
                                               "corner_turn_fraction": fraction})

    assert plan_scenario(parse_scenario(curve(0.0))).final_clearance_m < straight - 0.6
    for fraction, rel in ((0.75, 0.03), ("auto", 0.002)):
        path = write_yaml(tmp_path, curve(fraction))
        plan = plan_scenario(load_scenario(path))
        assert len(plan.segments) == 35 and not plan.open_reason
        assert plan.final_clearance_m == pytest.approx(straight, rel=rel)
        r, d = simulate(path)
        assert d["outcome"] == "completed", r.stderr
        assert [s["clearance_m"] for s in d["switches"]] == pytest.approx(
            [s.clearance_m for s in plan.segments], rel=0.02)
    assert parse_scenario(curved_case(35, -2.0)).guidance.corner_turn_fraction is None


@settings(max_examples=25, deadline=None)
@given(bend_deg=st.floats(-30.0, 60.0).filter(lambda b: abs(b) > 1.0),
       fov_deg=st.floats(50.0, 70.0))
def test_each_corners_own_share_gives_the_straight_walls_clearance_back(bend_deg, fov_deg):
    """"auto": after a single corner of -30..+60 deg (a field of view of 50-70 deg) and 40
    beacons beyond it, the closed form ends where a straight wall of as many beacons does,
    within 1 mm; no single share does that for all of them (0.6-0.93 is needed)."""
    guidance = {"fov_deg": fov_deg, "initial_heading_deg": 20}
    straight = plan_scenario(parse_scenario(long_case(45, speed_m_s=2.0, guidance=guidance)))
    plan = plan_scenario(parse_scenario(bent_case(bend_deg, after=40, guidance=guidance)))
    assume(not plan.open_reason)
    assert plan.final_clearance_m == pytest.approx(straight.final_clearance_m, abs=1e-3)


@settings(max_examples=25, deadline=None)
@given(bend_deg=st.floats(2.0, 45.0), fov_deg=st.floats(65.0, 70.0))
def test_across_a_corner_away_from_the_vehicle_the_course_turns_past_it(bend_deg, fov_deg):
    """"auto" at a corner away from the vehicle: the course is carried across the corner's
    switch (which comes before the corner) but for a small early step, and takes the rest
    of its share at the next one, so the closed-form path comes no nearer the line than at
    that switch but for 10 mm (taking the share at the corner's switch cut toward the corner
    by about 20 mm per degree; carried across with no early step, 2 mm per degree), and
    still ends where the straight wall does."""
    guidance = {"fov_deg": fov_deg, "initial_heading_deg": 20}
    sc = parse_scenario(bent_case(bend_deg, guidance=guidance))
    (corner,) = sc.corner_schedule()
    assert corner.deferred and corner.at_place == corner.place + 1 == 6
    steps = sc.place_course_steps()
    assert steps[6] == pytest.approx(corner.share * math.radians(bend_deg))
    assert steps[5] == pytest.approx(corner.early_share * math.radians(bend_deg))
    assert abs(corner.early_share) < 0.2
    plan = plan_scenario(sc)
    assert not plan.open_reason
    dip = plan.segments[4].clearance_m - closed_form_least_m(sc, plan, 6)
    assert dip < 0.01
    straight = plan_scenario(parse_scenario(long_case(10, speed_m_s=2.0, guidance=guidance)))
    assert plan.final_clearance_m == pytest.approx(straight.final_clearance_m, rel=0.01)


@pytest.mark.parametrize(("fov_deg", "bend_deg"), [(70, 20), (70, 60), (60, 45), (50, 20),
                                                 (50, 45)])
def test_auto_takes_the_share_where_the_path_comes_least_near_the_line(monkeypatch, fov_deg,
                                                                       bend_deg):
    """Of the schedules (the share at the corner's switch, at the next, or split between
    them), auto takes the one whose closed-form path comes least near the line: never
    nearer than the share taken at the corner's switch, nor than the share carried whole
    to the next switch. Where the carried path dips (a sharp corner, a narrow field of
    view) the split keeps it farther out: at 50 deg, 45 deg, 3.09 m against 2.07 m at the
    corner's switch and 2.00 m carried."""
    guidance = {"fov_deg": fov_deg, "initial_heading_deg": 20}
    sc = parse_scenario(bent_case(bend_deg, guidance=guidance))
    auto = closed_form_least_m(sc, plan_scenario(sc), 6)
    (corner,) = sc.corner_schedule()
    assert corner.deferred
    monkeypatch.setattr(corners, "_best_split", lambda *a, **k: None)
    config._corner_schedule.cache_clear()        # solved again with the patch
    carried = closed_form_least_m(sc, plan_scenario(sc), 6)
    assert auto >= carried - 1e-12
    monkeypatch.setattr(corners, "_deferred", lambda *a, **k: None)
    config._corner_schedule.cache_clear()
    (at_switch,) = sc.corner_schedule()
    assert not at_switch.deferred
    assert auto >= closed_form_least_m(sc, plan_scenario(sc), 6) - 1e-12
    if (fov_deg, bend_deg) == (50, 45):
        assert auto > 3.0 > 2.1 > carried


def _truth_least_m(truth, line, t_from_s: float, mode: str = "OFFBOARD") -> float:
    """The least true distance from the line in a stub's --truth CSV from ``t_from_s`` on."""
    import csv
    with open(truth, newline="") as f:
        return min(line.clearance_m(float(x["north_m"]), float(x["east_m"]))
                   for x in csv.DictReader(f) if float(x["t_s"]) >= t_from_s
                   and x["mode"] == mode)


@pytest.mark.parametrize(("bend_deg", "failed"), [(20.0, 5), (20.0, 6), (45.0, 6)])
def test_a_failed_beacon_at_a_corner_away_takes_a_split_solved_for_it(tmp_path, bend_deg,
                                                                       failed):
    """The paper's Case 3 at a corner away from the vehicle. Every failed beacon moves the
    switch that crosses the corner: with the corner's first beacon (6) failed it comes where
    the switch onto 6 would have, before the corner; with the one before the corner (5)
    failed, a segment earlier still. The crossing takes an early share solved for that
    flight (``CornerTurn.if_skipped``) and the switch after it the rest
    (``CornerTurn.after_skip``): in closed form the flight never comes nearer the line than
    with none failed, but for 10 mm (taking the corner's whole share at the crossing, it
    came 0.41 m nearer at 20 deg with 6 failed, 1.22 m at 45 deg; with 5 failed it converged
    0.45 m nearer the wall), and converges to the same clearance within 1 %. Against the stub
    too."""
    doc = bent_case(bend_deg, after=10)
    sc = parse_scenario(doc)
    (corner,) = sc.corner_schedule()
    places = {p for p, _ in corner.if_skipped}
    assert {5, 6} <= places and (4 in places) is (bend_deg == 20.0)   # 45: 6 behind then
    assert {(p, q) for p, q, _ in corner.after_skip} == (
        {(4, 6), (5, 7)} if bend_deg == 20.0 else {(5, 7)})
    whole = plan_scenario(sc)
    plan = plan_scenario(sc, frozenset({failed}))
    assert not plan.open_reason and len(plan.segments) == 14
    assert plan.final_clearance_m == pytest.approx(whole.final_clearance_m, rel=0.01)
    assert closed_form_least_m(sc, plan, 4) > closed_form_least_m(sc, whole, 4) - 0.01
    doc["sim"] = {**doc.get("sim", {}), "failed_beacons": [failed]}
    truth = tmp_path / "truth.csv"
    r, d = simulate(write_yaml(tmp_path, doc), "--truth", str(truth))
    assert d["outcome"] == "completed", r.stderr
    ids = [b["id"] for b in doc["beacons"]]
    assert [s["from_beacon"] for s in d["switches"]] == [i for i in ids if i != failed]
    assert d["final_clearance_m"] == pytest.approx(plan.final_clearance_m, rel=0.02)
    # the log says the steps the flight took, not the corner's plan for a flight with none
    crossing = f"switch: beacon {failed - 1} -> {failed + 1}, segment {failed}"
    assert crossing in r.stderr and "(a beacon passed over here)" in r.stderr
    assert (f"switch: beacon {failed + 1} -> {failed + 2}" in r.stderr
            and "(a beacon passed over at the switch before)" in r.stderr)
    t_4 = next(s["t_s"] for s in d["switches"] if s["to_beacon"] == 4)
    assert _truth_least_m(truth, BrokenLine.of(sc.frames), t_4) > (
        closed_form_least_m(sc, plan, 4) - 0.05)


def test_a_virtual_failed_beacon_flies_as_the_stubs_failed_one(tmp_path):
    """``sensor.virtual_failed_beacons`` (the virtual camera never sees it), flown against
    the stub: the same flight as ``sim.failed_beacons``, every beacon but it in order, ending
    where the closed form without it does; the form the SITL test flies it in."""
    doc = bent_case(20.0, after=10, sensor={"source": "virtual", "virtual_failed_beacons": [6]})
    sc = parse_scenario(doc)
    r, d = simulate(write_yaml(tmp_path, doc))
    assert d["outcome"] == "completed" and "skipped beacon 6, never seen" in r.stderr, r.stderr
    ids = [b["id"] for b in doc["beacons"]]
    assert [s["from_beacon"] for s in d["switches"]] == [i for i in ids if i != 6]
    assert d["final_clearance_m"] == pytest.approx(
        plan_scenario(sc, frozenset({6})).final_clearance_m, rel=0.02)


@pytest.mark.parametrize("bend_deg", [20.0, 45.0])
def test_two_failed_beacons_at_a_corner_keep_the_course_out(bend_deg):
    """The corner's first beacon (6) and its third (8) failed: nothing is solved for that
    flight, and the second switch that passes over a beacon takes the steps between, as if
    the first had not failed: the course stays out from the wall (it ends 6.4 m and 12 m
    out), never nearer the line than with none failed; the step solved for beacon 8's
    switch, taken at beacon 9's instead, ended 1.5 m and 1.2 m from the wall."""
    sc = parse_scenario(bent_case(bend_deg, after=10))
    whole = plan_scenario(sc)
    plan = plan_scenario(sc, frozenset({6, 8}))
    assert not plan.open_reason
    assert plan.final_clearance_m > whole.final_clearance_m + 1.0
    assert closed_form_least_m(sc, plan, 4) > closed_form_least_m(sc, whole, 4) - 0.01


def test_a_step_after_a_switch_that_passed_over_one_beacon():
    """``switch_step_rad``: the step of ``after`` only at a switch that passes over none,
    after one that passed over that beacon alone; else the place's own."""
    steps, after = (0.0, 0.1, 0.2, 0.3), {(1, 3): 0.5}
    assert corners.switch_step_rad(steps, {}, 3, 3, after, 1) == 0.5
    assert corners.switch_step_rad(steps, {}, 3, 3, after, -1) == 0.3
    assert corners.switch_step_rad(steps, {}, 3, 3, after, 2) == 0.3
    assert corners.switch_step_rad(steps, {}, 2, 3, after, 1) == pytest.approx(0.5)  # 2 + 3


def test_a_failed_beacon_before_a_corner_toward_the_vehicle(tmp_path):
    """The beacon before a corner toward the vehicle failed: the switch that crosses the
    corner comes where the one onto the failed beacon would have, earlier; the share solved
    for that switch keeps the clearance within 1 % (the share meant for the corner's own
    switch ended 1.6 m farther out). Against the stub too."""
    doc = bent_case(-20.0)
    sc = parse_scenario(doc)
    (corner,) = sc.corner_schedule()
    assert corner.if_skipped[0][0] == 4 and not corner.deferred
    plan = plan_scenario(sc, frozenset({5}))
    assert plan.final_clearance_m == pytest.approx(plan_scenario(sc).final_clearance_m, rel=0.01)
    doc["sim"] = {**doc.get("sim", {}), "failed_beacons": [5]}
    r, d = simulate(write_yaml(tmp_path, doc))
    assert d["outcome"] == "completed", r.stderr
    assert [s["from_beacon"] for s in d["switches"]] == [1, 2, 3, 4, 6, 7, 8, 9, 10]
    assert d["final_clearance_m"] == pytest.approx(plan.final_clearance_m, rel=0.02)


def test_toward_the_vehicle_the_share_is_taken_at_the_corners_switch():
    """A corner toward the vehicle does not dip when the course turns at its switch; carried
    across it, the course would close on the new wall."""
    (corner,) = parse_scenario(bent_case(-20.0)).corner_schedule()
    assert not corner.deferred and 0.5 < corner.share < 1.0


def test_a_corner_turns_the_short_way_round():
    """A wall along 170 deg turning to -170 deg turns by +20 deg, not -340: the heading in
    the new frame, the core's and the closed form's alike."""
    assert switch_heading_rad(0.0, 1, math.radians(170.0), math.radians(-170.0),
                              math.radians(10.0)) == pytest.approx(math.radians(10.0))
    a = WallFrame((0.0, 0.0), math.radians(170.0), 1)
    b = WallFrame((-10.0, 0.0), math.radians(-170.0), 1)
    core = SequentialPN(a, [0, 1], math.radians(70.0), initial_alpha_rad=0.0,
                        frames=(a, b), course_steps_rad=(0.0, math.radians(10.0)))
    yaw = math.radians(170.0)
    core.step(BearingSample(0.0, yaw, {0: math.radians(10.0)}))
    c = core.step(BearingSample(0.02, yaw, {0: math.radians(71.0), 1: math.radians(30.0)}))
    assert c.active_beacon == 1 and c.alpha_rad == pytest.approx(math.radians(10.0))
    assert c.course_rad == pytest.approx(math.radians(180.0), abs=1e-12) or \
        c.course_rad == pytest.approx(math.radians(-180.0), abs=1e-12)


def test_a_corner_turn_fraction_takes_0_to_1_and_nothing_else(tmp_path):
    for fraction, code in ((0.0, 0), (1.0, 0), ("auto", 0), (1.2, 2), (-0.1, 2), ("most", 2),
                           (None, 2)):
        doc = bent_case(15.0, guidance={"fov_deg": 70, "initial_heading_deg": 20,
                                        "corner_turn_fraction": fraction})
        r = run_cli("plan", str(write_yaml(tmp_path, doc)))
        assert r.returncode == code, (fraction, r.stderr)
        assert "Traceback" not in r.stderr
        if code:
            assert "guidance.corner_turn_fraction" in r.stderr


def test_a_broken_lines_flight_is_plotted_unrolled_in_its_pieces_frames(tmp_path):
    """`simulate --plot` across a corner draws what flew: the line unrolled (the beacons 5 m
    apart along it), the clearance to the nearest piece (the stub's own truth), the heading
    and the look angle in the active beacon's piece's frame (the law's: inside the field of
    view, converging to the new wall), the closed form mapped piece by piece."""
    from companion.commands.cli import _companion_factory
    from companion.commands.plot import flight_series
    from companion.flight.simulate import simulate as fly

    sc = load_scenario(write_yaml(tmp_path, bent_case(20.0)))
    plan = plan_scenario(sc)
    report = fly(sc, _companion_factory(sc, lambda line: None), keep_rows=100_000)
    assert report.outcome == "completed"
    series = flight_series(sc, report, plan)
    assert series["beacon_along"] == pytest.approx([5.0 * k for k in range(10)], abs=1e-9)
    rows = [r for r in report.truth if r["mode"] == "OFFBOARD"]
    assert series["clearance"] == pytest.approx([float(r["clearance_m"]) for r in rows],
                                                abs=1e-6)
    fov = math.degrees(sc.guidance.fov_rad)
    assert all(-1.0 < a < fov + 1.0 for a in series["look"])
    moving = [a for a, k in zip(series["alpha"], series["segment"], strict=True) if 1 <= k < 10]
    assert max(abs(a) for a in moving[-20:]) < 0.2          # the new wall's heading
    assert max(abs(a) for a in moving) < 25.0
    assert series["plan_clearance"][-1] == pytest.approx(plan.final_clearance_m, abs=1e-6)
    assert series["plan_along"][-1] > 40.0


def test_a_plan_with_no_beacon_failed_solves_no_contingencies():
    """Without failed beacons `plan` asks for the corners' own shares alone (the shares of
    flights that pass over a failed beacon are half the work on a winding path): they are
    the full schedule's, and once the full one is solved (a flight asked for it) it serves
    the plan too."""
    sc = parse_scenario(bent_case(20.0, after=10))
    own = sc.corner_schedule(contingencies=False)
    full = sc.corner_schedule()
    assert own is not full and len(own) == len(full) == 1
    assert any(c.if_skipped for c in full) and not any(c.if_skipped or c.after_skip
                                                       for c in own)
    strip = [(c.place, c.turn_rad, c.share, c.at_place, c.early_share, c.fallback)
             for c in full]
    assert [(c.place, c.turn_rad, c.share, c.at_place, c.early_share, c.fallback)
            for c in own] == strip
    assert sc.corner_schedule(contingencies=False) is full       # the full one serves
    config._corner_schedule.cache_clear()
    plan = plan_scenario(sc)
    assert plan.corners == own                                    # solved without them
    assert plan_scenario(sc, frozenset({6})).corners == full


@given(st.lists(st.lists(st.one_of(st.floats(-2.0, 2.0), st.just(0.0), st.just(math.nan),
                                   st.just(math.inf)), min_size=17, max_size=17),
                min_size=1, max_size=12))
def test_a_grid_pass_brackets_every_row_as_it_would_alone(rows):
    """The root search's grid pass, all rows at once (``corners._brackets``), gives each row
    what the one-row rule (``corners._bracket``) gives it: nothing finite, the point nearest
    the target, or the two points around the first change of sign among its finite points
    (rows with gaps of non-finite points between finite ones too)."""
    import numpy as np
    d = np.array(rows, dtype=float)
    f = np.linspace(0.0, 1.0, d.shape[1]) + np.arange(len(d))[:, None]
    kind, at, d_at = corners._brackets(f, d)
    for i in range(len(d)):
        alone = corners._bracket(f[i], d[i])
        if alone is None:
            assert kind[i] == 0
        elif isinstance(alone, float):
            assert kind[i] == 1 and at[i, 0] == alone
        else:
            assert kind[i] == 2 and (*at[i], *d_at[i]) == alone
