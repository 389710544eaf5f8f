# Charter: the beacon bearing sensor model: which beacons the camera sees, with noise,
# dropouts, failures and latency, all from one seeded generator. Pure given its inputs.
"""A body-fixed beacon camera reporting relative bearings (LANDING_TARGET contents)."""

from __future__ import annotations

import collections
import math
import random
from typing import NamedTuple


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

    The beacons are kept in a grid of ``range_m`` cells, and a sample looks only at the
    nine cells around the vehicle: its cost grows with the beacons within range, not with
    the layout.
    """

    def __init__(self, beacons, fov_rad, noise_rad=0.0, dropout=0.0, failed=(), failures=(),
                 latency_s=0.0, blackout=(), seed=0, range_m=30.0, max_targets=16,
                 misread=0.0):
        self.beacons = tuple(beacons)
        self.misread = misread
        self._ids = sorted({b[0] for b in self.beacons})
        self.range_m = range_m
        self.max_targets = max_targets
        self._cell_m = max(range_m, 1e-3)
        self._grid: dict[tuple[int, int], list] = {}
        for place, (bid, bn, be) in enumerate(self.beacons):
            key = (math.floor(bn / self._cell_m), math.floor(be / self._cell_m))
            self._grid.setdefault(key, []).append((place, bid, bn, be))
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
        if any(a <= t_s < b for a, b in self.blackout):
            return
        n, e, d = pos_ned_m
        height = max(0.0, -d)
        ci, cj = math.floor(n / self._cell_m), math.floor(e / self._cell_m)
        in_view = []
        r2_max, grid, failed, failures = self.range_m ** 2, self._grid, self.failed, self.failures
        for a in (-1, 0, 1):
            for c in (-1, 0, 1):
                for place, bid, bn, be in grid.get((ci + a, cj + c), ()):
                    dn, de = bn - n, be - e
                    r2 = dn * dn + de * de
                    if r2 > r2_max or bid in failed or (bid in failures
                                                        and t_s >= failures[bid]):
                        continue
                    b = (math.atan2(de, dn) - yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
                    if abs(b) < self.fov_rad:
                        in_view.append((math.sqrt(r2), place, bid, b))
        in_view.sort()                        # nearest first; the cap keeps the nearest
        out = []
        for r, _place, bid, b in in_view[:self.max_targets]:
            if self.dropout and self._rng.random() < self.dropout:
                continue
            if self.noise_rad:
                b += self._rng.gauss(0.0, self.noise_rad)
            if self.misread and self._rng.random() < self.misread and len(self._ids) > 1:
                bid = self._rng.choice([i for i in self._ids if i != bid])
            out.append(BeaconReading(bid, b, math.atan2(height, r), t_s))
        self._queue.append((t_s + self.latency_s, out))

    def due(self, t_s: float) -> list[BeaconReading]:
        """Readings whose delivery time has come (oldest first)."""
        ready: list[BeaconReading] = []
        q = self._queue
        while q and q[0][0] <= t_s + 1e-9:
            ready.extend(q.popleft()[1])
        return ready
