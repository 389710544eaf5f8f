"""The guidance core's behaviour: switching, failed and lost beacons, noise, phases."""

import math
import random

import pytest

from companion.core.analysis import Layout, chain
from companion.core.geometry import WallFrame
from companion.core.guidance import (
    TRANSITIONS,
    BearingSample,
    EventKind,
    IllegalTransition,
    Phase,
    SequentialPN,
    Trigger,
)
from tests.kinematics import bearing, fly

SIGMA70 = math.radians(70)
BEACONS = {i + 1: (7.0 + 5.0 * i, 0.0) for i in range(5)}
FRAME = WallFrame.from_line(BEACONS[1], BEACONS[5], (0.0, -1.0))
YAW0 = FRAME.wall2ned_angle(math.radians(20))


def _core(**kw):
    return SequentialPN(FRAME, list(BEACONS), SIGMA70, **kw)


def test_case3_failed_beacon_is_skipped():
    seen = {k: v for k, v in BEACONS.items() if k != 3}
    flight = fly(_core(), seen, (0.0, -1.0), YAW0, 2.0, dt_s=2e-3)
    hops = [(s.from_beacon, s.to_beacon) for s in flight.switches
            if s.kind is EventKind.SEGMENT_SWITCH]
    assert hops == [(1, 2), (2, 4), (4, 5)]
    assert flight.completed
    # and it matches the closed form of the layout without B3
    lay = Layout((1, 2, 4, 5), (0.0, 5.0, 15.0, 20.0), -7.0, 1.0, SIGMA70)
    c = chain(lay, math.radians(20))
    ends = [s for s in flight.switches if s.kind in (EventKind.SEGMENT_SWITCH, EventKind.COMPLETE)]
    ys = [FRAME.ned2wall(*s.pos_ned_m)[1] for s in ends]
    assert ys == pytest.approx(list(c.clearance_m), abs=1e-4)


def _sample(p, yaw, t, visible):
    return BearingSample(t, yaw, {i: bearing(p, yaw, BEACONS[i]) for i in visible})


def test_short_dropout_coasts_then_reacquires():
    core = _core(beacon_timeout_s=0.2)
    p = (0.0, -1.0)
    c0 = core.step(_sample(p, YAW0, 0.0, BEACONS))
    assert c0.phase is Phase.TRACKING and c0.active_beacon == 1
    c1 = core.step(_sample(p, YAW0, 0.1, [2, 3]))
    assert c1.phase is Phase.COASTING and c1.active_beacon == 1 and not c1.events
    assert c1.course_rad == pytest.approx(c0.course_rad)
    c2 = core.step(_sample(p, YAW0, 0.15, BEACONS))
    assert c2.phase is Phase.TRACKING and c2.active_beacon == 1


def test_active_beacon_lost_mid_segment_switches_to_next_in_view():
    core = _core(beacon_timeout_s=0.2)
    p = (0.0, -1.0)
    core.step(_sample(p, YAW0, 0.0, BEACONS))
    core.step(_sample(p, YAW0, 0.1, [3, 4]))
    c = core.step(_sample(p, YAW0, 0.31, [3, 4]))
    kinds = [e.kind for e in c.events]
    assert kinds == [EventKind.BEACON_LOST, EventKind.SEGMENT_SWITCH]
    assert c.events[1].from_beacon == 1 and c.events[1].to_beacon == 3
    assert c.active_beacon == 3 and c.segment == 2
    # heading continuous across the switch (eq. 19)
    assert c.alpha_rad == pytest.approx(math.radians(20))


def test_nothing_in_view_searches_with_heading_held_then_acquires():
    """Nothing in view: the heading held. The first beacon is waited for
    ``beacon_timeout_s`` from the first sample; after that the first in view is taken
    (the paper's Case 3: beacon 1 failed)."""
    core = _core(beacon_timeout_s=0.2)
    p = (0.0, -1.0)
    c = core.step(_sample(p, YAW0, 0.0, []))
    assert c.phase is Phase.SEARCHING and c.active_beacon is None
    assert c.course_rad == pytest.approx(YAW0) and c.yaw_rate_rad_s == pytest.approx(0.0)
    c = core.step(_sample(p, YAW0, 0.02, [2]))
    assert c.phase is Phase.SEARCHING and c.active_beacon is None
    c = core.step(_sample(p, YAW0, 0.21, [2]))
    assert c.phase is Phase.TRACKING and c.active_beacon == 2
    assert core.skipped == ((1, False),)


def test_a_dropout_of_the_first_beacon_in_the_first_sample_does_not_skip_it():
    """Beacon 1 missing from the first sample only (a camera frame without it): the core
    waits for it, and the flight is the one the layout promises, from beacon 1 (before,
    it started from beacon 2: in 4.4 % of Monte Carlo flights of case 1 with 5 % dropout,
    each ending 1.2 m farther out)."""
    core = _core(beacon_timeout_s=0.2)
    p = (0.0, -1.0)
    c = core.step(_sample(p, YAW0, 0.0, [2, 3, 4]))
    assert c.phase is Phase.SEARCHING and c.active_beacon is None
    c = core.step(_sample(p, YAW0, 0.02, BEACONS))
    assert c.phase is Phase.TRACKING and c.active_beacon == 1 and not core.skipped


def test_a_dropout_of_the_beacon_after_a_failed_one_does_not_skip_it_too():
    """Beacon 2 failed (never reported); as the switch from beacon 1 passes over it, beacon
    3 is missing from that one sample (a dropout) while 4 is in view: the core waits for 3,
    which was in view a moment ago, instead of passing over it too (it used to: the flight
    ended beacon_skipped, 3 named as seen, in one of four batch flights at 3 % dropout)."""
    core = _core(beacon_timeout_s=0.2)
    p = (0.0, -1.0)
    c = core.step(_sample(p, YAW0, 0.0, [1, 3, 4]))
    assert c.active_beacon == 1
    core.step(_sample(p, YAW0, 0.02, [1, 3, 4]))
    # beacon 1 past the field of view: its line of sight turned so far that the law's look
    # angle, alpha - theta (the heading the PN update gives, not the nose's), is past 70 deg
    at_fov = {1: FRAME.look2bearing(math.radians(86.0)), 4: bearing(p, YAW0, BEACONS[4])}
    c = core.step(BearingSample(0.04, YAW0, at_fov))
    assert c.look_rad >= SIGMA70
    assert c.phase is Phase.SEARCHING and c.active_beacon == 1
    c = core.step(_sample(p, YAW0, 0.06, [3, 4]))
    assert c.active_beacon == 3 and core.skipped == ((2, False),)


def test_last_beacon_lost_completes():
    core = SequentialPN(FRAME, [1, 2], SIGMA70, beacon_timeout_s=0.1)
    p = (0.0, -1.0)
    core.step(_sample(p, YAW0, 0.0, [1, 2]))
    core.step(_sample(p, YAW0, 0.05, [2]))
    c = core.step(_sample(p, YAW0, 0.2, [2]))
    assert c.active_beacon == 2
    core.step(_sample(p, YAW0, 0.25, []))
    c = core.step(_sample(p, YAW0, 0.4, []))
    assert c.done and [e.kind for e in c.events] == [EventKind.BEACON_LOST, EventKind.COMPLETE]


def test_transition_table_rejects_illegal():
    assert (Phase.COMPLETE, Trigger.ACQUIRED) not in TRANSITIONS
    core = _core()
    with pytest.raises(IllegalTransition):
        core._go(Trigger.REACQUIRED)  # READY --reacquired--> is not in the table


def test_yaw_rate_steers_nose_to_course():
    core = _core(yaw_gain_1_s=4.0)
    p = (0.0, -1.0)
    c = core.step(_sample(p, YAW0 + 0.1, 0.0, BEACONS))
    # first sample: alpha_1i taken from the yaw, so no error; feed a yaw off the course
    c = core.step(_sample(p, c.course_rad - 0.05, 0.02, BEACONS))
    assert c.yaw_rate_rad_s == pytest.approx(4.0 * 0.05, abs=0.02)


def _fly_50hz(noise_rad: float, seed: int):
    """50 Hz zero-order-hold flight of the paper's kinematics with noisy bearings."""
    rng = random.Random(seed)
    core = _core()
    p, yaw, t, dt = (0.0, -1.0), YAW0, 0.0, 0.02
    max_rate = 0.0
    while t < 40.0:
        bs = {i: bearing(p, yaw, b) + rng.gauss(0.0, noise_rad) for i, b in BEACONS.items()}
        bs = {i: b for i, b in bs.items() if abs(b) < math.radians(80)}
        cmd = core.step(BearingSample(t, yaw, bs))
        if cmd.done:
            return FRAME.ned2wall(*p)[1], cmd, max_rate
        max_rate = max(max_rate, abs(cmd.yaw_rate_rad_s))
        yaw = cmd.course_rad
        p = (p[0] + 2.0 * dt * math.cos(yaw), p[1] + 2.0 * dt * math.sin(yaw))
        t += dt
    raise AssertionError("flight did not complete")


@pytest.mark.parametrize("seed", range(8))
def test_one_degree_noise_at_50hz_is_stable(seed):
    clean, clean_cmd, _ = _fly_50hz(0.0, 0)
    noisy, cmd, max_rate = _fly_50hz(math.radians(1.0), seed)
    assert cmd.segment == clean_cmd.segment == 5
    assert abs(noisy - clean) < 0.05 * clean
    assert abs(cmd.alpha_rad) < math.radians(3.0)   # still converged toward the wall
    assert max_rate < 0.6                          # no divergence in the rate command
