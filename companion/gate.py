# Charter: bearing plausibility. Each measured bearing is checked against the beacon map and
# the vehicle's own position estimate, and against the fastest a bearing can physically
# turn; what fails is dropped and counted by reason. Sans-IO: samples in, samples out.
"""The bearing gate (sensor.gate_deg).

A bearing sensor can be fooled (a spoofed LANDING_TARGET, a reflection, a marker that is
not ours) or broken (a wrong id). The companion knows where the beacons are and, from the
autopilot's LOCAL_POSITION_NED, roughly where it is, so it knows roughly where each beacon
must appear:

* **id**: a bearing to an id that is not in the layout is dropped (``unknown_beacon``);
* **position**: a bearing more than ``gate_rad`` from the one predicted from the position
  estimate and the map is dropped (``gated_position``); the gate is wide (25 deg by default)
  because the estimate drifts, and it is skipped while no fresh position is known;
* **rate**: a bearing that turned faster than a bearing can since the beacon's last
  accepted one is dropped (``gated_rate``). A bearing turns at the yaw rate plus the line of
  sight's rate, and the line of sight turns at most at speed over range; the range to any
  beacon is at least the distance to the beacon line, which the flight never lets fall under
  ``guidance.min_clearance_m``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping

#: the speed over ground the rate check allows, as a multiple of the guidance speed (the
#: velocity setpoint's lead and a gust push it above the speed flown)
RATE_SPEED_FACTOR = 2.0
#: and what it allows on top, rad: the sensor's noise between two samples
RATE_SLACK_RAD = math.radians(5.0)
#: the position is carried to the bearing's time with its velocity by at most this, s
MAX_EXTRAPOLATION_S = 0.1
#: an older position estimate is not used for the position check, s
MAX_POSITION_AGE_S = 0.3

_TWO_PI = 2.0 * math.pi


class BearingGate:
    """Check a sample's bearings; keep those that are plausible.

    Parameters
    ----------
    beacons_ne_m : mapping
        Beacon id -> (north, east) metres: the map.
    gate_rad : float or None
        Widest difference from the predicted bearing, radians; None: no position check.
    speed_m_s : float
        The guidance speed, m/s.
    min_range_m : float
        The least range to a beacon the flight allows (``guidance.min_clearance_m``), m.
    """

    __slots__ = ("_map", "_gate", "_max_los_rate", "_last", "_t", "_out", "dropped")

    def __init__(self, beacons_ne_m: Mapping[int, tuple[float, float]], gate_rad: float | None,
                 speed_m_s: float, min_range_m: float):
        self._map = dict(beacons_ne_m)
        self._gate = gate_rad
        self._max_los_rate = RATE_SPEED_FACTOR * speed_m_s / max(min_range_m, 0.1)
        self._last: dict[int, tuple[float, float]] = {}   # id -> (t_s, bearing_rad) accepted
        self._t = math.nan
        self._out: dict[int, float] = {}
        #: what was dropped, by reason: unknown_beacon, gated_position, gated_rate
        self.dropped: Counter = Counter()

    def check(self, t_s: float, bearings_rad: Mapping[int, float], yaw_rad: float,
              yaw_rate_rad_s: float, position=None) -> dict[int, float]:
        """The plausible bearings of the sample taken at ``t_s``.

        A sample is judged once: asked again for the same ``t_s`` (the flight loop answers
        several ticks from one camera sample) the same result comes back, uncounted.

        Parameters
        ----------
        t_s : float
            The sample's time (autopilot time), s.
        bearings_rad : mapping
            Beacon id -> bearing (body frame, positive clockwise), rad.
        yaw_rad, yaw_rate_rad_s : float
            The vehicle's yaw at ``t_s`` and its rate.
        position : (t_s, (n, e), (vn, ve)) or None
            The newest position estimate (NED m, m/s) and its time.
        """
        if t_s == self._t:
            return self._out
        pred_n = pred_e = math.nan
        if self._gate is not None and position is not None:
            pt, (n, e), (vn, ve) = position
            age = t_s - pt
            if -MAX_EXTRAPOLATION_S <= age <= MAX_POSITION_AGE_S:
                dt = min(max(age, 0.0), MAX_EXTRAPOLATION_S)
                pred_n, pred_e = n + vn * dt, e + ve * dt
        out: dict[int, float] = {}
        turn_rate = abs(yaw_rate_rad_s) + self._max_los_rate
        for bid, b in bearings_rad.items():
            where = self._map.get(bid)
            if where is None:
                self.dropped["unknown_beacon"] += 1
                continue
            if pred_n == pred_n:         # a position to predict from
                los = math.atan2(where[1] - pred_e, where[0] - pred_n)
                err = (b - (los - yaw_rad) + math.pi) % _TWO_PI - math.pi
                if not abs(err) <= self._gate:
                    self.dropped["gated_position"] += 1
                    continue
            last = self._last.get(bid)
            if last is not None:
                turned = abs((b - last[1] + math.pi) % _TWO_PI - math.pi)
                if not turned <= RATE_SLACK_RAD + turn_rate * max(t_s - last[0], 0.0):
                    self.dropped["gated_rate"] += 1
                    continue
            self._last[bid] = (t_s, b)
            out[bid] = b
        self._t, self._out = t_s, out
        return out
