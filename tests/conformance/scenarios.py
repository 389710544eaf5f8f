# Charter: the conformance scenarios. Each scripts a Probe against a fresh autopilot and
# returns what it observed as a flat dict of named facts: words (COMMAND_ACK results, mode
# sequences), flags, times (keys ending ``_s``) and rates (``_hz``). The same scenario runs
# against the stub and against real PX4 SIH / ArduCopter SITL; tests.conformance.compare
# says where they agree. A scenario never asserts: a difference is a finding, not a crash.
"""Scripted protocol scenarios, one fresh autopilot each."""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from tests.conformance.probe import (
    MASK_POS_YAWRATE,
    MASK_VEL_YAWRATE,
    Probe,
    Setpoint,
    result_name,
)

#: the mode a companion flies, and the hold a GCS switches to, per personality
CONTROL = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
HOLD = {"px4": "LOITER", "ardupilot": "BRAKE"}
TAKEOFF_ALT_M = 2.5
#: the message a scenario asks for so it knows where the vehicle is (ArduPilot's serial
#: ports stream nothing unasked)
POSITION_HZ = 10.0
#: a command no autopilot implements (MAV_CMD_USER_1)
UNSUPPORTED_COMMAND = M.MAV_CMD_USER_1
#: a message id no autopilot streams (none is defined with it)
UNKNOWN_MESSAGE_ID = 4242
STREAMS = ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
           "EXTENDED_SYS_STATE", "HOME_POSITION", "POSITION_TARGET_LOCAL_NED")


def mode_params(personality: str, mode: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE's first three parameters for a mode."""
    if personality == "px4":
        return mavutil.px4_map[mode]
    number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[mode]
    return (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, 0)


# --- building blocks -----------------------------------------------------------------------
def _command(p: Probe, settle_s: float, command: int, *params: float) -> float:
    """Send a command, wait for its (first) COMMAND_ACK (at most 5 s: a loaded machine
    answers late), then ``settle_s`` more; returns the time it was sent."""
    t = p.command(command, *params)
    p.pump(5.0, lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
    p.pump(settle_s)
    return t


def _request_mode(p: Probe, personality: str, mode: str) -> float:
    return p.command(M.MAV_CMD_DO_SET_MODE, *mode_params(personality, mode))


def _results(p: Probe, t_s: float, command: int) -> str:
    """The COMMAND_ACK results of ``command`` since ``t_s``, in order: 'ACCEPTED' or
    'ACCEPTED,TEMPORARILY_REJECTED' (two answers), '' (none)."""
    return ",".join(result_name(r) for _t, r in p.acks(t_s, command))


def _modes(p: Probe, t_s: float) -> str:
    """The mode sequence since ``t_s`` (the mode at ``t_s`` first): 'LOITER>OFFBOARD'."""
    out: list[str] = []
    for _t, mode, _armed in p.modes(t_s):
        if not out or out[-1] != mode:
            out.append(mode)
    return ">".join(out)


def _reaction_s(p: Probe, t_s: float, pred: Callable[[str, bool], bool]) -> float | None:
    """Time from ``t_s`` to the first HEARTBEAT whose (mode, armed) satisfies ``pred``."""
    for t, mode, armed in p.modes(t_s):
        if t > t_s and pred(mode, armed):
            return round(t - t_s, 2)
    return None


def _warned(p: Probe, t_s: float) -> bool:
    """A STATUSTEXT of severity WARNING or worse since ``t_s``."""
    return any(m.severity <= M.MAV_SEVERITY_WARNING for _t, m in p.since(t_s, "STATUSTEXT"))


def _ask_position(p: Probe) -> None:
    p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
              1e6 / POSITION_HZ)
    p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1e6 / POSITION_HZ)
    p.pump(1.0)


def _pos(p: Probe):
    return p.last("LOCAL_POSITION_NED")


def _hold_here(p: Probe) -> Setpoint:
    pos = _pos(p)
    return Setpoint(type_mask=MASK_POS_YAWRATE, pos_ned_m=(pos.x, pos.y, pos.z))


def _airborne(p: Probe, personality: str) -> dict:
    """Arm and take off to ``TAKEOFF_ALT_M`` as each autopilot's users do: PX4, arm then
    MAV_CMD_NAV_TAKEOFF (AUTO.TAKEOFF, then LOITER); ArduCopter, GUIDED, arm, then
    MAV_CMD_NAV_TAKEOFF. Returns the facts seen on the way."""
    _ask_position(p)
    facts: dict = {}
    if personality == "ardupilot":
        t = _request_mode(p, personality, "GUIDED")
        p.pump(1.0)
        facts["guided_acks"] = _results(p, t, M.MAV_CMD_DO_SET_MODE)
    t = _command(p, 1.5, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    facts["arm_acks"] = _results(p, t, M.MAV_CMD_COMPONENT_ARM_DISARM)
    home = _pos(p)
    alt = math.nan if personality == "px4" else TAKEOFF_ALT_M   # PX4: MIS_TAKEOFF_ALT
    t = p.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt)
    up = p.pump(30.0, lambda m: m.get_type() == "LOCAL_POSITION_NED"
                and m.z < home.z - (TAKEOFF_ALT_M - 0.3))
    facts["takeoff_acks"] = _results(p, t, M.MAV_CMD_NAV_TAKEOFF)
    facts["climb_s"] = None if up is None else round(p.now() - t, 1)
    p.pump(3.0)                        # the takeoff's end: PX4 goes to LOITER
    facts["modes_takeoff"] = _modes(p, t)
    return facts


def _in_control(p: Probe, personality: str) -> float:
    """Airborne: stream a hold of where it is, then ask for the control mode."""
    p.stream = _hold_here(p)
    p.pump(1.5)
    t = _request_mode(p, personality, CONTROL[personality])
    p.pump(2.0)
    return t


# --- the scenarios -------------------------------------------------------------------------
def mode_without_setpoint(p: Probe, personality: str) -> dict:
    """On the ground, disarmed: ask for the control mode with no setpoint ever sent."""
    t = _request_mode(p, personality, CONTROL[personality])
    p.pump(3.0)
    return {"acks": _results(p, t, M.MAV_CMD_DO_SET_MODE), "modes": _modes(p, t),
            "warning": _warned(p, t)}


def mode_after_one_setpoint(p: Probe, personality: str) -> dict:
    """On the ground: one velocity setpoint, then at once ask for the control mode (MAVSDK's
    offboard recipe); and what 3 s without another does."""
    p.setpoint_once(Setpoint())
    p.pump(0.05)
    t = _request_mode(p, personality, CONTROL[personality])
    p.pump(3.0)
    return {"acks": _results(p, t, M.MAV_CMD_DO_SET_MODE), "modes": _modes(p, t),
            "warning": _warned(p, t)}


def mode_with_stream_then_arm(p: Probe, personality: str) -> dict:
    """On the ground: a 20 Hz stream, the control mode, arm, then disarm."""
    p.stream = Setpoint()
    p.pump(1.5)
    t = _request_mode(p, personality, CONTROL[personality])
    p.pump(2.0)
    facts = {"acks": _results(p, t, M.MAV_CMD_DO_SET_MODE), "modes": _modes(p, t)}
    t = _command(p, 2.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    facts["arm_acks"] = _results(p, t, M.MAV_CMD_COMPONENT_ARM_DISARM)
    facts["armed"] = p.mode_now()[1]
    t = _command(p, 2.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    facts["disarm_acks"] = _results(p, t, M.MAV_CMD_COMPONENT_ARM_DISARM)
    facts["disarmed"] = not p.mode_now()[1]
    return facts


def arm_after_stream_stopped(p: Probe, personality: str) -> dict:
    """On the ground: enter the control mode with a stream, stop it, wait 3 s, arm."""
    p.stream = Setpoint()
    p.pump(1.5)
    t = _request_mode(p, personality, CONTROL[personality])
    p.pump(1.5)
    p.stream = None
    p.pump(3.0)
    facts = {"modes": _modes(p, t)}
    t = _command(p, 2.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    facts["arm_acks"] = _results(p, t, M.MAV_CMD_COMPONENT_ARM_DISARM)
    facts["armed"] = p.mode_now()[1]
    facts["warning"] = _warned(p, t)
    return facts


def offboard_loss(p: Probe, personality: str) -> dict:
    """Airborne in the control mode on a 20 Hz hold stream: the stream stops for 6 s, then
    comes back for 4 s. What mode, how soon, and is the control mode resumed?"""
    facts = _airborne(p, personality)
    t = _in_control(p, personality)
    facts["control_acks"] = _results(p, t, M.MAV_CMD_DO_SET_MODE)
    control = CONTROL[personality]
    p.pump(1.0)
    p.stream = None
    t_stop = p.sent_setpoints[-1]
    p.pump(6.0)
    facts["modes_after_loss"] = _modes(p, t_stop)
    facts["loss_reaction_s"] = _reaction_s(p, t_stop, lambda mode, _a: mode != control)
    t_back = p.now()
    p.stream = _hold_here(p)
    p.pump(4.0)
    facts["modes_after_resume"] = _modes(p, t_back)
    return facts


def gcs_mode_change(p: Probe, personality: str) -> dict:
    """Airborne in the control mode: a GCS switches to the hold mode; the stream goes on."""
    _airborne(p, personality)
    _in_control(p, personality)
    t = _request_mode(p, personality, HOLD[personality])
    p.pump(3.0)
    return {"acks": _results(p, t, M.MAV_CMD_DO_SET_MODE), "modes": _modes(p, t),
            "reaction_s": _reaction_s(p, t, lambda mode, _a: mode == HOLD[personality])}


def takeoff_and_land(p: Probe, personality: str) -> dict:
    """Take off, then MAV_CMD_NAV_LAND until disarmed (at most 40 s)."""
    facts = _airborne(p, personality)
    t = p.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    p.pump(40.0, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
               and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    facts["land_acks"] = _results(p, t, M.MAV_CMD_NAV_LAND)
    facts["modes_land"] = _modes(p, t)
    facts["disarmed_after_land"] = not p.mode_now()[1]
    return facts


def idle_on_ground(p: Probe, personality: str) -> dict:
    """Armed on the ground, nothing else: when does the autopilot disarm by itself?"""
    if personality == "ardupilot":
        _request_mode(p, personality, "GUIDED")
        p.pump(1.0)
    t = _command(p, 1.0, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    facts = {"arm_acks": _results(p, t, M.MAV_CMD_COMPONENT_ARM_DISARM)}
    p.pump(25.0, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
           and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    facts["disarm_after_s"] = _reaction_s(p, t, lambda _m, armed: not armed)
    return facts


def setpoint_kinds(p: Probe, personality: str) -> dict:
    """Airborne in the control mode: 3 s of each setpoint kind the companion sends, and one
    it does not (an acceleration alone, 0.3 m/s^2 north; a frame neither knows): is it
    flown ('followed'), does the vehicle stop ('held'), or go elsewhere ('moving')?"""
    _airborne(p, personality)
    _in_control(p, personality)
    facts: dict = {}
    for name, make in KINDS.items():
        sp = make(_pos(p))              # from where the vehicle is now
        p.stream = sp
        t = p.now()
        p.pump(KIND_S.get(name, 3.0))
        if name not in UNFLOWN_KINDS:
            facts[name] = _verdict(p, sp)
        facts[f"{name}_modes"] = _modes(p, t)
        facts[f"{name}_warning"] = _warned(p, t)
        p.stream = _hold_here(p)         # back to a hold between kinds
        p.pump(2.0)
    return facts


def _verdict(p: Probe, sp: Setpoint) -> str:
    """'followed' (a velocity flown within 0.25 m/s, a position reached within 0.3 m),
    'held' (stopped, under 0.15 m/s, where it was not asked to go), or 'moving'."""
    pos = _pos(p)
    speed = math.hypot(pos.vx, pos.vy)
    if not sp.type_mask & M.POSITION_TARGET_TYPEMASK_X_IGNORE and sp.frame == M.MAV_FRAME_LOCAL_NED:
        if math.hypot(pos.x - sp.pos_ned_m[0], pos.y - sp.pos_ned_m[1]) < 0.3:
            return "followed"
    else:
        want = _want_ned(p, sp)
        if want is not None and math.hypot(pos.vx - want[0], pos.vy - want[1]) < 0.25:
            return "followed"
    if speed < 0.15:
        return "held"
    return "moving"           # elsewhere: a failsafe flying home, say (see the modes)


#: how long each kind is flown before it is judged, s (default 3): PX4's jerk-limited
#: trajectory takes 3-5 s to bring a hovering vehicle 1 m to a position target and stop
KIND_S = {"position_local": 6.0}
#: kinds an autopilot drops: what follows is its failsafe, whose motion depends on where it
#: is (PX4's RTL climbs first, or not), so only the modes and the warning are facts
UNFLOWN_KINDS = ("global_frame",)
#: the setpoint kinds: those the companion sends, and two it does not (built from the
#: vehicle's LOCAL_POSITION_NED when each begins)
KINDS = {
    "velocity_local": lambda pos: Setpoint(type_mask=MASK_VEL_YAWRATE, vel_ned_m_s=(0.5, 0.0, 0.0)),
    "velocity_body": lambda pos: Setpoint(frame=M.MAV_FRAME_BODY_NED, type_mask=MASK_VEL_YAWRATE,
                                          vel_ned_m_s=(0.5, 0.0, 0.0)),
    "position_local": lambda pos: Setpoint(type_mask=MASK_POS_YAWRATE,
                                           pos_ned_m=(pos.x + 1.0, pos.y, pos.z)),
    "acceleration_only": lambda pos: Setpoint(
        type_mask=(MASK_VEL_YAWRATE | M.POSITION_TARGET_TYPEMASK_VX_IGNORE
                   | M.POSITION_TARGET_TYPEMASK_VY_IGNORE | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
        & ~(M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE), acc_ned_m_s2=(0.3, 0.0, 0.0)),
    "global_frame": lambda pos: Setpoint(frame=M.MAV_FRAME_GLOBAL_INT, type_mask=MASK_VEL_YAWRATE,
                                         vel_ned_m_s=(0.5, 0.0, 0.0)),
}


def _want_ned(p: Probe, sp: Setpoint):
    """The horizontal NED velocity the setpoint asks for, m/s (None: not a velocity)."""
    if sp.type_mask & M.POSITION_TARGET_TYPEMASK_VX_IGNORE:
        return (0.0, 0.0) if not sp.type_mask & M.POSITION_TARGET_TYPEMASK_X_IGNORE else None
    vx, vy = sp.vel_ned_m_s[0], sp.vel_ned_m_s[1]
    if sp.frame == M.MAV_FRAME_BODY_NED:
        att = p.last("ATTITUDE")
        c, s = math.cos(att.yaw), math.sin(att.yaw)
        return c * vx - s * vy, s * vx + c * vy
    if sp.frame != M.MAV_FRAME_LOCAL_NED:
        return None
    return vx, vy


def message_interval(p: Probe, personality: str) -> dict:
    """MAV_CMD_SET_MESSAGE_INTERVAL: a stream on at 10 Hz, one off, HEARTBEAT, an unknown
    message id; and the rates that result."""
    facts: dict = {}
    t = p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5)
    p.pump(1.0)
    facts["position_10hz_acks"] = _results(p, t, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    t0 = p.now()
    p.pump(3.0)
    facts["position_10hz_hz"] = round(p.rate_hz("LOCAL_POSITION_NED", t0, p.now()), 1)
    t = p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
    p.pump(1.0)
    facts["attitude_off_acks"] = _results(p, t, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    t0 = p.now()
    p.pump(2.0)
    facts["attitude_off_hz"] = round(p.rate_hz("ATTITUDE", t0, p.now()), 1)
    t = p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 5e5)
    p.pump(1.0)
    facts["heartbeat_acks"] = _results(p, t, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    t = p.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, UNKNOWN_MESSAGE_ID, 1e5)
    p.pump(1.0)
    facts["unknown_id_acks"] = _results(p, t, M.MAV_CMD_SET_MESSAGE_INTERVAL)
    return facts


def unsupported_command(p: Probe, personality: str) -> dict:
    """A command the autopilot does not implement."""
    t = p.command(UNSUPPORTED_COMMAND)
    p.pump(2.0)
    return {"acks": _results(p, t, UNSUPPORTED_COMMAND)}


def default_streams(p: Probe, personality: str) -> dict:
    """What arrives, at what rate, on the companion's link when nothing was asked for."""
    t0 = p.now()
    p.pump(5.0)
    return {f"{name.lower()}_hz": round(p.rate_hz(name, t0, p.now()), 1) for name in STREAMS}


SCENARIOS: dict[str, Callable[[Probe, str], dict]] = {
    f.__name__: f for f in (
        mode_without_setpoint, mode_after_one_setpoint, mode_with_stream_then_arm,
        arm_after_stream_stopped, offboard_loss, gcs_mode_change, takeoff_and_land,
        idle_on_ground, setpoint_kinds, message_interval, unsupported_command, default_streams)
}
