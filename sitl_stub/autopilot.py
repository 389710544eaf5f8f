# Charter: the PX4-like autopilot (on sitl_stub.commander, shared with the ArduCopter one):
# flight modes and arming as an explicit transition table,
# offboard proof-of-life supervision and failsafe, command handling, and the controller
# that turns the mode and setpoint into a velocity command. Pure: time comes in as an
# argument; outgoing text and acks are returned, never sent.
"""A PX4-like commander for the stub (modes, arming, offboard rules, failsafe)."""

from __future__ import annotations

import collections
import enum
import math

from pymavlink.dialects.v20 import common as mav

from sitl_stub.commander import (
    LAND_SPEED_M_S,
    POS_GAIN_1_S,
    TAKEOFF_SPEED_M_S,
    Commander,
    IllegalModeTransition,
    Setpoint,
    yaw_rate_of,
)
from sitl_stub.vehicle import VelocityCommand

PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_TAKEOFF = 2
PX4_SUB_LOITER = 3
PX4_SUB_RTL = 5
PX4_SUB_LAND = 6

FORCE_DISARM_MAGIC = 21196
__all__ = ["Autopilot", "Ev", "IllegalModeTransition", "Mode", "Setpoint", "TRANSITIONS",
           "parse_setpoint"]


class Mode(enum.Enum):
    """PX4 modes the stub knows, valued by (main mode, sub mode)."""

    POSCTL = (PX4_MAIN_POSCTL, 0)
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0)
    TAKEOFF = (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF)
    LOITER = (PX4_MAIN_AUTO, PX4_SUB_LOITER)
    RTL = (PX4_MAIN_AUTO, PX4_SUB_RTL)
    LAND = (PX4_MAIN_AUTO, PX4_SUB_LAND)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> Mode | None:
        if main == PX4_MAIN_AUTO:
            return next((m for m in cls if m.value == (main, sub)), None)
        return next((m for m in cls if m.value[0] == main and m.value[0] != PX4_MAIN_AUTO), None)


class Ev(enum.Enum):
    """Everything that can change the mode."""

    REQUEST = "request"                  # a DO_SET_MODE / NAV command asked for a mode
    OFFBOARD_LOSS = "offboard_loss"      # no setpoint for offboard_loss_timeout_s
    STREAM_RESUMED = "stream_resumed"    # setpoints back during the loss hold
    TAKEOFF_DONE = "takeoff_done"
    RTL_HOME = "rtl_home"
    PILOT = "pilot"                      # the RC mode switch (scripted takeover)


_ALL = tuple(Mode)
#: (mode, event) -> allowed target modes. The one place that decides every transition.
TRANSITIONS: dict[tuple[Mode, Ev], frozenset[Mode]] = {
    **{(m, Ev.REQUEST): frozenset(_ALL) for m in _ALL},
    **{(m, Ev.PILOT): frozenset({Mode.POSCTL}) for m in _ALL},
    (Mode.OFFBOARD, Ev.OFFBOARD_LOSS): frozenset({Mode.LOITER, Mode.RTL, Mode.LAND}),
    (Mode.LOITER, Ev.STREAM_RESUMED): frozenset({Mode.OFFBOARD}),
    (Mode.TAKEOFF, Ev.TAKEOFF_DONE): frozenset({Mode.LOITER}),
    (Mode.RTL, Ev.RTL_HOME): frozenset({Mode.LAND}),
}


M = mav
_IGN = ((M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
         M.POSITION_TARGET_TYPEMASK_Z_IGNORE),
        (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
         M.POSITION_TARGET_TYPEMASK_VZ_IGNORE),
        (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
         M.POSITION_TARGET_TYPEMASK_AZ_IGNORE))


def parse_setpoint(msg, t_s: float) -> tuple[Setpoint | None, str | None]:
    """Validate a SET_POSITION_TARGET_LOCAL_NED as PX4 does.

    Returns
    -------
    (Setpoint, None) when usable, else (None, reason).
    """
    frame = msg.coordinate_frame
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        return None, f"setpoint frame {frame} not supported (LOCAL_NED or BODY_NED only)"
    tm = msg.type_mask

    def used(group, values):
        return tuple(None if tm & bit else v for bit, v in zip(_IGN[group], values, strict=True))

    pos = used(0, (msg.x, msg.y, msg.z))
    vel = used(1, (msg.vx, msg.vy, msg.vz))
    acc = used(2, (msg.afx, msg.afy, msg.afz))
    finite = [v for v in (*pos, *vel, *acc) if v is not None]
    if not finite or not all(math.isfinite(v) for v in finite):
        return None, "setpoint has no finite position, velocity or acceleration"
    if frame == M.MAV_FRAME_BODY_NED and any(v is None for v in vel) and any(
            v is not None for v in vel):
        return None, "BODY_NED setpoint with an ignored velocity axis dropped"
    yaw = None if tm & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
    yaw_rate = None if tm & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
    if yaw is not None and not math.isfinite(yaw):
        yaw = None
    if yaw_rate is not None and not math.isfinite(yaw_rate):
        yaw_rate = None
    return Setpoint(t_s, int(msg.time_boot_ms), frame, tm, pos, vel, yaw, yaw_rate), None


class Autopilot(Commander):
    """Modes, arming and offboard supervision.

    Parameters
    ----------
    start_ned_m : tuple of float
        Start position (also home), NED metres.
    airborne : bool
        Start hovering armed in LOITER, or landed and disarmed in POSCTL.
    loss_timeout_s, loss_action, resume
        PX4's COM_OF_LOSS_T, COM_OBL_RC_ACT (hold/rtl/land) and the return to OFFBOARD.
    """

    AUTOPILOT = M.MAV_AUTOPILOT_PX4
    ACKS_MODE_AT_ONCE = True     # the MAVLink layer ACKs DO_SET_MODE, then commander answers
    TEXT_TO_GCS_ONLY = True      # STATUSTEXT goes only to peers whose HEARTBEAT says GCS
    CONTROL_MODE = Mode.OFFBOARD
    LAND_MODE = Mode.LAND

    def __init__(self, start_ned_m, airborne: bool, loss_timeout_s: float = 1.0,
                 loss_action: str = "hold", resume: bool = True,
                 refuse_arming: str | None = None):
        super().__init__(start_ned_m, airborne, refuse_arming)
        self.takeoff_alt_m = -start_ned_m[2] if start_ned_m[2] < 0 else 2.0
        self.mode = Mode.LOITER if airborne else Mode.POSCTL
        self.loss_timeout_s = loss_timeout_s
        self.loss_action = {"hold": Mode.LOITER, "rtl": Mode.RTL, "land": Mode.LAND}[loss_action]
        self.resume = resume
        self._in_loss_hold = False
        self._sp_times: collections.deque = collections.deque(maxlen=64)   # proof of life

    def mode_for(self, base_mode: int, main: float, sub: float) -> Mode | None:
        """The mode a MAV_CMD_DO_SET_MODE asks for, or None."""
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return Mode.from_px4(int(main), int(sub))

    def parse_setpoint(self, msg, t_s: float) -> tuple[Setpoint | None, str | None]:
        """See :func:`parse_setpoint` (PX4 takes setpoints in any mode)."""
        return parse_setpoint(msg, t_s)

    def reject(self, why: str, _pos_ned_m) -> None:
        """A setpoint PX4 cannot use: dropped, with a warning."""
        self.say(M.MAV_SEVERITY_WARNING, why)

    def land(self, t_s: float, pos_ned_m) -> int:
        """MAV_CMD_NAV_LAND: AUTO.LAND."""
        return self.request_mode(Mode.LAND, t_s, pos_ned_m)

    # --- transitions -------------------------------------------------------------------
    def _transition(self, ev: Ev, target: Mode, t_s: float, why: str,
                    pos_ned_m=None) -> None:
        self._enter(TRANSITIONS, ev, target, pos_ned_m)
        self._in_loss_hold = ev is Ev.OFFBOARD_LOSS and target is Mode.LOITER
        self.say(M.MAV_SEVERITY_INFO if ev is Ev.REQUEST else M.MAV_SEVERITY_WARNING,
                 f"mode {target.name} ({why}) t={t_s:.2f}")

    # --- offboard stream ----------------------------------------------------------------
    def stream_alive(self, t_s: float) -> bool:
        """Setpoints at 2 Hz or more over the last second (PX4's proof of life)."""
        recent = [t for t in self._sp_times if t_s - t <= 1.0]
        return len(recent) >= 2 and t_s - recent[-1] <= 0.5

    def on_setpoint(self, sp: Setpoint, pos_ned_m) -> None:
        self.setpoint = sp
        self._sp_times.append(sp.t_s)
        if self._in_loss_hold and self.resume and self.mode is Mode.LOITER:
            self._transition(Ev.STREAM_RESUMED, Mode.OFFBOARD, sp.t_s, "setpoints resumed")

    # --- commands ----------------------------------------------------------------------
    def request_mode(self, target: Mode, t_s: float, pos_ned_m) -> int:
        """A mode request; returns the MAV_RESULT of the real answer."""
        if target is Mode.OFFBOARD and not self.landed and not self.stream_alive(t_s):
            self.say(M.MAV_SEVERITY_WARNING, "OFFBOARD denied: no setpoint stream")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if target is Mode.TAKEOFF and (not self.armed or not self.landed):
            self.say(M.MAV_SEVERITY_WARNING, "takeoff denied: not armed on the ground")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if target is self.mode:
            return M.MAV_RESULT_ACCEPTED
        self._transition(Ev.REQUEST, target, t_s, "commanded", pos_ned_m)
        return M.MAV_RESULT_ACCEPTED

    def arm(self, arm: bool, force: bool, t_s: float) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM; returns the MAV_RESULT."""
        if arm:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            if self.mode is Mode.OFFBOARD and not self.stream_alive(t_s) and not force:
                self.say(M.MAV_SEVERITY_WARNING, "arming denied: OFFBOARD without setpoints")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            if self._prearm_failed():
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self._arm(t_s)
            return M.MAV_RESULT_ACCEPTED
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            self.say(M.MAV_SEVERITY_WARNING, "disarm denied: in flight")
            return M.MAV_RESULT_DENIED
        self._disarm(t_s, "commanded")
        return M.MAV_RESULT_ACCEPTED

    def takeoff(self, alt_m: float, t_s: float, pos_ned_m) -> int:
        if math.isfinite(alt_m) and alt_m > 0.0:
            self.takeoff_alt_m = alt_m
        return self.request_mode(Mode.TAKEOFF, t_s, pos_ned_m)

    # --- supervision, called every physics step ----------------------------------------
    def supervise(self, t_s: float, pos_ned_m, pilot_takeover_s: float | None) -> None:
        if self.mode is Mode.OFFBOARD and self.armed:   # disarmed, PX4 does not fail safe
            last = self.setpoint.t_s if self.setpoint else -math.inf
            if t_s - last > self.loss_timeout_s:
                self.say(M.MAV_SEVERITY_CRITICAL, "failsafe: offboard setpoints lost")
                self._transition(Ev.OFFBOARD_LOSS, self.loss_action, t_s, "offboard loss",
                                 pos_ned_m)
        if self._pilot_due(t_s, pilot_takeover_s):
            self._transition(Ev.PILOT, Mode.POSCTL, t_s, "pilot took over", pos_ned_m)
        alt = -pos_ned_m[2]
        if self.mode is Mode.TAKEOFF and alt >= self.takeoff_alt_m - 0.05:
            self.landed = False
            self._transition(Ev.TAKEOFF_DONE, Mode.LOITER, t_s, "takeoff done", pos_ned_m)
        if self.mode is Mode.RTL and self._home_reached(pos_ned_m):
            self._transition(Ev.RTL_HOME, Mode.LAND, t_s, "home reached", pos_ned_m)
        self._ground_checks(t_s, alt)

    # --- control ------------------------------------------------------------------------
    def command(self, pos_ned_m, yaw_rad: float) -> VelocityCommand:
        """The velocity command for the vehicle in the current mode."""
        if not self.armed:
            return VelocityCommand((0.0, 0.0, 0.0), 0.0)
        if self.mode is Mode.OFFBOARD and self.setpoint is not None:
            return self._offboard(pos_ned_m, yaw_rad, self.setpoint)
        if self.mode is Mode.TAKEOFF:
            return VelocityCommand((0.0, 0.0, -TAKEOFF_SPEED_M_S), 0.0)
        if self.mode is Mode.LAND:
            return self._vertical_velocity(pos_ned_m, LAND_SPEED_M_S)
        if self.mode is Mode.RTL:
            return self._return_velocity(pos_ned_m)
        # POSCTL with sticks centred, LOITER, or OFFBOARD before any setpoint: hold.
        if self.landed:
            return VelocityCommand((0.0, 0.0, 0.0), 0.0)
        return self._hold_velocity(pos_ned_m)

    @staticmethod
    def _offboard(pos, yaw, sp: Setpoint) -> VelocityCommand:
        body = sp.frame == M.MAV_FRAME_BODY_NED
        v = []
        for axis in range(3):
            if sp.vel[axis] is not None:
                v.append(sp.vel[axis])
            elif sp.pos[axis] is not None and not body:
                v.append((sp.pos[axis] - pos[axis]) * POS_GAIN_1_S)
            else:
                v.append(0.0)
        if body and sp.pos[2] is not None and sp.vel[2] is None:
            v[2] = (sp.pos[2] - pos[2]) * POS_GAIN_1_S
        return VelocityCommand((v[0], v[1], v[2]), yaw_rate_of(sp, yaw), body)
