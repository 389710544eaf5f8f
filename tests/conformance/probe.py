# Charter: the conformance suite's MAVLink client: a ground station on one link to an
# autopilot (the stub or a real SITL), that heartbeats as a GCS, sends commands and
# setpoint streams, and records every message it receives with its time (the autopilot's
# clock: the wall's, or a sped-up stub's). Scenarios
# (tests.conformance.scenarios) script it; nothing here interprets what it saw.
"""A scripted ground-station peer that records what an autopilot says."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

PROBE_SYSID = 255
PROBE_COMPID = M.MAV_COMP_ID_MISSIONPLANNER     # 190, a GCS's (QGC's) component id
AUTOPILOT_SYSID = 1
AUTOPILOT_COMPID = M.MAV_COMP_ID_AUTOPILOT1
_IGNORE_ALL_BUT_VEL = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                       | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
                       | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                       | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                       | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                       | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
#: velocity and yaw rate, as the companion flies (DESIGN section 5)
MASK_VEL_YAWRATE = _IGNORE_ALL_BUT_VEL
#: position and yaw rate, as the companion holds a point
MASK_POS_YAWRATE = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A SET_POSITION_TARGET_LOCAL_NED to stream (NaN where ignored)."""

    frame: int = M.MAV_FRAME_LOCAL_NED
    type_mask: int = MASK_VEL_YAWRATE
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acc_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rate_rad_s: float = 0.0


class Probe:
    """A GCS on one MAVLink link.

    Parameters
    ----------
    url : str
        pymavlink URL of the autopilot's link (``udpin:...`` where the autopilot sends to
        us, ``tcp:...`` for ArduPilot's serial ports).
    speed : float
        The autopilot's clock against the wall's (a stub run with ``--speed``; 1 for a
        real autopilot). Every time the probe keeps, waits or sends by is on that clock,
        so a scenario sees the same seconds, rates and timeouts at any speed.
    """

    def __init__(self, url: str, speed: float = 1.0):
        self.speed = speed
        self.conn = mavutil.mavlink_connection(url, source_system=PROBE_SYSID,
                                               source_component=PROBE_COMPID, dialect="common")
        self.conn.mav.robust_parsing = True
        self.t0 = time.monotonic()
        self.log: list[tuple[float, object]] = []     # (s since t0, message) from the autopilot
        self.stream: Setpoint | None = None
        self.stream_hz = 20.0
        self.sent_setpoints: list[float] = []
        self._next_sp = 0.0
        self._next_hb = 0.0
        self.hb = None

    @property
    def port(self) -> int:
        """The local port (``udpin:127.0.0.1:0`` picks a free one)."""
        return self.conn.port.getsockname()[1]

    def now(self) -> float:
        """Seconds since the probe started, on the autopilot's clock."""
        return (time.monotonic() - self.t0) * self.speed

    def close(self) -> None:
        self.conn.close()

    # --- the loop -----------------------------------------------------------------------
    def pump(self, seconds: float, until: Callable[[object], bool] | None = None) -> object:
        """Receive (and heartbeat, and stream) for ``seconds``, or until ``until(msg)`` is
        true for a message; returns that message, or None."""
        end = self.now() + seconds
        while True:
            t = self.now()
            if t >= self._next_hb:
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                             M.MAV_STATE_ACTIVE)
                self._next_hb = t + 1.0
            if self.stream is not None and t >= self._next_sp:
                self._send_setpoint(self.stream)
                self._next_sp = t + 1.0 / self.stream_hz
            if t >= end:
                return None
            wait = min(end, self._next_hb, self._next_sp if self.stream else end) - t
            msg = self.conn.recv_match(blocking=True,
                                       timeout=max(0.001, min(0.02, wait)) / self.speed)
            while msg is not None:
                if (msg.get_srcSystem() == AUTOPILOT_SYSID and msg.get_type() != "BAD_DATA"):
                    self.log.append((self.now(), msg))
                    if (msg.get_type() == "HEARTBEAT"
                            and msg.get_srcComponent() == AUTOPILOT_COMPID):
                        self.hb = msg
                    if until is not None and until(msg):
                        return msg
                msg = self.conn.recv_match(blocking=False)

    def wait_for(self, mtype: str, seconds: float, cond=lambda m: True):
        return self.pump(seconds, lambda m: m.get_type() == mtype and cond(m))

    # --- sending ------------------------------------------------------------------------
    def command(self, command: int, *params: float, target_component: int = AUTOPILOT_COMPID
                ) -> float:
        """COMMAND_LONG to the autopilot; returns the time it was sent."""
        p = [*params, *(0.0,) * (7 - len(params))]
        self.conn.mav.command_long_send(AUTOPILOT_SYSID, target_component, command, 0, *p)
        return self.now()

    def _send_setpoint(self, sp: Setpoint) -> None:
        (x, y, z), (vx, vy, vz) = sp.pos_ned_m, sp.vel_ned_m_s
        ax, ay, az = sp.acc_ned_m_s2
        boot_ms = int(self.now() * 1000) & 0xFFFFFFFF
        self.conn.mav.set_position_target_local_ned_send(
            boot_ms, AUTOPILOT_SYSID, AUTOPILOT_COMPID, sp.frame, sp.type_mask, x, y, z, vx, vy,
            vz, ax, ay, az, math.nan, sp.yaw_rate_rad_s)
        self.sent_setpoints.append(self.now())

    def setpoint_once(self, sp: Setpoint) -> float:
        self._send_setpoint(sp)
        return self.now()

    # --- reading the log ----------------------------------------------------------------
    def since(self, t_s: float, mtype: str | None = None) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.log if t >= t_s and (mtype is None
                                                              or m.get_type() == mtype)]

    def acks(self, t_s: float, command: int) -> list[tuple[float, int]]:
        """COMMAND_ACKs of ``command`` to us since ``t_s``: (time, MAV_RESULT)."""
        return [(t, m.result) for t, m in self.since(t_s, "COMMAND_ACK")
                if m.command == command and m.target_system in (0, PROBE_SYSID)]

    def modes(self, t_s: float) -> list[tuple[float, str, bool]]:
        """The autopilot's (mode, armed) changes since ``t_s`` (the state at ``t_s`` first)."""
        out: list[tuple[float, str, bool]] = []
        for t, m in [(t, m) for t, m in self.log if m.get_type() == "HEARTBEAT"
                     and m.get_srcComponent() == AUTOPILOT_COMPID]:
            state = (mode_name(m), bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
            if t < t_s:
                out[:] = [(t_s, *state)]
            elif not out or out[-1][1:] != state:
                out.append((t, *state))
        return out

    def mode_now(self) -> tuple[str, bool] | None:
        if self.hb is None:
            return None
        return mode_name(self.hb), bool(self.hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def rate_hz(self, mtype: str, t0_s: float, t1_s: float) -> float:
        n = sum(1 for t, m in self.log if t0_s <= t < t1_s and m.get_type() == mtype
                and m.get_srcComponent() == AUTOPILOT_COMPID)
        return n / (t1_s - t0_s)

    def last(self, mtype: str):
        for _t, m in reversed(self.log):
            if m.get_type() == mtype:
                return m
        return None


def mode_name(hb) -> str:
    """The HEARTBEAT's mode as pymavlink names it (PX4 and ArduCopter)."""
    if hb.autopilot == M.MAV_AUTOPILOT_PX4:
        return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)
    return mavutil.mode_mapping_acm.get(hb.custom_mode, f"MODE{hb.custom_mode}")


def result_name(result: int) -> str:
    return M.enums["MAV_RESULT"][result].name.removeprefix("MAV_RESULT_") \
        if result in M.enums["MAV_RESULT"] else str(result)


def severity_name(sev: int) -> str:
    return M.enums["MAV_SEVERITY"][sev].name.removeprefix("MAV_SEVERITY_") \
        if sev in M.enums["MAV_SEVERITY"] else str(sev)
