# Charter: hot-path MAVLink 2 encoding for the stub's per-tick telemetry (ATTITUDE,
# LOCAL_POSITION_NED, LANDING_TARGET): pymavlink's wire formats and CRC extras, packed with
# one struct call and one CRC call per frame. Shares the sequence counter with pymavlink so
# the link's packet-loss accounting stays right. Everything else is sent with pymavlink.
"""Fast MAVLink 2 framing for the messages the stub sends every tick."""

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
