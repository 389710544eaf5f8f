# Charter: beacon identity. A beacon is its place in the layout's sequence; its id is only
# what the sensor reports, and ids may repeat along a long path. This maps a reported id to
# the beacon it can be (the nearest ahead with that id, within reach of the active one),
# at a cost that grows with the bearings reported, never with the layout. Pure.
"""Reported beacon ids to places in the sequence.

A sensor sees no farther than ``range_m``. While the companion flies on beacon ``k`` (it
sees it, so it is within ``range_m`` of it), any beacon it sees is within ``2 * range_m``
of beacon ``k``. The config refuses two beacons with one id closer than that
(:func:`companion.config._check_ids`), so a reported id names at most one beacon that can
be in view: the first with that id at or after ``k`` in the sequence whose distance from
``k`` along the path is under ``2 * range_m`` (the *reach* of ``k``; always at least the
next beacon, which a vehicle coasting toward it may only see from farther on, and which
the config never lets share ``k``'s id). A reported
id beyond the reach is a far beacon (a misread, a reflection, a spoof) and is dropped.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from collections.abc import Mapping, Sequence


class BeaconIndex:
    """Which beacon of the layout a reported id means.

    Parameters
    ----------
    ids : sequence of int
        The id of each beacon, in flight order (repeats allowed).
    ne_m : sequence of (float, float)
        Each beacon's (north, east), metres.
    range_m : float
        The sensor's greatest range (``sensor.range_m``), m.
    """

    __slots__ = ("ids", "ne_m", "range_m", "_where", "_reach", "_along", "dropped")

    def __init__(self, ids: Sequence[int], ne_m: Sequence[tuple[float, float]], range_m: float):
        self.ids = tuple(ids)
        self.ne_m = tuple(ne_m)
        self.range_m = range_m
        where: dict[int, list[int]] = {}
        for i, bid in enumerate(self.ids):
            where.setdefault(bid, []).append(i)
        self._where = {bid: tuple(v) for bid, v in where.items()}
        n = len(self.ids)
        along = [0.0] * n                 # distance along the path from the first beacon
        for i in range(1, n):
            (n0, e0), (n1, e1) = self.ne_m[i - 1], self.ne_m[i]
            along[i] = along[i - 1] + math.hypot(n1 - n0, e1 - e0)
        reach, j = [0] * n, 0
        for i in range(n):
            j = max(j, i)
            while j + 1 < n and along[j + 1] - along[i] < 2.0 * range_m:
                j += 1
            reach[i] = min(max(j, i + 1), n - 1)
        self._reach = tuple(reach)
        self._along = tuple(along)
        #: reported ids dropped, by reason: unknown_beacon (no such id), far_beacon
        self.dropped: Counter = Counter()

    def __len__(self) -> int:
        return len(self.ids)

    def reach(self, anchor: int) -> int:
        """The last beacon that can be in view while flying on beacon ``anchor``."""
        return self._reach[anchor]

    def places(self, bearings_rad: Mapping[int, float], anchor: int) -> dict[int, float]:
        """A sample's bearings keyed by place instead of reported id. An unknown id or a
        beacon out of reach is dropped and counted (``dropped``); one already passed is left
        out (the camera may still see it), not counted."""
        out: dict[int, float] = {}
        where_of, reach = self._where, self._reach[anchor]
        for bid, b in bearings_rad.items():
            where = where_of.get(bid)
            if where is None:
                self.dropped["unknown_beacon"] += 1
                continue
            k = bisect.bisect_left(where, anchor) if len(where) > 1 else 0
            i = where[k] if k < len(where) else -1
            if anchor <= i <= reach:
                out[i] = b
            elif i > reach and not (k and self._passed(where[k - 1], anchor)):
                self.dropped["far_beacon"] += 1
            # else: a beacon already passed, still in a wide camera's view: not flown again
        return out

    def _passed(self, place: int, anchor: int) -> bool:
        """Is ``place`` behind ``anchor`` but near enough to be in view still?"""
        return self._along[anchor] - self._along[place] <= 2.0 * self.range_m
