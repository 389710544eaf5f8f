"""A refused command ends the flight with the autopilot's own words (runner._refuse): the
COMMAND_ACK comes first, its STATUSTEXT may follow; both are waited for a short while."""

from types import SimpleNamespace

import pytest
from pymavlink.dialects.v20 import common as M

from companion.config import load_scenario
from companion.errors import AutopilotRejected
from companion.link import StatusText
from companion.runner import REASON_MAX_AGE_S, REASON_WAIT_S, Companion
from tests.helpers import case1, write_yaml

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


class _Clock:
    def __init__(self):
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def _companion(tmp_path, clock):
    link = SimpleNamespace(pending=lambda: False, rx_ns=1, sent_setpoints=0)
    source = SimpleNamespace(separate=False, samples=0, rx_ns=None)
    return Companion(load_scenario(write_yaml(tmp_path, case1())), link, source,
                     log=lambda s: None, clock=clock)


def _refused_at(c, clock, t_s):
    clock.now_s = t_s
    c._ack_wall_s[ARM] = t_s
    c._refuse("arming", "MAV_RESULT_FAILED", ARM)


def test_the_reason_that_follows_the_ack_is_waited_for(tmp_path):
    clock = _Clock()
    c = _companion(tmp_path, clock)
    _refused_at(c, clock, 100.0)
    clock.now_s = 100.0 + 0.5 * REASON_WAIT_S
    c._raise_refusal()                                    # nothing said yet: wait
    c._on_text(StatusText(M.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate"))
    with pytest.raises(AutopilotRejected) as exc:
        c._raise_refusal()
    assert exc.value.reason == "PreArm: Need Position Estimate"
    assert str(exc.value) == ('autopilot rejected arming: MAV_RESULT_FAILED (it said: '
                              '"PreArm: Need Position Estimate")')


def test_without_a_reason_the_refusal_ends_the_flight_after_the_wait(tmp_path):
    clock = _Clock()
    c = _companion(tmp_path, clock)
    clock.now_s = 100.0 - REASON_MAX_AGE_S - 0.1
    c._on_text(StatusText(M.MAV_SEVERITY_WARNING, "an old, unrelated warning"))
    clock.now_s = 99.9
    c._on_text(StatusText(M.MAV_SEVERITY_INFO, "info is not a reason"))
    _refused_at(c, clock, 100.0)
    clock.now_s = 100.0 + REASON_WAIT_S - 0.01
    c._raise_refusal()
    clock.now_s = 100.0 + REASON_WAIT_S + 0.01
    with pytest.raises(AutopilotRejected) as exc:
        c._raise_refusal()
    assert exc.value.reason == "" and str(exc.value).endswith("MAV_RESULT_FAILED")


def test_a_reason_just_before_the_ack_counts_and_repeats_are_said_once(tmp_path):
    clock = _Clock()
    c = _companion(tmp_path, clock)
    for t in (99.0, 99.5):
        clock.now_s = t
        c._on_text(StatusText(M.MAV_SEVERITY_CRITICAL, "PreArm: Gyros inconsistent"))
    _refused_at(c, clock, 100.0)
    clock.now_s = 100.05
    c._on_text(StatusText(M.MAV_SEVERITY_WARNING, "PreArm: Compass not calibrated"))
    with pytest.raises(AutopilotRejected) as exc:
        c._raise_refusal()
    assert exc.value.reason == "PreArm: Gyros inconsistent; PreArm: Compass not calibrated"
