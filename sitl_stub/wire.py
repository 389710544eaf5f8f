# Charter: hot-path MAVLink 2 framing for the stub: its per-tick telemetry (ATTITUDE,
# LOCAL_POSITION_NED, LANDING_TARGET, and any pymavlink message it streams) packed with one
# struct call and one CRC call per frame, and the companion's SET_POSITION_TARGET_LOCAL_NED
# unpacked the same way; pymavlink's wire formats and CRC extras. Shares the sequence
# counter with pymavlink so the link's packet-loss accounting stays right. A datagram is
# split into whole good frames here (resynchronising after a bad one); everything but an
# unsigned setpoint is then decoded by pymavlink, whose signature check is replaced by
# the C library's order.
"""Fast MAVLink 2 framing for the messages the stub sends and reads every tick."""

from __future__ import annotations

import hashlib
import re
import struct

from pymavlink.dialects.v20 import common as M
from pymavlink.dialects.v20 import development as DEV  # CURRENT_MODE and the like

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

    def landing_target_beacons(self, readings) -> list[bytes]:
        """One :meth:`landing_target_beacon` frame per reading (``beacon_id``, ``t_s``,
        ``bearing_rad``, ``elevation_rad``) whose id fits LANDING_TARGET's one byte, framed
        in one loop on an unsigned link (a tick's camera frames were a third of the stub's
        work before its answer on a long layout)."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            return [self.landing_target_beacon(round(r.t_s * 1e6), r.beacon_id, r.bearing_rad,
                                               r.elevation_rad)
                    for r in readings if 0 <= r.beacon_id <= 255]
        lt = self._lt
        pack, header_of, crc, crc_of = lt.unpacker.pack, _HEADER.pack, _mcrf4xx, _CRC.pack
        extra, lo, hi = bytes((lt.crc_extra,)), lt.id & 0xFFFF, lt.id >> 16
        magic, src_system, src_component = M.PROTOCOL_MARKER_V2, mav.srcSystem, mav.srcComponent
        frd, light = M.MAV_FRAME_BODY_FRD, M.LANDING_TARGET_TYPE_LIGHT_BEACON
        seq, out = mav.seq, []
        for r in readings:
            bid = r.beacon_id
            if not 0 <= bid <= 255:
                continue
            payload = pack(round(r.t_s * 1e6), r.bearing_rad, r.elevation_rad, 0.0, 0.0, 0.0,
                           bid, frd, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, light, 0)
            body = payload.rstrip(b"\0") or payload[:1]       # as frame(): truncated
            header = header_of(magic, len(body), 0, 0, seq, src_system, src_component, lo, hi)
            seq = (seq + 1) % 256
            out.append(header + body + crc_of(crc(header[1:] + body + extra, 0xFFFF)))
        mav.seq = seq
        return out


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


_V2, _V1 = M.PROTOCOL_MARKER_V2, M.PROTOCOL_MARKER_V1
_SIGNED = M.MAVLINK_IFLAG_SIGNED
_SIG_LEN = M.MAVLINK_SIGNATURE_BLOCK_LEN
_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in DEV.mavlink_map.items()}
#: what the CRC's last step (the extra byte, any of 256) XORs into the state shifted by 8
_LAST_STEP = frozenset(((t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF for t in range(256))


#: message id -> the longest payload a MAVLink 1 frame of it may have (no extensions in
#: MAVLink 1): a longer one is not that message, and costs no CRC
_V1_MAX_LEN = {mid: cls.unpacker.size for mid, cls in DEV.mavlink_map.items()}
#: bad starts one datagram may cost before the rest of it is dropped as one bad run
MAX_RESYNCS = 512
_START = re.compile(b"[\xfd\xfe]")


def _frame_end(data: bytes, i: int, n: int, known_only: bool = False,
               look_inside: bool = True) -> int:
    """The end of the whole frame at ``i`` with a good CRC (MAVLink 2, signed or not, or
    MAVLink 1), or -1: garbage, a stray start byte, unknown incompat flags, a frame cut off
    by the datagram's end or with a bad CRC. A message this dialect does not know (its CRC
    extra unknown) is taken when its CRC fits one of the 256 extras, it ends where the
    datagram ends or another frame starts, and no known frame whose CRC checks starts
    inside it and ends where the datagram ends or another whole frame that checks starts;
    ``known_only``: it is not; ``look_inside`` False: the frames inside it are not searched
    (one level deep, whatever a stranger nests)."""
    if data[i] == _V2:
        if i + 10 > n or data[i + 2] & ~_SIGNED:
            return -1
        crc_end = i + 12 + data[i + 1]
        end = crc_end + _SIG_LEN if data[i + 2] else crc_end
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
    elif data[i] == _V1:
        if i + 6 > n:
            return -1
        end = crc_end = i + 8 + data[i + 1]
        msg_id = data[i + 5]
        if data[i + 1] > _V1_MAX_LEN.get(msg_id, 255):
            return -1
    else:
        return -1
    if end > n:
        return -1
    extra = _EXTRA.get(msg_id)
    if extra is None:               # is there a CRC extra its CRC fits (1 in 256 by chance)?
        if known_only or (end != n and data[end] != _V2 and data[end] != _V1) or (
                _CRC.unpack_from(data, crc_end - 2)[0]
                ^ (_mcrf4xx(data[i + 1:crc_end - 2], 0xFFFF) >> 8)) not in _LAST_STEP:
            return -1
        j = _next_start(data, i + 1) if look_inside else end
        while j < end:      # and it does not swallow a frame that checks and is followed by
            inner = _frame_end(data, j, n, True)        # one that checks (or the end)
            if inner >= 0 and (inner == n or _frame_end(data, inner, n, False, False) >= 0):
                return -1
            j = _next_start(data, j + 1)
        return end
    if _mcrf4xx(data[i + 1:crc_end - 2] + extra, 0xFFFF) != _CRC.unpack_from(
            data, crc_end - 2)[0]:
        return -1
    return end


def _next_start(data: bytes, i: int) -> int:
    """The first start byte (MAVLink 2's or 1's) at or after ``i``, else ``len(data)`` (one
    search that stops at the first)."""
    m = _START.search(data, i)
    return len(data) if m is None else m.start()


def split_setpoints(data: bytes, decode: bool = True) -> list:
    """One datagram, a unit, as a list in wire order of :class:`SetpointMessage` (each
    unsigned MAVLink 2 SET_POSITION_TARGET_LOCAL_NED with a good CRC; none when not
    ``decode``: a signing link gives them all to pymavlink), ``bytes`` (every other whole
    frame with a good CRC, for pymavlink's parser) and pymavlink ``BAD_DATA`` messages (one
    for each run of bytes that is no good frame: garbage, a bad CRC, a cut-off frame).

    A bad frame is skipped up to the next start byte after its first byte, never by the
    length it claims: a flipped length byte or a stray start byte loses no good frame after
    it (as PX4's and ArduPilot's parsers, byte by byte, resynchronise).
    """
    out: list = []
    i, n = 0, len(data)
    unpack = _SPT.unpacker.unpack
    size = _SPT.unpacker.size
    new = object.__new__
    bad_from = -1                           # where the current run of bad bytes began
    resyncs = 0
    while i < n:
        if decode and data[i] == _V2 and i + 10 <= n and data[i + 2] == 0 and (
                data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)) == _SPT_ID:
            end = i + 12 + data[i + 1]
            if end > n or _mcrf4xx(data[i + 1:end - 2] + _SPT_EXTRA, 0xFFFF) != _CRC.unpack_from(
                    data, end - 2)[0]:
                end = -1
            else:
                if bad_from >= 0:
                    out.append(M.MAVLink_bad_data(data[bad_from:i], "bad frame"))
                    bad_from = -1
                plen = data[i + 1]
                payload = data[i + 10:end - 2]
                if plen < size:             # MAVLink 2 truncates trailing zero bytes
                    payload += bytes(size - plen)
                elif plen > size:
                    payload = payload[:size]
                msg = new(SetpointMessage)
                for name, value in zip(_SPT_FIELDS, unpack(payload), strict=True):
                    setattr(msg, name, value)
                msg._src = (data[i + 5], data[i + 6])
                out.append(msg)
                i = end
                continue
        else:
            end = _frame_end(data, i, n)
        if end < 0:                         # resynchronise just after its start
            if bad_from < 0:
                bad_from = i
            resyncs += 1
            if resyncs > MAX_RESYNCS:       # the rest of a datagram of garbage: dropped
                i = n
                break
            i = _next_start(data, i + 1)
            continue
        if bad_from >= 0:
            out.append(M.MAVLink_bad_data(data[bad_from:i], "bad frame"))
            bad_from = -1
        out.append(data[i:end])
        i = end
    if bad_from >= 0:
        out.append(M.MAVLink_bad_data(data[bad_from:], "bad frame"))
    return out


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
