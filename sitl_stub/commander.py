# Charter: what the stub's two autopilot personalities (PX4 in sitl_stub.autopilot,
# ArduCopter in sitl_stub.ardupilot) share: the validated setpoint, arming state, landing
# and ground-disarm detection, the hold / land / return velocity laws, and the yaw rate a
# setpoint asks for. Each personality keeps its own modes and transition table. Pure.
"""The common part of the stub's autopilots."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from sitl_stub.vehicle import VelocityCommand

GROUND_DISARM_S = 10.0       # PX4 COM_DISARM_PRFLT (commander_params.c), ArduCopter
                             # DISARM_DELAY (Parameters.cpp, AUTO_DISARMING_DELAY): defaults
TAKEOFF_ALT_M = 2.5          # PX4 MIS_TAKEOFF_ALT (navigator/mission_params.c)
TAKEOFF_SPEED_M_S = 1.0      # (the stub's climb when a personality names none)
LAND_SPEED_M_S = 0.7         # PX4 MPC_LAND_SPEED (mc_pos_control/multicopter_takeoff_land_
                             # params.c); ArduCopter lands at LAND_SPEED 0.5 m/s (config.h)
                             # below LAND_ALT_LOW: the stub uses PX4's for both
RTL_SPEED_M_S = 2.0          # the stub's (PX4 returns at MPC_XY_CRUISE, 5 m/s; ArduCopter at
                             # WPNAV_SPEED): slow, so that a short test sees RTL under way
POS_GAIN_1_S = 1.0           # the stub's position loop (PX4 MPC_XY_P 0.95; the calibrated
                             # vehicles of sitl_stub.estimator carry the real response)
YAW_GAIN_1_S = 2.0           # the stub's yaw loop
MAX_XY_SPEED_M_S = 12.0      # PX4 MPC_XY_VEL_MAX (mc_pos_control_params.c); ArduCopter's
                             # WPNAV_SPEED is 10 m/s: a huge setpoint flies at the limit
MAX_UP_SPEED_M_S = 3.0       # PX4 MPC_Z_VEL_MAX_UP (ArduCopter WPNAV_SPEED_UP 2.5 m/s)
MAX_DOWN_SPEED_M_S = 1.5     # PX4 MPC_Z_VEL_MAX_DN (ArduCopter WPNAV_SPEED_DN 1.5 m/s)


def limit_velocity(v) -> tuple[float, float, float]:
    """A commanded velocity within the position controller's limits, NED m/s; an axis the
    setpoint leaves uncontrolled (None: ignored, or not finite) is 0."""
    vx, vy, vz = v
    if vx is None:
        vx = 0.0
    if vy is None:
        vy = 0.0
    if vz is None:
        vz = 0.0
    if vx * vx + vy * vy > _NEAR_XY_LIMIT_SQ:       # a cheap test first (rare: then exactly)
        speed = math.hypot(vx, vy)
        if speed > MAX_XY_SPEED_M_S:
            vx, vy = vx * MAX_XY_SPEED_M_S / speed, vy * MAX_XY_SPEED_M_S / speed
    return vx, vy, max(-MAX_UP_SPEED_M_S, min(MAX_DOWN_SPEED_M_S, vz))


#: under the speed limit squared by far more than rounding: a speed whose square is below
#: it is certainly within the limit
_NEAR_XY_LIMIT_SQ = (MAX_XY_SPEED_M_S * (1.0 - 1e-9)) ** 2


class IllegalModeTransition(RuntimeError):
    """A transition the table does not allow (a bug in the stub)."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A validated SET_POSITION_TARGET_LOCAL_NED, with None for every ignored field."""

    t_s: float
    time_boot_ms: int
    frame: int
    type_mask: int
    pos: tuple[float | None, float | None, float | None]
    vel: tuple[float | None, float | None, float | None]
    yaw: float | None
    yaw_rate: float | None


class Commander:
    """State and behaviour both personalities share.

    Subclasses set ``AUTOPILOT`` (HEARTBEAT autopilot), ``ACKS_MODE_AT_ONCE``,
    ``TEXT_TO_GCS_ONLY``, ``CONTROL_MODE`` (the mode a companion flies) and ``LAND_MODES``
    (the modes that land and then disarm),
    and keep ``mode``.
    """

    AUTOPILOT: int
    ACKS_MODE_AT_ONCE: bool
    TEXT_TO_GCS_ONLY: bool
    CONTROL_MODE: enum.Enum
    LAND_MODES: tuple

    def __init__(self, start_ned_m, airborne: bool, refuse_arming: str | None = None):
        self.home = tuple(start_ned_m)
        self.refuse_arming = refuse_arming    # a pre-arm failure to report, or None
        self.armed = airborne
        self.landed = not airborne
        self.setpoint: Setpoint | None = None
        self._armed_ground_since: float | None = None
        self.ground_disarm_s = GROUND_DISARM_S   # armed on the ground this long: disarm
        self.land_disarm_s = 0.0                 # landed after a flight this long: disarm
        self._touchdown_t: float | None = None
        self._rtl_landing = False                # RTL is over home, coming down
        self._now = 0.0                          # the last supervise's time, s
        self._climb_t0: float | None = None      # when the takeoff under way could begin
        self.hold_pos = list(start_ned_m)
        self._took_over = False
        self.messages: list[tuple[int, str]] = []   # (severity, text) to send
        self._sp_memo: tuple[Setpoint, VelocityCommand] | None = None

    def _setpoint_command(self, build, pos_ned_m, yaw_rad: float, sp: Setpoint):
        """``build(pos_ned_m, yaw_rad, sp)``, the command a setpoint asks for: built once per
        setpoint when it depends on the setpoint alone (a velocity on every axis, no
        position, a yaw rate or no yaw: what a companion streams), and that one returned at
        every physics step until the next setpoint (the same command, a quarter of the
        work), else built at every step."""
        memo = self._sp_memo
        if memo is not None and memo[0] is sp:
            return memo[1]
        cmd = build(pos_ned_m, yaw_rad, sp)
        if None not in sp.vel and sp.pos == (None, None, None) and (
                sp.yaw_rate is not None or sp.yaw is None):
            self._sp_memo = (sp, cmd)
        return cmd

    @property
    def external(self) -> bool:
        """In the mode a companion flies."""
        return self.mode is self.CONTROL_MODE

    def _enter(self, table: dict, ev: enum.Enum, target: enum.Enum, pos_ned_m) -> None:
        """The one place a mode changes: ``table[(mode, ev)]`` must allow ``target``; the
        hold point moves to ``pos_ned_m`` when given."""
        if target not in table.get((self.mode, ev), frozenset()):
            raise IllegalModeTransition(f"{self.mode.name} --{ev.value}--> {target.name}")
        if pos_ned_m is not None:
            self.hold_pos = list(pos_ned_m)
        self.mode = target
        self._rtl_landing = False

    def say(self, severity: int, text: str) -> None:
        self.messages.append((severity, text[:50]))

    def _prearm_failed(self) -> bool:
        """``sim.refuse_arming``: the pre-arm check fails, with that text (sent after the
        COMMAND_ACK, as autopilots do)."""
        if self.refuse_arming is None:
            return False
        self.say(M.MAV_SEVERITY_CRITICAL, self.refuse_arming)
        return True

    def _arm(self, t_s: float) -> None:
        self.armed = True
        self._armed_ground_since = t_s if self.landed else None
        self.say(M.MAV_SEVERITY_INFO, f"armed t={t_s:.2f}")

    def _disarm(self, t_s: float, why: str) -> None:
        self.armed = False
        self._armed_ground_since = None
        self.say(M.MAV_SEVERITY_INFO, f"disarmed ({why}) t={t_s:.2f}")

    def _pilot_due(self, t_s: float, pilot_takeover_s: float | None) -> bool:
        """The scripted RC mode switch, once, at ``pilot_takeover_s``."""
        if pilot_takeover_s is None or t_s < pilot_takeover_s or self._took_over:
            return False
        self._took_over = True
        return True

    def _home_reached(self, pos_ned_m) -> bool:
        return math.hypot(pos_ned_m[0] - self.home[0], pos_ned_m[1] - self.home[1]) < 0.2

    # --- takeoff ----------------------------------------------------------------------------
    #: a takeoff's profile: on the ground this long after it could begin (spool-up), then up
    #: at this speed, slowing as it nears the target (this gain, never under the creep).
    #: Calibrated per personality on real SITL takeoffs (docs/stub-conformance.md)
    TAKEOFF_DELAY_S = 0.0
    TAKEOFF_CLIMB_M_S = TAKEOFF_SPEED_M_S
    TAKEOFF_APPROACH_1_S = math.inf
    TAKEOFF_CREEP_M_S = TAKEOFF_SPEED_M_S

    def _takeoff_clock(self, t_s: float, climbing: bool) -> None:
        """Called each step: when the takeoff under way (``climbing``) could begin."""
        self._now = t_s
        if not climbing:
            self._climb_t0 = None
        elif self._climb_t0 is None:
            self._climb_t0 = t_s

    def _takeoff_velocity(self, pos_ned_m, target_alt_m: float) -> VelocityCommand:
        """The takeoff's climb (``TAKEOFF_*``) over the hold point, to ``target_alt_m``."""
        t0 = self._climb_t0
        if t0 is None or self._now - t0 < self.TAKEOFF_DELAY_S:
            return VelocityCommand((0.0, 0.0, 0.0), 0.0)
        left_m = target_alt_m + pos_ned_m[2] - self.home[2]
        up = max(self.TAKEOFF_CREEP_M_S, min(self.TAKEOFF_CLIMB_M_S,
                                             self.TAKEOFF_APPROACH_1_S * left_m))
        return self._vertical_velocity(pos_ned_m, -up if left_m > 0 else 0.0)

    def _ground_checks(self, t_s: float, alt_m: float, timer_paused: bool = False) -> None:
        """Lift-off, touchdown in the land mode (disarm ``land_disarm_s`` later), and the
        disarm of a vehicle armed on the ground that does not take off within
        ``ground_disarm_s``."""
        if self.armed and alt_m > 0.1:
            self.landed = False
            self._armed_ground_since = None
            self._touchdown_t = None
        if self.armed and not self.landed and alt_m <= 0.01 and self.mode in self.LAND_MODES:
            self._touchdown_t = t_s if self._touchdown_t is None else self._touchdown_t
            if t_s - self._touchdown_t >= self.land_disarm_s:
                self.landed = True
                self._touchdown_t = None
                self._disarm(t_s, "landed")
            return
        if self.armed and self.landed and not timer_paused:
            if self._armed_ground_since is None:
                self._armed_ground_since = t_s
            elif t_s - self._armed_ground_since > self.ground_disarm_s:
                self._disarm(t_s, f"no takeoff within {self.ground_disarm_s:g} s")

    # --- velocity laws --------------------------------------------------------------------
    def _hold_velocity(self, pos_ned_m) -> VelocityCommand:
        hn, he, hd = self.hold_pos
        return VelocityCommand(((hn - pos_ned_m[0]) * POS_GAIN_1_S,
                                (he - pos_ned_m[1]) * POS_GAIN_1_S,
                                (hd - pos_ned_m[2]) * POS_GAIN_1_S), 0.0)

    def _vertical_velocity(self, pos_ned_m, vd_m_s: float) -> VelocityCommand:
        """Over the hold point, at a vertical speed (landing > 0, climbing < 0)."""
        hn, he, _ = self.hold_pos
        return VelocityCommand(((hn - pos_ned_m[0]) * POS_GAIN_1_S,
                                (he - pos_ned_m[1]) * POS_GAIN_1_S, vd_m_s), 0.0)

    def _return_velocity(self, pos_ned_m) -> VelocityCommand:
        """Home at ``RTL_SPEED_M_S`` at the hold altitude, then down over it: both autopilots
        land at the end of RTL without leaving the mode (PX4 navigator/rtl.cpp, ArduCopter
        mode_rtl.cpp's land stage)."""
        if self._rtl_landing or self._home_reached(pos_ned_m):
            self._rtl_landing = True
            self.hold_pos[0], self.hold_pos[1] = self.home[0], self.home[1]
            return self._vertical_velocity(pos_ned_m, LAND_SPEED_M_S)
        dn, de = self.home[0] - pos_ned_m[0], self.home[1] - pos_ned_m[1]
        dist = math.hypot(dn, de)
        k = min(RTL_SPEED_M_S, dist * POS_GAIN_1_S) / dist if dist > 1e-9 else 0.0
        return VelocityCommand((dn * k, de * k, (self.hold_pos[2] - pos_ned_m[2]) * POS_GAIN_1_S),
                               0.0)


def yaw_rate_of(sp: Setpoint, yaw_rad: float) -> float:
    """The yaw rate a setpoint asks for: its rate, else a P loop on its yaw, else 0."""
    if sp.yaw_rate is not None:
        return sp.yaw_rate
    if sp.yaw is not None:
        return YAW_GAIN_1_S * ((sp.yaw - yaw_rad + math.pi) % (2 * math.pi) - math.pi)
    return 0.0
