"""The virtual camera (``sensor.source: virtual``): bearings from the autopilot's own
position and yaw and the beacon map, for flying a SITL that has no beacon camera."""

import math

from hypothesis import given
from hypothesis import strategies as st

from companion.adapters.bearings import MAX_POSITION_AGE_S, MAX_POSITION_EXTRAPOLATION_S, VirtualBearings
from companion.adapters.link import Attitude, Position
from companion.core.beacon_index import BeaconIndex

BEACONS = {1: (7.0, 0.0), 2: (12.0, 0.0), 3: (17.0, 0.0), 4: (2.0, 8.0)}
#: the layout as the virtual camera knows it: within range of everything here
INDEX = BeaconIndex(list(BEACONS), list(BEACONS.values()), range_m=100.0)


def _expected(n, e, yaw, half_fov):
    """Clockwise-positive relative bearings in (-pi, pi], by complex numbers."""
    out = {}
    for bid, (bn, be) in BEACONS.items():
        rel = complex(bn - n, be - e) * complex(math.cos(-yaw), math.sin(-yaw))
        b = math.atan2(rel.imag, rel.real)
        if abs(b) < half_fov:
            out[bid] = b
    return out


@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-3, 3), st.floats(-3, 3),
       st.floats(-math.pi, math.pi), st.floats(0.0, MAX_POSITION_AGE_S - 1e-6),
       st.floats(0.3, 1.5))
def test_bearings_from_the_position_carried_to_the_attitude_time(n, e, vn, ve, yaw, age_s,
                                                                  half_fov):
    """A LOCAL_POSITION_NED ``age_s`` older than the ATTITUDE: the bearings are those seen
    from the position moved on with its velocity for that age (at most 0.1 s)."""
    src = VirtualBearings(INDEX, half_fov)
    src.feed(Position(10.0, (n, e, -2.0), (vn, ve, 0.0)))
    src.feed(Attitude(10.0 + age_s, yaw, 0.0))
    dt = min(age_s, MAX_POSITION_EXTRAPOLATION_S)
    want = _expected(n + vn * dt, e + ve * dt, yaw, half_fov)
    t_s, got = src.sample(10.0 + age_s, 0.5)
    assert t_s == 10.0 + age_s and src.samples == 1
    near_edge = {b for d in (want, got) for b, x in d.items() if abs(abs(x) - half_fov) < 1e-9}
    assert set(got) - near_edge == set(want) - near_edge
    for bid in set(got) & set(want):
        assert abs(math.remainder(got[bid] - want[bid], 2 * math.pi)) < 1e-9


def test_no_position_no_bearings():
    src = VirtualBearings(INDEX, 1.0)
    src.feed(Attitude(1.0, 0.0, 0.0))
    assert src.samples == 0 and src.sample(1.0, 0.5) is None


def test_a_stale_position_gives_no_bearings():
    """LOCAL_POSITION_NED stopped (the estimate failed): after MAX_POSITION_AGE_S no new
    sample, so the newest one ages and the companion's stale-bearing hold takes over."""
    src = VirtualBearings(INDEX, 1.2)
    src.feed(Position(1.0, (0.0, -1.0, -2.0), (2.0, 0.0, 0.0)))
    for k in range(30):                          # ages 0.01, 0.03, ... 0.59 s
        src.feed(Attitude(1.01 + 0.02 * k, 0.3, 0.0))
    assert src.samples == 15                     # up to the age of 0.29 s
    assert src.sample(1.6, 0.5)[0] == 1.01 + 0.02 * 14
    assert src.sample(2.0, 0.5) is None


def test_a_virtual_failed_beacon_is_never_seen():
    """``sensor.virtual_failed_beacons``: the paper's Case 3 on an autopilot's SITL. The
    failed place is never reported; the others are, as without it."""
    whole, failed = VirtualBearings(INDEX, 1.5), VirtualBearings(INDEX, 1.5, frozenset({1}))
    for src in (whole, failed):
        src.feed(Position(1.0, (0.0, -1.0, -2.0), (0.0, 0.0, 0.0)))
        src.feed(Attitude(1.0, 0.0, 0.0))
    got, want = failed.sample(1.0, 0.5)[1], whole.sample(1.0, 0.5)[1]
    assert 2 in want and set(got) == set(want) - {2}
    assert all(got[b] == want[b] for b in got)
