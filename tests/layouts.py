# Charter: hypothesis strategies and builders for random beacon layouts, shared by the
# core's property tests.
"""Random layouts: spacing, start offset, sigma_max, alpha_1i, azimuth and side."""

from __future__ import annotations

import math
from dataclasses import dataclass

from hypothesis import strategies as st

from companion.core.analysis import Layout
from companion.core.geometry import WallFrame


@dataclass(frozen=True)
class Case:
    """A random flight: wall-frame layout plus where it sits in NED."""

    first_x_m: float
    gaps_m: tuple[float, ...]
    start_y_m: float
    sigma_max_rad: float
    alpha_fraction: float
    azimuth_rad: float
    side: int

    @property
    def xs(self) -> list[float]:
        """Along-track beacon positions in the wall frame (B1 at the origin), metres."""
        xs = [0.0]
        for g in self.gaps_m:
            xs.append(xs[-1] + g)
        return xs

    @property
    def theta1(self) -> float:
        return math.atan2(-self.start_y_m, self.first_x_m)

    @property
    def alpha1(self) -> float:
        # alpha_1i in (0, sigma_max + theta1): eq. 1 with the beacon on the
        # wall side of the nose.
        return self.alpha_fraction * (self.sigma_max_rad + self.theta1)

    def layout(self) -> Layout:
        ids = tuple(range(1, len(self.xs) + 1))
        return Layout(ids, tuple(self.xs), -self.first_x_m, self.start_y_m, self.sigma_max_rad)

    def frame(self) -> WallFrame:
        # Put the first beacon at an arbitrary NED point, line along azimuth.
        return WallFrame((3.0, -2.0), self.azimuth_rad, self.side)

    def ned(self):
        f = self.frame()
        beacons = {i + 1: f.wall2ned(x, 0.0) for i, x in enumerate(self.xs)}
        start = f.wall2ned(-self.first_x_m, self.start_y_m)
        return beacons, start


@st.composite
def cases(draw, max_beacons: int = 6) -> Case:
    n = draw(st.integers(2, max_beacons))
    sigma = math.radians(draw(st.floats(35.0, 85.0)))
    first = draw(st.floats(2.0, 15.0))
    y0 = draw(st.floats(0.3, 5.0))
    theta1 = math.atan2(-y0, first)
    if sigma + theta1 <= math.radians(3.0):  # B1 barely in view at any heading
        sigma = min(math.radians(85.0), -theta1 + math.radians(10.0))
    return Case(
        first_x_m=first,
        gaps_m=tuple(draw(st.floats(2.0, 10.0)) for _ in range(n - 1)),
        start_y_m=y0,
        sigma_max_rad=sigma,
        alpha_fraction=draw(st.floats(0.02, 0.97)),
        azimuth_rad=draw(st.floats(-math.pi, math.pi, exclude_max=True)),
        side=draw(st.sampled_from([1, -1])),
    )
