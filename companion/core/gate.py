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
_NO_POSITION = (math.nan, math.nan)
_UNREAD = object()           # a bearing not read yet (None: read, and dropped)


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

    __slots__ = ("_map", "_known", "_gate", "_max_los_rate", "_last", "_t", "_out", "dropped")


    def __init__(self, beacons_ne_m: Mapping[int, tuple[float, float]], gate_rad: float | None,
                 speed_m_s: float, min_range_m: float):
        self._map = dict(beacons_ne_m)
        self._known = self._map.keys()
        self._gate = gate_rad
        self._max_los_rate = RATE_SPEED_FACTOR * speed_m_s / max(min_range_m, 0.1)
        self._last: dict[int, tuple[float, float]] = {}   # id -> (t_s, bearing_rad) accepted
        self._t = math.nan
        self._out: GatedBearings | None = None
        #: what was dropped, by reason: unknown_beacon, gated_position, gated_rate
        self.dropped: Counter = Counter()

    def check(self, t_s: float, bearings_rad: Mapping[int, float], yaw_rad: float,
              yaw_rate_rad_s: float, position=None) -> GatedBearings:
        """The sample taken at ``t_s``, its bearings checked as they are read.

        Returns a read-only mapping over the reported ids: ``get(id)`` (or ``[id]``) checks
        that bearing on first use and gives it, or None (``KeyError``) when it fails, so a
        tick costs the checks of the bearings guidance reads (the active beacon's, and the
        candidates' at a switch), not of every beacon in view. Ids the layout does not have
        are dropped (and counted) at once. Asked again for the same ``t_s`` (the flight loop
        answers several ticks from one camera sample), the same view comes back.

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
        if not self._known >= bearings_rad.keys():       # one set comparison, in C
            unknown = bearings_rad.keys() - self._known
            self.dropped["unknown_beacon"] += len(unknown)
            bearings_rad = {k: v for k, v in bearings_rad.items() if k not in unknown}
        view = _new_view(GatedBearings)              # (see GatedBearings.__slots__)
        view._gate, view._raw, view._t, view._yaw = self, bearings_rad, t_s, yaw_rad
        view._turn = abs(yaw_rate_rad_s) + self._max_los_rate
        view._position, view._pred, view._seen = position, None, {}
        self._t, self._out = t_s, view
        return view

    def _predicted(self, t_s: float, position) -> tuple[float, float]:
        """The position (n, e) at ``t_s`` from the estimate, or (nan, nan): none to use."""
        if self._gate is None or position is None:
            return _NO_POSITION
        pt, (n, e), (vn, ve) = position
        dt = t_s - pt                    # the estimate's age, carried by at most the limit
        if not -MAX_EXTRAPOLATION_S <= dt <= MAX_POSITION_AGE_S:
            return _NO_POSITION
        if dt < 0.0:
            dt = 0.0
        elif dt > MAX_EXTRAPOLATION_S:
            dt = MAX_EXTRAPOLATION_S
        return n + vn * dt, e + ve * dt

    def _judge(self, view: GatedBearings, bid: int, b: float) -> bool:
        """Is bearing ``b`` of beacon ``bid`` in ``view``'s sample plausible? (Counts what
        is not.)"""
        pred = view._pred
        if pred is None:                 # the position at the sample's time: once a sample
            pred = view._pred = self._predicted(view._t, view._position)
        pred_n, pred_e = pred
        t_s = view._t
        if pred_n == pred_n:             # a position to predict from
            where = self._map[bid]
            err = (b - (math.atan2(where[1] - pred_e, where[0] - pred_n) - view._yaw)
                   + math.pi) % _TWO_PI - math.pi
            if not abs(err) <= self._gate:
                self.dropped["gated_position"] += 1
                return False
        last = self._last.get(bid)
        if last is not None:
            dt = t_s - last[0]
            turned = abs((b - last[1] + math.pi) % _TWO_PI - math.pi)
            if not turned <= RATE_SLACK_RAD + view._turn * (dt if dt > 0.0 else 0.0):
                self.dropped["gated_rate"] += 1
                return False
        self._last[bid] = (t_s, b)
        return True


class GatedBearings(Mapping):
    """One sample's bearings, each checked by its :class:`BearingGate` when first read.

    A bearing that fails its check reads as absent: ``get`` gives None, ``[]`` raises
    KeyError, ``in`` is False, and ``keys``, ``items`` and ``values`` leave it out. Plain
    iteration (``for bid in view``) gives every reported id of the layout without checking
    any: what a caller reads through ``get`` is what costs.
    """

    # made by BearingGate.check only, which sets every field (no __init__: it runs a tick):
    # the gate, the reported bearings, the sample's time and yaw, the fastest a bearing can
    # turn, the position estimate, the position predicted from it (None until first needed)
    # and the bearings read so far (id -> bearing, or None: dropped)
    __slots__ = ("_gate", "_raw", "_t", "_yaw", "_turn", "_position", "_pred", "_seen")

    def get(self, bid, default=None):
        seen = self._seen
        b = seen.get(bid, _UNREAD)
        if b is _UNREAD:
            b = self._raw.get(bid)
            if b is not None and not self._gate._judge(self, bid, b):
                b = None
            seen[bid] = b
        return default if b is None else b

    def __getitem__(self, bid):
        b = self.get(bid)
        if b is None:
            raise KeyError(bid)
        return b

    def __contains__(self, bid) -> bool:
        return self.get(bid) is not None

    def __iter__(self):
        return iter(self._raw)

    def items(self) -> list[tuple[int, float]]:
        return [(k, b) for k in self._raw if (b := self.get(k)) is not None]

    def keys(self) -> list[int]:
        return [k for k, _b in self.items()]

    def values(self) -> list[float]:
        return [b for _k, b in self.items()]

    def __len__(self) -> int:
        return len(self._raw)


_new_view = object.__new__
