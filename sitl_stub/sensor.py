# Charter: the beacon bearing sensor model: which beacons the camera sees, with noise,
# dropouts, failures and latency, all from one seeded generator. Pure given its inputs.
"""A body-fixed beacon camera reporting relative bearings (LANDING_TARGET contents)."""

from __future__ import annotations

import collections
import math
import random
from typing import NamedTuple

#: the grid's cells are this many to the sensor's range: finer cells list fewer beacons
#: beyond range, but each beacon is listed in more cells (about 67 at 4)
CELLS_PER_RANGE = 4


def _reach_grid(beacons, range_m: float, cell_m: float) -> dict[tuple[int, int], list]:
    """Cell (i, j), the square [i, i+1) x [j, j+1) cells north and east, -> the beacons
    (place, id, north_m, east_m), in sequence, within ``range_m`` of some point of it
    (with a micrometre's slack for the rounding of a position's cell)."""
    grid: dict[tuple[int, int], list] = {}
    reach = range_m + 1e-6
    for place, (bid, bn, be) in enumerate(beacons):
        entry = (place, bid, bn, be)
        i0, i1 = math.floor((bn - reach) / cell_m), math.floor((bn + reach) / cell_m)
        j0, j1 = math.floor((be - reach) / cell_m), math.floor((be + reach) / cell_m)
        for i in range(i0, i1 + 1):
            dn = max(i * cell_m - bn, 0.0, bn - (i + 1) * cell_m)
            for j in range(j0, j1 + 1):
                de = max(j * cell_m - be, 0.0, be - (j + 1) * cell_m)
                if dn * dn + de * de <= reach * reach:
                    grid.setdefault((i, j), []).append(entry)
    return grid


class BeaconReading(NamedTuple):
    """One detection: beacon id, bearing (rad, clockwise +), elevation (rad), sample time.
    (Immutable, as a tuple: a sample makes one per beacon in view, at under half a frozen
    dataclass's cost.)"""

    beacon_id: int
    bearing_rad: float
    elevation_rad: float
    t_s: float


class BeaconSensor:
    """Sample the beacons in view and deliver them after the configured latency.

    Parameters
    ----------
    beacons : sequence of (id, north_m, east_m)
    fov_rad : float
        Half-angle of the camera's horizontal field of view, radians.
    noise_rad : float
        1-sigma Gaussian bearing noise, radians.
    dropout : float
        Probability that a detection is missing from a sample.
    failed : iterable of int
        Beacons never reported.
    failures : iterable of (id, t_s)
        Beacons that go dark at a time.
    latency_s : float
        Delay between measuring and delivering a sample.
    blackout : iterable of (start_s, end_s)
        Windows in which nothing is reported.
    seed : int
    range_m : float
        Greatest range, m: a beacon farther is not seen.
    max_targets : int
        At most this many detections a sample: the nearest in view.
    misread : float
        Probability that a detection reports another of the layout's ids.

    Each cell of a grid a quarter of ``range_m`` wide lists, in sequence, the beacons within
    range of some point of it, and a sample looks only at the vehicle's cell: its cost grows
    with the beacons within range (and a quarter-range's slack), not with the layout.
    """

    def __init__(self, beacons, fov_rad, noise_rad=0.0, dropout=0.0, failed=(), failures=(),
                 latency_s=0.0, blackout=(), seed=0, range_m=30.0, max_targets=16,
                 misread=0.0):
        self.beacons = tuple(beacons)
        self.misread = misread
        self._ids = sorted({b[0] for b in self.beacons})
        self.range_m = range_m
        self.max_targets = max_targets
        self._cell_m = max(range_m / CELLS_PER_RANGE, 1e-3)
        self._grid = _reach_grid(self.beacons, range_m, self._cell_m)
        self.fov_rad = fov_rad
        self.noise_rad = noise_rad
        self.dropout = dropout
        self.failed = frozenset(failed)
        self.failures = dict(failures)
        self.latency_s = latency_s
        self.blackout = tuple(blackout)
        self._rng = random.Random(seed)
        self._queue: collections.deque = collections.deque()

    def measure(self, t_s: float, pos_ned_m, yaw_rad: float) -> None:
        """Take a sample now; it becomes deliverable at ``t_s + latency_s``."""
        if self.blackout and any(a <= t_s < b for a, b in self.blackout):
            return
        n, e, d = pos_ned_m
        height = max(0.0, -d)
        cell = self._cell_m
        in_view = []
        r2_max, failed, failures, fov = self.range_m ** 2, self.failed, self.failures, self.fov_rad
        atan2, pi, two_pi = math.atan2, math.pi, 2.0 * math.pi
        for place, bid, bn, be in self._grid.get((math.floor(n / cell), math.floor(e / cell)),
                                                 ()):
            dn, de = bn - n, be - e
            r2 = dn * dn + de * de
            if r2 > r2_max or bid in failed or (failures and bid in failures
                                                and t_s >= failures[bid]):
                continue
            b = (atan2(de, dn) - yaw_rad + pi) % two_pi - pi
            if abs(b) < fov:
                in_view.append((r2, place, bid, b))
        in_view.sort()                        # nearest first; the cap keeps the nearest
        if len(in_view) > self.max_targets:
            del in_view[self.max_targets:]
        out = []
        rng, sqrt = self._rng, math.sqrt
        for r2, _place, bid, b in in_view:
            if self.dropout and rng.random() < self.dropout:
                continue
            if self.noise_rad:
                b += rng.gauss(0.0, self.noise_rad)
            if self.misread and rng.random() < self.misread and len(self._ids) > 1:
                bid = rng.choice([i for i in self._ids if i != bid])
            out.append(BeaconReading(bid, b, atan2(height, sqrt(r2)), t_s))
        self._queue.append((t_s + self.latency_s, out))

    def due(self, t_s: float) -> list[BeaconReading]:
        """Readings whose delivery time has come (oldest first)."""
        ready: list[BeaconReading] = []
        q = self._queue
        while q and q[0][0] <= t_s + 1e-9:
            ready.extend(q.popleft()[1])
        return ready
