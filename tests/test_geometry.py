"""Wall frame, side detection, angle wrapping and bearing <-> look angle (DESIGN section 2)."""

import math

from hypothesis import given
from hypothesis import strategies as st

from companion.core.geometry import (
    PIECE_CELL_M,
    WALL_LEFT,
    WALL_RIGHT,
    BrokenLine,
    WallFrame,
    relative_bearing,
    wrap_pi,
)

angles = st.floats(-math.pi, math.pi, exclude_max=True)
coords = st.floats(-100.0, 100.0)


@given(st.floats(-50.0, 50.0))
def test_wrap_pi_range_and_identity(a):
    w = wrap_pi(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_side_detection_paper_layout():
    # Wall along north at east=0, vehicle west of it heading north: wall on its right.
    f = WallFrame.from_line((7.0, 0.0), (27.0, 0.0), (0.0, -1.0))
    assert f.side == WALL_RIGHT
    assert f.ned2wall(0.0, -1.0) == (-7.0, 1.0)
    g = WallFrame.from_line((7.0, 0.0), (27.0, 0.0), (0.0, 1.0))
    assert g.side == WALL_LEFT
    assert g.ned2wall(0.0, 1.0) == (-7.0, 1.0)


@given(angles, coords, coords, coords, coords, st.sampled_from([1, -1]))
def test_position_round_trip_and_y_positive_on_vehicle_side(az, n0, e0, x, y, side):
    f = WallFrame((n0, e0), az, side)
    n, e = f.wall2ned(x, y)
    x2, y2 = f.ned2wall(n, e)
    assert math.isclose(x2, x, abs_tol=1e-9) and math.isclose(y2, y, abs_tol=1e-9)


@given(angles, st.floats(1.0, 50.0), st.floats(0.1, 20.0), st.sampled_from([1, -1]))
def test_from_line_puts_vehicle_at_positive_y(az, length, offset, side):
    frame = WallFrame((0.0, 0.0), az, side)
    last = frame.wall2ned(length, 0.0)
    veh = frame.wall2ned(-2.0, offset)
    f = WallFrame.from_line((0.0, 0.0), last, veh)
    assert f.side == side
    assert math.isclose(f.ned2wall(*veh)[1], offset, rel_tol=1e-9)


@given(angles, st.sampled_from([1, -1]), st.floats(-1.4, 1.4), st.floats(-1.4, 1.4))
def test_angles_match_conventions(az, side, alpha, theta):
    f = WallFrame((0.0, 0.0), az, side)
    psi = f.wall2ned_angle(alpha)
    lam = f.wall2ned_angle(theta)
    # DESIGN: psi = A - s alpha, lambda = A - s theta, b = s sigma.
    assert math.isclose(wrap_pi(psi - (az - side * alpha)), 0.0, abs_tol=1e-9)
    assert math.isclose(f.ned2wall_angle(psi), alpha, abs_tol=1e-9)
    b = wrap_pi(lam - psi)
    assert math.isclose(f.bearing2look(b), wrap_pi(alpha - theta), abs_tol=1e-9)
    assert math.isclose(f.look2bearing(f.bearing2look(b)), b, abs_tol=1e-12)


@given(angles, st.sampled_from([1, -1]), st.floats(-20, -1), st.floats(0.5, 10),
       st.floats(-1.2, 1.2))
def test_measured_bearing_gives_wall_look_angle(az, side, x, y, alpha):
    # A vehicle at (x, y) with heading alpha sees the beacon at the origin with the
    # bearing whose look angle is alpha - theta, theta = atan2(-y, -x).
    f = WallFrame((5.0, 5.0), az, side)
    pos = f.wall2ned(x, y)
    b = relative_bearing(pos, f.wall2ned_angle(alpha), f.origin_ned_m)
    theta = math.atan2(-y, -x)
    assert math.isclose(wrap_pi(f.bearing2look(b) - (alpha - theta)), 0.0, abs_tol=1e-9)


# --- a broken line's nearest piece: the grid finds what the whole scan finds ---------------
def _polyline(turns_deg, piece_m, side):
    """WallFrames of a path of straight pieces ``piece_m`` long turning by ``turns_deg``
    at each corner (a curve, a zig-zag, parallel runs), starting north from the origin."""
    frames, n, e, az = [], 0.0, 0.0, 0.0
    for turn in (0.0, *turns_deg):
        az += math.radians(turn)
        frames.append(WallFrame((n, e), az, side))
        n, e = n + piece_m * math.cos(az), e + piece_m * math.sin(az)
    return frames


@given(st.lists(st.sampled_from([-20.0, -5.0, -1.0, 0.0, 0.5, 3.0, 15.0, 40.0, 165.0,
                                 -170.0]), min_size=1, max_size=40),
       st.floats(2.0, 200.0), st.sampled_from([WALL_LEFT, WALL_RIGHT]),
       st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=1,
                max_size=8))
def test_the_nearest_piece_is_the_whole_scans_to_the_last_bit(turns, piece_m, side, points):
    """Points near the line (where a flight is) and far from it: the grid's answer equals
    the scan of every piece, distance and piece index, ties to the first piece."""
    line = BrokenLine.of(_polyline(turns, piece_m, side))
    extent = piece_m * (len(turns) + 1)
    for u, v in points:
        for scale in (0.3, 1.0, 3.0):
            n, e = u * extent * scale, v * extent * scale
            assert line.nearest(n, e) == line._nearest_of(range(len(line.frames)), n, e)
    # and along the path itself, a few metres off it, at every corner
    for f in line.frames:
        for dx in (-0.7 * piece_m, 0.0, 0.3 * piece_m, 0.5 * piece_m):
            for dy in (-9.0, -3.0, 0.5, 4.0, 25.0):
                n, e = f.wall2ned(dx, dy)
                assert line.nearest(n, e) == line._nearest_of(range(len(line.frames)), n, e)


@given(st.lists(st.sampled_from([-20.0, -5.0, 0.0, 3.0, 15.0, 40.0, 165.0]), min_size=1,
                max_size=5),
       st.floats(2.0, 50.0), st.sampled_from([WALL_LEFT, WALL_RIGHT]),
       st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=1,
                max_size=20))
def test_many_points_at_once_are_each_points_clearance(turns, piece_m, side, points):
    """``clearances_m`` (numpy, the corner schedule's paths) is ``clearance_m`` point by
    point, within an ulp or two (numpy's hypot is not math's)."""
    import numpy as np
    line = BrokenLine.of(_polyline(turns, piece_m, side))
    extent = piece_m * (len(turns) + 1)
    n = np.array([u * extent for u, _ in points])
    e = np.array([v * extent for _, v in points])
    got = line.clearances_m(n, e)
    want = [line.clearance_m(a, b) for a, b in zip(n.tolist(), e.tolist(), strict=True)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_a_long_curved_lines_nearest_costs_the_same_as_a_short_ones():
    """Cost per tick must not grow with the layout (issue 14): the pieces tried for a
    point beside a 400-piece curve are as few as beside a 4-piece one."""
    for pieces in (4, 400):
        line = BrokenLine.of(_polyline([-0.5] * (pieces - 1), 5.0, WALL_RIGHT))
        tried = [len(line._cells.get((math.floor(n / PIECE_CELL_M), math.floor(e / PIECE_CELL_M)),
                                     line._unbounded))
                 for f in line.frames for n, e in [f.wall2ned(2.5, 3.0)]]
        assert max(tried) <= 20, (pieces, max(tried))
