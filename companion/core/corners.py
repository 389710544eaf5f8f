# Charter: the course at a corner of a broken beacon line. The heading carried into the new
# piece's frame and the course's steps at the switches (one formula for the core, the plan
# and the batch), and each corner's share of the turn, when and where it is taken, chosen in
# closed form so the clearance the first piece promised is held (an Algorithm 1 at every
# corner). Pure: no I/O; angles in radians.
"""Corners of a broken beacon line: the heading across one, and how much of it to turn.

The law runs per straight piece in that piece's wall frame. At the switch onto a beacon the
wall-frame heading is ``alpha' = alpha + s wrap(A' - A) - step``: the course carried on
(turned by the whole corner, when the switch crosses one) less the course's *step* at that
switch. A corner's share ``f`` of its turn is a step of ``f s wrap(A' - A)``: ``f = 0``
carries the course on, ``f = 1`` snaps it to the new wall. No constant ``f`` holds the
clearance: over corners of -30 to +60 deg and fields of view of 50 to 70 deg (beacons 5 m
apart, case 1's start) the ``f`` that gives the straight wall's clearance back runs from 0.6
to 0.93. :func:`corner_schedule` therefore chooses it per corner: the ``f`` whose closed-form
flight on the new piece, continued straight at its spacing, converges to the clearance the
first piece converges to.

*When* it is taken matters too. The switch onto the corner's beacon comes before the
vehicle reaches the corner, so a course that turns there, at a corner away from the vehicle,
cuts toward the corner: the clearance dipped 0.4 m at a 20 deg corner and 1.5 m at 60 deg.
So at a corner away from the vehicle the course is carried on across the corner's switch and
takes its share at the next one, past the corner (when the new piece has a second beacon and
that share is in closed form); toward the vehicle the share is taken at the corner's switch,
which does not dip. Where the path carried across the corner still comes nearer the line
than the switch (a sharp corner, a narrow field of view: the law's own turn onto the
corner's beacon cuts it), the corner's switch takes a small step too (an *early share*, of
either sign) and the next switch the rest, the early share chosen so the closed-form path
across the corner comes least near the line. The corners are chained in order from the
designed start, as ``plan`` chains them; the flight takes each step on the heading it
actually has at the switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.analysis import HALF_PI, Chain, Layout, chain, converged_clearance_m
from companion.core.geometry import BrokenLine, WallFrame, wrap_pi

#: the share of the turn taken where a corner has no closed-form choice (its beacon out of
#: view or behind the vehicle at the switch in the ideal flight; the flight may still fly
#: it, or hold with a reason): the best single value over the corners measured
#: (docs/long-paths.md)
FALLBACK_FRACTION = 0.75
_GRID = 17          # points per pass; two passes, then the root between the bracketing
_PASSES = 2         # two by linear interpolation: (1/16)^2 of the interval, ~1e-6 in f
#: the heading that counts as converged, with the clearance's geometric tail added
#: (converged_clearance_m's ``tail``: ~1e-9 m, as 1e-10 rad without it)
_CONVERGED_RAD = 1e-6
#: (while searching an early share: ~1e-5 m, against the search's 1e-2 m)
_SEARCH_CONVERGED_RAD = 1e-4
_LOOK_MARGIN_RAD = 1e-6
#: across a corner the closed-form path is measured at this many points a segment, over
#: the first segments of the new piece, to the pieces this near the corner; where an early
#: share is searched for, at the finer count (the coarse one aliases millimetres of the
#: path's least into the search's choice)
_PATH_SAMPLES = 16
_FINE_PATH_SAMPLES = 64
_ACROSS_SEGMENTS = 2
_NEAR_PIECES = 2
#: a corner's share is taken at the next switch without trying the corner's own when the
#: path comes no nearer the line than the switch but for this, m
_DIP_SLACK_M = 1e-3
#: the early share's search (a corner away whose carried path dips): the interval, as a
#: share of the turn (negative: a step away from the new wall), a grid over it, and finer
#: grids around the grid's best (each of _REFINE_GRID shares between two of the last grid's
#: points: 2 / (_REFINE_GRID + 1) of the interval each time, 1/64 after two)
_EARLY_RANGE = (-0.5, 1.0)
_EARLY_GRID = 9
_EARLY_REFINE = 2
_REFINE_GRID = 15
#: ... or, where some share does not dip, toward the least such share, to this (a share of
#: the turn), in rounds of a grid and a cluster at the linear estimate of the edge
_EARLY_TOL = 1e-3
_EARLY_EDGE_ROUNDS = 4
_EDGE_GRID = 7
_EDGE_CLUSTER = 6
#: the early step keeps the corner's beacon this far inside the field of view, radians
_EARLY_LOOK_MARGIN_RAD = math.radians(5.0)
#: a split's second share must be a root: its flight converges this near the target, m
_SPLIT_TARGET_M = 1e-3
#: (while searching, with the rest's share solved in one grid pass: this near)
_SEARCH_TARGET_M = 1e-2
#: ... and the early share is searched for only when the carried path dips more than this
#: under the switch (less is not worth a second step, nor the search's 5-10 ms a corner)
_SPLIT_MIN_DIP_M = 5e-3
#: a failed beacon at a corner away from the vehicle (the corner's first, or the one
#: before it) gets a split of its own from this turn on (under it, the corner's share
#: taken at the crossing, 2 cm per degree of the turn nearer the line: not worth 3-30 ms a
#: corner on a long gentle curve), and the rest's share may turn the course this far past
#: the new wall's direction (a share of the turn): the switch that crosses the corner comes
#: a segment early, and the course flown across it stays out farther
_FAILED_SPLIT_MIN_TURN_RAD = math.radians(5.0)
_FAILED_MOST = 2.0


@dataclass(frozen=True, slots=True)
class CornerTurn:
    """One corner of a broken line, and how the course takes its turn."""

    place: int              # the place of the new piece's first beacon
    turn_rad: float         # the wall's turn, s wrap(A' - A): positive away from the vehicle
    share: float            # the share of it the course takes at ``at_place``, 0..1
    at_place: int           # the switch where it is taken: ``place``, or ``place + 1``
    #: (a place, the share): when the switch passes over that one beacon (a failed beacon:
    #: the corner's first, the one where a deferred share is taken, or the one before the
    #: corner), the share taken at the switch onto the one after it instead, solved for the
    #: flight that does so
    if_skipped: tuple[tuple[int, float], ...] = ()
    #: a deferred share's early part: the share taken at the corner's own switch (negative:
    #: a step away from the new wall), the rest (``share``) at the next
    early_share: float = 0.0
    #: (a place p, a place q, the share): the switch onto q, when the switch before it
    #: passed over p alone (a failed beacon: the corner's first, or the one before the
    #: corner), takes this share instead of q's own step; solved, with p's entry in
    #: ``if_skipped``, for the flight that passes over p
    after_skip: tuple[tuple[int, int, float], ...] = ()
    #: "auto" found no closed-form choice here (or before): the share is FALLBACK_FRACTION
    fallback: bool = False

    @property
    def deferred(self) -> bool:
        """Is the share taken at the switch after the corner's?"""
        return self.at_place != self.place


def switch_heading_rad(alpha_rad: float, side: float, from_azimuth_rad: float,
                       to_azimuth_rad: float, step_rad: float) -> float:
    """The wall-frame heading after a switch.

    Parameters
    ----------
    alpha_rad : float
        Heading in the old beacon's piece's frame, radians.
    side : float
        The wall frame's side (+1 or -1, the same for every piece).
    from_azimuth_rad, to_azimuth_rad : float
        The old and the new beacon's pieces' wall directions, radians (any branch: a corner
        is turned the short way round; equal within a piece).
    step_rad : float
        The course's step at this switch (:func:`course_steps_rad`), radians.

    Returns
    -------
    float
        ``wrap(alpha + side wrap(A' - A) - step)``, radians.
    """
    return wrap_pi(alpha_rad + side * wrap_pi(to_azimuth_rad - from_azimuth_rad) - step_rad)


def course_steps_rad(corners, n_places: int) -> tuple[float, ...]:
    """The course's step at the switch onto each place, radians: each corner's share of its
    turn, at the switch where it is taken."""
    steps = [0.0] * n_places
    for c in corners:
        if c.early_share and c.place < n_places:
            steps[c.place] += c.early_share * c.turn_rad
        if c.at_place < n_places:
            steps[c.at_place] += c.share * c.turn_rad
    return tuple(steps)


def skip_steps_rad(corners) -> dict[tuple[int, int], float]:
    """(from place, onto place) -> the course's step at a switch that passes over the one
    beacon between (:attr:`CornerTurn.if_skipped`), radians."""
    return {(p, p + 1): share * c.turn_rad for c in corners for p, share in c.if_skipped}


def after_skip_steps_rad(corners) -> dict[tuple[int, int], float]:
    """(place passed over, onto place) -> the course's step at the switch onto a place when
    the switch before it passed over that one beacon (:attr:`CornerTurn.after_skip`),
    radians."""
    return {(p, q): share * c.turn_rad for c in corners for p, q, share in c.after_skip}


def switch_step_rad(steps_rad, skips, first: int, last: int, after=None,
                    passed: int = -1) -> float:
    """The course's step at the switch onto place ``last`` when the next beacon was place
    ``first`` (``first < last``: the beacons between were passed over): a corner's own
    share for passing over one of its beacons (``skips``, :func:`skip_steps_rad`), else
    every step between (:func:`steps_between`). A switch that passes over none, after one
    that passed over place ``passed`` alone, takes ``after[(passed, last)]`` where there is
    one (:func:`after_skip_steps_rad`). One that passes over beacons after such a switch (a
    second failed beacon near a corner, for which nothing was solved) takes the steps
    between, as if the first had not failed: the course stays out from the wall (a 45 deg
    corner, its first and third beacons failed: 11 m out at the end; the step meant for the
    third taken at the fourth's switch instead would end 1.2 m from the wall)."""
    if last == first:
        if after and passed >= 0:
            return after.get((passed, last), steps_rad[last])
        return steps_rad[last]
    step = skips.get((first, last))
    return steps_between(steps_rad, first, last) if step is None else step


def steps_between(steps_rad, first: int, last: int) -> float:
    """The steps of the switches onto places ``first``..``last``: a switch that passes over
    beacons (a failed one) takes their steps too. Summed left to right, one float at a time
    (the core and the batch simulator call this one function)."""
    total = 0.0
    for k in range(first, last + 1):
        total += steps_rad[k]
    return total


def _spacing(xs: list[float], before_ne, first_ne) -> float:
    """The piece's spacing: its last two beacons', or for a one-beacon piece the distance
    from the beacon before it."""
    if len(xs) >= 2:
        return xs[-1] - xs[-2]
    return math.hypot(first_ne[0] - before_ne[0], first_ne[1] - before_ne[1])


def solve_fraction(layout: Layout, spacing_m: float, alpha_rad: float, turn_rad: float,
                   target_m: float, passes: int = _PASSES, most: float = 1.0) -> float | None:
    """The share of a corner's turn whose flight on the new piece converges to a clearance.

    Parameters
    ----------
    layout : Layout
        The new piece in its frame, from the vehicle's place at the switch.
    spacing_m : float
        Spacing of the beacons imagined beyond the piece's last.
    alpha_rad : float
        Heading at the switch in the old frame, radians.
    turn_rad : float
        ``side * wrap(A' - A)``, radians: the heading in the new frame is
        ``alpha_rad + (1 - f) turn_rad``.
    target_m : float
        Clearance to converge to, metres.
    passes : int
        Grid passes before the linear root (one: ~1e-4 in ``f``, for the shares of a flight
        that passed over a beacon).
    most : float
        The largest share tried (1: the course snapped to the new wall; more turns it past
        the wall's direction, toward the wall).

    Returns
    -------
    float or None
        ``f`` in [0, most]: the root when there is one, else the end of the feasible interval
        nearest the target; None when the piece does not start in closed form (its first
        beacon behind the vehicle, or out of view from the course carried into the corner).
    """
    f = solve_fractions(layout.beacon_x_m, np.array([float(layout.start_x_m)]),
                        np.array([float(layout.start_y_m)]), layout.sigma_max_rad, spacing_m,
                        np.array([float(alpha_rad)]), turn_rad, target_m, passes, most)[0]
    return None if math.isnan(f) else float(f)


def solve_fractions(beacon_x_m, start_x_m, start_y_m, fov_rad: float, spacing_m: float,
                    alpha_rad, turn_rad: float, target_m: float, passes: int = _PASSES,
                    most: float = 1.0, converged_rad: float = _CONVERGED_RAD) -> np.ndarray:
    """:func:`solve_fraction` for many starts and headings on one piece at once.

    Parameters
    ----------
    beacon_x_m : tuple of float
        The piece's beacons along its wall, metres.
    start_x_m, start_y_m, alpha_rad : ndarray
        One start (metres) and heading in the old frame (radians) a row.
    fov_rad, spacing_m, turn_rad, target_m, passes, most
        As :func:`solve_fraction`.
    converged_rad : float
        The heading at which a flight counts as converged (:func:`_converged_m`), radians.

    Returns
    -------
    ndarray
        ``f`` a row; nan where :func:`solve_fraction` gives None.
    """
    theta = np.arctan2(-start_y_m, beacon_x_m[0] - start_x_m)
    # look(f) = alpha(f) - theta = c0 - f turn must lie in (0, fov), and at f = 0 too: the
    # flight acquires the beacon from the course it carries into the corner
    c0 = alpha_rad + turn_rad - theta
    lo, hi = np.zeros(c0.shape), np.full(c0.shape, float(most))
    if turn_rad != 0.0:
        a, b = (c0 - fov_rad) / turn_rad, c0 / turn_rad
        lo, hi = np.maximum(lo, np.minimum(a, b)), np.minimum(hi, np.maximum(a, b))
    width = hi - lo
    lo, hi = lo + _LOOK_MARGIN_RAD * width, hi - _LOOK_MARGIN_RAD * width
    live = ((theta > -HALF_PI) & (theta < 0.0) & (start_y_m > 0.0) & (c0 > 0.0) & (c0 < fov_rad)
            & (lo < hi))
    out = np.full(c0.shape, math.nan)
    d_lo, d_hi = np.zeros(c0.shape), np.zeros(c0.shape)
    piece = Layout(tuple(range(len(beacon_x_m))), tuple(beacon_x_m), 0.0, 0.0, fov_rad)
    rows = np.flatnonzero(live)
    for _ in range(passes):
        if not len(rows):
            return out
        f = np.linspace(lo[rows], hi[rows], _GRID, axis=1)
        d = _converged_m(piece, alpha_rad[rows, None] + (1.0 - f) * turn_rad, spacing_m,
                         (start_x_m[rows, None], start_y_m[rows, None]),
                         converged_rad) - target_m
        kind, at, d_at = _brackets(f, d)
        out[rows[kind == 1]] = at[kind == 1, 0]
        two = kind == 2
        hit = rows[two]
        lo[hit], hi[hit], d_lo[hit], d_hi[hit] = at[two, 0], at[two, 1], d_at[two, 0], d_at[two, 1]
        rows = hit
    # d is smooth and nearly linear in f: the root between the bracketing two
    out[rows] = lo[rows] + (hi[rows] - lo[rows]) * d_lo[rows] / (d_lo[rows] - d_hi[rows])
    return out


def _converged_m(layout: Layout, alpha_rad, spacing_m: float, start_m=None,
                 converged_rad: float = _CONVERGED_RAD) -> np.ndarray:
    """The clearance a chain converges to (:func:`converged_clearance_m` with the tail: to
    about 1e-9 m with the default ``converged_rad``), metres."""
    return converged_clearance_m(layout, alpha_rad, spacing_m, converged_rad, start_m=start_m,
                                 tail=True)


def _brackets(f: np.ndarray, d: np.ndarray):
    """:func:`_bracket` of every row of a grid pass at once.

    Returns
    -------
    kind : ndarray of int
        0: no point finite; 1: no change of sign (``at[:, 0]`` the point nearest the
        target); 2: ``at`` and ``d_at`` the two points around the first change.
    at, d_at : ndarray, shape (rows, 2)
    """
    rows = len(f)
    kind, at, d_at = np.zeros(rows, dtype=int), np.zeros((rows, 2)), np.zeros((rows, 2))
    ok = np.isfinite(d)
    sign = np.sign(d)
    change = ok[:, :-1] & ok[:, 1:] & (sign[:, :-1] != sign[:, 1:])
    # a row whose finite points are one run: its first change between neighbours is the
    # first between its finite points (any other row is worked out by itself)
    one_run = ok[:, 0] + (~ok[:, :-1] & ok[:, 1:]).sum(axis=1) <= 1
    has = change.any(axis=1)
    k = np.arange(rows)
    flat = one_run & ok.any(axis=1) & ~has
    at[flat, 0] = f[k[flat], np.where(ok, np.abs(d), math.inf).argmin(axis=1)[flat]]
    kind[flat] = 1
    two = one_run & has
    j = change.argmax(axis=1)[two]
    at[two] = np.stack((f[k[two], j], f[k[two], j + 1]), axis=1)
    d_at[two] = np.stack((d[k[two], j], d[k[two], j + 1]), axis=1)
    kind[two] = 2
    for i in np.flatnonzero(~one_run):
        got = _bracket(f[i], d[i])
        if got is None:
            continue
        if isinstance(got, float):
            kind[i], at[i, 0] = 1, got
        else:
            kind[i], at[i], d_at[i] = 2, got[:2], got[2:]
    return kind, at, d_at


def _bracket(f: np.ndarray, d: np.ndarray):
    """One row of a grid pass: None when no point is finite; the point nearest the target
    (a float) when ``d`` does not change sign; else (f, f', d, d') around the first
    change."""
    ok = np.isfinite(d)
    if not ok.any():
        return None
    f, d = f[ok], d[ok]
    change = np.nonzero(np.sign(d[:-1]) != np.sign(d[1:]))[0]
    if not len(change):
        return float(f[np.argmin(np.abs(d))])
    j = int(change[0])
    return float(f[j]), float(f[j + 1]), float(d[j]), float(d[j + 1])


def corner_schedule(frames: tuple[WallFrame, ...], piece_beacons_ne_m, start_ne_m,
                    alpha1_rad: float, fov_rad: float, fixed: float | None = None,
                    contingencies: bool = True) -> tuple[CornerTurn, ...]:
    """Every corner's share of its turn, and the switch where the course takes it.

    Parameters
    ----------
    frames : tuple of WallFrame
        One per piece, in order.
    piece_beacons_ne_m : sequence of sequences of (north, east)
        Each piece's beacons, metres.
    start_ne_m : (float, float)
        The vehicle's start, metres.
    alpha1_rad, fov_rad : float
        The designed initial heading and the field of view, radians.
    fixed : float or None
        ``guidance.corner_turn_fraction`` when it is a number: every corner takes it, at its
        own switch. None ("auto"): chosen per corner by :func:`solve_fraction`, chained from
        the start in closed form, toward the clearance the first piece converges to; at a
        corner away from the vehicle taken at the switch after the corner's (when that is in
        closed form); a corner with no closed-form choice, and every corner after it, takes
        :data:`FALLBACK_FRACTION` at its own switch.
    contingencies : bool
        Solve, too, the shares of the flights that pass over a failed beacon at a corner
        (:attr:`CornerTurn.if_skipped`, :attr:`CornerTurn.after_skip`): what a flight needs,
        where any beacon may fail. False: every corner's own share alone, as a plan of a
        flight with no failed beacon needs it (half the work on a long winding path).

    Returns
    -------
    tuple of CornerTurn
        One per corner (per piece but the first), in order.
    """
    firsts, place = [], 0
    for bs in piece_beacons_ne_m:
        firsts.append(place)
        place += len(bs)
    turns = [frames[k].side * wrap_pi(frames[k].azimuth_rad - frames[k - 1].azimuth_rad)
             for k in range(1, len(frames))]
    if fixed is not None or len(frames) == 1:
        return tuple(CornerTurn(firsts[k], turns[k - 1], float(fixed or 0.0), firsts[k])
                     for k in range(1, len(frames)))
    out: list[CornerTurn] = []

    def fallback(k0: int) -> tuple[CornerTurn, ...]:
        return tuple(out) + tuple(CornerTurn(firsts[k], turns[k - 1], FALLBACK_FRACTION,
                                             firsts[k], fallback=True)
                                  for k in range(k0, len(frames)))

    n0, e0 = start_ne_m
    target = math.nan
    alpha = alpha1_rad
    before_last = None        # (north, east, heading) where the switch onto a piece's last
                              # beacon is: a flight that passes over that beacon crosses here
    for k, (frame, bs) in enumerate(zip(frames, piece_beacons_ne_m, strict=True)):
        x0, y0 = frame.ned2wall(n0, e0)
        xs = [frame.ned2wall(nb, eb)[0] for nb, eb in bs]
        before = piece_beacons_ne_m[k - 1][-1] if k else piece_beacons_ne_m[1][0]
        layout = Layout(tuple(range(len(xs))), tuple(xs), x0, y0, fov_rad)
        spacing = _spacing(xs, before, bs[0])
        if k == 0:
            target = float(_converged_m(layout, alpha1_rad, spacing))
            c = _chain(layout, alpha)
        elif not math.isfinite(target):
            return fallback(k)
        else:
            turn = turns[k - 1]
            # across the corner only the pieces near it can be the nearest
            line = BrokenLine.of(frames[max(0, k - _NEAR_PIECES):k + _NEAR_PIECES + 1])
            away = turn > 0.0 and len(xs) >= 2
            later = _deferred(frame, line, layout, spacing, alpha, turn, target) if away else None
            now = None
            # every path starts at the switch, so none comes less near the line than the
            # switch is: one within _DIP_SLACK_M of it cannot be bettered by more
            at_switch = line.clearance_m(n0, e0)
            samples = _PATH_SAMPLES
            if away and (later is None or later[2] < at_switch - _SPLIT_MIN_DIP_M):
                samples = _FINE_PATH_SAMPLES         # every path measured finely from here
                if later is not None:
                    later = _remeasured(frame, line, layout, alpha, turn, later, samples)
                split = _best_split(frame, line, layout, spacing, alpha, turn, target,
                                    at_switch - _DIP_SLACK_M)
                # a split is a second step: worth it only for more than the slack
                if split is not None and (later is None
                                          or split[2] > later[2] + _DIP_SLACK_M):
                    later = split
            if later is None or later[2] < at_switch - _DIP_SLACK_M:
                f = solve_fraction(layout, spacing, alpha, turn, target)
                if f is not None:
                    a_now = switch_heading_rad(alpha, frame.side, frames[k - 1].azimuth_rad,
                                               frame.azimuth_rad, f * turn)
                    c = _chain(layout, a_now)
                    now = (f, c, _least_clearance_m(frame, line, xs, c, samples=samples))
            # a failed corner beacon: the switch onto the one after it takes a share
            # solved for it (the vehicle switches where it would have onto the first)
            first_off = _without_first(layout) if contingencies else None
            f_off = (solve_fraction(first_off, spacing, alpha, turn, target, passes=1)
                     if first_off is not None else None)
            skipped = () if f_off is None else ((firsts[k], f_off),)
            # the beacon before the corner failed: the switch onto the corner's beacon
            # comes where the one onto it would have, earlier (from there, in this frame)
            from_before = None
            if before_last is not None and contingencies:
                nb, eb, a_b = before_last
                from_before = (Layout(layout.beacon_ids, layout.beacon_x_m,
                                      *frame.ned2wall(nb, eb), fov_rad), a_b,
                               line.clearance_m(nb, eb))
            if later is not None and (now is None or later[2] > now[2]):
                f, c, _least, rest, a_rest, early = later
                after: tuple[tuple[int, int, float], ...] = ()
                if turn >= _FAILED_SPLIT_MIN_TURN_RAD and contingencies:
                    # a failed corner beacon: the switch onto the one after it comes before
                    # the corner; it takes an early share too, and the switch after it the
                    # rest (with a piece of three beacons or more: that switch is the
                    # piece's own)
                    got = (_failed_split(frame, line, first_off, spacing, alpha, turn, target,
                                         early, at_switch)
                           if first_off is not None and len(xs) >= 3 else None)
                    if got is not None:
                        skipped = ((firsts[k], got[5]),)
                        after += ((firsts[k], firsts[k] + 2, got[0]),)
                    if from_before is not None:
                        lay_b, a_b, crossing_m = from_before
                        got = _failed_split(frame, line, lay_b, spacing, a_b, turn, target,
                                            early, crossing_m)
                        if got is not None:
                            skipped = ((firsts[k] - 1, got[5]),) + skipped
                            after = ((firsts[k] - 1, firsts[k] + 1, got[0]),) + after
                second_off = _without_first(rest) if contingencies else None
                f_off = (solve_fraction(second_off, spacing, a_rest - turn, turn, target,
                                        passes=1)
                         if second_off is not None else None)
                if f_off is not None:
                    skipped += ((firsts[k] + 1, f_off),)
                out.append(CornerTurn(firsts[k], turn, f, firsts[k] + 1, skipped, early,
                                      after))
            elif now is not None:
                f, c, _least = now
                if from_before is not None:       # the beacon before the corner failed
                    lay_b, a_b, _crossing_m = from_before
                    f_off = solve_fraction(lay_b, spacing, a_b, turn, target, passes=1)
                    if f_off is not None:
                        skipped = ((firsts[k] - 1, f_off),) + skipped
                out.append(CornerTurn(firsts[k], turn, f, firsts[k], skipped))
            else:
                return fallback(k)
        x_f, y_f, alpha = float(c.x_f_m[-1]), float(c.clearance_m[-1]), float(c.alpha_f_rad[-1])
        if not all(map(math.isfinite, (x_f, y_f, alpha))):
            return fallback(k + 1)
        n0, e0 = frame.wall2ned(x_f, y_f)
        # the switch onto the piece's last beacon, when it is within the piece (not across a
        # corner, nor before a step): there a flight that passes over that beacon crosses
        before_last = None
        if len(c.gain) >= 2 and len(xs) >= 2:
            xb, yb, ab = (float(c.x_f_m[-2]), float(c.clearance_m[-2]),
                          float(c.alpha_f_rad[-2]))
            if all(map(math.isfinite, (xb, yb, ab))):
                before_last = (*frame.wall2ned(xb, yb), ab)
    return tuple(out)


def _without_first(layout: Layout) -> Layout | None:
    """The layout from the same start without its first beacon (None: it has one)."""
    if len(layout.beacon_x_m) < 2:
        return None
    return Layout(layout.beacon_ids[1:], layout.beacon_x_m[1:], layout.start_x_m,
                  layout.start_y_m, layout.sigma_max_rad)


def _chain(layout: Layout, alpha_rad: float, n_segments: int | None = None) -> Chain:
    with np.errstate(all="ignore"):
        return chain(layout, alpha_rad, n_segments=n_segments)


def _least_clearance_m(frame: WallFrame, line: BrokenLine, beacon_x_m, c: Chain,
                       segments: int = _ACROSS_SEGMENTS, samples: int = _PATH_SAMPLES
                       ) -> float:
    """The least distance from the line along a chain's closed-form path across a corner
    (eq. 6 along its first ``segments``, ``samples`` points a segment), metres
    (inf: none finite)."""
    return float(_least_clearances_m(frame, line, beacon_x_m, c, segments, samples)[0])


def _least_clearances_m(frame: WallFrame, line: BrokenLine, beacon_x_m, c: Chain,
                        segments: int, samples: int) -> np.ndarray:
    """:func:`_least_clearance_m` of every column of a chain of many flights (a chain of one
    flight is one column), metres."""
    u = np.linspace(0.0, 1.0, samples)
    width = int(np.size(c.gain[0])) if len(c.gain) else 1
    least = np.full(width, math.inf)
    with np.errstate(all="ignore"):
        for k in range(min(len(c.gain), segments)):
            th_i = np.reshape(c.theta_i_rad[k], (-1, 1))
            th_f = np.reshape(c.theta_f_rad[k], (-1, 1))
            gain = np.reshape(c.gain[k], (-1, 1))
            look_i = np.reshape(c.alpha_i_rad[k], (-1, 1)) - th_i
            th = th_i + (th_f - th_i) * u
            r = np.reshape(c.range_i_m[k], (-1, 1)) * (
                np.sin(look_i + (gain - 1.0) * (th - th_i)) / np.sin(look_i)
            ) ** (1.0 / (gain - 1.0))
            x, y = beacon_x_m[k] - r * np.cos(th), -r * np.sin(th)
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.any():
                d = line.clearances_m(*frame.wall2ned(np.where(ok, x, 0.0),
                                                      np.where(ok, y, 0.0)))
                least = np.minimum(least, np.where(ok, d, math.inf).min(axis=1))
    return least


def _deferred(frame: WallFrame, line: BrokenLine, layout: Layout, spacing_m: float,
              alpha_rad: float, turn_rad: float, target_m: float, early: float = 0.0,
              root_only: bool = False, samples: int = _PATH_SAMPLES, most: float = 1.0,
              passes: int = _PASSES, root_tol_m: float = _SPLIT_TARGET_M):
    """A corner away from the vehicle, its share taken at the switch after the corner's:
    the course carried across the first segment of the new piece but for an ``early`` share
    of the turn taken at the corner's switch, the rest solved at the next switch.

    Parameters
    ----------
    frame, line : WallFrame, BrokenLine
        The new piece's frame, and the pieces near the corner.
    layout : Layout
        The new piece in its frame, from the vehicle's place at the corner's switch.
    spacing_m : float
    alpha_rad : float
        The heading at the corner's switch, in the old frame, radians.
    turn_rad, target_m : float
    early : float
        The share taken at the corner's switch (0: the course carried on).
    root_only : bool
        None unless the rest's share is a root (its flight converges to the target within
        ``root_tol_m``).
    samples : int
        Points a segment where the path is measured.
    most, passes : float, int
        The largest share tried for the rest, and the grid passes (:func:`solve_fraction`).

    Returns
    -------
    tuple or None
        (the rest's share, the chain of the rest of the piece from the next switch, the
        least clearance across the corner, the rest of the piece as a layout, the heading at
        that switch before its step, ``early``), or None when a part is not in closed form
        (the corner's beacon must be in view from the course carried into the switch, where
        the flight acquires it, and from the stepped one).
    """
    f, least, x, y, alpha, _miss = _deferred_many(frame, line, layout, spacing_m, alpha_rad,
                                                  turn_rad, target_m, np.array([float(early)]),
                                                  root_only, samples, most, passes,
                                                  root_tol_m)
    return _deferred_of(layout, turn_rad, early, f[0], least[0], x[0], y[0], alpha[0])


def _deferred_of(layout: Layout, turn_rad: float, early: float, f, least, x, y, alpha):
    """:func:`_deferred`'s tuple from one row of :func:`_deferred_many` (None: nan share)."""
    if math.isnan(f):
        return None
    rest = Layout(layout.beacon_ids[1:], layout.beacon_x_m[1:], float(x), float(y),
                  layout.sigma_max_rad)
    a_rest = switch_heading_rad(float(alpha), 1.0, 0.0, 0.0, float(f) * turn_rad)
    return float(f), _chain(rest, a_rest), float(least), rest, float(alpha), early


def _remeasured(frame: WallFrame, line: BrokenLine, layout: Layout, alpha_rad: float,
                turn_rad: float, got, samples: int):
    """:func:`_deferred`'s ``got`` (from ``layout`` and ``alpha_rad``) with the least
    clearance of its path measured again, at ``samples`` points a segment."""
    f, c, _least, rest, a_rest, early = got
    first = _chain(layout, np.array([alpha_rad + turn_rad - early * turn_rad]), n_segments=1)
    least = min(_least_clearance_m(frame, line, layout.beacon_x_m, first, 1, samples),
                _least_clearance_m(frame, line, rest.beacon_x_m, c, _ACROSS_SEGMENTS - 1,
                                   samples))
    return f, c, least, rest, a_rest, early


def _deferred_many(frame: WallFrame, line: BrokenLine, layout: Layout, spacing_m: float,
                   alpha_rad: float, turn_rad: float, target_m: float, early: np.ndarray,
                   root_only: bool, samples: int, most: float, passes: int,
                   root_tol_m: float, converged_rad: float = _CONVERGED_RAD):
    """:func:`_deferred` for many early shares at once (``converged_rad``: as
    :func:`solve_fractions`).

    Returns
    -------
    tuple of ndarray
        A row per early share: the rest's share (nan: None), the least clearance across the
        corner (-inf: None), the next switch's place (x, y, metres) and heading before its
        step (radians), and how far the rest's flight converges from the target (metres;
        nan unless ``root_only``).
    """
    theta, fov = layout.theta1_rad, layout.sigma_max_rad
    carried = alpha_rad + turn_rad
    stepped = carried - early * turn_rad
    nan = np.full(early.shape, math.nan)
    none = (nan, np.full(early.shape, -math.inf), nan, nan, nan, nan)
    if not (-HALF_PI < theta < 0.0 and layout.start_y_m > 0.0 and 0.0 < carried - theta < fov):
        return none
    stepped = np.where((stepped - theta > 0.0) & (stepped - theta < fov), stepped, math.nan)
    first = _chain(layout, stepped, n_segments=1)
    x, y, alpha = first.x_f_m[0], first.clearance_m[0], first.alpha_f_rad[0]
    live = np.isfinite(x) & np.isfinite(y) & np.isfinite(alpha)
    if not live.any():
        return none
    x, y, alpha = np.where(live, x, 0.0), np.where(live, y, -1.0), np.where(live, alpha, 0.0)
    rest_x = layout.beacon_x_m[1:]
    # solve_fraction's heading is alpha' + (1 - f) turn: from alpha - turn, alpha - f turn
    f = solve_fractions(rest_x, x, y, fov, spacing_m, alpha - turn_rad, turn_rad, target_m,
                        passes, most, converged_rad)
    a_rest = wrap_pi(alpha - f * turn_rad)                   # as switch_heading_rad
    rest = Layout(layout.beacon_ids[1:], rest_x, 0.0, 0.0, fov)
    miss = nan
    if root_only:
        with np.errstate(all="ignore"):
            miss = _converged_m(rest, a_rest, spacing_m, (x, y), converged_rad) - target_m
        f = np.where(np.abs(miss) <= root_tol_m, f, math.nan)
    f = np.where(live, f, math.nan)
    ok = np.isfinite(f)
    if not ok.any():
        return none
    with np.errstate(all="ignore"):
        c = chain(rest, np.where(ok, a_rest, 0.0), n_segments=min(len(rest_x),
                                                                  _ACROSS_SEGMENTS - 1),
                  start_m=(x, y))
    least = np.minimum(_least_clearances_m(frame, line, layout.beacon_x_m, first, 1, samples),
                       _least_clearances_m(frame, line, rest_x, c, _ACROSS_SEGMENTS - 1,
                                           samples))
    return f, np.where(ok, least, -math.inf), x, y, alpha, miss


def _best_split(frame: WallFrame, line: BrokenLine, layout: Layout, spacing_m: float,
                alpha_rad: float, turn_rad: float, target_m: float, cap_m: float,
                most: float = 1.0):
    """The deferred share with the early share whose closed-form path across the corner
    comes least near the line, as :func:`_deferred` returns it, or None.

    A grid over the early shares that keep the corner's beacon in view (only splits whose
    rest converges to the target), then around its best, each time a finer grid worked out
    at once: where some early share keeps the path as far from the line as the switch is
    (``cap_m``, no path can do better), toward the smallest such share (the least step
    that does not dip), else toward the best. ``most``: the largest share tried for the
    rest.
    """
    c0 = alpha_rad + turn_rad - layout.theta1_rad      # the look from the carried course
    margin = _EARLY_LOOK_MARGIN_RAD
    lo = max(_EARLY_RANGE[0], (c0 - layout.sigma_max_rad + margin) / turn_rad)
    hi = min(_EARLY_RANGE[1], (c0 - margin) / turn_rad)
    if not lo < hi:
        return None
    memo: dict[float, float] = {}        # early share -> least clearance (-inf: None)
    solved: dict[float, tuple] = {}      # early share -> a _deferred_many row, solved in full

    def scores(es, full: bool = False) -> list[float]:
        """The shares' least clearances, capped; ``full``: the rest's share solved as
        _final solves it (the search's last round: its result needs no second solve)."""
        todo = np.array([e for e in es if e not in memo])
        if len(todo):
            got = _deferred_many(frame, line, layout, spacing_m, alpha_rad, turn_rad,
                                 target_m, todo, True, _FINE_PATH_SAMPLES, most,
                                 _PASSES if full else 1, _SEARCH_TARGET_M,
                                 _CONVERGED_RAD if full else _SEARCH_CONVERGED_RAD)
            memo.update(zip(todo.tolist(), got[1].tolist(), strict=True))
            if full:
                solved.update((e, row) for e, *row in zip(todo.tolist(), *got, strict=True))
        return [min(memo[e], cap_m) for e in es]

    def _final(e: float):       # the search solves the rest's share in one pass; this in full
        if e in solved and math.isfinite(solved[e][0]):    # as in full (a root to 1e-2 m)
            f, least, x, y, alpha, _miss = solved[e]
            return _deferred_of(layout, turn_rad, e, f, least, x, y, alpha)
        got = _deferred(frame, line, layout, spacing_m, alpha_rad, turn_rad, target_m, e,
                        root_only=True, samples=_FINE_PATH_SAMPLES, most=most)
        if got is None:
            got = _deferred(frame, line, layout, spacing_m, alpha_rad, turn_rad, target_m, e,
                            root_only=True, samples=_FINE_PATH_SAMPLES, most=most, passes=1,
                            root_tol_m=_SEARCH_TARGET_M)
        return got

    grid = sorted({*(float(e) for e in np.linspace(lo, hi, _EARLY_GRID)),
                   *((0.0,) if lo < 0.0 < hi else ())})
    got = scores(grid)
    best = max(got)
    if best == -math.inf:
        return None
    if best >= cap_m:
        # the plateau's edge nearest 0: between the capped share nearest 0 and the next
        # share toward 0 (one that dips, or 0 itself)
        on = min((e for e, x in zip(grid, got, strict=True) if x >= cap_m), key=abs)
        toward = [e for e in grid if abs(e) < abs(on) and (e <= 0.0) == (on <= 0.0)]
        if toward:
            on = _plateau_edge(scores, memo, cap_m, max(toward, key=abs), on)
        return _final(on)
    j = got.index(best)
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    for _ in range(_EARLY_REFINE):
        inner = [float(e) for e in np.linspace(a, b, _REFINE_GRID + 2)]
        got = scores(inner)
        j = got.index(max(got))
        a, b = inner[max(j - 1, 0)], inner[min(j + 1, len(inner) - 1)]
    return _final(max(memo, key=lambda e: min(memo[e], cap_m)))


def _edge_estimate(memo: dict, cap_m: float, off: float, on: float) -> float | None:
    """Where the least clearance reaches ``cap_m`` between ``off`` and ``on``, extrapolated
    along the line through ``off`` and the nearest share worked out beyond it (the path's
    least rises toward the cap and stops there: a line from ``off`` to ``on`` would cut the
    corner); None when there is no such share, or the least does not rise toward ``on``."""
    width = on - off
    beyond = [e for e, v in memo.items() if (e - off) / width < 0.0 and math.isfinite(v)]
    v_off = memo[off]
    if not beyond or not math.isfinite(v_off):
        return None
    e2 = max(beyond, key=lambda e: (e - off) / width)          # the nearest beyond off
    rise = (v_off - memo[e2]) / (off - e2)
    if not rise * width > 0.0:
        return None
    return off + (cap_m - v_off) / rise


def _plateau_edge(scores, memo: dict, cap_m: float, off: float, on: float) -> float:
    """The early share nearest ``off`` (a share whose path dips under ``cap_m``) of those
    whose path does not (``on`` is one), to :data:`_EARLY_TOL`: each round works out at once
    a grid between the two and a cluster around where the least clearance reaches the cap
    (:func:`_edge_estimate`; when the cluster brackets the edge one round does), and keeps
    the two shares either side of the first that does not dip."""
    for _ in range(_EARLY_EDGE_ROUNDS):
        width = on - off
        if abs(width) <= _EARLY_TOL:
            break
        pts = {float(e) for e in np.linspace(off, on, _EDGE_GRID + 2)[1:-1]}
        est = _edge_estimate(memo, cap_m, off, on)
        if est is not None:
            step = math.copysign(0.5 * _EARLY_TOL, width)
            pts |= {est + k * step for k in range(-_EDGE_CLUSTER, _EDGE_CLUSTER + 1)}
        inner = sorted((e for e in pts if 0.0 < (e - off) / width < 1.0),
                       key=lambda e: (e - off) / width)
        capped = [e for e, x in zip(inner, scores(inner, True), strict=True) if x >= cap_m]
        if capped:            # the first that does not dip, from off's side
            k = inner.index(capped[0])
            on, off = capped[0], (inner[k - 1] if k else off)
        else:
            off = inner[-1]
    return on


def _failed_split(frame: WallFrame, line: BrokenLine, layout: Layout, spacing_m: float,
                  alpha_rad: float, turn_rad: float, target_m: float, early: float,
                  crossing_m: float):
    """A flight that passes over a failed beacon at a corner away from the vehicle: from the
    switch that crosses the corner (``layout``, from there; ``alpha_rad``, the heading
    then, in the old frame; ``crossing_m``, its clearance) an early share there and the
    rest at the next switch, as :func:`_deferred` returns it: the corner's own early share
    when its path does not dip, else :func:`_best_split`'s, whichever comes less near the
    line; None when neither is in closed form."""
    first = _deferred(frame, line, layout, spacing_m, alpha_rad, turn_rad, target_m, early,
                      root_only=True, most=_FAILED_MOST)
    if first is not None and first[2] >= crossing_m - _SPLIT_MIN_DIP_M:
        return first
    best = _best_split(frame, line, layout, spacing_m, alpha_rad, turn_rad, target_m,
                       crossing_m - _DIP_SLACK_M, most=_FAILED_MOST)
    got = [x for x in (first, best) if x is not None]
    return max(got, key=lambda x: x[2]) if got else None
