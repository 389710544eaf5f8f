# Charter: what differs between the autopilots the companion flies, PX4 (OFFBOARD) and
# ArduPilot Copter (GUIDED), as plain data: the mode names and how to ask for one, how
# to take off, how to hold altitude in a setpoint, which streams to ask for. The runner
# reads a Dialect and never tests which autopilot it has. Pure; no I/O.
"""Autopilot dialects: PX4 and ArduPilot Copter."""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from companion.errors import UnsupportedAutopilot


@dataclass(frozen=True, slots=True)
class Dialect:
    """How one autopilot is flown by a companion.

    Attributes
    ----------
    name : str
        For messages ("PX4", "ArduPilot Copter").
    control_mode : str
        The mode in which it follows SET_POSITION_TARGET_LOCAL_NED (OFFBOARD, GUIDED), as
        pymavlink names it from the HEARTBEAT.
    hold_mode, land_mode : str
        The modes ``mavlink.end_action`` hold and land hand the vehicle to.
    takeoff_by_command : bool
        On the ground, take off with MAV_CMD_NAV_TAKEOFF (ArduCopter: velocity targets do
        not lift off, and a target during the takeoff ends it) instead of climbing with
        setpoints (PX4 OFFBOARD).
    altitude_by_velocity : bool
        Hold altitude with a vertical velocity loop (velocity-only type_mask 1479), never a
        z position beside an xy velocity (type_mask 1507): ArduCopter ignores the whole
        position when any axis of it is ignored, and would let the altitude drift.
    prestream_s : float
        Hold setpoints streamed before the mode is asked for (PX4 refuses OFFBOARD without
        a stream; ArduCopter ignores setpoints outside GUIDED and needs none).
    request_streams : bool
        Ask for ATTITUDE and LOCAL_POSITION_NED with MAV_CMD_SET_MESSAGE_INTERVAL as soon
        as the autopilot is found (ArduPilot streams at the port's SRn_ rates, often a few
        hertz or none on a companion's port) rather than only when one is missing.
    position_wait : str
        What a missing LOCAL_POSITION_NED means on this autopilot, for the waiting line.
    mode_report : bool
        Ask for CURRENT_MODE at the setpoint rate: PX4 sends each link a HEARTBEAT at a
        fixed 1 Hz, and refuses a faster one, but sends CURRENT_MODE within one stream
        interval of a mode change (CURRENT_MODE.hpp: on every vehicle_status update, which
        Commander publishes at once when the mode changes). ArduCopter sends a HEARTBEAT on
        every mode change (ArduCopter/mode.cpp) and has no CURRENT_MODE.
    """

    name: str
    control_mode: str
    hold_mode: str
    land_mode: str
    takeoff_by_command: bool
    altitude_by_velocity: bool
    prestream_s: float
    request_streams: bool
    position_wait: str
    mode_report: bool
    _modes: dict[str, tuple[int, int, int]]     # name -> MAV_CMD_DO_SET_MODE params 1-3

    def mode_name(self, custom_mode: int) -> str:
        """The mode name (as pymavlink names it from a HEARTBEAT) of a ``custom_mode``."""
        if self is PX4:
            return mavutil.interpret_px4_mode(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        return mavutil.mode_mapping_acm.get(custom_mode, f"Mode({custom_mode})")

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 (base mode, then custom mode) for a mode name."""
        return tuple(float(p) for p in self._modes[mode])


def _px4_modes(*names: str) -> dict[str, tuple[int, int, int]]:
    """pymavlink's PX4 (base, main, sub) for each name (base has the custom-mode flag)."""
    return {n: mavutil.px4_map[n] for n in names}


def _copter_modes(*names: str) -> dict[str, tuple[int, int, int]]:
    """ArduCopter: the custom-mode flag, then the mode number (pymavlink's table)."""
    by_name = {v: k for k, v in mavutil.mode_mapping_acm.items()}
    return {n: (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, by_name[n], 0) for n in names}


PX4 = Dialect("PX4", "OFFBOARD", "LOITER", "LAND", takeoff_by_command=False,
              altitude_by_velocity=False, prestream_s=1.0, request_streams=False,
              position_wait="PX4 sends it once it has a local position estimate",
              mode_report=True,
              _modes=_px4_modes("OFFBOARD", "LOITER", "LAND"))
ARDUCOPTER = Dialect("ArduPilot Copter", "GUIDED", "BRAKE", "LAND", takeoff_by_command=True,
                     altitude_by_velocity=True, prestream_s=0.0, request_streams=True,
                     position_wait="ArduPilot sends it once its EKF uses GPS",
                     mode_report=False,
                     _modes=_copter_modes("GUIDED", "BRAKE", "LAND"))


def dialect_for(autopilot: int, mav_type: int) -> Dialect:
    """The dialect for a HEARTBEAT's ``autopilot`` and ``type``.

    Raises
    ------
    UnsupportedAutopilot
        Neither PX4 nor an ArduPilot multicopter (ArduPlane, Rover and Sub fly other modes).
    """
    if autopilot == M.MAV_AUTOPILOT_PX4:
        return PX4
    if autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA:
        if mavutil.mode_mapping_bynumber(mav_type) is mavutil.mode_mapping_acm:
            return ARDUCOPTER
        entry = M.enums["MAV_TYPE"].get(mav_type)
        raise UnsupportedAutopilot(f"ARDUPILOTMEGA on a {entry.name if entry else mav_type}")
    entry = M.enums["MAV_AUTOPILOT"].get(autopilot)
    raise UnsupportedAutopilot(entry.name if entry else str(autopilot))
