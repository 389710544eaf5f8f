# Charter: the tests' own integrator of the paper's kinematics (eqs. 2-4 in Cartesian
# form: x' = v cos(psi), y' = v sin(psi) in NED), with the guidance core in the loop.
# Independent of companion.core.analysis: it only feeds the core bearings from true geometry.
"""Fine-step integration of a sequential-PN flight, for checking the closed form."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

from companion.core.guidance import BearingSample, EventKind, SequentialPN


def bearing(p_ned, yaw, target_ned) -> float:
    los = math.atan2(target_ned[1] - p_ned[1], target_ned[0] - p_ned[0])
    return (los - yaw + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Switch:
    t_s: float
    kind: EventKind
    from_beacon: int | None
    to_beacon: int | None
    pos_ned_m: tuple[float, float]
    alpha_rad: float


@dataclass
class Flight:
    switches: list[Switch] = field(default_factory=list)
    completed: bool = False
    t_s: float = 0.0
    track: list[tuple[float, float, float]] = field(default_factory=list)


def fly(core: SequentialPN, beacons_ned: dict[int, tuple[float, float]],
        start_ned: tuple[float, float], yaw0_rad: float, speed_m_s: float, dt_s: float = 1e-3,
        t_max_s: float = 200.0, locate_events: bool = True,
        fov_rad: float | None = None) -> Flight:
    """Heun-integrate the ideal kinematics (nose on the velocity) with the core in the loop.

    Each step: the core answers the sample at p_n (heading a_n); a copy of the core answers
    the Euler-predicted point (heading a*); the vehicle moves along the mean direction.
    When the predicted point would trigger an event, the step is shortened by bisection so
    that the event is met within 1e-10 s of its true time.
    """
    p = start_ned
    yaw = yaw0_rad
    t = 0.0
    out = Flight()

    def sample(pos, yaw_, t_):
        bs = {}
        for i, b in beacons_ned.items():
            br = bearing(pos, yaw_, b)
            if fov_rad is None or abs(br) < fov_rad:
                bs[i] = br
        return BearingSample(t_, yaw_, bs)

    while t < t_max_s:
        cmd = core.step(sample(p, yaw, t))
        for ev in cmd.events:
            out.switches.append(Switch(t, ev.kind, ev.from_beacon, ev.to_beacon, p, cmd.alpha_rad))
        if cmd.done:
            out.completed = True
            break
        a = cmd.course_rad
        h = dt_s

        def predict(hh):
            pp = (p[0] + speed_m_s * hh * math.cos(a), p[1] + speed_m_s * hh * math.sin(a))
            # The heading at pp is the core's answer there; ask twice so that the look
            # angle (which uses the yaw) is evaluated with that heading, not with a.
            guess = copy.copy(core).step(sample(pp, a, t + hh)).course_rad
            return pp, copy.copy(core).step(sample(pp, guess, t + hh))

        pp, pc = predict(h)
        if locate_events and pc.events:
            lo, hi = 0.0, h
            while hi - lo > 1e-10:
                mid = 0.5 * (lo + hi)
                if predict(mid)[1].events:
                    hi = mid
                else:
                    lo = mid
            h = hi
            pp, pc = predict(h)
        a2 = pc.course_rad
        cx = 0.5 * (math.cos(a) + math.cos(a2))
        cy = 0.5 * (math.sin(a) + math.sin(a2))
        norm = math.hypot(cx, cy)
        p = (p[0] + speed_m_s * h * cx / norm, p[1] + speed_m_s * h * cy / norm)
        yaw = a2
        t += h
        out.track.append((t, p[0], p[1]))
    out.t_s = t
    return out


