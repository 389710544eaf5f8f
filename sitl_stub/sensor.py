# Charter: the beacon bearing sensor model: which beacons the camera sees, with noise,
# dropouts, failures and latency, all from one seeded generator. Pure given its inputs.
"""A body-fixed beacon camera reporting relative bearings (LANDING_TARGET contents)."""

from __future__ import annotations

import collections
import math
import random
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class BeaconReading:
    """One detection: beacon id, bearing (rad, clockwise +), elevation (rad), sample time."""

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
    """

    def __init__(self, beacons, fov_rad, noise_rad=0.0, dropout=0.0, failed=(), failures=(),
                 latency_s=0.0, blackout=(), seed=0):
        self.beacons = tuple(beacons)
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
        out = []
        n, e, d = pos_ned_m
        height = max(0.0, -d)
        for bid, bn, be in self.beacons:
            if bid in self.failed or (bid in self.failures and t_s >= self.failures[bid]):
                continue
            dn, de = bn - n, be - e
            b = (math.atan2(de, dn) - yaw_rad + math.pi) % (2.0 * math.pi) - math.pi
            if abs(b) >= self.fov_rad:
                continue
            if self.dropout and self._rng.random() < self.dropout:
                continue
            if self.noise_rad:
                b += self._rng.gauss(0.0, self.noise_rad)
            out.append(BeaconReading(bid, b, math.atan2(height, math.hypot(dn, de)), t_s))
        self._queue.append((t_s + self.latency_s, out))

    def due(self, t_s: float) -> list[BeaconReading]:
        """Readings whose delivery time has come (oldest first)."""
        ready: list[BeaconReading] = []
        q = self._queue
        while q and q[0][0] <= t_s + 1e-9:
            ready.extend(q.popleft()[1])
        return ready
