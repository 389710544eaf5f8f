"""A refused command ends the flight with the autopilot's own words (companion.core.refusal):
the COMMAND_ACK comes first and its STATUSTEXT may follow, so it is waited for a moment."""

from pymavlink.dialects.v20 import common as M

from companion.core.refusal import REASON_MAX_AGE_S, REASON_WAIT_S, Refusals

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def _refused_at(wall_s: float) -> Refusals:
    r = Refusals()
    r.acked(ARM, wall_s)
    r.refuse("arming", "MAV_RESULT_FAILED", wall_s + 0.02, ARM)   # seen at the next tick
    return r


def test_nothing_is_due_without_a_refusal():
    r = Refusals()
    r.warning(1.0, "PreArm: Need Position Estimate")
    assert r.due(100.0) is None and not r.pending
    r.refuse("arming", "MAV_RESULT_FAILED", 100.0)
    assert r.pending


def test_the_reason_that_follows_the_ack_is_waited_for():
    r = _refused_at(100.0)
    assert r.due(100.0 + 0.5 * REASON_WAIT_S) is None          # nothing said yet: wait
    r.warning(100.0 + 0.5 * REASON_WAIT_S, "PreArm: Need Position Estimate")
    exc = r.due(100.0 + 0.5 * REASON_WAIT_S)
    assert exc.reason == "PreArm: Need Position Estimate"
    assert str(exc) == ('autopilot rejected arming: MAV_RESULT_FAILED (it said: '
                        '"PreArm: Need Position Estimate")')


def test_without_a_reason_the_refusal_is_due_after_the_wait():
    r = Refusals()
    r.warning(100.0 - REASON_MAX_AGE_S - 0.1, "an old, unrelated warning")
    r.acked(ARM, 100.0)
    r.refuse("arming", "MAV_RESULT_FAILED", 100.0, ARM)
    assert r.due(100.0 + REASON_WAIT_S - 0.01) is None
    exc = r.due(100.0 + REASON_WAIT_S + 0.01)
    assert exc.reason == "" and str(exc) == "autopilot rejected arming: MAV_RESULT_FAILED"


def test_the_wait_dates_from_the_ack_not_from_when_the_refusal_was_seen():
    r = Refusals()
    r.acked(ARM, 100.0)
    r.refuse("arming", "MAV_RESULT_FAILED", 100.0 + REASON_WAIT_S, ARM)
    assert r.due(100.0 + REASON_WAIT_S + 0.01) is not None


def test_a_reason_just_before_the_ack_counts_and_repeats_are_said_once():
    r = Refusals()
    for t in (99.0, 99.5):
        r.warning(t, "PreArm: Gyros inconsistent")
    r.acked(ARM, 100.0)
    r.refuse("arming", "MAV_RESULT_FAILED", 100.0, ARM)
    r.warning(100.05, "PreArm: Compass not calibrated")
    assert r.due(100.05).reason == "PreArm: Gyros inconsistent; PreArm: Compass not calibrated"


def test_only_the_first_refusal_counts():
    r = Refusals()
    r.refuse("GUIDED", "HEARTBEAT still shows LOITER after 5 s", 100.0)
    r.refuse("arming", "MAV_RESULT_FAILED", 100.1, ARM)
    assert r.due(100.0 + REASON_WAIT_S + 0.01).command == "GUIDED"
