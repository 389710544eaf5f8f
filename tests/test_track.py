"""The cross-track hold and the velocity-error estimate (companion/core/track.py), against a
small independent integration of a vehicle that flies what it is told, or that flies its
biased velocity estimate."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.core.track import MAX_TRACK_CORRECTION_RAD, TrackHold, VelocityBias

DT = 0.02


def _fly(courses, hold: TrackHold, bias: VelocityBias | None, vel_error=(0.0, 0.0),
         speed=1.0, dt=DT, report_error=(0.0, 0.0)):
    """Integrate a point mass whose true velocity is the command minus ``vel_error`` (an
    autopilot that drives its estimated velocity, true + ``vel_error``, to the command) and
    that reports ``true + report_error`` as its velocity. Returns the cross-track errors and
    the corrections, per tick."""
    pos = [0.0, 0.0]
    vel_true = None                  # over the last tick: what the vehicle reports now
    errors, corrections = [], []
    for k, law in enumerate(courses):
        t = k * dt
        if bias is not None and vel_true is not None:
            bias.feed(t, tuple(pos), (vel_true[0] + report_error[0],
                                      vel_true[1] + report_error[1]))
        course = hold.step(t, law, speed, t, tuple(pos))
        vn, ve = speed * math.cos(course), speed * math.sin(course)
        if bias is not None:
            bn, be = bias.estimate()
            vn, ve = vn + bn, ve + be
        vel_true = (vn - vel_error[0], ve - vel_error[1])
        pos[0] += vel_true[0] * dt
        pos[1] += vel_true[1] * dt
        errors.append(hold.cross_track_m)
        corrections.append(course - law)
    return errors, corrections


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-math.radians(0.3), math.radians(0.3)), min_size=50, max_size=400),
       st.floats(-math.pi, math.pi), st.floats(0.3, 5.0))
def test_a_vehicle_that_flies_what_it_is_told_is_never_corrected(turns, course0, speed):
    """The law's course changes by up to 0.3 deg a tick (Case 1 at 2 m/s: under 0.1 deg),
    and the vehicle holds each command until the next (the stub's ideal vehicle): the
    reference is the vehicle and the velocity-error estimate is zero, so nothing is
    corrected."""
    courses = [course0 + sum(turns[:k]) for k in range(len(turns))]
    for bias in (None, VelocityBias()):
        errors, corrections = _fly(courses, TrackHold(3.0, 1.0), bias, speed=speed)
        assert max(abs(e) for e in errors) < 1e-9
        assert max(abs(c) for c in corrections) < 1e-9


def test_the_velocity_error_of_a_smooth_consistent_estimate_is_small():
    """A real vehicle's velocity is smooth, sampled at its instant: the estimate then errs
    by half a sample of the change (turn rate x speed x dt / 2), here 3 mm/s."""
    bias = VelocityBias(window_s=1.0)
    for k in range(200):
        t = k * DT
        vel = (math.cos(0.3 * t), math.sin(0.3 * t))        # turning at 0.3 rad/s
        pos = (math.sin(0.3 * t) / 0.3, (1.0 - math.cos(0.3 * t)) / 0.3)
        bias.feed(t, pos, vel)
    bn, be = bias.estimate()
    assert math.hypot(bn, be) == pytest.approx(0.3 * 1.0 * DT / 2, rel=0.05)


def test_the_velocity_error_is_the_offset_of_the_reported_velocity():
    bias = VelocityBias(window_s=1.0)
    assert bias.estimate() == (0.0, 0.0)          # nothing seen yet
    for k in range(100):
        t = k * DT
        bias.feed(t, (t * 1.0, 0.0), (1.0 + 0.1, -0.05))
    bn, be = bias.estimate()
    assert math.isclose(bn, 0.1, abs_tol=1e-9) and math.isclose(be, -0.05, abs_tol=1e-9)


def test_the_velocity_error_is_limited():
    bias = VelocityBias(window_s=1.0, max_m_s=0.5)
    for k in range(100):
        bias.feed(k * DT, (0.0, 0.0), (3.0, 4.0))
    assert math.isclose(math.hypot(*bias.estimate()), 0.5)


def test_the_recent_track_sees_a_drift_the_window_mean_hides():
    """A hold that stood still for 0.7 s, then drifted east at 0.3 m/s: over the second
    its track moved 0.09 m/s, over the last 0.3 s it moves the full 0.3 m/s."""
    bias = VelocityBias(window_s=1.0)
    t, east = 0.0, 0.0
    for k in range(151):                      # 3 s, the drift in the last 0.3 s
        t = k * DT
        if t > 2.7 + 1e-9:
            east += 0.3 * DT
        bias.feed(t, (0.0, east), (0.0, 0.0))
    mean = bias.track_velocity()
    recent = bias.track_velocity(0.3)
    assert mean[1] == pytest.approx(0.09, abs=0.01)
    assert recent[1] == pytest.approx(0.3, abs=1e-9) and recent[0] == 0.0
    assert bias.track_velocity(5.0) is None   # longer than what was kept


def test_a_vehicle_right_of_its_path_is_turned_left():
    hold = TrackHold(1.0, 0.0, start_ne_m=(0.0, 0.0))
    hold.step(0.0, 0.0, 1.0)
    course = hold.step(0.1, 0.0, 1.0, 0.1, (0.1, 0.5))    # course north, 0.5 m east: right
    assert hold.cross_track_m == 0.5
    assert course < 0.0                                    # turned toward the west
    assert math.isclose(course, -math.atan2(0.5, 1.0))


def test_the_correction_is_limited():
    hold = TrackHold(10.0, 0.0, start_ne_m=(0.0, 0.0))
    hold.step(0.0, 0.0, 1.0)
    assert hold.step(0.1, 0.0, 1.0, 0.1, (0.1, -5.0)) == MAX_TRACK_CORRECTION_RAD


def test_the_along_track_part_is_dropped():
    """A vehicle behind its reference (it accelerated from rest, say) is not corrected."""
    hold = TrackHold(3.0, 1.0, start_ne_m=(0.0, 0.0))
    hold.step(0.0, 0.5, 1.0)
    course = hold.step(1.0, 0.5, 1.0, 1.0, (0.3 * math.cos(0.5), 0.3 * math.sin(0.5)))
    assert abs(hold.cross_track_m) < 1e-12 and math.isclose(course, 0.5, abs_tol=1e-12)


def test_a_biased_velocity_estimate_is_flown_back_to_the_path():
    """The autopilot drives its estimate, 0.25 m/s off the truth across the path, to the
    command: without the hold the vehicle leaves the path at that rate; with the PI hold
    alone it comes back; with the velocity-error estimate too, it never gets far."""
    courses = [0.3] * 1500                                 # 30 s at 50 Hz
    err = (-0.25 * math.sin(0.3), 0.25 * math.cos(0.3))   # the estimate: 0.25 m/s too far right
    free, _ = _fly(courses, TrackHold(0.0, 0.0), None, vel_error=err)
    assert math.isclose(free[-1], -0.25 * 29.98, rel_tol=1e-3)        # so 7.5 m to the left
    pi_only, _ = _fly(courses, TrackHold(3.0, 1.0), None, vel_error=err)
    assert max(abs(e) for e in pi_only) < 0.1 and abs(pi_only[-1]) < 0.005
    both, _ = _fly(courses, TrackHold(3.0, 1.0), VelocityBias(), vel_error=err,
                   report_error=err)
    assert max(abs(e) for e in both) < 0.1 and abs(both[-1]) < 1e-3


_ANGLE = st.floats(-math.pi, math.pi, allow_nan=False)
_OFFSET = st.floats(-0.5, 0.5, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(azimuth=_ANGLE, side=st.sampled_from([-1, 1]),
       alpha=st.floats(-1.2, 1.2, allow_nan=False), dx=_OFFSET, dy=_OFFSET)
def test_the_hold_never_starts_by_pulling_the_vehicle_toward_the_wall(azimuth, side, alpha,
                                                                        dx, dy):
    """Wherever guidance begins near the start, the first correction turns the course away
    from the wall or not at all; a vehicle on the wall's side of the planned path is steered
    out to it (its reference is the configured start), one beyond it is left where it is.
    And the batch simulator's arrays get the same starts as single positions."""
    from companion.core.geometry import WallFrame
    from companion.core.track import reference_start

    frame = WallFrame((3.0, -2.0), azimuth, side)
    start = frame.wall2ned(-4.0, 1.0)
    vehicle = frame.wall2ned(-4.0 + dx, 1.0 + dy)
    course = frame.wall2ned_angle(alpha)
    ref = reference_start(frame, alpha, start, vehicle)
    hold = TrackHold(start_ne_m=ref)
    turned = hold.step(0.0, course, 1.0, 0.0, vehicle)
    y_rate = lambda c: math.sin(frame.ned2wall_angle(c))      # noqa: E731 (away from the wall)
    assert y_rate(turned) >= y_rate(course) - 1e-12
    wall_side = dy * math.cos(alpha) - dx * math.sin(alpha) < -1e-9
    if wall_side:
        assert ref == start and y_rate(turned) > y_rate(course)
    elif dy * math.cos(alpha) - dx * math.sin(alpha) > 1e-9:
        assert ref == vehicle and turned == course
    import numpy as np
    arrays = reference_start(frame, alpha, start, (np.array([vehicle[0], start[0]]),
                                                   np.array([vehicle[1], start[1]])))
    assert (arrays[0][0], arrays[1][0]) == ref
