# Charter: the paper's closed-form analysis as pure, numpy-vectorised functions: the
# segment chain (eqs. 5, 6, 8, 9, 15, 23, 25, 45), n_min (eq. 42) and the chain's own
# count, Algorithm 1 and the clearance sweeps of Fig. 5 and Fig. 10d. No I/O; angles in radians.
"""Closed-form prediction of a sequential-beacon PN flight (Suresh & Ratnoo 2020).

Everything here works in the wall frame of :mod:`companion.core.geometry`: beacons on
``y = 0`` at along-track positions ``x_k``, the vehicle starting at ``(x0, y0)`` with
``y0 > 0``. Functions accept numpy arrays for the initial heading ``alpha1_rad`` and the
field of view ``sigma_max_rad`` and broadcast them, so one call sweeps thousands of
flights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HALF_PI = 0.5 * math.pi
MAX_CHAIN_SEGMENTS = 100_000     # segments_to_heading_fraction gives up after these


@dataclass(frozen=True, slots=True)
class Layout:
    """A beacon layout in the wall frame.

    Parameters
    ----------
    beacon_ids : tuple of int
        Beacon ids in flight order.
    beacon_x_m : tuple of float
        Along-track position of each beacon (strictly increasing), metres.
    start_x_m, start_y_m : float
        Vehicle start in the wall frame, metres (``start_y_m > 0``).
    sigma_max_rad : float
        Sensor field-of-view half-angle, radians, in (0, pi/2).
    """

    beacon_ids: tuple[int, ...]
    beacon_x_m: tuple[float, ...]
    start_x_m: float
    start_y_m: float
    sigma_max_rad: float

    @property
    def theta1_rad(self) -> float:
        """Initial line-of-sight angle to the first beacon, radians (negative)."""
        return math.atan2(-self.start_y_m, self.beacon_x_m[0] - self.start_x_m)

    @property
    def alpha1_max_rad(self) -> float:
        """Largest initial heading keeping B1 in view: sigma_max + theta_1i (eq. 1), rad."""
        return self.sigma_max_rad + self.theta1_rad

    def without(self, beacon_ids: set[int] | frozenset[int]) -> Layout:
        """The same layout with some beacons removed (failed beacons, paper Case 3)."""
        keep = [(i, x) for i, x in zip(self.beacon_ids, self.beacon_x_m, strict=True)
                if i not in beacon_ids]
        return Layout(tuple(i for i, _ in keep), tuple(x for _, x in keep),
                      self.start_x_m, self.start_y_m, self.sigma_max_rad)


@dataclass(frozen=True, slots=True)
class Chain:
    """The closed-form chain, one row per segment (arrays broadcast over the inputs).

    Attributes are arrays of shape ``(n_segments,) + broadcast(alpha1, sigma_max).shape``:
    ``gain`` (eq. 9), ``alpha_i_rad``, ``theta_i_rad``, ``range_i_m`` (eqs. 8, 19, 25),
    ``alpha_f_rad`` (eq. 15), ``theta_f_rad`` (eq. 11), ``range_f_m`` (eq. 6), ``beta``
    (eq. 23), ``clearance_m`` (eq. 45) and ``x_f_m``, the along-track position at the
    segment's end.
    """

    gain: np.ndarray
    alpha_i_rad: np.ndarray
    theta_i_rad: np.ndarray
    range_i_m: np.ndarray
    alpha_f_rad: np.ndarray
    theta_f_rad: np.ndarray
    range_f_m: np.ndarray
    beta: np.ndarray
    clearance_m: np.ndarray
    x_f_m: np.ndarray


def chain(layout: Layout, alpha1_rad, sigma_max_rad=None, n_segments: int | None = None,
          spacing_m=None, places=None, start_m=None) -> Chain:
    """Run the paper's closed-form chain over the segments of a layout.

    Parameters
    ----------
    layout : Layout
        Beacons and start; ``layout.sigma_max_rad`` is used unless ``sigma_max_rad``
        is given.
    alpha1_rad : float or array_like
        Initial heading alpha_1i, radians.
    sigma_max_rad : float or array_like, optional
        Field of view, radians; broadcast against ``alpha1_rad``.
    n_segments : int, optional
        Number of segments (default: one per beacon). Beyond the last beacon the
        spacing of the last two beacons is repeated (the paper's Fig. 5 extrapolation).
    spacing_m : float or array_like, optional
        A regular layout's spacing instead of the layout's own (beacon k at the first
        beacon's x plus k times it), broadcast with the others: a sweep over spacings.
    places : sequence of int, optional
        With ``spacing_m``: the places of the beacons flown, one segment each (beacon k at
        the first beacon's x plus ``places[k]`` times the spacing): a regular layout with
        failed beacons left out. Default ``0, 1, ..., n - 1``.
    start_m : (array_like, array_like), optional
        The start (x, y) in the wall frame, metres, instead of the layout's: one per
        heading, broadcast against ``alpha1_rad`` (chains from many places at once).

    Returns
    -------
    Chain
    """
    sm = np.asarray(layout.sigma_max_rad if sigma_max_rad is None else sigma_max_rad, float)
    alpha = np.asarray(alpha1_rad, dtype=float)
    xs = list(layout.beacon_x_m)
    n = len(xs) if n_segments is None else n_segments
    if spacing_m is not None:
        step = np.asarray(spacing_m, dtype=float)
        alpha, sm, step = np.broadcast_arrays(alpha, sm, step)
        if places is not None:
            n = len(places)
        xs = [xs[0] + k * step for k in (range(n) if places is None else places)]
    else:
        alpha, sm = np.broadcast_arrays(alpha, sm)
        spacing = xs[-1] - xs[-2] if len(xs) >= 2 else 0.0
        while len(xs) < n:
            xs.append(xs[-1] + spacing)
    sin_sm = np.sin(sm)
    x, y = _start(layout, alpha.shape, start_m)
    rows = []
    for k in range(n):
        seg = _segment(xs[k], x, y, alpha, sm, sin_sm)
        rows.append(seg)
        x, y, alpha = seg[9], seg[8], seg[4]                    # eq. 19
    # one array of (segment, field, ...), each field a view of it
    table = np.array(rows, dtype=float).reshape((n, len(Chain.__dataclass_fields__))
                                                + alpha.shape)
    return Chain(*(table[:, i] for i in range(table.shape[1])))


def _start(layout: Layout, shape, start_m):
    """The start's x and y as fresh float arrays of ``shape``: the layout's, or ``start_m``
    broadcast."""
    x0, y0 = (layout.start_x_m, layout.start_y_m) if start_m is None else start_m
    return (np.array(np.broadcast_to(np.asarray(x0, dtype=float), shape)),
            np.array(np.broadcast_to(np.asarray(y0, dtype=float), shape)))


def _segment(beacon_x_m, x, y, alpha, sm, sin_sm):
    """One segment of the chain from (x, y, alpha), in :class:`Chain`'s field order."""
    dx = beacon_x_m - x
    r_i = np.hypot(dx, y)                                       # eq. 8
    th_i = np.arctan2(-y, dx)                                   # eq. 25
    gain = alpha / (HALF_PI + th_i)                             # eq. 9
    look_i = alpha - th_i
    r_f = r_i * (sin_sm / np.sin(look_i)) ** (1.0 / (gain - 1.0))   # eq. 6
    a_f = (gain * sm - (alpha - gain * th_i)) / (gain - 1.0)        # eq. 15
    th_f = a_f - sm                                             # eq. 11
    beta = (HALF_PI - sm) / (HALF_PI - look_i)                  # eq. 23
    d_f = -r_f * np.sin(th_f)                                   # eq. 45
    x_f = beacon_x_m - r_f * np.cos(th_f)
    return gain, alpha, th_i, r_i, a_f, th_f, r_f, beta, d_f, x_f


def converged_clearance_m(layout: Layout, alpha1_rad, spacing_m: float | None = None,
                          tolerance_rad: float = 1e-10, max_segments: int = 1000,
                          start_m=None, tail: bool = False):
    """The clearance the chain converges to: the layout's beacons, then more beyond the
    last at ``spacing_m`` (default: the last two's) until the heading is within
    ``tolerance_rad`` of the wall's, vectorised over ``alpha1_rad``.

    Parameters
    ----------
    layout : Layout
    alpha1_rad : float or array_like
        Initial heading, radians.
    spacing_m : float, optional
        Spacing of the beacons beyond the layout's (needed for a one-beacon layout).
    tolerance_rad : float
        Stop once every |alpha| is under this, radians.
    max_segments : int
        Or after this many segments.
    start_m : (array_like, array_like), optional
        The start (x, y), metres, instead of the layout's, broadcast against
        ``alpha1_rad`` (as :func:`chain`).
    tail : bool
        Add the rest of the clearance's geometric tail (Aitken's extrapolation of the last
        three clearances on beacons at ``spacing_m``) once every heading is under
        ``tolerance_rad``: near the wall's direction the chain's heading and clearance
        steps shrink by a nearly constant ratio (beta), so a tolerance of 1e-6 rad with the
        tail gives what 1e-13 rad gives without it to about 1e-9 m (1e-5 rad: 1e-7 m), in
        about 30 % fewer segments than 1e-10 rad without it.

    Returns
    -------
    ndarray
        Clearance, metres; NaN where the chain breaks down (a segment starting with its
        beacon out of view).
    """
    xs = list(layout.beacon_x_m)
    step = (xs[-1] - xs[-2]) if spacing_m is None else float(spacing_m)
    alpha = np.asarray(alpha1_rad, dtype=float)
    sm = np.full(alpha.shape, float(layout.sigma_max_rad))
    sin_sm = np.sin(sm)
    x, y = _start(layout, alpha.shape, start_m)
    # with the tail, three clearances on the regular beacons beyond the layout's are needed
    least = len(xs) + (2 if tail else 0)
    ys = [y, y, y]                # the last three clearances
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for k in range(max_segments):
            bx = xs[k] if k < len(xs) else xs[-1] + (k - len(xs) + 1) * step
            seg = _segment(bx, x, y, alpha, sm, sin_sm)
            x, y, alpha = seg[9], seg[8], seg[4]
            ys = [ys[1], ys[2], y]
            a = np.abs(alpha)
            if k + 1 >= least and not (a[np.isfinite(a)] >= tolerance_rad).any():
                break
        if tail:
            before, last = ys[1] - ys[0], ys[2] - ys[1]
            ratio = last / before
            geometric = ((np.abs(alpha) < tolerance_rad) & (ratio >= 0.0) & (ratio < 1.0))
            y = y + np.where(geometric, last * ratio / (1.0 - ratio), 0.0)
    return np.where(np.isfinite(alpha), y, np.nan)


def n_min(beta1, beta2, final_heading_fraction: float = 0.01):
    """Minimum number of segments for |alpha| < fraction * alpha_1i (eq. 42).

    Parameters
    ----------
    beta1, beta2 : float or array_like
        beta of the first two segments (eq. 23).
    final_heading_fraction : float
        The 0.01 of eq. 41.

    Returns
    -------
    int or ndarray of int
        At least 1.
    """
    b1 = np.asarray(beta1, float)
    b2 = np.asarray(beta2, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = 1.0 + np.log(final_heading_fraction / b1) / np.log(b2)
    out = np.maximum(1, np.ceil(np.where(np.isfinite(k), k, 1.0))).astype(int)
    return int(out) if out.ndim == 0 else out


def segments_to_heading_fraction(layout: Layout, alpha1_rad: float,
                                 final_heading_fraction: float = 0.01,
                                 max_segments: int = MAX_CHAIN_SEGMENTS) -> int | None:
    """How many segments the closed-form chain itself takes to bring |alpha| under
    ``final_heading_fraction * alpha_1i``: eq. 41 solved along the chain, not by eq. 42.

    Eq. 42 takes beta_2 for every segment after the second, but beta_k keeps changing
    (alpha_kf = beta_k alpha_ki): where it falls n_min counts too many (the paper's Case 2),
    where it grows toward 1 (a narrow field of view, close beacons, a start far out) too
    few. Beyond the last beacon the spacing of the last two is repeated, as in
    :func:`chain`. The chain breaks down (non-finite values) where a segment starts with
    its beacon outside the view (look angle outside (0, sigma_max); closely spaced beacons
    and a narrow field of view); the count stops there.

    Parameters
    ----------
    layout : Layout
    alpha1_rad : float
        Initial heading alpha_1i, radians (> 0).
    final_heading_fraction : float
        The 0.01 of eq. 41.
    max_segments : int
        Give up after this many segments.

    Returns
    -------
    int or None
        The first segment k (1-based) with |alpha_kf| < fraction * |alpha_1i| (1 for
        alpha_1i = 0), or None if there is none before the chain breaks down or within
        ``max_segments``.
    """
    target = final_heading_fraction * abs(float(alpha1_rad))
    if target == 0.0:
        return 1                    # alpha_1i = 0: along the wall from the start
    n = max(len(layout.beacon_x_m), 16)
    while True:
        n = min(n, max_segments)
        with np.errstate(invalid="ignore"):
            a = np.abs(chain(layout, float(alpha1_rad), n_segments=n).alpha_f_rad)
        valid = np.isfinite(a)
        end = n if valid.all() else int(np.argmin(valid))    # the first broken segment
        below = a[:end] < target
        if below.any():
            return int(np.argmax(below)) + 1
        if end < n or n == max_segments:
            return None
        n *= 4


def clearance_after_n_min(layout: Layout, alpha1_rad, sigma_max_rad=None,
                          final_heading_fraction: float = 0.01, extrapolate: bool = False):
    """Clearance at the end of segment min(n_min, n_beacons), vectorised (Fig. 5, Fig. 10d).

    Parameters
    ----------
    layout : Layout
    alpha1_rad, sigma_max_rad : float or array_like
        Broadcast together; ``sigma_max_rad`` defaults to the layout's.
    final_heading_fraction : float
        The 0.01 of eq. 41.
    extrapolate : bool
        When true, segments beyond the last beacon continue the spacing (as the paper
        does for Fig. 5) instead of stopping at the last beacon.

    Returns
    -------
    clearance_m : ndarray
        Clearance, metres.
    n_used : ndarray of int
        The segment at whose end the clearance is taken.
    """
    n_beacons = len(layout.beacon_x_m)
    c = chain(layout, alpha1_rad, sigma_max_rad)
    nm = np.asarray(n_min(c.beta[0], c.beta[1], final_heading_fraction))
    if extrapolate and int(nm.max()) > n_beacons:
        c = chain(layout, alpha1_rad, sigma_max_rad, n_segments=int(nm.max()))
        n_used = nm
    else:
        n_used = np.minimum(nm, n_beacons)
    d = np.take_along_axis(c.clearance_m, (n_used - 1)[np.newaxis, ...], axis=0)[0]
    return d, n_used


class ClearanceOutOfRange(ValueError):
    """A desired clearance this layout cannot give (Algorithm 1's (d_min, d_max)).

    Attributes
    ----------
    clearance_m, d_min_m, d_max_m : float
        Desired clearance and the open interval of achievable ones, metres.
    """

    def __init__(self, clearance_m: float, d_min_m: float, d_max_m: float, detail: str = ""):
        self.clearance_m, self.d_min_m, self.d_max_m = clearance_m, d_min_m, d_max_m
        super().__init__(detail or f"must be in ({d_min_m:.4g}, {d_max_m:.4g}) m for this layout")


@dataclass(frozen=True, slots=True)
class Design:
    """Result of Algorithm 1.

    Attributes
    ----------
    alpha1_rad : float
        Initial heading giving the desired clearance, radians.
    n_min : int
        Segments used (min(n_min(alpha1), n_beacons)).
    achieved_clearance_m : float
        Closed-form clearance at the end of that segment, metres.
    """

    alpha1_rad: float
    n_min: int
    achieved_clearance_m: float


def design_initial_heading(layout: Layout, clearance_m: float,
                           final_heading_fraction: float = 0.01,
                           tolerance_m: float = 1e-6) -> Design:
    """Algorithm 1: the initial heading alpha_1i that gives a desired final clearance.

    The clearance at the end of segment min(n_min(alpha_1i), n) grows with alpha_1i from
    d_min (alpha_1i = 0, where it equals the start offset) to d_max (alpha_1i = sigma_max
    + theta_1i). A grid scan brackets the answer and bisection refines it.

    Parameters
    ----------
    layout : Layout
    clearance_m : float
        Desired clearance, metres.
    final_heading_fraction : float
        The 0.01 of eq. 41.
    tolerance_m : float
        Largest accepted mismatch between the desired and achieved clearance, metres.

    Returns
    -------
    Design

    Raises
    ------
    ClearanceOutOfRange
        If the clearance is outside (d_min, d_max), or falls in a gap where n_min jumps.
    """
    a_max = layout.alpha1_max_rad
    grid = np.linspace(0.0, a_max, 4097)
    d, _ = clearance_after_n_min(layout, grid, final_heading_fraction=final_heading_fraction)
    d_min, d_max = float(d[0]), float(d[-1])
    if not (d_min < clearance_m < d_max) or not math.isfinite(clearance_m):
        raise ClearanceOutOfRange(clearance_m, d_min, d_max)
    idx = int(np.argmax(d >= clearance_m))
    lo, hi = float(grid[idx - 1]), float(grid[idx])

    def f(a: float) -> float:
        return float(clearance_after_n_min(layout, a, final_heading_fraction=final_heading_fraction)[0])

    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if f(mid) >= clearance_m:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-13:
            break
    d_lo, d_hi = f(lo), f(hi)
    best = lo if abs(d_lo - clearance_m) < abs(d_hi - clearance_m) else hi
    d_best, n_used = clearance_after_n_min(layout, best, final_heading_fraction=final_heading_fraction)
    if abs(float(d_best) - clearance_m) > tolerance_m:
        raise ClearanceOutOfRange(
            clearance_m, d_min, d_max,
            f"{clearance_m:g} m falls in a gap ({d_lo:.4f}, {d_hi:.4f}) m where n_min changes"
            f" at alpha_1i = {math.degrees(best):.3f} deg; pick a clearance outside it")
    return Design(best, int(n_used), float(d_best))


def design_initial_headings(layout: Layout, clearance_m: float, sigma_max_rad,
                            spacing_m=None, final_heading_fraction: float = 0.01,
                            tolerance_m: float = 1e-6, scan_elements: int = 1 << 17):
    """Algorithm 1 (:func:`design_initial_heading`) at many points at once: the same grid
    scan and bisection, step for step, vectorised over a field of view and a regular
    spacing (a design sweep of a scenario given by ``desired_clearance_m``).

    Parameters
    ----------
    layout : Layout
        The layout (its first beacon's x, and its own beacons when ``spacing_m`` is None).
    clearance_m : float
        Desired clearance, metres.
    sigma_max_rad : array_like
        Field of view at every point, radians.
    spacing_m : array_like, optional
        A regular layout's spacing at every point (as in :func:`chain`), metres;
        broadcast with ``sigma_max_rad``.
    final_heading_fraction, tolerance_m : float
        As in :func:`design_initial_heading`.
    scan_elements : int
        Headings of the grid scan evaluated at once (bounds the memory: the scan is
        4097 headings a point).

    Returns
    -------
    alpha1_rad : ndarray
        The designed alpha_1i, radians; NaN where Algorithm 1 has no answer.
    d_min_m, d_max_m : ndarray
        The achievable clearances' open interval at every point, metres.
    in_gap : ndarray of bool
        In range, but in a gap where n_min changes (NaN alpha_1i there too).
    """
    sm = np.asarray(sigma_max_rad, dtype=float)
    step = None if spacing_m is None else np.asarray(spacing_m, dtype=float)
    shape = np.broadcast_shapes(sm.shape, () if step is None else step.shape)
    sm = np.broadcast_to(sm, shape).ravel()
    step = None if step is None else np.broadcast_to(step, shape).ravel()
    n_beacons = len(layout.beacon_x_m)

    def after_n_min(alpha, fov, spacing):          # clearance_after_n_min, with a spacing
        c = chain(layout, alpha, fov, spacing_m=spacing)
        nm = np.asarray(n_min(c.beta[0], c.beta[1], final_heading_fraction))
        n_used = np.minimum(nm, n_beacons)
        return np.take_along_axis(c.clearance_m, (n_used - 1)[np.newaxis, ...], axis=0)[0]

    a_max = sm + layout.theta1_rad                  # Layout.alpha1_max_rad, eq. 1
    lo, hi = np.empty_like(sm), np.empty_like(sm)
    d_min, d_max = np.empty_like(sm), np.empty_like(sm)
    per = max(1, scan_elements // 4097)
    for a in range(0, sm.size, per):
        z = slice(a, a + per)
        grid = np.linspace(0.0, a_max[z], 4097, axis=-1)
        d = after_n_min(grid, sm[z, None], None if step is None else step[z, None])
        d_min[z], d_max[z] = d[:, 0], d[:, -1]
        idx = np.argmax(d >= clearance_m, axis=1)
        rows = np.arange(len(idx))
        lo[z], hi[z] = grid[rows, idx - 1], grid[rows, idx]
    ok = (d_min < clearance_m) & (clearance_m < d_max) & math.isfinite(clearance_m)

    def f(alpha):
        return after_n_min(alpha, sm, step)

    active = ok.copy()
    for _ in range(80):
        if not active.any():
            break
        mid = 0.5 * (lo + hi)
        up = f(mid) >= clearance_m
        hi = np.where(active & up, mid, hi)
        lo = np.where(active & ~up, mid, lo)
        active &= ~(hi - lo < 1e-13)
    d_lo, d_hi = f(lo), f(hi)
    best = np.where(np.abs(d_lo - clearance_m) < np.abs(d_hi - clearance_m), lo, hi)
    in_gap = ok & ~(np.abs(f(best) - clearance_m) <= tolerance_m)
    alpha = np.where(ok & ~in_gap, best, np.nan)
    return (alpha.reshape(shape), d_min.reshape(shape), d_max.reshape(shape),
            in_gap.reshape(shape))
