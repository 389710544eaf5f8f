# Charter: turn a scenario into the closed-form flight plan (per-segment table, n_min,
# final clearance) as plain data, ready for the CLI's table or JSON. Pure; no I/O.
"""Closed-form plan of a scenario, in the units the CLI prints (degrees at this edge)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import Scenario, pieces
from companion.core.analysis import HALF_PI, Layout, chain, n_min, segments_to_heading_fraction
from companion.core.corners import CornerTurn, switch_heading_rad, switch_step_rad

#: how a reason for a beacon beyond the sensor's range ends
OUT_OF_REACH = "the sensor does not report it"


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
    :func:`~companion.core.analysis.segments_to_heading_fraction`; None beyond its limit). It is
    for the human table only: the ``plan --json`` keys are fixed.
    """

    alpha1_deg: float
    n_min: int
    final_clearance_m: float
    segments: tuple[SegmentPlan, ...]
    segments_needed: int | None = None
    #: why the segments after the last row are not in closed form ("" when every segment
    #: is): a broken line, past a corner, or a beacon beyond the sensor's range
    open_reason: str = ""
    #: every corner's share of its turn and the switch where it is taken, as flown
    corners: tuple[CornerTurn, ...] = ()
    #: the rows stop at a beacon beyond ``sensor.range_m`` (not at a corner)
    out_of_reach: bool = False

    def to_json(self) -> dict:
        """The ``plan --json`` document (keys fixed by the CLI contract)."""
        return {
            "alpha1_deg": self.alpha1_deg,
            "n_min": self.n_min,
            "final_clearance_m": (None if math.isnan(self.final_clearance_m)
                                  else self.final_clearance_m),      # strict JSON: null
            "segments": [
                {f: getattr(s, f) for f in SegmentPlan.__dataclass_fields__}
                for s in self.segments
            ],
        }


def plan_scenario(scenario: Scenario, skip_beacons: frozenset[int] = frozenset()) -> FlightPlan:
    """Predict every segment of a scenario's flight in closed form.

    On a broken line (beacons with ``wall_deg``) each piece is chained in its own wall
    frame, from where the last segment of the piece before it ends: the position carried
    over, the heading turned by the corner but for the course's step at the switch (a
    corner's share of its turn, ``guidance.corner_turn_fraction`` or each corner's own:
    ``Scenario.corner_schedule``; at a corner away from the vehicle, by default, taken at
    the next switch, where the chain is cut again). A segment whose beacon is not in view
    when it should begin (look angle outside (0, fov)), or is behind the vehicle or past the
    wall in its frame, is not in closed form: the rows stop there and ``open_reason`` says
    why. So does a segment whose beacon is farther than ``sensor.range_m`` when it should
    begin (the flight would find nothing to switch to); when that is the first, there are no
    rows and the final clearance is nan.

    Parameters
    ----------
    scenario : Scenario
    skip_beacons : frozenset of int
        Beacon ids to leave out (failed beacons).

    Returns
    -------
    FlightPlan
    """
    alpha1 = scenario.guidance.initial_heading_rad
    fov = scenario.guidance.fov_rad
    deg = math.degrees
    rows: list[SegmentPlan] = []
    frames = scenario.frames
    layout = scenario.layout.without(skip_beacons)
    first_layout, reason = layout, ""
    state = None                          # (north, east, alpha, azimuth) at the last switch
    # with no beacon failed, no corner's contingencies are flown: not solved (on a long
    # winding path they are half the work)
    corners = scenario.corner_schedule(contingencies=bool(skip_beacons))
    steps = scenario.place_course_steps(corners)
    skips = scenario.skip_course_steps(corners)
    after = scenario.after_skip_course_steps(corners)
    skipped = {p for p, b in enumerate(scenario.beacons) if b.id in skip_beacons}
    after_cuts = {q for p, q in after if p in skipped}
    reach = scenario.sensor.range_m
    last = -1                             # the place of the last beacon chained
    before = -1                           # ... and of the one chained before it
    for (first, end), frame in zip(pieces(scenario.beacons), frames, strict=True):
        # a run: the piece, cut where the course steps inside it (a deferred share, or a
        # step after a switch that passed over a failed beacon)
        cuts = [first, *(p for p in range(first + 1, end)
                         if steps[p] != 0.0 or p in after_cuts), end]
        for a, z in zip(cuts[:-1], cuts[1:], strict=True):
            run = [(p, b) for p, b in enumerate(scenario.beacons[a:z], start=a)
                   if b.id not in skip_beacons]
            if not run:
                continue
            bs = [b for _, b in run]
            if state is not None:
                n, e, alpha_prev, a_prev = state
                x0, y0 = frame.ned2wall(n, e)
                where = "the corner" if a_prev != frame.azimuth_rad else "the switch"
                passed = before + 1 if last - before == 2 else -1   # by the switch onto last
                alpha1 = switch_heading_rad(alpha_prev, frame.side, a_prev, frame.azimuth_rad,
                                            switch_step_rad(steps, skips, last + 1,
                                                            run[0][0], after, passed))
                layout = Layout(tuple(b.id for b in bs),
                                tuple(frame.ned2wall(b.north_m, b.east_m)[0] for b in bs),
                                x0, y0, fov)
                theta = layout.theta1_rad
                if not (-HALF_PI < theta < 0.0 and y0 > 0.0):
                    reason = (f"beacon {bs[0].id} is behind the vehicle or past the wall in "
                              f"its piece's frame at {where} (theta {deg(theta):.1f} deg)")
                    break
                # in view from the course flown into the switch (where the flight acquires
                # it) and from the course the segment starts on
                carried = switch_heading_rad(alpha_prev, frame.side, a_prev, frame.azimuth_rad,
                                             0.0)
                for look in (carried - theta, alpha1 - theta):
                    if not 0.0 < look < fov:
                        reason = (f"beacon {bs[0].id} is out of view at {where} (look angle "
                                  f"{deg(look):.1f} deg, fov {deg(fov):g})")
                        break
                if reason:
                    break
            with np.errstate(all="ignore"):   # a segment out of closed form: nan, said below
                c = chain(layout, alpha1)
            k0 = len(rows)
            rows += [
                SegmentPlan(k0 + k + 1, bid, float(c.gain[k]), deg(c.alpha_i_rad[k]),
                            deg(c.theta_i_rad[k]), float(c.range_i_m[k]), deg(c.alpha_f_rad[k]),
                            deg(c.theta_f_rad[k]), float(c.range_f_m[k]), float(c.beta[k]),
                            float(c.clearance_m[k]))
                for k, bid in enumerate(layout.beacon_ids)
            ]
            far = next((k0 + k for k in range(len(layout.beacon_ids))
                        if not c.range_i_m[k] <= reach), None)      # nan: out of reach too
            if far is not None:
                reason = (f"beacon {rows[far].beacon_id} is {rows[far].range_i_m:.1f} m away "
                          f"when its segment should begin, beyond sensor.range_m = "
                          f"{reach:g} m: {OUT_OF_REACH}")
                del rows[far:]
                break
            x_f, y_f = float(c.x_f_m[-1]), float(c.clearance_m[-1])
            n, e = frame.wall2ned(x_f, y_f)
            state = (n, e, float(c.alpha_f_rad[-1]), frame.azimuth_rad)
            before = run[-2][0] if len(run) >= 2 else last
            last = run[-1][0]
        if reason:
            break
    alpha1 = scenario.guidance.initial_heading_rad
    with np.errstate(all="ignore"):
        c1 = chain(first_layout, alpha1)
    nm = n_min(float(c1.beta[0]), float(c1.beta[1]) if len(c1.beta) > 1 else float(c1.beta[0]),
               scenario.guidance.final_heading_fraction)
    needed = segments_to_heading_fraction(first_layout, alpha1,
                                          scenario.guidance.final_heading_fraction)
    final = rows[-1].clearance_m if rows else math.nan       # not even the first in reach
    return FlightPlan(deg(alpha1), int(nm), final, tuple(rows), needed, reason, corners,
                      reason.endswith(OUT_OF_REACH))


def closed_form_path(plan: FlightPlan, beacon_x_m: dict, speed_m_s: float,
                     samples: int = 60):
    """The closed form's own trajectory in the wall frame: along every segment the range
    as a function of the line of sight (eq. 6 with the segment's gain, from its start),
    ``samples`` points a segment. ``beacon_x_m``: beacon id -> x along the wall.

    Returns
    -------
    x_m, y_m, alpha_deg, t_s : list of float
        Position, heading, and the time along the path at ``speed_m_s``.
    """
    xs, ys, al, ts = [], [], [], []
    t = 0.0
    for s in plan.segments:
        xb = beacon_x_m[s.beacon_id]
        th_i, th_f = math.radians(s.theta_i_deg), math.radians(s.theta_f_deg)
        a_i, gain = math.radians(s.alpha_i_deg), s.gain
        look_i = a_i - th_i
        for j in range(samples):
            th = th_i + (th_f - th_i) * j / (samples - 1)
            look = look_i + (gain - 1.0) * (th - th_i)
            r = s.range_i_m * (math.sin(look) / math.sin(look_i)) ** (1.0 / (gain - 1.0))
            x, y = xb - r * math.cos(th), -r * math.sin(th)
            if xs:
                t += math.hypot(x - xs[-1], y - ys[-1]) / speed_m_s
            xs.append(x)
            ys.append(y)
            al.append(math.degrees(a_i + gain * (th - th_i)))
            ts.append(t)
    return xs, ys, al, ts
