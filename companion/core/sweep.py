# Charter: the design sweep of `sweep`: the closed form over a grid of one or two scenario
# keys, in one vectorised chain, with the points the closed form cannot fly marked (eq. 1,
# a broken chain) and where n_min jumps. Pure: arrays in, arrays out.
"""Closed-form sweeps over a grid of scenario keys (``beacon-companion sweep``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import Decimal

import numpy as np

from companion.core.analysis import Layout, chain, design_initial_headings, n_min

#: keys the closed form depends on (the rest change only Monte Carlo flights)
GEOMETRY_KEYS = ("guidance.fov_deg", "guidance.initial_heading_deg", "beacons.spacing_m")
#: every key a sweep takes besides ``dispersion.<key>``
SWEEP_KEYS = GEOMETRY_KEYS + ("vehicle.speed_m_s",)


@dataclass(frozen=True, slots=True)
class Axis:
    """One swept key and its values (in the YAML's units: degrees, metres, m/s)."""

    key: str
    values: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Grid:
    """The closed form at every point (arrays shaped like the grid, axes in order).

    ``feasible`` is false where eq. 1 fails (the first beacon out of view at the start) or
    the chain breaks down (a segment begins with its beacon out of view); ``reason`` says
    which. ``n_min_jump`` marks a point whose n_min (eq. 42) differs from the point before
    it along an axis: the clearance after n_min segments jumps there (Fig. 5's gaps).
    """

    axes: tuple[Axis, ...]
    final_clearance_m: np.ndarray
    n_min: np.ndarray
    feasible: np.ndarray
    reason: np.ndarray            # str per point ("" where feasible)
    n_min_jump: np.ndarray


def closed_form_grid(layout: Layout, alpha1_rad: float, axes, final_heading_fraction: float,
                     spacing_m: float | None = None, skip_beacons: frozenset[int] = frozenset(),
                     desired_clearance_m: float | None = None) -> Grid:
    """The closed form over the grid of ``axes`` (one or two :class:`Axis`): at every point
    the plan (:func:`companion.core.plan.plan_scenario`) of the scenario that point's
    Monte Carlo flies, failed beacons left out and alpha_1i designed again where the
    scenario asks for a clearance.

    Parameters
    ----------
    layout : Layout
        The scenario's (first piece's) layout, every beacon: its fov and the given alpha_1i
        are the values of the keys not swept.
    alpha1_rad : float
        The scenario's alpha_1i (given, or Algorithm 1's for the unswept layout).
    axes : sequence of Axis
    final_heading_fraction : float
        The 0.01 of eq. 41 (for n_min).
    spacing_m : float, optional
        The layout's regular spacing (needed when ``beacons.spacing_m`` is swept).
    skip_beacons : frozenset of int
        Beacon ids left out of the chain (``sim.failed_beacons``), as ``plan_scenario`` does.
    desired_clearance_m : float, optional
        The scenario's ``guidance.desired_clearance_m``: Algorithm 1 is run again at every
        field of view and spacing swept (:func:`design_initial_headings`, 6-13 ms a
        point: a 100 x 100 grid of both takes a minute), unless ``initial_heading_deg`` is
        swept (a heading given replaces the clearance, as in the YAML).
    """
    axes = tuple(axes)
    shape = tuple(len(a.values) for a in axes)
    keys = [a.key for a in axes]
    open_grids = dict(zip(keys, np.meshgrid(*(np.asarray(a.values, dtype=float) for a in axes),
                                            indexing="ij", sparse=True), strict=True))
    grids = {k: np.broadcast_to(v, shape) for k, v in open_grids.items()}
    ones = np.ones(shape)
    fov = np.radians(grids["guidance.fov_deg"]) if "guidance.fov_deg" in grids else (
        layout.sigma_max_rad * ones)
    spacing = grids.get("beacons.spacing_m")
    reason = np.full(shape, "", dtype=object)
    designed = np.ones(shape, dtype=bool)
    if "guidance.initial_heading_deg" in grids:
        alpha = np.radians(grids["guidance.initial_heading_deg"])
    elif desired_clearance_m is not None and ({"guidance.fov_deg", "beacons.spacing_m"}
                                              & set(keys)):
        a, _, _, gap = design_initial_headings(
            layout, desired_clearance_m,
            np.radians(open_grids["guidance.fov_deg"]) if "guidance.fov_deg" in open_grids
            else layout.sigma_max_rad, open_grids.get("beacons.spacing_m"),
            final_heading_fraction)
        alpha = np.broadcast_to(a, shape)
        designed = np.isfinite(alpha)
        gap = np.broadcast_to(gap, shape)
        for idx in zip(*np.nonzero(~designed), strict=True):
            reason[idx] = (f"Algorithm 1: {desired_clearance_m:g} m is in a gap where n_min "
                           "changes" if gap[idx] else f"Algorithm 1: {desired_clearance_m:g} "
                           "m is outside this layout's (d_min, d_max)")
    else:
        alpha = alpha1_rad * ones
    look = alpha - layout.theta1_rad
    eq1 = designed & (look > 0.0) & (look < fov)
    flown = [(p, i) for p, i in enumerate(layout.beacon_ids) if i not in skip_beacons]
    flown_layout = layout.without(skip_beacons)
    with np.errstate(all="ignore"):
        if spacing is None:
            c = chain(flown_layout, np.where(eq1, alpha, np.nan), fov)
        else:
            c = chain(layout, np.where(eq1, alpha, np.nan), fov, spacing_m=spacing,
                      places=[p for p, _ in flown])
        final = c.clearance_m[-1]
        beta2 = c.beta[1] if len(c.beta) > 1 else c.beta[0]
        nm = np.asarray(n_min(c.beta[0], beta2, final_heading_fraction)) * ones
    broken = eq1 & ~np.all(np.isfinite(c.clearance_m), axis=0)
    reason[designed & ~eq1] = "eq. 1: the first beacon is out of view at the start"
    reason[broken] = "the chain breaks down: a segment begins with its beacon out of view"
    feasible = eq1 & ~broken
    final = np.where(feasible, final, math.nan)
    nm = np.where(feasible, nm, 0).astype(int)
    jump = np.zeros(shape, dtype=bool)
    for ax in range(len(shape)):
        a = np.moveaxis(nm, ax, 0)
        f = np.moveaxis(feasible, ax, 0)
        j = np.moveaxis(jump, ax, 0)
        j[1:] |= (a[1:] != a[:-1]) & f[1:] & f[:-1]
    return Grid(axes, final, nm, feasible, reason, jump)


def parse_axis(text: str, allowed_extra=()) -> Axis:
    """``KEY=START:STOP:STEP`` (STOP included when a whole number of steps away) ->
    :class:`Axis`. Raises ValueError with a message for the user."""
    key, sep, rng = text.partition("=")
    key = key.strip()
    if not sep:
        raise ValueError(f"{text!r}: must be KEY=START:STOP:STEP")
    if key not in SWEEP_KEYS and key not in allowed_extra:
        raise ValueError(f"{key!r}: unknown key (allowed: {', '.join(SWEEP_KEYS)}, "
                         "dispersion.<key>)")
    parts = rng.split(":")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{key}: {rng!r} must be START:STOP:STEP, three numbers") from None
    if not all(math.isfinite(v) for v in (start, stop, step)) or step <= 0 or stop < start:
        raise ValueError(f"{key}: {rng!r} needs STEP > 0 and STOP >= START")
    count = math.floor((stop - start) / step + 1e-9) + 1
    if count > 10_000:
        raise ValueError(f"{key}: {count} values; at most 10000 per key")
    places = max(_decimals(parts[0]), _decimals(parts[2]))   # 0.1 * 3 prints as 0.3
    return Axis(key, tuple(round(start + k * step, places) for k in range(count)))


def _decimals(text: str) -> int:
    """Decimal places of a number as typed (``0.25``: 2, ``1e-3``: 3, ``5``: 0), at most 15."""
    exponent = Decimal(text.strip()).as_tuple().exponent
    return min(15, max(0, -exponent)) if isinstance(exponent, int) else 15
