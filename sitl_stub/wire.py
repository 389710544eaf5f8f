# Charter: hot-path MAVLink 2 framing for the stub: its per-tick telemetry (ATTITUDE,
# LOCAL_POSITION_NED, LANDING_TARGET, and any pymavlink message it streams) packed with one
# struct call and one CRC call per frame, and the companion's SET_POSITION_TARGET_LOCAL_NED
# unpacked the same way; pymavlink's wire formats and CRC extras. Shares the sequence
# counter with pymavlink so the link's packet-loss accounting stays right. Everything else
# (commands, signed input) goes through pymavlink, whose signature check is replaced by the
# C library's order.
"""Fast MAVLink 2 framing for the messages the stub sends and reads every tick."""

from __future__ import annotations

import hashlib
import struct

from pymavlink.dialects.v20 import common as M

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_TS = struct.Struct("<Q")
#: MAVLink's CRC-16/MCRF4XX (fastcrc's, a pymavlink dependency, else pymavlink's own)
_mcrf4xx = M.mcrf4xx or (lambda buf, _seed: M.x25crc(buf).crc)


class FrameEncoder:
    """Build MAVLink 2 frames from a pymavlink ``MAVLink`` object's identity and sequence.

    Parameters
    ----------
    mav : pymavlink MAVLink
        Supplies ``srcSystem``, ``srcComponent``, the shared ``seq`` counter and the
        signing state (pymavlink's ``MAVLinkSigning``).
    """

    def __init__(self, mav):
        self.mav = mav
        self._att = M.MAVLink_attitude_message
        self._lpn = M.MAVLink_local_position_ned_message
        self._lt = M.MAVLink_landing_target_message
        self._gpi = M.MAVLink_global_position_int_message

    def frame(self, cls, payload: bytes) -> bytes:
        """One frame for ``payload`` (already in wire order) of message class ``cls``;
        signed, with the link's signing state, when the link signs (``sim.signing_key_file``)."""
        mav = self.mav
        body = payload.rstrip(b"\0") or payload[:1]     # MAVLink 2 payload truncation
        msg_id = cls.id
        signing = mav.signing
        signed = signing.sign_outgoing
        header = _HEADER.pack(M.PROTOCOL_MARKER_V2, len(body),
                              M.MAVLINK_IFLAG_SIGNED if signed else 0, 0, mav.seq,
                              mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
        mav.seq = (mav.seq + 1) % 256
        out = header + body + _CRC.pack(_mcrf4xx(header[1:] + body + bytes((cls.crc_extra,)),
                                                 0xFFFF))
        if signed:      # MAVLink 2 signing: link id, 48-bit timestamp, SHA-256 of it all
            tail = bytes((signing.link_id,)) + _TS.pack(signing.timestamp)[:6]
            out += tail + hashlib.sha256(signing.secret_key + out + tail).digest()[:6]
            signing.timestamp += 1
        return out

    def message(self, msg) -> bytes:
        """The frame of a pymavlink message object, as ``mav.send(msg)`` would write it
        (its class's wire order; numeric array fields only, as every streamed message has)."""
        cls = msg.__class__
        plan = _PLANS.get(cls)
        if plan is None:
            plan = _PLANS[cls] = _plan(cls)
        values = []
        for name, is_array in plan:
            if is_array:
                values.extend(getattr(msg, name))
            else:
                values.append(getattr(msg, name))
        return self.frame(cls, cls.unpacker.pack(*values))

    def global_position_int(self, time_boot_ms: int, lat, lon, alt, relative_alt, vx, vy, vz,
                            hdg) -> bytes:
        """GLOBAL_POSITION_INT (the one slow stream at the tick rate on PX4)."""
        return self.frame(self._gpi, self._gpi.unpacker.pack(
            time_boot_ms, lat, lon, alt, relative_alt, vx, vy, vz, hdg))

    def attitude(self, time_boot_ms: int, roll, pitch, yaw, rollspeed, pitchspeed,
                 yawspeed) -> bytes:
        return self.frame(self._att, self._att.unpacker.pack(
            time_boot_ms, roll, pitch, yaw, rollspeed, pitchspeed, yawspeed))

    def local_position_ned(self, time_boot_ms: int, x, y, z, vx, vy, vz) -> bytes:
        return self.frame(self._lpn, self._lpn.unpacker.pack(time_boot_ms, x, y, z, vx, vy, vz))

    def landing_target_beacon(self, time_usec: int, target_num: int, angle_x: float,
                              angle_y: float) -> bytes:
        """LANDING_TARGET of a light beacon: bearings only, body FRD, identity quaternion."""
        return self.frame(self._lt, self._lt.unpacker.pack(
            time_usec, angle_x, angle_y, 0.0, 0.0, 0.0, target_num, M.MAV_FRAME_BODY_FRD,
            0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0))


#: message class -> [(field name, is an array)] in wire order, for FrameEncoder.message
_PLANS: dict = {}


def _plan(cls) -> list[tuple[str, bool]]:
    lengths = dict(zip(cls.fieldnames, cls.array_lengths, strict=True))
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    if any(types[n] == "char" for n in cls.fieldnames if lengths[n]):
        raise ValueError(f"{cls.msgname}: a char array is packed by pymavlink only")
    return [(n, lengths[n] > 0) for n in cls.ordered_fieldnames]


_SPT = M.MAVLink_set_position_target_local_ned_message
_SPT_ID = _SPT.id
_SPT_EXTRA = bytes((_SPT.crc_extra,))
_SPT_FIELDS = tuple(_SPT.ordered_fieldnames)


class SetpointMessage:
    """A SET_POSITION_TARGET_LOCAL_NED decoded here, with pymavlink's attribute names and
    the accessors the stub uses (``get_type``, ``get_srcSystem``, ``get_srcComponent``)."""

    __slots__ = (*_SPT_FIELDS, "_src")

    def get_type(self) -> str:
        return "SET_POSITION_TARGET_LOCAL_NED"

    def get_srcSystem(self) -> int:     # noqa: N802 (pymavlink's name)
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._src[1]


def split_setpoints(data: bytes) -> list:
    """One unsigned datagram as a list of :class:`SetpointMessage` (each unsigned MAVLink 2
    SET_POSITION_TARGET_LOCAL_NED with a good CRC) and ``bytes`` (everything else, whole
    frames or the datagram's remainder from the first byte not understood here, for
    pymavlink's parser), in wire order."""
    out: list = []
    i, n = 0, len(data)
    other = 0                               # where the bytes not decoded here begin
    unpack = _SPT.unpacker.unpack
    size = _SPT.unpacker.size
    new = object.__new__
    while i < n:
        if data[i] != M.PROTOCOL_MARKER_V2 or i + 10 > n or data[i + 2] != 0:
            break
        plen = data[i + 1]
        end = i + 12 + plen
        if end > n:
            break
        if (data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) != _SPT_ID or _mcrf4xx(
                data[i + 1:end - 2] + _SPT_EXTRA, 0xFFFF) != _CRC.unpack_from(data, end - 2)[0]:
            i = end                         # another message, or a bad CRC: pymavlink's
            continue
        if other < i:
            out.append(data[other:i])
        payload = data[i + 10:end - 2]
        if plen < size:                     # MAVLink 2 truncates trailing zero bytes
            payload += bytes(size - plen)
        elif plen > size:
            payload = payload[:size]
        msg = new(SetpointMessage)
        for name, value in zip(_SPT_FIELDS, unpack(payload), strict=True):
            setattr(msg, name, value)
        msg._src = (data[i + 5], data[i + 6])
        out.append(msg)
        i = other = end
    if other < n:
        out.append(data[other:])
    return out


_SIG_LEN = M.MAVLINK_SIGNATURE_BLOCK_LEN


def check_signature(state, frame, src_system: int, src_component: int) -> bool:
    """The MAVLink C library's check (``mavlink_signature_check``, PX4's and ArduPilot's):
    the signature first; only a frame that passes it may move its stream's timestamp.
    pymavlink's own stores the timestamp first, so one forged frame with a future timestamp
    under the companion's ids locked the companion out. ``state``: pymavlink's
    ``MAVLinkSigning``."""
    if hashlib.sha256(state.secret_key + frame[:-6]).digest()[:6] != frame[-6:]:
        return False
    stream = (frame[-_SIG_LEN], src_system, src_component)
    timestamp = int.from_bytes(frame[-_SIG_LEN + 1:-6], "little")
    last = state.stream_timestamps.get(stream)
    if last is None:
        if timestamp + 6000 * 1000 < state.timestamp:     # a new stream a minute old
            return False
    elif timestamp <= last:                               # a replay
        return False
    state.stream_timestamps[stream] = timestamp
    state.timestamp = max(state.timestamp, timestamp)
    return True
