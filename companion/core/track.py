# Charter: the cross-track hold. It keeps the vehicle on the path the guidance law flies,
# measured in the autopilot's position estimate rather than its velocity estimate. Pure:
# times and positions come in, a course correction goes out; no clock, socket or logger.
"""Cross-track hold on the reference path of the guidance law.

The reference path is where an ideal vehicle would be: it starts at the configured start
(where the plan starts; guidance begins within centimetres of it), unless the vehicle
began on the side of that path away from the wall (:func:`reference_start`: the hold pulls
a vehicle out to the plan, never in toward the wall from where it began), or where the first
position estimate puts the vehicle, and integrates the law's velocity (``speed`` along the
law's course, before any correction) from tick to tick. Each new position estimate is compared with the
reference at the estimate's own time; the along-track part of the difference is dropped
(the reference slides along with the vehicle: the law is geometric, timing does not matter
to it), and the cross-track part ``e`` (m, positive to the right of the course) turns the
commanded velocity by::

    delta = -atan((k_p e + k_i * integral(e dt)) / speed),   |delta| <= max_correction_rad

A vehicle that flies exactly what it is told stays on the reference (``e`` = 0, no
correction), so the ideal results are unchanged. A real one whose velocity estimate is
biased (PX4 SIH: 0.2-0.3 m/s for seconds; ArduCopter SITL: 0.02 m/s) or whose velocity lags
its setpoint flies another course; its position estimate, which GPS keeps near the truth,
shows it, and the hold steers it back.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: the hold may steer the velocity at most this far from the law's course, rad
MAX_TRACK_CORRECTION_RAD = math.radians(30.0)
#: the integral term is limited to this cross-track speed, m/s
MAX_INTEGRAL_M_S = 0.5
#: a position estimate more than this older than the tick is not used, s
MAX_POSITION_AGE_S = 0.3


def reference_start(frame, alpha_rad: float, start_ne_m, vehicle_ne_m):
    """Where the cross-track reference starts (north, east, m).

    The configured start, when the vehicle is on the wall's side of the path the law flies
    from there (the straight line through the start along ``alpha_rad``) or on it: the
    hold then steers it out to the planned path. Otherwise where the vehicle is: pulling it
    across to the planned path would take it nearer the beacon line than where guidance
    began (PX4 SIH began up to 0.1 m beyond the start and dipped 0.02 m under its start
    clearance). Works elementwise on numpy arrays of positions.

    Parameters
    ----------
    frame : WallFrame
        The first piece's wall frame.
    alpha_rad : float
        The law's initial course in that frame (alpha_1i), rad.
    start_ne_m, vehicle_ne_m : pair of float (or of arrays)
        The configured start and the vehicle's position estimate, north and east, m.
    """
    xs, ys = frame.ned2wall(start_ne_m[0], start_ne_m[1])
    xv, yv = frame.ned2wall(vehicle_ne_m[0], vehicle_ne_m[1])
    beyond = (yv - ys) * math.cos(alpha_rad) - (xv - xs) * math.sin(alpha_rad) > 0.0
    if np.ndim(beyond) == 0:
        return (vehicle_ne_m[0], vehicle_ne_m[1]) if beyond else (start_ne_m[0], start_ne_m[1])
    return (np.where(beyond, vehicle_ne_m[0], start_ne_m[0]),
            np.where(beyond, vehicle_ne_m[1], start_ne_m[1]))


class TrackHold:
    """Cross-track hold, one object per guided flight.

    Parameters
    ----------
    gain_1_s : float
        Proportional gain on the cross-track error, 1/s (0: the hold is off).
    integral_1_s2 : float
        Integral gain, 1/s^2: removes a steady offset that a constant velocity bias leaves
        with the proportional term alone (bias / gain_1_s).
    max_correction_rad : float
        Limit of the course correction, rad.
    start_ne_m : tuple of float, optional
        Where the reference path starts (north, east, m), at the first tick; None: at the
        first position estimate.
    """

    __slots__ = ("_kp", "_ki", "_max", "_ref", "_t", "_vel", "_err", "_int", "_pos_t")

    def __init__(self, gain_1_s: float = 3.0, integral_1_s2: float = 1.0,
                 max_correction_rad: float = MAX_TRACK_CORRECTION_RAD,
                 start_ne_m: tuple[float, float] | None = None):
        self._kp = gain_1_s
        self._ki = integral_1_s2
        self._max = max_correction_rad
        self._ref: list[float] | None = None   # reference position (north, east) at _t, m
        self._t = math.nan                     # time of the last tick, s
        self._vel = (0.0, 0.0)                 # the law's velocity since _t, m/s (N, E)
        self._err = 0.0                        # latest cross-track error, m (right +)
        self._int = 0.0                        # integral term, m/s
        self._pos_t = -math.inf                # time of the last position used, s
        if start_ne_m is not None:
            self._ref = [start_ne_m[0], start_ne_m[1]]

    @property
    def cross_track_m(self) -> float:
        """The latest cross-track error, m (positive: right of the law's course)."""
        return self._err

    @property
    def enabled(self) -> bool:
        return self._kp > 0.0 or self._ki > 0.0

    def reference_at(self, t_s: float) -> tuple[float, float] | None:
        """The reference position (north, east) at ``t_s``, extrapolated from the last
        tick with the law's velocity; None before the first tick."""
        if self._ref is None:
            return None
        dt = t_s - self._t
        return self._ref[0] + self._vel[0] * dt, self._ref[1] + self._vel[1] * dt

    def step(self, t_s: float, course_rad: float, speed_m_s: float,
             pos_t_s: float | None = None, pos_ne_m: tuple[float, float] | None = None) -> float:
        """The corrected course for this tick.

        Parameters
        ----------
        t_s : float
            Tick time (autopilot time), s.
        course_rad : float
            The law's course for this tick, NED, rad.
        speed_m_s : float
            Commanded speed, m/s.
        pos_t_s, pos_ne_m : float, tuple of float, optional
            A position estimate (autopilot time, s; north, east, m), given when there is a
            new one. The first one starts the reference.

        Returns
        -------
        float
            Course to command, NED, rad.
        """
        if self._ref is None:
            if pos_ne_m is None:
                return course_rad
            self._ref = [pos_ne_m[0], pos_ne_m[1]]
            self._t = pos_t_s
            self._pos_t = pos_t_s
        if self._t != self._t:                 # the first tick, from a given start
            self._t = t_s
        dt = t_s - self._t
        if dt > 0.0:
            self._ref[0] += self._vel[0] * dt
            self._ref[1] += self._vel[1] * dt
            self._t = t_s
        c, s = math.cos(course_rad), math.sin(course_rad)
        if (pos_ne_m is not None and pos_t_s > self._pos_t
                and t_s - pos_t_s <= MAX_POSITION_AGE_S):
            ref = self.reference_at(pos_t_s)
            dn, de = pos_ne_m[0] - ref[0], pos_ne_m[1] - ref[1]
            along = dn * c + de * s
            self._ref[0] += along * c              # slide along with the vehicle
            self._ref[1] += along * s
            self._err = -dn * s + de * c          # right of the course: positive
            step_s = min(pos_t_s - self._pos_t, 0.1)
            self._int = max(-MAX_INTEGRAL_M_S, min(MAX_INTEGRAL_M_S,
                                                   self._int + self._ki * self._err * step_s))
            self._pos_t = pos_t_s
        self._vel = (speed_m_s * c, speed_m_s * s)
        if not self.enabled or speed_m_s <= 0.0:
            return course_rad
        push = self._kp * self._err + self._int
        delta = -math.atan2(push, speed_m_s)
        delta = max(-self._max, min(self._max, delta))
        return course_rad + delta


#: how long the velocity-error estimate averages over, s
BIAS_WINDOW_S = 1.0
#: its limit, m/s
MAX_BIAS_M_S = 0.5


class VelocityBias:
    """The autopilot's velocity-estimate error, measured against its own position track.

    Over the last ``window_s`` of LOCAL_POSITION_NED samples, the mean reported velocity
    (time-weighted, each sample's velocity taken over the interval that ends at it, as an
    autopilot that holds each setpoint until the next reports it) minus the displacement
    over the same span divided by its length. The two are the same for any consistent
    estimate (the integral of the velocity is the displacement), so it is zero on a vehicle
    that does what it reports, and it is the
    offset of a velocity estimate that disagrees with the position (ArduCopter SITL: 0.02
    m/s; PX4 SIH: 0.05-0.32 m/s for seconds). An autopilot flies its estimated velocity to
    the setpoint, so adding this to the setpoint makes the vehicle fly the setpoint.

    Parameters
    ----------
    window_s : float
        Averaging span, s.
    max_m_s : float
        Limit of the magnitude, m/s.
    """

    __slots__ = ("_w", "_max", "_samples", "_sum_n", "_sum_e")

    def __init__(self, window_s: float = BIAS_WINDOW_S, max_m_s: float = MAX_BIAS_M_S):
        self._w = window_s
        self._max = max_m_s
        self._samples: deque = deque()   # (t, north, east, v_n dt, v_e dt) per sample
        self._sum_n = self._sum_e = 0.0  # the v dt of every sample but the first, m

    def feed(self, t_s: float, pos_ne_m, vel_ne_m_s) -> None:
        """One position estimate (autopilot time, s; north, east, m and m/s)."""
        q = self._samples
        if q and t_s <= q[-1][0]:
            return                      # the same sample again, or out of order
        dt = t_s - q[-1][0] if q else 0.0
        dn, de = vel_ne_m_s[0] * dt, vel_ne_m_s[1] * dt
        q.append((t_s, pos_ne_m[0], pos_ne_m[1], dn, de))
        self._sum_n += dn
        self._sum_e += de
        while len(q) > 2 and t_s - q[1][0] >= self._w:
            q.popleft()
            first = q[0]                # its interval now starts before the window
            self._sum_n -= first[3]
            self._sum_e -= first[4]

    def track_velocity(self, span_s: float | None = None) -> tuple[float, float] | None:
        """The velocity of the position track (north, east), m/s: over the whole window, or
        over its last ``span_s`` (from the newest sample back to the newest one at least
        ``span_s`` older; a short span sees a drift that the window's mean still hides).
        None until half a window (or the span) was seen."""
        q = self._samples
        if len(q) < 2 or q[-1][0] - q[0][0] < 0.5 * self._w:
            return None
        last = q[-1]
        if span_s is None:
            first = q[0]
        else:
            first = None
            for i in range(len(q) - 2, -1, -1):      # newest first: a few samples
                if last[0] - q[i][0] >= span_s - 1e-9:     # timestamps in float
                    first = q[i]
                    break
            if first is None:
                return None
        span = last[0] - first[0]
        return (last[1] - first[1]) / span, (last[2] - first[2]) / span

    def estimate(self) -> tuple[float, float]:
        """The velocity error (north, east), m/s; zero until half a window was seen."""
        q = self._samples
        if len(q) < 2 or q[-1][0] - q[0][0] < 0.5 * self._w:
            return 0.0, 0.0
        first, last = q[0], q[-1]
        span = last[0] - first[0]
        bn = (self._sum_n - (last[1] - first[1])) / span
        be = (self._sum_e - (last[2] - first[2])) / span
        size = math.hypot(bn, be)
        if size > self._max:
            bn, be = bn * self._max / size, be * self._max / size
        return bn, be
