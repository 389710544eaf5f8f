# Charter: statistics that merge. One Stat per quantity per block of flights, merged in a
# fixed order, gives the same bits however the blocks were spread over workers; memory is a
# histogram's, not the data's. Pure: arrays in, numbers out.
"""Mergeable summaries of many flights (for ``montecarlo``).

* mean and standard deviation: each block's own (numpy on the block's values), merged by the
  pairwise formulas of Chan, Golub and LeVeque, always in block order, so the result does not
  depend on which worker ran which block;
* percentiles (1st, 50th, 99th, numpy's linear definition): from a histogram of 2^17 buckets
  per octave (a bucket is under 8e-6 of its value wide) that keeps each bucket's count,
  least and greatest value. Merging adds counts, so it is exact and order-free; a
  percentile is read within its bucket, between the bucket's least and greatest value, and
  is exact whenever its bucket holds one distinct value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: buckets per octave of the percentile histogram: log2 of it
OCTAVE_BITS = 17
_EXP_OFFSET = 1100          # frexp exponents are at least -1073


def bucket_keys(x: np.ndarray) -> np.ndarray:
    """Integer keys that sort as the values do, one bucket per 2^-17 of an octave."""
    m, e = np.frexp(np.abs(x))
    mag = (e.astype(np.int64) + _EXP_OFFSET) * (1 << OCTAVE_BITS) + np.floor(
        (m - 0.5) * (1 << (OCTAVE_BITS + 1))).astype(np.int64)
    return np.where(x == 0.0, 0, np.where(x < 0.0, -mag, mag))


@dataclass
class Stat:
    """Count, mean, sum of squared deviations and the bucket histogram of one quantity."""

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0
    #: bucket key -> [count, least, greatest]
    buckets: dict = field(default_factory=dict)

    @classmethod
    def of(cls, values) -> Stat:
        x = np.asarray(values, dtype=float)
        x = x[np.isfinite(x)]
        if len(x) == 0:
            return cls()
        mean = float(x.mean())
        m2 = float(((x - mean) ** 2).sum())
        keys = bucket_keys(x)
        order = np.argsort(keys, kind="stable")
        keys, xs = keys[order], x[order]
        starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        counts = np.diff(np.r_[starts, len(keys)])
        lows = np.minimum.reduceat(xs, starts)
        highs = np.maximum.reduceat(xs, starts)
        buckets = {int(k): [int(c), float(lo), float(hi)]
                   for k, c, lo, hi in zip(keys[starts], counts, lows, highs, strict=True)}
        return cls(len(x), mean, m2, buckets)

    def merge(self, other: Stat) -> None:
        """Add ``other`` (the next block) into this one."""
        if other.n == 0:
            return
        if self.n == 0:
            self.n, self.mean, self.m2 = other.n, other.mean, other.m2
            self.buckets = {k: list(v) for k, v in other.buckets.items()}
            return
        n = self.n + other.n
        delta = other.mean - self.mean
        self.mean += delta * other.n / n
        self.m2 += other.m2 + delta * delta * self.n * other.n / n
        self.n = n
        for k, (c, lo, hi) in other.buckets.items():
            mine = self.buckets.get(k)
            if mine is None:
                self.buckets[k] = [c, lo, hi]
            else:
                mine[0] += c
                mine[1] = min(mine[1], lo)
                mine[2] = max(mine[2], hi)

    def std(self) -> float:
        """Sample standard deviation (n - 1); 0 for one value."""
        return math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else 0.0

    def percentile(self, p: float) -> float:
        """The p-th percentile (numpy's linear interpolation between order statistics)."""
        if self.n == 0:
            return math.nan
        rank = (self.n - 1) * p / 100.0
        lo, hi = math.floor(rank), math.ceil(rank)
        a, b = self._order_stat([lo, hi])
        return a + (b - a) * (rank - lo)

    def _order_stat(self, ranks):
        out, seen = [], 0
        keys = sorted(self.buckets)
        want = iter(sorted(ranks))
        r = next(want)
        for k in keys:
            c, low, high = self.buckets[k]
            while r is not None and r < seen + c:
                out.append(low if c == 1 else low + (high - low) * (r - seen) / (c - 1))
                r = next(want, None)
            seen += c
            if r is None:
                break
        return out

    def to_json(self) -> dict:
        """{"mean", "std", "p01", "p50", "p99"}; nulls when there is no value."""
        if self.n == 0:
            return {"mean": None, "std": None, "p01": None, "p50": None, "p99": None}
        return {"mean": self.mean, "std": self.std(), "p01": self.percentile(1.0),
                "p50": self.percentile(50.0), "p99": self.percentile(99.0)}

    def histogram(self, bins: int = 60) -> tuple[np.ndarray, np.ndarray]:
        """(counts, edges) of ``bins`` equal bins from the least to the greatest value, from
        the buckets (for a plot)."""
        lo = min(v[1] for v in self.buckets.values())
        hi = max(v[2] for v in self.buckets.values())
        edges = np.linspace(lo, hi if hi > lo else lo + 1e-9, bins + 1)
        mids = np.array([0.5 * (v[1] + v[2]) for v in self.buckets.values()])
        counts = np.array([v[0] for v in self.buckets.values()])
        return np.histogram(mids, edges, weights=counts)[0], edges
