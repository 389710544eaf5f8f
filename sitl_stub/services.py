# Charter: what a ground station or an SDK asks an autopilot for besides flying: the
# parameter protocol (a small real parameter set that drives the stub's behaviour),
# the mission protocol (an empty mission), AUTOPILOT_VERSION, HOME_POSITION, and the
# global position and landed state streams. Pure: messages in, pymavlink message
# objects out; the server sends them. Values follow PX4's and ArduPilot's sources
# (cited at each).
"""Parameters, mission, version, home: the ground-station services of the stub."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

EARTH_RADIUS_M = 6371000.0          # PX4 lib/geo CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True, slots=True)
class Home:
    """The geodetic origin of the local frame (``sim.home``)."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) of a local NED point: PX4's azimuthal equidistant
        projection (lib/geo geo.cpp MapProjection::reproject) about home."""
        lat0, lon0 = math.radians(self.lat_deg), math.radians(self.lon_deg)
        x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c < 1e-15:
            return self.lat_deg, self.lon_deg, self.alt_m - down_m
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
        lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
        return math.degrees(lat), math.degrees(lon), self.alt_m - down_m


@dataclass
class Param:
    """One parameter: its value, MAV_PARAM_TYPE and the limits a PARAM_SET must respect."""

    name: str
    value: float
    ptype: int
    lo: float
    hi: float

    @property
    def integer(self) -> bool:
        return self.ptype != M.MAV_PARAM_TYPE_REAL32


#: PX4's parameters the stub honours (name, default, type, min, max; PX4 sources:
#: commander/commander_params.c and module.yaml files, see docs/stub-conformance.md)
PX4_PARAMS = (
    ("COM_OF_LOSS_T", 1.0, M.MAV_PARAM_TYPE_REAL32, 0.0, 60.0),
    ("COM_OBL_RC_ACT", 0, M.MAV_PARAM_TYPE_INT32, 0, 7),
    ("COM_DISARM_PRFLT", 10.0, M.MAV_PARAM_TYPE_REAL32, -1.0, 20.0),
)
#: ArduCopter's (ArduCopter/Parameters.cpp)
ARDUPILOT_PARAMS = (
    ("GUID_TIMEOUT", 3.0, M.MAV_PARAM_TYPE_REAL32, 0.1, 5.0),
    ("DISARM_DELAY", 10, M.MAV_PARAM_TYPE_INT8, 0, 127),
)


class Params:
    """A personality's parameter set, applied to its commander as it changes.

    PX4 puts an integer's bits into PARAM_VALUE.param_value (bytewise, its
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE; mavlink/mavlink_parameters.cpp
    send_param); ArduPilot converts it to a float (GCS_Param.cpp cast_to_float). A PARAM_SET
    is answered with the value now, taken or not. (PX4 also sends _HASH_CHECK first and
    PARAM_ERROR for an unknown name: the stub does neither, see docs/stub-conformance.md.)
    """

    def __init__(self, table, bytewise: bool, apply, initial: dict | None = None):
        self.items = [Param(*row) for row in table]
        self.by_name = {p.name: p for p in self.items}
        self.bytewise = bytewise
        self._apply = apply
        for name, value in (initial or {}).items():
            self.by_name[name].value = value
        for p in self.items:
            apply(p.name, p.value)

    def decode(self, p: Param, wire: float) -> float | None:
        """A PARAM_SET's value for ``p``, or None when it is not one."""
        bits = p.integer and self.bytewise
        value = struct.unpack("<i", struct.pack("<f", wire))[0] if bits else wire
        if not math.isfinite(value) or not p.lo <= value <= p.hi:
            return None
        return float(round(value)) if p.integer else float(value)

    def encode(self, p: Param) -> float:
        if p.integer and self.bytewise:
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return float(p.value)

    def value_msg(self, p: Param):
        name = p.name.encode()
        return M.MAVLink_param_value_message(name, self.encode(p), p.ptype, len(self.items),
                                             self.items.index(p))

    def handle(self, msg) -> list:
        """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUEs to send."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            return [self.value_msg(p) for p in self.items]
        if t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                p = self.items[msg.param_index] if msg.param_index < len(self.items) else None
            else:
                p = self.by_name.get(_name(msg.param_id))
            return [] if p is None else [self.value_msg(p)]
        if t == "PARAM_SET":
            p = self.by_name.get(_name(msg.param_id))
            if p is None:
                return []
            value = self.decode(p, msg.param_value)
            if value is not None:
                p.value = value
                self._apply(p.name, value)
            return [self.value_msg(p)]     # the value now, whether the set was taken or not
        return []


def _name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode(errors="replace")
    return param_id.rstrip("\0")


def autopilot_version(personality: str):
    """AUTOPILOT_VERSION as each autopilot fills it, less what the stub does not do (FTP,
    attitude targets, flight termination, compass calibration, terrain). PX4:
    mavlink/mavlink_main.cpp Mavlink::send_autopilot_capabilities (params bytewise);
    ArduCopter: GCS_MAVLink_Copter.cpp capabilities() and GCS_Common.cpp
    GCS_MAVLINK::capabilities (params cast to float, neither encoding flag set)."""
    cap = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
           | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
           | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
           | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
           | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
    if personality == "px4":
        cap |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        version = (1 << 24) | (17 << 16) | (0 << 8) | 0        # 1.17.0, dev (PX4 main)
    else:
        cap |= M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        version = (4 << 24) | (7 << 16) | (0 << 8) | 0         # 4.7.0, dev (master)
    return M.MAVLink_autopilot_version_message(
        cap, version, 0, 0, 0, b"5374756200000000"[:8], b"\0" * 8, b"\0" * 8, 0, 0,
        0x5157554253, b"\0" * 18)


def mission_count(msg):
    """MISSION_REQUEST_LIST -> MISSION_COUNT 0 (the stub has no mission, fence or rally)."""
    return M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                           getattr(msg, "mission_type", 0))


def mission_ack(msg, result: int = M.MAV_MISSION_ACCEPTED):
    return M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                         getattr(msg, "mission_type", 0))


def home_position(home: Home, home_ned_m, t_us: int):
    lat, lon, alt = home.geodetic(*home_ned_m)
    return M.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), home_ned_m[0],
        home_ned_m[1], home_ned_m[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)


def global_position_fields(home: Home, t_ms: int, pos_ned_m, vel_ned_m_s, yaw_rad: float,
                           home_down_m: float) -> tuple[int, ...]:
    """GLOBAL_POSITION_INT's fields, in pymavlink's argument order (time_boot_ms, lat, lon,
    alt, relative_alt, vx, vy, vz, hdg)."""
    lat, lon, alt = home.geodetic(*pos_ned_m)
    hdg = int(round(math.degrees(yaw_rad) % 360.0 * 100)) % 36000
    vn, ve, vd = vel_ned_m_s
    return (t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round((home_down_m - pos_ned_m[2]) * 1000)), int(round(vn * 100)),
            int(round(ve * 100)), int(round(vd * 100)), hdg)


def extended_sys_state(landed: bool, armed: bool, climbing: bool, descending: bool):
    """EXTENDED_SYS_STATE: landed state as PX4's land detector reports it."""
    if landed:
        state = M.MAV_LANDED_STATE_ON_GROUND
    elif climbing:
        state = M.MAV_LANDED_STATE_TAKEOFF
    elif descending:
        state = M.MAV_LANDED_STATE_LANDING
    else:
        state = M.MAV_LANDED_STATE_IN_AIR
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, state)
