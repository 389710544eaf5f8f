"""A vehicle whose velocity lags its setpoint (first order, tau): the course loop and the
velocity lead keep the flight on the closed form. The vehicle model here is independent of
the stub's: explicit sub-stepping of v' = (v_cmd - v) / tau, 50 Hz commands, zero-order hold.
"""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.core.analysis import Layout, chain
from companion.core.geometry import WallFrame, relative_bearing
from companion.core.guidance import BearingSample, SequentialPN, velocity_setpoint_ned

SIGMA70 = math.radians(70)
BEACONS = {i + 1: (7.0 + 5.0 * i, 0.0) for i in range(5)}
FRAME = WallFrame.from_line(BEACONS[1], BEACONS[5], (0.0, -1.0))
SPEED = 2.0
DT = 0.02          # command period
SUB = 20           # model sub-steps per command


def _fly(tau_s: float, alpha1_deg: float, course_ki: float, lead_tau_s: float) -> float:
    """Final clearance (m) of a flight of the case-1 layout, starting at rest."""
    core = SequentialPN(FRAME, list(BEACONS), SIGMA70, course_ki_1_s=course_ki)
    yaw = FRAME.wall2ned_angle(math.radians(alpha1_deg))
    p, v = [0.0, -1.0], [0.0, 0.0]
    t = 0.0
    for _ in range(3000):
        speed = math.hypot(*v)
        course = math.atan2(v[1], v[0]) if speed > 0.5 * SPEED else None
        seen = {}
        for i, b in BEACONS.items():
            br = relative_bearing(tuple(p), yaw, b)
            if abs(br) < SIGMA70 + math.radians(10):
                seen[i] = br
        cmd = core.step(BearingSample(t, yaw, seen, course))
        if cmd.done:
            return FRAME.ned2wall(*p)[1]
        vc = velocity_setpoint_ned(cmd.course_rad, cmd.course_rate_rad_s, SPEED, lead_tau_s)
        h = DT / SUB
        for _ in range(SUB):
            if tau_s > 0.0:
                k = h / tau_s
                v = [v[0] + (vc[0] - v[0]) * k, v[1] + (vc[1] - v[1]) * k]
            else:
                v = list(vc)
            p = [p[0] + v[0] * h, p[1] + v[1] * h]
            yaw += cmd.yaw_rate_rad_s * h
        t += DT
    raise AssertionError("flight did not complete")


def _ideal(alpha1_deg: float) -> float:
    lay = Layout(tuple(BEACONS), tuple(5.0 * i for i in range(5)), -7.0, 1.0, SIGMA70)
    return float(chain(lay, math.radians(alpha1_deg)).clearance_m[-1])


@given(st.floats(0.1, 0.8), st.floats(5.0, 40.0))
def test_the_course_loop_holds_the_closed_form_under_lag(tau_s, alpha1_deg):
    ideal = _ideal(alpha1_deg)
    assert _fly(tau_s, alpha1_deg, course_ki=2.0, lead_tau_s=0.0) == pytest.approx(ideal, rel=0.02)


@given(st.floats(0.1, 0.8), st.floats(5.0, 40.0))
def test_a_known_lag_is_cancelled_by_the_velocity_lead(tau_s, alpha1_deg):
    ideal = _ideal(alpha1_deg)
    assert _fly(tau_s, alpha1_deg, course_ki=0.0, lead_tau_s=tau_s) == pytest.approx(ideal, rel=0.02)


def test_without_either_the_lag_costs_clearance():
    """The reason for both: uncompensated, a 0.5 s lag adds about 10 % clearance."""
    ideal = _ideal(20.0)
    off = _fly(0.5, 20.0, course_ki=0.0, lead_tau_s=0.0)
    assert off > ideal * 1.05
    assert abs(_fly(0.5, 20.0, 2.0, 0.0) - ideal) < 0.2 * (off - ideal)


def test_the_course_loop_leaves_an_ideal_vehicle_alone():
    assert _fly(0.0, 20.0, 2.0, 0.0) == pytest.approx(_fly(0.0, 20.0, 0.0, 0.0), rel=1e-3)


def test_lead_for_a_steady_turn():
    """v_cmd = v_d + tau v_d': a first-order lag then flies the desired course exactly."""
    tau, rate, c0 = 0.4, 0.3, 0.2
    for lead, expect_lag in ((tau, 0.0), (0.0, tau * rate)):
        v = list(velocity_setpoint_ned(c0, rate, SPEED, lead))
        h, t = 1e-4, 0.0
        while t < 10 * tau:
            vc = velocity_setpoint_ned(c0 + rate * t, rate, SPEED, lead)
            v = [v[0] + (vc[0] - v[0]) * h / tau, v[1] + (vc[1] - v[1]) * h / tau]
            t += h
        lag = (c0 + rate * t) - math.atan2(v[1], v[0])
        assert lag == pytest.approx(expect_lag, abs=2e-3)
