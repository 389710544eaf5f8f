# Charter: the PX4-like autopilot (on sitl_stub.commander, shared with the ArduCopter one):
# flight modes and arming as an explicit transition table,
# offboard proof-of-life supervision and failsafe, command handling, and the controller
# that turns the mode and setpoint into a velocity command. Pure: time comes in as an
# argument; outgoing text and acks are returned, never sent. Every rule names the PX4
# source it follows (PX4 main, 2026-03; src/modules/commander unless said otherwise).
"""A PX4-like commander for the stub (modes, arming, offboard rules, failsafe)."""

from __future__ import annotations

import enum
import math

from pymavlink.dialects.v20 import common as mav

from sitl_stub.commander import (
    LAND_SPEED_M_S,
    POS_GAIN_1_S,
    TAKEOFF_ALT_M,
    Commander,
    IllegalModeTransition,
    Setpoint,
    limit_velocity,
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

FORCE_DISARM_MAGIC = 21196      # Commander.cpp handle_command ARM_DISARM: param2 21196
#: COM_OBL_RC_ACT -> the failsafe mode (failsafe/failsafe.cpp fromOffboardLossActParam). 0-2
#: (position, altitude, stabilized) need a pilot's sticks: without RC they become
#: NAV_RCL_ACT, default 2, Return (Failsafe::checkModeFallback); the stub has no RC
#: (PX4 SITL: COM_RC_IN_MODE 1, joystick only, and no joystick)
OFFBOARD_LOSS_MODES = {0: "RTL", 1: "RTL", 2: "RTL", 3: "RTL", 4: "LAND", 5: "LOITER",
                       6: "RTL", 7: "RTL"}
#: sim.offboard_loss_action -> COM_OBL_RC_ACT (none given: PX4's default, 0)
LOSS_ACTION_PARAM = {None: 0, "rtl": 3, "land": 4, "hold": 5}
SPOOLUP_TIME_S = 1.0            # COM_SPOOLUP_TIME: added to COM_DISARM_PRFLT (handleAutoDisarm)
DISARM_LAND_S = 2.0             # COM_DISARM_LAND: landed this long after a flight -> disarm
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
    PILOT = "pilot"                      # the RC mode switch (scripted takeover)
    DISARMED = "disarmed"                # back to the last intended mode that can arm


#: lib/modes/ui.hpp nav_state_names, as printRejectMode names modes
NAV_STATE_NAMES = {Mode.POSCTL: "Position", Mode.OFFBOARD: "Offboard", Mode.TAKEOFF: "Takeoff",
                   Mode.LOITER: "Hold", Mode.RTL: "Return", Mode.LAND: "Land"}

_ALL = tuple(Mode)
#: (mode, event) -> allowed target modes. The one place that decides every transition.
TRANSITIONS: dict[tuple[Mode, Ev], frozenset[Mode]] = {
    # UserModeIntention::change: any mode; Autopilot.request_mode refuses what commander
    # would (OFFBOARD armed without the offboard signal)
    **{(m, Ev.REQUEST): frozenset(_ALL) for m in _ALL},
    # the stub's scripted RC mode switch (sim.pilot_takeover_s): a pilot flips to Position
    **{(m, Ev.PILOT): frozenset({Mode.POSCTL}) for m in _ALL},
    # UserModeIntention::onDisarm: the last mode the user asked for that neither prevents
    # arming (RTL, LAND) nor is a takeoff (UserModeIntention::change, _nav_state_after_disarming)
    **{(m, Ev.DISARMED): frozenset({Mode.POSCTL, Mode.OFFBOARD, Mode.LOITER}) for m in _ALL},
    # failsafe/failsafe.cpp: offboard loss is a mode fallback (fromOffboardLossActParam),
    # cleared "WhenConditionClears": the user's intended mode, OFFBOARD, comes back
    (Mode.OFFBOARD, Ev.OFFBOARD_LOSS): frozenset({Mode.LOITER, Mode.RTL, Mode.LAND}),
    **{(m, Ev.STREAM_RESUMED): frozenset({Mode.OFFBOARD})
       for m in (Mode.LOITER, Mode.RTL, Mode.LAND)},
    # navigator/takeoff.cpp: at the takeoff altitude, AUTO.LOITER
    (Mode.TAKEOFF, Ev.TAKEOFF_DONE): frozenset({Mode.LOITER}),
}


M = mav
_IGN = ((M.POSITION_TARGET_TYPEMASK_X_IGNORE, M.POSITION_TARGET_TYPEMASK_Y_IGNORE,
         M.POSITION_TARGET_TYPEMASK_Z_IGNORE),
        (M.POSITION_TARGET_TYPEMASK_VX_IGNORE, M.POSITION_TARGET_TYPEMASK_VY_IGNORE,
         M.POSITION_TARGET_TYPEMASK_VZ_IGNORE),
        (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
         M.POSITION_TARGET_TYPEMASK_AZ_IGNORE))


def parse_setpoint(msg, t_s: float) -> tuple[Setpoint | None, str | None]:
    """Validate a SET_POSITION_TARGET_LOCAL_NED as PX4 does (mavlink/mavlink_receiver.cpp
    handle_message_set_position_target_local_ned): LOCAL_NED takes each axis alone;
    BODY_NED has no position, and a velocity (acceleration) with any axis ignored is
    ignored whole; any other frame, or none of position, velocity and acceleration, is
    dropped with a critical text. A non-finite value counts as ignored (NaN there).

    Returns
    -------
    (Setpoint, None) when usable, else (None, reason).
    """
    frame = msg.coordinate_frame
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        return None, f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported"
    tm = msg.type_mask
    body = frame == M.MAV_FRAME_BODY_NED

    def used(group, values):
        bits = _IGN[group]
        if body and (group == 0 or any(tm & bit for bit in bits)):
            return (None, None, None)
        return tuple(None if tm & bit or not math.isfinite(v) else v
                     for bit, v in zip(bits, values, strict=True))

    pos = used(0, (msg.x, msg.y, msg.z))
    vel = used(1, (msg.vx, msg.vy, msg.vz))
    acc = used(2, (msg.afx, msg.afy, msg.afz))
    if tm & M.POSITION_TARGET_TYPEMASK_FORCE_SET and any(a is not None for a in acc):
        return None, "SET_POSITION_TARGET_LOCAL_NED force not supported"
    if all(v is None for v in (*pos, *vel, *acc)):
        return None, "SET_POSITION_TARGET_LOCAL_NED invalid"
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
    LAND_MODES = (Mode.LAND, Mode.RTL)   # RTL lands by itself, in RTL
    # AUTO.TAKEOFF on PX4 SIH (two takeoffs, MIS_TAKEOFF_ALT 2.5 m): 3 s on the ground after
    # the command (spool-up, MPC_TKO_RAMP_T), up at 0.8-0.9 m/s, then 0.2-0.3 m/s over the last
    # half metre; 2.2 m reached 8.5-10 s after the command
    TAKEOFF_DELAY_S = 3.0
    TAKEOFF_CLIMB_M_S = 0.9
    TAKEOFF_APPROACH_1_S = 0.4
    TAKEOFF_CREEP_M_S = 0.2

    def __init__(self, start_ned_m, airborne: bool, loss_timeout_s: float = 1.0,
                 loss_action: str | None = None, resume: bool = True,
                 refuse_arming: str | None = None):
        super().__init__(start_ned_m, airborne, refuse_arming)
        self.takeoff_alt_m = -start_ned_m[2] if start_ned_m[2] < 0 else TAKEOFF_ALT_M
        # PX4 SITL boots in Hold (AUTO.LOITER): no RC, so no manual mode to start in
        self.mode = Mode.LOITER
        self.loss_timeout_s = loss_timeout_s        # COM_OF_LOSS_T
        self.loss_param = LOSS_ACTION_PARAM[loss_action]     # COM_OBL_RC_ACT
        self.ground_disarm_s = SPOOLUP_TIME_S + 10.0           # + COM_DISARM_PRFLT
        self.land_disarm_s = DISARM_LAND_S
        self.resume = resume
        self._in_failsafe = False
        self._after_disarm = Mode.LOITER       # the boot mode, until the user asks another

    @property
    def loss_action(self) -> Mode:
        return Mode[OFFBOARD_LOSS_MODES[self.loss_param]]

    def set_param(self, name: str, value: float) -> None:
        """A parameter changed (sitl_stub.services.Params): what it means here."""
        if name == "COM_OF_LOSS_T":
            self.loss_timeout_s = value
        elif name == "COM_OBL_RC_ACT":
            self.loss_param = int(value)
        elif name == "COM_DISARM_PRFLT":
            self.ground_disarm_s = SPOOLUP_TIME_S + value if value > 0 else math.inf

    def mode_for(self, base_mode: int, main: float, sub: float) -> Mode | None:
        """The mode a MAV_CMD_DO_SET_MODE asks for, or None."""
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return Mode.from_px4(int(main), int(sub))

    def parse_setpoint(self, msg, t_s: float) -> tuple[Setpoint | None, str | None]:
        """See :func:`parse_setpoint` (PX4 takes setpoints in any mode)."""
        return parse_setpoint(msg, t_s)

    def reject(self, why: str, _pos_ned_m) -> None:
        """A setpoint PX4 cannot use: dropped, with a critical text (mavlink_log_critical)."""
        self.say(M.MAV_SEVERITY_CRITICAL, why)

    def reject_text(self, target: Mode) -> None:
        """Commander::printRejectMode, for a refused DO_SET_MODE: sent only when the request
        came from component 190, QGC's (Commander::handle_command DO_SET_MODE:
        ``cmd.from_external && cmd.source_component == 190``)."""
        self.say(M.MAV_SEVERITY_CRITICAL,
                 f"Switching to {NAV_STATE_NAMES[target]} is currently not available")

    def land(self, t_s: float, pos_ned_m) -> int:
        """MAV_CMD_NAV_LAND: AUTO.LAND."""
        return self.request_mode(Mode.LAND, t_s, pos_ned_m)

    # --- transitions -------------------------------------------------------------------
    def _transition(self, ev: Ev, target: Mode, t_s: float, why: str,
                    pos_ned_m=None) -> None:
        self._enter(TRANSITIONS, ev, target, pos_ned_m)
        self._in_failsafe = ev is Ev.OFFBOARD_LOSS
        self.say(M.MAV_SEVERITY_INFO if ev is Ev.REQUEST else M.MAV_SEVERITY_WARNING,
                 f"mode {target.name} ({why}) t={t_s:.2f}")

    # --- offboard stream ----------------------------------------------------------------
    def stream_alive(self, t_s: float) -> bool:
        """Offboard is available: one setpoint newer than COM_OF_LOSS_T, and no count
        (HealthAndArmingChecks/checks/offboardCheck.cpp OffboardChecks::checkAndReport:
        ``now < offboard_control_mode.timestamp + COM_OF_LOSS_T``; mavlink_receiver.cpp
        publishes offboard_control_mode for every valid setpoint, in any mode)."""
        return self.setpoint is not None and t_s - self.setpoint.t_s < self.loss_timeout_s

    def on_setpoint(self, sp: Setpoint, pos_ned_m) -> None:
        self.setpoint = sp
        if self._in_failsafe and self.resume and self.mode is not Mode.OFFBOARD:
            # the fallback clears with its condition: back to the intended OFFBOARD
            # (failsafe/framework.cpp removeAction; checkModeFallback keeps the intention)
            self._transition(Ev.STREAM_RESUMED, Mode.OFFBOARD, sp.t_s, "setpoints resumed")

    # --- commands ----------------------------------------------------------------------
    def request_mode(self, target: Mode, t_s: float, pos_ned_m) -> int:
        """A mode request; returns the MAV_RESULT of the real answer."""
        # UserModeIntention::change: "Always allow mode change while disarmed"; armed, the
        # mode's requirements must hold (ModeUtil/mode_requirements.cpp: OFFBOARD needs the
        # offboard signal). Commander::handle_command DO_SET_MODE: TEMPORARILY_REJECTED,
        # and printRejectMode's text goes only to QGC's component id (190): not sent here
        if target is Mode.OFFBOARD and self.armed and not self.stream_alive(t_s):
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if target not in (Mode.TAKEOFF, Mode.LAND, Mode.RTL):
            self._after_disarm = target
        if target is self.mode:
            return M.MAV_RESULT_ACCEPTED
        self._in_failsafe = False          # the user changed mode: no resume
        self._transition(Ev.REQUEST, target, t_s, "commanded", pos_ned_m)
        return M.MAV_RESULT_ACCEPTED

    def arm(self, arm: bool, force: bool, t_s: float) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM; returns the MAV_RESULT."""
        if arm:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            if self.mode is Mode.OFFBOARD and not self.stream_alive(t_s) and not force:
                # checks/modeCheck.cpp "No offboard signal" (an event only), then
                # Commander::arm: "Arming denied: Resolve system health failures first"
                self.say(M.MAV_SEVERITY_CRITICAL,
                         "Arming denied: Resolve system health failures first")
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

    def _disarm(self, t_s: float, why: str) -> None:
        super()._disarm(t_s, why)
        if self.mode is not self._after_disarm:
            self._transition(Ev.DISARMED, self._after_disarm, t_s, "disarmed")

    def takeoff(self, alt_m: float, t_s: float, pos_ned_m) -> int:
        """MAV_CMD_NAV_TAKEOFF (Commander::handle_command: a switch to AUTO.TAKEOFF,
        ACCEPTED, disarmed too; arming then starts the climb). ``alt_m`` above home; NaN:
        MIS_TAKEOFF_ALT (navigator/takeoff.cpp)."""
        self.takeoff_alt_m = alt_m if math.isfinite(alt_m) and alt_m > 0.0 else TAKEOFF_ALT_M
        return self.request_mode(Mode.TAKEOFF, t_s, pos_ned_m)

    # --- supervision, called every physics step ----------------------------------------
    def supervise(self, t_s: float, pos_ned_m, pilot_takeover_s: float | None) -> None:
        if self.mode is Mode.OFFBOARD and self.armed:   # disarmed, PX4 does not fail safe
            last = self.setpoint.t_s if self.setpoint else -math.inf
            if t_s - last >= self.loss_timeout_s:
                # failsafe/framework.cpp notifyUser; no COM_FAIL_ACT_T hold first (the
                # offboard fallback "cannotBeDeferred")
                self.say(M.MAV_SEVERITY_CRITICAL, "Failsafe activated")
                self._transition(Ev.OFFBOARD_LOSS, self.loss_action, t_s, "offboard loss",
                                 pos_ned_m)
        if self._pilot_due(t_s, pilot_takeover_s):
            self._transition(Ev.PILOT, Mode.POSCTL, t_s, "pilot took over", pos_ned_m)
        alt = -pos_ned_m[2]
        self._takeoff_clock(t_s, self.mode is Mode.TAKEOFF and self.armed)
        if self.mode is Mode.TAKEOFF and self.armed and alt >= self.takeoff_alt_m - 0.05:
            self.landed = False
            self._transition(Ev.TAKEOFF_DONE, Mode.LOITER, t_s, "takeoff done", pos_ned_m)
        self._ground_checks(t_s, alt)    # Commander::handleAutoDisarm

    # --- control ------------------------------------------------------------------------
    def command(self, pos_ned_m, yaw_rad: float) -> VelocityCommand:
        """The velocity command for the vehicle in the current mode."""
        if not self.armed:
            return VelocityCommand((0.0, 0.0, 0.0), 0.0)
        if self.mode is Mode.OFFBOARD and self.setpoint is not None:
            return self._setpoint_command(self._offboard, pos_ned_m, yaw_rad, self.setpoint)
        if self.mode is Mode.TAKEOFF and self.takeoff_alt_m > -pos_ned_m[2]:
            return self._takeoff_velocity(pos_ned_m, self.takeoff_alt_m)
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
        # each axis its velocity, else a P loop on its position (not x and y in the body
        # frame: a body-frame position means nothing here), else 0 (straight-line code:
        # this runs at every physics step)
        body = sp.frame == M.MAV_FRAME_BODY_NED
        (vx, vy, vz), (px, py, pz) = sp.vel, sp.pos
        if vx is None:
            vx = 0.0 if px is None or body else (px - pos[0]) * POS_GAIN_1_S
        if vy is None:
            vy = 0.0 if py is None or body else (py - pos[1]) * POS_GAIN_1_S
        if vz is None:
            vz = 0.0 if pz is None else (pz - pos[2]) * POS_GAIN_1_S
        v = (vx, vy, vz)
        return VelocityCommand(limit_velocity(v), yaw_rate_of(sp, yaw), body)
