# Charter: turn a scenario into the closed-form flight plan (per-segment table, n_min,
# final clearance) as plain data, ready for the CLI's table or JSON. Pure; no I/O.
"""Closed-form plan of a scenario, in the units the CLI prints (degrees at this edge)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.analysis import chain, n_min, segments_to_heading_fraction
from companion.config import Scenario


@dataclass(frozen=True, slots=True)
class SegmentPlan:
    """One segment of the closed-form chain (angles in degrees, for output)."""

    k: int
    beacon_id: int
    gain: float
    alpha_i_deg: float
    theta_i_deg: float
    range_i_m: float
    alpha_f_deg: float
    theta_f_deg: float
    range_f_m: float
    beta: float
    clearance_m: float


@dataclass(frozen=True, slots=True)
class FlightPlan:
    """The whole prediction: alpha_1i, n_min (eq. 42) and one row per beacon.

    ``segments_needed`` is the chain's own count for eq. 41 (see
    :func:`~companion.analysis.segments_to_heading_fraction`; None beyond its limit). It is
    for the human table only: the ``plan --json`` keys are fixed.
    """

    alpha1_deg: float
    n_min: int
    final_clearance_m: float
    segments: tuple[SegmentPlan, ...]
    segments_needed: int | None = None

    def to_json(self) -> dict:
        """The ``plan --json`` document (keys fixed by the CLI contract)."""
        return {
            "alpha1_deg": self.alpha1_deg,
            "n_min": self.n_min,
            "final_clearance_m": self.final_clearance_m,
            "segments": [
                {f: getattr(s, f) for f in SegmentPlan.__dataclass_fields__}
                for s in self.segments
            ],
        }


def plan_scenario(scenario: Scenario, skip_beacons: frozenset[int] = frozenset()) -> FlightPlan:
    """Predict every segment of a scenario's flight in closed form.

    Parameters
    ----------
    scenario : Scenario
    skip_beacons : frozenset of int
        Beacon ids to leave out (failed beacons).

    Returns
    -------
    FlightPlan
    """
    layout = scenario.layout.without(skip_beacons)
    alpha1 = scenario.guidance.initial_heading_rad
    c = chain(layout, alpha1)
    nm = n_min(float(c.beta[0]), float(c.beta[1]), scenario.guidance.final_heading_fraction)
    deg = math.degrees
    rows = tuple(
        SegmentPlan(k + 1, bid, float(c.gain[k]), deg(c.alpha_i_rad[k]), deg(c.theta_i_rad[k]),
                    float(c.range_i_m[k]), deg(c.alpha_f_rad[k]), deg(c.theta_f_rad[k]),
                    float(c.range_f_m[k]), float(c.beta[k]), float(c.clearance_m[k]))
        for k, bid in enumerate(layout.beacon_ids)
    )
    needed = segments_to_heading_fraction(layout, alpha1, scenario.guidance.final_heading_fraction)
    return FlightPlan(deg(alpha1), int(nm), rows[-1].clearance_m, rows, needed)
