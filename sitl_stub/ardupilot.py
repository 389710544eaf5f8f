# Charter: the ArduPilot-Copter-like autopilot (sim.autopilot: ardupilot): flight modes and
# arming as an explicit transition table, GUIDED's rules for SET_POSITION_TARGET_LOCAL_NED
# (as ArduCopter's GCS_Mavlink.cpp reads the type_mask), its takeoff command and its
# velocity timeout, on sitl_stub.commander like the PX4 stub (sitl_stub.autopilot), whose
# interface it has. Pure: time comes in as an argument, text is returned, never sent.
"""An ArduCopter-like flight-mode logic for the stub (GUIDED, takeoff, BRAKE, LAND)."""

from __future__ import annotations

import enum
import math

from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as M

from sitl_stub.commander import (
    LAND_SPEED_M_S,
    POS_GAIN_1_S,
    Commander,
    Setpoint,
    limit_velocity,
    yaw_rate_of,
)
from sitl_stub.vehicle import VelocityCommand

GUIDED_TIMEOUT_S = 3.0       # GUID_TIMEOUT (ArduCopter/Parameters.cpp): a velocity target
                             # older than this is dropped (mode_guided.cpp velaccel_control_run)
_POS_BITS = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
             | M.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_BITS = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
             | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)


class CopterMode(enum.Enum):
    """The ArduCopter modes the stub knows, valued by their custom_mode number."""

    STABILIZE = apm.COPTER_MODE_STABILIZE
    GUIDED = apm.COPTER_MODE_GUIDED
    LOITER = apm.COPTER_MODE_LOITER
    RTL = apm.COPTER_MODE_RTL
    LAND = apm.COPTER_MODE_LAND
    BRAKE = apm.COPTER_MODE_BRAKE

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: the mode number itself."""
        return self.value


class Ev(enum.Enum):
    """Everything that can change the mode."""

    REQUEST = "request"      # MAV_CMD_DO_SET_MODE, or MAV_CMD_NAV_LAND
    PILOT = "pilot"          # the RC mode switch (scripted takeover)


_ALL = tuple(CopterMode)
#: (mode, event) -> allowed target modes. The one place that decides every transition.
TRANSITIONS: dict[tuple[CopterMode, Ev], frozenset[CopterMode]] = {
    # Copter::set_mode (mode.cpp): any mode, disarmed "ignore_checks"; armed, the stub knows
    # no mode that would refuse (GUIDED needs a position, which the stub always has)
    **{(m, Ev.REQUEST): frozenset(_ALL) for m in _ALL},
    # the stub's scripted RC mode switch (sim.pilot_takeover_s): a pilot flips to LOITER
    **{(m, Ev.PILOT): frozenset({CopterMode.LOITER}) for m in _ALL},
}


class ArduCopter(Commander):
    """Modes, arming, GUIDED targets and takeoff, as ArduCopter 4.x handles them.

    What differs from the PX4 stub: setpoints count only in GUIDED (no stream is needed
    to enter it, and none keeps it: there is no offboard-loss failsafe, only the velocity
    target's 3 s timeout); a type_mask that ignores any axis of a group ignores the group;
    on the ground, GUIDED needs MAV_CMD_NAV_TAKEOFF (velocity targets do not lift off);
    DO_SET_MODE is answered once, with the result.

    Parameters
    ----------
    start_ned_m : tuple of float
        Start position (also home), NED metres.
    airborne : bool
        Start hovering armed in LOITER, or landed and disarmed in STABILIZE.
    """

    AUTOPILOT = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    ACKS_MODE_AT_ONCE = False         # one COMMAND_ACK, with the result
    TEXT_TO_GCS_ONLY = False          # STATUSTEXT to every link
    CONTROL_MODE = CopterMode.GUIDED
    # MAV_CMD_NAV_TAKEOFF in GUIDED on ArduCopter SITL (two takeoffs to 2.5 m): 1.8 s on the
    # ground (spool-up), up at 1.2 m/s, slowing over the last 0.8 m; 2.2 m at 4.4 s
    TAKEOFF_DELAY_S = 1.8
    TAKEOFF_CLIMB_M_S = 1.25
    TAKEOFF_APPROACH_1_S = 1.5
    TAKEOFF_CREEP_M_S = 0.2
    LAND_MODES = (CopterMode.LAND, CopterMode.RTL)   # RTL lands by itself, in RTL

    def __init__(self, start_ned_m, airborne: bool, refuse_arming: str | None = None,
                 **_px4_only):
        super().__init__(start_ned_m, airborne, refuse_arming)
        self.mode = CopterMode.LOITER if airborne else CopterMode.STABILIZE
        self.takeoff_alt_m: float | None = None     # a takeoff under way in GUIDED
        self.guided_timeout_s = GUIDED_TIMEOUT_S

    def set_param(self, name: str, value: float) -> None:
        """A parameter changed (sitl_stub.services.Params): what it means here."""
        if name == "GUID_TIMEOUT":
            self.guided_timeout_s = max(0.1, value)      # ModeGuided::get_timeout_ms
        elif name == "DISARM_DELAY":                     # motors.cpp auto_disarm_check
            self.ground_disarm_s = value if value > 0 else math.inf

    def mode_for(self, base_mode: int, custom_mode: float, _sub: float) -> CopterMode | None:
        """The mode a MAV_CMD_DO_SET_MODE asks for, or None."""
        if not base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        return next((m for m in CopterMode if m.value == int(custom_mode)), None)

    # --- transitions -------------------------------------------------------------------
    def _transition(self, ev: Ev, target: CopterMode, t_s: float, why: str,
                    pos_ned_m=None) -> None:
        self._enter(TRANSITIONS, ev, target, pos_ned_m)
        self.setpoint = None            # a new mode starts without a guided target
        self.takeoff_alt_m = None
        self.say(M.MAV_SEVERITY_INFO, f"mode {target.name} ({why}) t={t_s:.2f}")

    # --- setpoints ----------------------------------------------------------------------
    def parse_setpoint(self, msg, t_s: float) -> tuple[Setpoint | None, str | None]:
        """Read a SET_POSITION_TARGET_LOCAL_NED as ArduCopter does: a field group counts only
        when none of its axes is ignored; position, velocity, or both. (ArduCopter also flies
        acceleration alone; the stub does not.) Returns (None, None) for a setpoint ignored
        without a word (outside GUIDED), (None, reason) for one that stops the vehicle."""
        if not self.external:
            return None, None               # ignored, silently, outside GUIDED
        frame = msg.coordinate_frame
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
            return None, f"setpoint frame {frame} not supported: stop"
        tm = msg.type_mask
        use_pos, use_vel = not tm & _POS_BITS, not tm & _VEL_BITS
        if not (use_pos or use_vel):
            return None, "setpoint without position or velocity: stop"
        pos = (msg.x, msg.y, msg.z) if use_pos else (None, None, None)
        vel = (msg.vx, msg.vy, msg.vz) if use_vel else (None, None, None)
        if not all(math.isfinite(v) for v in (*pos, *vel) if v is not None):
            return None, "setpoint not finite: stop"
        yaw = None if tm & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else msg.yaw
        yaw_rate = None if tm & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
        return Setpoint(t_s, int(msg.time_boot_ms), frame, tm, pos, vel, yaw, yaw_rate), None

    def reject(self, why: str, pos_ned_m) -> None:
        """A target GUIDED cannot use: ArduCopter stops and holds where it is, without a word
        (GCS_MAVLink_Copter.cpp handle_message_set_position_target_local_ned:
        ``copter.mode_guided.init(true)``). ``why`` is the stub's own account of it."""
        self.setpoint = None
        self.hold_pos = list(pos_ned_m)

    def on_setpoint(self, sp: Setpoint, pos_ned_m) -> None:
        self.setpoint = sp
        if self.takeoff_alt_m is not None:
            self.takeoff_alt_m = None        # a new target ends the takeoff (submode change)
            self.say(M.MAV_SEVERITY_WARNING, "takeoff cut short by a guided target")

    # --- commands ----------------------------------------------------------------------
    def request_mode(self, target: CopterMode, t_s: float, pos_ned_m) -> int:
        if target is self.mode:
            return M.MAV_RESULT_ACCEPTED
        self._transition(Ev.REQUEST, target, t_s, "commanded", pos_ned_m)
        return M.MAV_RESULT_ACCEPTED

    def arm(self, arm: bool, force: bool, t_s: float) -> int:
        if arm:
            if not self.armed:
                if self._prearm_failed():
                    return M.MAV_RESULT_FAILED
                self._arm(t_s)
            return M.MAV_RESULT_ACCEPTED
        if self.armed and not self.landed and not force:
            self.say(M.MAV_SEVERITY_WARNING, "disarm denied: flying")
            return M.MAV_RESULT_FAILED
        if self.armed:
            self._disarm(t_s, "commanded")
        return M.MAV_RESULT_ACCEPTED

    def takeoff(self, alt_m: float, t_s: float, pos_ned_m) -> int:
        """MAV_CMD_NAV_TAKEOFF: in GUIDED, armed and landed, to ``alt_m`` above home."""
        if (not self.external or not self.armed or not self.landed or not math.isfinite(alt_m)
                or alt_m <= -pos_ned_m[2]):
            self.say(M.MAV_SEVERITY_WARNING, "takeoff refused")
            return M.MAV_RESULT_FAILED
        self.takeoff_alt_m = alt_m
        self.setpoint = None
        self.hold_pos = [pos_ned_m[0], pos_ned_m[1], self.home[2] - alt_m]
        self._armed_ground_since = None
        self.say(M.MAV_SEVERITY_INFO, f"takeoff to {alt_m:g} m t={t_s:.2f}")
        return M.MAV_RESULT_ACCEPTED

    def reject_text(self, target) -> None:
        """ArduCopter never refuses a mode the stub knows (Copter::set_mode would say "Mode
        change to %s failed: %s")."""

    def land(self, t_s: float, pos_ned_m) -> int:
        """MAV_CMD_NAV_LAND: ArduCopter switches to LAND."""
        return self.request_mode(CopterMode.LAND, t_s, pos_ned_m)

    # --- supervision, called every physics step ----------------------------------------
    def supervise(self, t_s: float, pos_ned_m, pilot_takeover_s: float | None) -> None:
        if self._pilot_due(t_s, pilot_takeover_s):
            self._transition(Ev.PILOT, CopterMode.LOITER, t_s, "pilot took over", pos_ned_m)
        alt = -pos_ned_m[2]
        self._takeoff_clock(t_s, self.takeoff_alt_m is not None and self.armed)
        if self.takeoff_alt_m is not None and alt >= self.takeoff_alt_m - 0.05:
            self.takeoff_alt_m = None
            self.say(M.MAV_SEVERITY_INFO, f"takeoff done t={t_s:.2f}")
        self._ground_checks(t_s, alt, timer_paused=self.takeoff_alt_m is not None)
        sp = self.setpoint
        if (sp is not None and sp.vel[0] is not None and sp.pos[0] is None
                and t_s - sp.t_s > self.guided_timeout_s):
            self.setpoint = None
            self.hold_pos = list(pos_ned_m)
            # real ArduCopter says nothing here (the conformance traces: no warning after a
            # stream stopped): a note of the stub's own, below warning
            self.say(M.MAV_SEVERITY_INFO, "guided velocity timed out: holding")

    # --- control ------------------------------------------------------------------------
    def command(self, pos_ned_m, yaw_rad: float) -> VelocityCommand:
        if not self.armed:
            return VelocityCommand((0.0, 0.0, 0.0), 0.0)
        if self.mode is CopterMode.LAND:
            return self._vertical_velocity(pos_ned_m, LAND_SPEED_M_S)
        if self.takeoff_alt_m is not None:
            return self._takeoff_velocity(pos_ned_m, self.takeoff_alt_m)
        if self.landed:
            return VelocityCommand((0.0, 0.0, 0.0), 0.0)   # targets do not lift off
        if self.mode is CopterMode.GUIDED and self.setpoint is not None:
            return self._setpoint_command(self._guided, pos_ned_m, yaw_rad, self.setpoint)
        if self.mode is CopterMode.RTL:
            return self._return_velocity(pos_ned_m)
        # LOITER with the sticks centred, BRAKE, GUIDED without a target, STABILIZE: hold
        return self._hold_velocity(pos_ned_m)

    @staticmethod
    def _guided(pos, yaw, sp: Setpoint) -> VelocityCommand:
        body = sp.frame == M.MAV_FRAME_BODY_NED
        if sp.vel[0] is not None:
            v = list(sp.vel)
            if sp.pos[0] is not None and not body:        # position + velocity feedforward
                v = [(v[i] or 0.0) + (0.0 if sp.pos[i] is None else
                                      (sp.pos[i] - pos[i]) * POS_GAIN_1_S) for i in range(3)]
        else:
            v = [0.0 if sp.pos[i] is None else (sp.pos[i] - pos[i]) * POS_GAIN_1_S
                 for i in range(3)]
            body = False
        return VelocityCommand(limit_velocity(v), yaw_rate_of(sp, yaw), body)
