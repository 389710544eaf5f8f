# Charter: a MAVLink datagram mutator for the fuzz tests. From each real datagram that
# crosses the relay it makes broken or hostile variants: a field set to NaN, inf or huge, a
# time stamp from the past or the future, a frame cut off, bits flipped, MAVLink 1, signed
# with a key nobody has, duplicates, random bytes. Seeded: a failure replays.
"""Datagram mutations for fuzzing a MAVLink port."""

from __future__ import annotations

import math
import random
from collections import Counter

from pymavlink.dialects.v20 import common as M

from tests.relay import frames

#: the float fields a mutation may poison, per message (time fields handled apart)
_POISON = {
    M.MAVLINK_MSG_ID_ATTITUDE: ("yaw", "yawspeed", "roll", "pitch"),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("x", "y", "z", "vx", "vy", "vz"),
    M.MAVLINK_MSG_ID_LANDING_TARGET: ("angle_x", "angle_y", "distance"),
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: ("vx", "vy", "vz", "x", "y", "z",
                                                     "yaw_rate"),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (),
}
#: values a poisoned field gets: not finite, or far beyond any bound (the companion's checks
#: drop them; an autopilot ignores a non-finite setpoint field)
_POISONS = (math.nan, math.inf, -math.inf, 1e30, -1e30)
#: into a setpoint only what PX4 ignores (a huge finite velocity, PX4 would fly at its limit)
_SETPOINT_POISONS = (math.nan, math.inf, -math.inf)
_TIME = {M.MAVLINK_MSG_ID_ATTITUDE: ("time_boot_ms", 1e-3),
         M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("time_boot_ms", 1e-3),
         M.MAVLINK_MSG_ID_LANDING_TARGET: ("time_usec", 1e-6)}
NOBODYS_KEY = bytes(range(100, 132))


def _decode(packet: bytes):
    """The pymavlink message of one unsigned or signed MAVLink 2 packet, or None."""
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    try:
        msg = mav.parse_char(bytearray(packet))
    except Exception:       # noqa: BLE001 - a mutation source, anything odd is skipped
        return None
    return None if msg is None or msg.get_type() == "BAD_DATA" else msg


class Mutator:
    """Make ``n`` hostile variants of each datagram.

    Parameters
    ----------
    seed : int
    setpoints : bool
        The datagrams are the companion's (setpoints to an autopilot): poison only with what
        an autopilot ignores.
    """

    def __init__(self, seed: int, setpoints: bool = False):
        self.rng = random.Random(seed)
        self.setpoints = setpoints
        self.made: Counter = Counter()
        self._src = {}

    def _encoder(self, sys_id: int, comp_id: int, signed: bool = False):
        key = (sys_id, comp_id, signed)
        mav = self._src.get(key)
        if mav is None:
            mav = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
            if signed:
                mav.signing.secret_key = NOBODYS_KEY
                mav.signing.sign_outgoing = True
                mav.signing.timestamp = 1
            self._src[key] = mav
        return mav

    def variants(self, datagram: bytes, n: int) -> list[bytes]:
        """``n`` mutated datagrams made from ``datagram``'s frames."""
        packets = [p for _i, p in frames(datagram)] or [datagram]
        return [self._one(packets) for _ in range(n)]

    def _one(self, packets: list[bytes]) -> bytes:
        rng = self.rng
        packet = rng.choice(packets)
        kind = rng.choice(("poison", "poison", "time", "cut", "flip", "v1", "foreign_key",
                           "duplicate", "random"))
        if kind in ("poison", "time", "v1", "foreign_key"):
            msg = _decode(packet)
            if msg is None:
                kind = "flip"
            else:
                out = self._rewrite(msg, kind)
                if out is not None:
                    self.made[kind] += 1
                    return out
                kind = "flip"
        self.made[kind] += 1
        if kind == "cut":
            return packet[:rng.randrange(1, len(packet))]
        if kind == "flip":          # a burst of at most 16 bits: CRC-16 catches every one
            data = bytearray(packet)
            start = rng.randrange(1, len(data) * 8 - 16)
            for b in range(start, start + rng.randrange(1, 17)):
                if rng.random() < 0.5 or b == start:
                    data[b // 8] ^= 1 << (b % 8)
            return bytes(data)
        if kind == "duplicate":
            return b"".join(packets)
        return bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300)))

    def _rewrite(self, msg, kind: str) -> bytes | None:
        rng = self.rng
        msg_id = msg.get_msgId()
        if kind == "poison":
            fields = _POISON.get(msg_id)
            if not fields:
                return None
            name = rng.choice(fields)
            values = _SETPOINT_POISONS if self.setpoints else _POISONS
            setattr(msg, name, rng.choice(values))
        elif kind == "time":
            if msg_id not in _TIME:
                return None
            name, unit = _TIME[msg_id]
            now = getattr(msg, name)
            if rng.random() < 0.5 and now > 0:
                setattr(msg, name, rng.randrange(0, now))            # the past
            else:                                                   # the future
                setattr(msg, name, now + int(rng.uniform(2.0, 1e5) / unit))
        elif msg_id in _POISON and _POISON[msg_id]:                 # v1 / foreign key:
            setattr(msg, rng.choice(_POISON[msg_id]), math.nan)     # poisoned too
        else:
            return None    # a valid copy in another framing would be the autopilot's word
        mav = self._encoder(msg.get_srcSystem(), msg.get_srcComponent(), kind == "foreign_key")
        try:
            return bytes(msg.pack(mav, force_mavlink1=kind == "v1"))
        except Exception:   # noqa: BLE001 - a value the packer cannot take: no variant
            return None
