# Charter: frames and angles. NED <-> wall frame, which side the wall is on, angle
# wrapping, and relative bearing <-> look angle, exactly per DESIGN section 2. Pure math.
"""Wall frame and angle conventions (DESIGN section 2).

The wall frame has x along the beacon line in the direction of travel and y away from
the wall toward the vehicle, angles counter-clockwise positive in that frame, so that a
heading ``alpha > 0`` points away from the wall and a beacon below the vehicle has a
line-of-sight angle ``theta < 0``.

With ``A`` the NED azimuth of the beacon line and ``s = +1`` when the wall is on the
vehicle's right (``s = -1`` on its left):

* heading:        ``psi = A - s * alpha``
* line of sight:  ``lambda = A - s * theta``
* bearing:        ``b = s * sigma`` with ``sigma = alpha - theta`` the look angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

WALL_RIGHT = 1
WALL_LEFT = -1


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi).

    Parameters
    ----------
    angle_rad : float
        Any angle, radians.

    Returns
    -------
    float
        The same direction in [-pi, pi), radians.
    """
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class WallFrame:
    """The wall frame of a straight beacon line.

    Parameters
    ----------
    origin_ned_m : tuple of float
        (north, east) of the frame origin (the first beacon), metres.
    azimuth_rad : float
        NED azimuth A of the beacon line, clockwise from north, radians.
    side : int
        ``WALL_RIGHT`` (+1) when the wall is on the vehicle's right, ``WALL_LEFT`` (-1).
    """

    origin_ned_m: tuple[float, float]
    azimuth_rad: float
    side: int

    @classmethod
    def from_line(
        cls, first_ned_m: tuple[float, float], last_ned_m: tuple[float, float],
        vehicle_ned_m: tuple[float, float],
    ) -> WallFrame:
        """Build the frame of the line first -> last, with the side taken from the vehicle.

        Parameters
        ----------
        first_ned_m, last_ned_m : tuple of float
            (north, east) of the first and last beacons, metres.
        vehicle_ned_m : tuple of float
            (north, east) of the vehicle at the start, metres; must not lie on the line.

        Returns
        -------
        WallFrame

        Raises
        ------
        ValueError
            If the two beacons coincide or the vehicle is on the line.
        """
        dn, de = last_ned_m[0] - first_ned_m[0], last_ned_m[1] - first_ned_m[1]
        length = math.hypot(dn, de)
        if length == 0.0:
            raise ValueError("first and last beacons coincide")
        un, ue = dn / length, de / length
        rn, re = vehicle_ned_m[0] - first_ned_m[0], vehicle_ned_m[1] - first_ned_m[1]
        # Component of the vehicle offset to the right of the direction of travel.
        right_m = -ue * rn + un * re
        if abs(right_m) < 1e-9 * max(1.0, length):
            raise ValueError("vehicle is on the beacon line")
        side = WALL_LEFT if right_m > 0.0 else WALL_RIGHT
        return cls((first_ned_m[0], first_ned_m[1]), math.atan2(de, dn), side)

    # --- positions --------------------------------------------------------------------
    def ned2wall(self, north_m: float, east_m: float) -> tuple[float, float]:
        """NED (north, east) -> wall frame (x along the line, y away from the wall), metres."""
        un, ue = math.cos(self.azimuth_rad), math.sin(self.azimuth_rad)
        rn, re = north_m - self.origin_ned_m[0], east_m - self.origin_ned_m[1]
        x_m = un * rn + ue * re
        y_m = self.side * (ue * rn - un * re)
        return x_m, y_m

    def wall2ned(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Wall frame (x, y) -> NED (north, east), metres."""
        un, ue = math.cos(self.azimuth_rad), math.sin(self.azimuth_rad)
        s = self.side
        north_m = self.origin_ned_m[0] + un * x_m + s * ue * y_m
        east_m = self.origin_ned_m[1] + ue * x_m - s * un * y_m
        return north_m, east_m

    # --- directions -------------------------------------------------------------------
    def ned2wall_angle(self, azimuth_rad: float) -> float:
        """NED azimuth (yaw, course or LOS) -> wall-frame angle (alpha or theta), radians."""
        return wrap_pi(self.side * (self.azimuth_rad - azimuth_rad))

    def wall2ned_angle(self, wall_angle_rad: float) -> float:
        """Wall-frame angle (alpha or theta) -> NED azimuth in [-pi, pi), radians."""
        return wrap_pi(self.azimuth_rad - self.side * wall_angle_rad)

    def bearing2look(self, bearing_rad: float) -> float:
        """Relative bearing (clockwise from the nose) -> look angle sigma, radians."""
        return self.side * bearing_rad

    def look2bearing(self, look_rad: float) -> float:
        """Look angle sigma -> relative bearing (clockwise from the nose), radians."""
        return self.side * look_rad


@dataclass(frozen=True, slots=True)
class BrokenLine:
    """A beacon line of straight pieces (a bend, a corner), each with its wall frame, all
    with the wall on one side; each piece runs between the corners where its line meets
    its neighbours' (the first and the last are unbounded). One piece: a straight line.

    Build it with :meth:`of`.
    """

    frames: tuple[WallFrame, ...]
    #: each piece's along-track extent in its own frame, m (x_lo, x_hi)
    bounds: tuple[tuple[float, float], ...]
    #: the pieces that can be nearest to a point of each grid cell (see :meth:`nearest`):
    #: cell -> piece indices, ascending; ``_unbounded`` for a cell not listed
    _cells: dict = field(default_factory=dict, compare=False, repr=False)
    _unbounded: tuple[int, ...] = field(default=(), compare=False, repr=False)

    @classmethod
    def of(cls, frames) -> BrokenLine:
        frames = tuple(frames)
        lo = [-math.inf] * len(frames)
        hi = [math.inf] * len(frames)
        for p in range(len(frames) - 1):
            a, b = frames[p], frames[p + 1]
            # where line a meets line b: a's origin + t * a's direction, on b (y_b = 0)
            ua = (math.cos(a.azimuth_rad), math.sin(a.azimuth_rad))
            _, y0 = b.ned2wall(*a.origin_ned_m)
            _, y1 = b.ned2wall(a.origin_ned_m[0] + ua[0], a.origin_ned_m[1] + ua[1])
            if y1 == y0:
                continue                                  # parallel: no corner
            t = y0 / (y0 - y1)
            corner = (a.origin_ned_m[0] + t * ua[0], a.origin_ned_m[1] + t * ua[1])
            hi[p] = a.ned2wall(*corner)[0]
            lo[p + 1] = b.ned2wall(*corner)[0]
        bounds = tuple(zip(lo, hi, strict=True))
        if len(frames) <= SCAN_PIECES:          # every piece is tried: no grid needed
            return cls(frames, bounds)
        return cls(frames, bounds, *_piece_cells(frames, bounds))

    def clearance_m(self, north_m: float, east_m: float) -> float:
        """Signed distance from the line, m: positive on the vehicle's side. Past a
        piece's end the distance is to the corner, on the vehicle's side if the point is
        on it for either piece that meets there (outside an outer corner, in its wedge)."""
        return self.nearest(north_m, east_m)[0]

    def nearest(self, north_m: float, east_m: float) -> tuple[float, int]:
        """(:meth:`clearance_m`, the index of the piece it is measured to: the first of the
        nearest). The pieces tried are those of the point's grid cell, so the cost does not
        grow with the line's length."""
        frames = self.frames
        if len(frames) == 1:               # a straight line (every tick of most flights)
            y = frames[0].ned2wall(north_m, east_m)[1]
            return (y if abs(y) < math.inf else math.inf), 0
        if len(frames) <= SCAN_PIECES:
            return self._nearest_of(range(len(frames)), north_m, east_m)
        # the pieces that can be nearest: those indexed near this cell and the unbounded
        # ones; when none is within PIECE_REACH_M, any may be (see _piece_cells)
        near = self._cells.get((math.floor(north_m / PIECE_CELL_M),
                                math.floor(east_m / PIECE_CELL_M)), self._unbounded)
        best, piece = self._nearest_of(near, north_m, east_m)
        if not abs(best) <= PIECE_REACH_M:
            best, piece = self._nearest_of(range(len(frames)), north_m, east_m)
        return best, piece

    def clearances_m(self, north_m, east_m):
        """:meth:`clearance_m` of many points at once (numpy arrays of north and east, m),
        trying every piece: for a short line (a corner's neighbourhood), whose cost grows
        with its pieces. Non-finite points give nan or inf."""
        n, e = np.asarray(north_m, dtype=float), np.asarray(east_m, dtype=float)
        xy = [f.ned2wall(n, e) for f in self.frames]
        last = len(xy) - 1
        best = np.full(n.shape, math.inf)
        with np.errstate(invalid="ignore"):
            for p, ((x, y), (lo, hi)) in enumerate(zip(xy, self.bounds, strict=True)):
                if lo == -math.inf and hi == math.inf:
                    d = y
                else:       # as _nearest_of: to the corner, past the piece's end
                    below = x < lo
                    q_y = np.where(below, xy[p - 1][1] if p > 0 else y,
                                   xy[p + 1][1] if p < last else y)
                    d_out = np.copysign(np.hypot(x - np.where(below, lo, hi), y),
                                        np.maximum(y, q_y))
                    d = np.where((lo <= x) & (x <= hi), y, d_out)
                best = np.where(np.abs(d) < np.abs(best) - PIECE_TIE_M, d, best)
        return best

    def _nearest_of(self, pieces, north_m: float, east_m: float) -> tuple[float, int]:
        """:meth:`nearest` over ``pieces`` (indices, ascending): the first of the nearest."""
        frames, bounds = self.frames, self.bounds
        best, piece = math.inf, 0
        for p in pieces:
            x, y = frames[p].ned2wall(north_m, east_m)
            lo, hi = bounds[p]
            if lo <= x <= hi:
                d = y
            else:       # to the corner, on the vehicle's side if it is for either piece
                q = p - 1 if x < lo else p + 1
                d = math.copysign(math.hypot(x - (lo if x < lo else hi), y), max(
                    y, frames[q].ned2wall(north_m, east_m)[1]) if 0 <= q < len(frames) else y)
            if abs(d) < abs(best) - PIECE_TIE_M:      # a tie: the first
                best, piece = d, p
        return best, piece


#: the grid of a broken line's pieces, m: a cell lists every bounded piece within
#: PIECE_REACH_M of any of its points, so a point nearer than that to some piece finds the
#: nearest among its cell's (and the unbounded ones), at a cost that does not grow with the
#: layout; a point farther from every piece than that tries the whole line
PIECE_CELL_M = 10.0
PIECE_REACH_M = 10.0
#: a line of this many pieces or fewer (a corner's neighbourhood) tries every piece
SCAN_PIECES = 6
#: two pieces whose distances differ by less than this are a tie, and the first is the
#: nearest (outside an outer corner both are the distance to the corner, equal but for the
#: rounding of hypot, which differs between math and numpy)
PIECE_TIE_M = 1e-9


def _piece_cells(frames, bounds) -> tuple[dict, tuple[int, ...]]:
    """(cell -> the pieces to try for a point in it, the unbounded pieces): a cell lists,
    ascending, the unbounded pieces (the two ends, a piece between parallel neighbours) and
    every bounded piece that comes within ``PIECE_REACH_M`` of some point of the cell (a
    superset: a cell is taken by its centre's distance to the piece, plus half the cell's
    diagonal)."""
    unbounded = tuple(p for p, (lo, hi) in enumerate(bounds)
                      if not (math.isfinite(lo) and math.isfinite(hi)))
    cells: dict = {}
    slack = PIECE_REACH_M + PIECE_CELL_M * math.sqrt(0.5)
    for p, (f, (lo, hi)) in enumerate(zip(frames, bounds, strict=True)):
        if p in unbounded:
            continue
        a, b = f.wall2ned(lo, 0.0), f.wall2ned(hi, 0.0)
        i0 = math.floor((min(a[0], b[0]) - slack) / PIECE_CELL_M)
        i1 = math.floor((max(a[0], b[0]) + slack) / PIECE_CELL_M)
        j0 = math.floor((min(a[1], b[1]) - slack) / PIECE_CELL_M)
        j1 = math.floor((max(a[1], b[1]) + slack) / PIECE_CELL_M)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                x, y = f.ned2wall((i + 0.5) * PIECE_CELL_M, (j + 0.5) * PIECE_CELL_M)
                if math.hypot(x - min(max(x, lo), hi), y) <= slack:
                    cells.setdefault((i, j), set()).add(p)
    return {k: tuple(sorted(v.union(unbounded))) for k, v in cells.items()}, unbounded


def relative_bearing(
    vehicle_ned_m: tuple[float, float], yaw_rad: float, target_ned_m: tuple[float, float]
) -> float:
    """Relative bearing of a target from the vehicle's nose, clockwise positive.

    Parameters
    ----------
    vehicle_ned_m, target_ned_m : tuple of float
        (north, east) positions, metres.
    yaw_rad : float
        Vehicle yaw, clockwise from north, radians.

    Returns
    -------
    float
        Bearing in [-pi, pi), radians.
    """
    los_rad = math.atan2(target_ned_m[1] - vehicle_ned_m[1], target_ned_m[0] - vehicle_ned_m[0])
    return wrap_pi(los_rad - yaw_rad)
