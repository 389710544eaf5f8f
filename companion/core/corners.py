# Charter: the course at a corner of a broken beacon line. The heading carried into the new
# piece's frame (one formula for the core, the plan and the batch) and each corner's share
# of the turn chosen in closed form so the clearance the first piece promised is held (an
# Algorithm 1 at every corner). Pure: no I/O; angles in radians.
"""Corners of a broken beacon line: the heading across one, and how much of it to turn.

The law runs per straight piece in that piece's wall frame. At the switch onto a beacon of
the next piece the wall-frame heading is ``alpha' = alpha + (1 - f) s (A' - A)``: ``f = 0``
carries the course on (the heading turned by the whole corner), ``f = 1`` snaps the course
to the new wall. No constant ``f`` holds the clearance: over corners of -30 to +60 deg and
fields of view of 50 to 70 deg (beacons 5 m apart, case 1's start) the ``f`` that gives the
straight wall's clearance back runs from 0.6 to 0.93. :func:`turn_fractions` therefore
chooses it per corner: the ``f`` whose closed-form flight on the new piece, continued
straight at its spacing, converges to the clearance the first piece converges to. The
corners are chained in order from the designed start, as ``plan`` chains them; the flight
applies each piece's ``f`` to the heading it actually has at the switch.
"""

from __future__ import annotations

import math

import numpy as np

from companion.core.analysis import HALF_PI, Layout, chain, converged_clearance_m
from companion.core.geometry import WallFrame, wrap_pi

#: the share of the turn taken where a corner has no closed-form choice (its beacon out of
#: view or behind the vehicle at the switch in the ideal flight; the flight may still fly
#: it, or hold with a reason): the best single value over the corners measured
#: (docs/long-paths.md)
FALLBACK_FRACTION = 0.75
_GRID = 17          # points per pass; two passes, then the root between the bracketing
_PASSES = 2         # two by linear interpolation: (1/16)^2 of the interval, ~1e-6 in f
_CONVERGED_RAD = 1e-9   # the heading that counts as converged (~1e-8 m of clearance)
_LOOK_MARGIN_RAD = 1e-6


def corner_heading_rad(alpha_rad: float, side: float, from_azimuth_rad: float,
                       to_azimuth_rad: float, fraction: float) -> float:
    """The wall-frame heading in the new piece's frame at a corner.

    Parameters
    ----------
    alpha_rad : float
        Heading in the old piece's frame, radians.
    side : float
        The wall frame's side (+1 or -1, the same for every piece).
    from_azimuth_rad, to_azimuth_rad : float
        The old and the new piece's wall direction, radians (any branch: the turn is taken
        the short way round).
    fraction : float
        The share of the turn the course takes, 0..1.

    Returns
    -------
    float
        ``wrap(alpha + (1 - fraction) side wrap(A' - A))``, radians.
    """
    turn = wrap_pi(to_azimuth_rad - from_azimuth_rad)
    return wrap_pi(alpha_rad + (1.0 - fraction) * side * turn)


def _spacing(xs: list[float], before_ne, first_ne) -> float:
    """The piece's spacing: its last two beacons', or for a one-beacon piece the distance
    from the beacon before it."""
    if len(xs) >= 2:
        return xs[-1] - xs[-2]
    return math.hypot(first_ne[0] - before_ne[0], first_ne[1] - before_ne[1])


def solve_fraction(layout: Layout, spacing_m: float, alpha_rad: float, turn_rad: float,
                   target_m: float) -> float | None:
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

    Returns
    -------
    float or None
        ``f`` in [0, 1]: the root when there is one, else the end of the feasible interval
        nearest the target; None when the piece does not start in closed form (its first
        beacon behind the vehicle, or out of view from the course carried into the corner).
    """
    theta = layout.theta1_rad
    if not (-HALF_PI < theta < 0.0 and layout.start_y_m > 0.0):
        return None
    # look(f) = alpha(f) - theta = c0 - f turn must lie in (0, fov), and at f = 0 too: the
    # flight acquires the beacon from the course it carries into the corner
    c0, fov = alpha_rad + turn_rad - theta, layout.sigma_max_rad
    if not 0.0 < c0 < fov:
        return None
    lo, hi = 0.0, 1.0
    if turn_rad != 0.0:
        a, b = (c0 - fov) / turn_rad, c0 / turn_rad
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    width = hi - lo
    lo, hi = lo + _LOOK_MARGIN_RAD * width, hi - _LOOK_MARGIN_RAD * width
    if not lo < hi:
        return None
    for _ in range(_PASSES):
        f = np.linspace(lo, hi, _GRID)
        d = converged_clearance_m(layout, alpha_rad + (1.0 - f) * turn_rad, spacing_m,
                                  _CONVERGED_RAD) - target_m
        ok = np.isfinite(d)
        if not ok.any():
            return None
        f, d = f[ok], d[ok]
        change = np.nonzero(np.sign(d[:-1]) != np.sign(d[1:]))[0]
        if not len(change):
            return float(f[np.argmin(np.abs(d))])
        j = int(change[0])
        lo, hi, d_lo, d_hi = float(f[j]), float(f[j + 1]), float(d[j]), float(d[j + 1])
    return lo + (hi - lo) * d_lo / (d_lo - d_hi)        # d is smooth and nearly linear in f


def turn_fractions(frames: tuple[WallFrame, ...], piece_beacons_ne_m, start_ne_m,
                   alpha1_rad: float, fov_rad: float, fixed: float | None = None
                   ) -> tuple[float, ...]:
    """Each piece's share of the turn at the corner onto it.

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
        ``guidance.corner_turn_fraction`` when it is a number: every corner takes it.
        None ("auto"): chosen per corner by :func:`solve_fraction`, chained from the start
        in closed form, toward the clearance the first piece converges to; a corner with
        no closed-form choice, and every corner after it, takes :data:`FALLBACK_FRACTION`.

    Returns
    -------
    tuple of float
        One per piece (the first piece's is 0: it has no corner).
    """
    n = len(frames)
    if fixed is not None or n == 1:
        return (0.0,) + (float(fixed or 0.0),) * (n - 1)
    out = [0.0]
    n0, e0 = start_ne_m
    target = None
    alpha = alpha1_rad
    for k, (frame, bs) in enumerate(zip(frames, piece_beacons_ne_m, strict=True)):
        x0, y0 = frame.ned2wall(n0, e0)
        xs = [frame.ned2wall(nb, eb)[0] for nb, eb in bs]
        before = piece_beacons_ne_m[k - 1][-1] if k else piece_beacons_ne_m[1][0]
        layout = Layout(tuple(range(len(xs))), tuple(xs), x0, y0, fov_rad)
        spacing = _spacing(xs, before, bs[0])
        if k == 0:
            target = float(converged_clearance_m(layout, alpha1_rad, spacing, _CONVERGED_RAD))
        else:
            turn = frame.side * wrap_pi(frame.azimuth_rad - frames[k - 1].azimuth_rad)
            f = (solve_fraction(layout, spacing, alpha, turn, target)
                 if math.isfinite(target) else None)
            if f is None:
                return tuple(out) + (FALLBACK_FRACTION,) * (n - k)
            out.append(f)
            alpha = corner_heading_rad(alpha, frame.side, frames[k - 1].azimuth_rad,
                                       frame.azimuth_rad, f)
        with np.errstate(all="ignore"):
            c = chain(layout, alpha)
        x_f, y_f, alpha = float(c.x_f_m[-1]), float(c.clearance_m[-1]), float(c.alpha_f_rad[-1])
        if not all(map(math.isfinite, (x_f, y_f, alpha))):
            return tuple(out) + (FALLBACK_FRACTION,) * (n - k - 1)
        n0, e0 = frame.wall2ned(x_f, y_f)
    return tuple(out)
