# Charter: the vehicle model: a point mass whose velocity follows the commanded velocity
# through a first-order lag and whose yaw follows the commanded yaw rate, integrated at a
# fixed step. Pure: no time source, no I/O.
"""Point-mass multicopter kinematics.

With ``tau = 0`` the velocity equals the command; with ``tau > 0`` it follows it through a
first-order lag, the horizontal change limited to ``max_accel_m_s2``. A body-frame velocity command with a
constant yaw rate is integrated in closed form over each step (an exact arc), so with the
defaults a command of speed v along the nose plus a yaw rate is exactly the paper's
kinematics (eqs. 3-4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """What the vehicle is asked to do for the next step.

    Attributes
    ----------
    vel_m_s : tuple of float
        Velocity (x, y, z); NED when ``body`` is false, else body axes rotated by yaw only.
    yaw_rate_rad_s : float
        Yaw rate, clockwise positive, rad/s.
    body : bool
        Velocity given in the yaw-rotated body frame (BODY_NED).
    """

    vel_m_s: tuple[float, float, float]
    yaw_rate_rad_s: float
    body: bool = False


class PointMass:
    """State: position NED (m), velocity NED (m/s), yaw (rad), yaw rate (rad/s)."""

    __slots__ = ("pos", "vel", "yaw", "yaw_rate", "tau_s", "max_yaw_rate", "max_accel")

    def __init__(self, pos_ned_m, yaw_rad: float, tau_s: float = 0.0,
                 max_yaw_rate_rad_s: float = math.inf, max_accel_m_s2: float = math.inf):
        self.pos = list(pos_ned_m)
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = yaw_rad
        self.yaw_rate = 0.0
        self.tau_s = tau_s
        self.max_yaw_rate = max_yaw_rate_rad_s
        self.max_accel = max_accel_m_s2     # horizontal, m/s^2 (with tau_s > 0)

    def step(self, cmd: VelocityCommand, dt_s: float, ground_down_m: float = 0.0) -> None:
        """Advance by ``dt_s`` seconds; the vehicle cannot go below the ground."""
        r = max(-self.max_yaw_rate, min(self.max_yaw_rate, cmd.yaw_rate_rad_s))
        yaw0 = self.yaw
        vx, vy, vz = cmd.vel_m_s
        if self.tau_s == 0.0:
            if cmd.body:
                if abs(r) > 1e-12:
                    # exact integral of R(yaw0 + r t) (vx, vy) over [0, dt]
                    y1 = yaw0 + r * dt_s
                    s0, c0, s1, c1 = math.sin(yaw0), math.cos(yaw0), math.sin(y1), math.cos(y1)
                    dn = (vx * (s1 - s0) + vy * (c1 - c0)) / r
                    de = (vx * (c0 - c1) + vy * (s1 - s0)) / r
                else:
                    c, s = math.cos(yaw0), math.sin(yaw0)
                    dn, de = (c * vx - s * vy) * dt_s, (s * vx + c * vy) * dt_s
                y1 = yaw0 + r * dt_s
                c, s = math.cos(y1), math.sin(y1)
                self.vel = [c * vx - s * vy, s * vx + c * vy, vz]
            else:
                dn, de = vx * dt_s, vy * dt_s
                self.vel = [vx, vy, vz]
            dd = vz * dt_s
        else:
            if cmd.body:
                c, s = math.cos(yaw0), math.sin(yaw0)
                vx, vy = c * vx - s * vy, s * vx + c * vy
            k = 1.0 - math.exp(-dt_s / self.tau_s)      # exact first-order step
            v0 = self.vel
            dvn, dve = (vx - v0[0]) * k, (vy - v0[1]) * k
            dv = math.hypot(dvn, dve)
            if dv > self.max_accel * dt_s:                # the tilt limit, horizontally
                dvn, dve = dvn * self.max_accel * dt_s / dv, dve * self.max_accel * dt_s / dv
            v1 = [v0[0] + dvn, v0[1] + dve, v0[2] + (vz - v0[2]) * k]
            dn, de, dd = ((a + b) * 0.5 * dt_s for a, b in zip(v0, v1, strict=True))
            self.vel = v1
        self.pos[0] += dn
        self.pos[1] += de
        self.pos[2] = min(self.pos[2] + dd, ground_down_m)
        if self.pos[2] >= ground_down_m and self.vel[2] > 0.0:
            self.vel[2] = 0.0
        self.yaw = (yaw0 + r * dt_s + math.pi) % (2.0 * math.pi) - math.pi
        self.yaw_rate = r
