"""The closed-form chain against an independent fine-step integration with the core in the loop."""

import math

from hypothesis import given

from companion.core.analysis import chain
from companion.core.guidance import EventKind, SequentialPN
from tests.kinematics import fly
from tests.layouts import cases


def _fly_case(case, dt_s=5e-3):
    beacons, start = case.ned()
    frame = case.frame()
    core = SequentialPN(frame, list(beacons), case.sigma_max_rad)
    yaw0 = frame.wall2ned_angle(case.alpha1)
    return frame, fly(core, beacons, start, yaw0, 2.0, dt_s=dt_s)


@given(cases())
def test_every_segment_matches_closed_form(case):
    frame, flight = _fly_case(case)
    c = chain(case.layout(), case.alpha1)
    assert flight.completed
    ends = [s for s in flight.switches if s.kind in (EventKind.SEGMENT_SWITCH, EventKind.COMPLETE)]
    assert len(ends) == len(case.xs)
    for k, s in enumerate(ends):
        _, y = frame.ned2wall(*s.pos_ned_m)
        assert abs(y - c.clearance_m[k]) < 1e-4, (k, y, c.clearance_m[k])
        assert abs(s.alpha_rad - c.alpha_f_rad[k]) < 1e-4, (k, s.alpha_rad, c.alpha_f_rad[k])
        assert s.from_beacon == k + 1


def test_paper_case1_segments_match_closed_form_tightly():
    from tests.layouts import Case

    case = Case(7.0, (5.0,) * 4, 1.0, math.radians(70), 0.0, 0.0, 1)
    case = Case(7.0, (5.0,) * 4, 1.0, math.radians(70),
                math.radians(20) / (math.radians(70) + case.theta1), 0.0, 1)
    frame, flight = _fly_case(case, dt_s=1e-3)
    c = chain(case.layout(), case.alpha1)
    ends = [s for s in flight.switches if s.kind in (EventKind.SEGMENT_SWITCH, EventKind.COMPLETE)]
    ys = [frame.ned2wall(*s.pos_ned_m)[1] for s in ends]
    assert max(abs(a - b) for a, b in zip(ys, c.clearance_m, strict=True)) < 1e-6
    # The whole case-1 flight takes 13-14 s at 2 m/s (paper, Fig. 6).
    assert 13.0 < flight.t_s < 14.0
