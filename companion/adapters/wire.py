# Charter: hot-path MAVLink 2 framing. The few telemetry messages that drive every guidance
# tick are unpacked straight from complete UDP frames, and the setpoint is packed straight
# into one, with pymavlink's own wire formats and CRC extras; every other frame, and anything
# unusual (MAVLink 1, signed frames, a frame cut off by the datagram's end), is handed to
# pymavlink unchanged. Pure functions on bytes.
"""Fast MAVLink 2 framing for selected messages.

pymavlink decodes a message in about 8-14 us (it builds a message object and walks a
byte-wise parser); ``simulate`` in lockstep decodes five or six messages per tick, which
alone was a quarter of the tick budget. Here a datagram is split into frames with two
slices and a struct unpack per frame, and a setpoint is one struct pack and one CRC. Both
are checked against pymavlink in ``tests/test_wire.py``. (The stub has its own encoder:
it imports nothing from the companion, and two independent codecs checked against
pymavlink keep it a fair oracle.)
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import NamedTuple

from pymavlink.dialects.v20 import common as M
from pymavlink.dialects.v20 import development as DEV  # CURRENT_MODE and the like

MAGIC_V2 = M.PROTOCOL_MARKER_V2
HEADER_LEN = 10                 # magic .. msgid (3 bytes)
CRC_LEN = 2
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
#: MAVLink's CRC-16/MCRF4XX (fastcrc's, a pymavlink dependency, else pymavlink's own)
_mcrf4xx = M.mcrf4xx or (lambda buf, _seed: M.x25crc(buf).crc)


@dataclass(frozen=True, slots=True)
class MessageSpec:
    """How to unpack one message type (taken from pymavlink's generated class)."""

    msg_id: int
    crc_extra_byte: bytes
    unpacker: struct.Struct
    index: dict[str, int]       # field name -> position in the unpacked tuple (arrays: first)

    @classmethod
    def of(cls, mavlink_class) -> MessageSpec:
        alen = dict(zip(mavlink_class.fieldnames, mavlink_class.array_lengths, strict=True))
        index, pos = {}, 0
        for name in mavlink_class.ordered_fieldnames:
            index[name] = pos
            pos += max(1, alen[name])
        return cls(mavlink_class.id, bytes((mavlink_class.crc_extra,)), mavlink_class.unpacker,
                   index)

    def values_of(self, msg) -> tuple:
        """A pymavlink message's fields as :meth:`unpacker` gives them (wire order, arrays
        flattened): what a frame decoded here carries as ``values``."""
        out: list = []
        for name in msg.ordered_fieldnames:
            v = getattr(msg, name)
            if isinstance(v, (list, tuple)):
                out.extend(v)
            else:
                out.append(v)
        return tuple(out)


class Frame(NamedTuple):
    """One decoded hot message: the unpacked payload and who sent it (a tuple, made with
    ``tuple.__new__``: a tick's frames cost a tenth of a dataclass's construction)."""

    msg_id: int
    src_system: int
    src_component: int
    values: tuple


SIGNATURE_LEN = M.MAVLINK_SIGNATURE_BLOCK_LEN     # 13: link id, timestamp, signature
_SIGNED = M.MAVLINK_IFLAG_SIGNED
#: MAVLink 1's start byte and header length (magic .. msgid)
MAGIC_V1 = M.PROTOCOL_MARKER_V1
HEADER_LEN_V1 = 6
#: message id -> CRC extra of every message of MAVLink's development dialect (common and more)
_CRC_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in DEV.mavlink_map.items()}
#: the CRC's last step (the CRC extra byte, any of 256) XORs one of these into the state
#: shifted right by 8: a frame of an unknown message fits some extra iff its CRC, so XORed,
#: is in this set
_LAST_STEP = frozenset(((t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF for t in range(256))


#: message id -> the longest payload a MAVLink 1 frame of it may have (MAVLink 1 has no
#: extensions a newer sender could add): a longer one is not that message, and costs no CRC
_V1_MAX_LEN = {mid: cls.unpacker.size for mid, cls in DEV.mavlink_map.items()}
#: bad starts one datagram may cost before the rest of it is dropped as one bad run: a
#: datagram of 64 KB of start bytes must not cost a 50 Hz loop several ticks
MAX_RESYNCS = 512
_START = re.compile(b"[\xfd\xfe]")


def next_start(data: bytes, i: int) -> int:
    """Where the next frame may begin: the first start byte (MAVLink 2's or 1's) at or
    after ``i``, else ``len(data)`` (one search that stops at the first: a datagram with
    only one kind of start byte costs no scan to its end at every step)."""
    m = _START.search(data, i)
    return len(data) if m is None else m.start()


def _other_frame(data: bytes, i: int, n: int, known_only: bool = False,
                 look_inside: bool = True) -> int:
    """The end of the whole, CRC-checked frame (MAVLink 2, signed or not, or MAVLink 1) at
    ``i``, for pymavlink; -1 when there is none: garbage, unknown incompat flags, a frame cut
    off by the datagram's end or with a bad CRC. A message this dialect does not know (its
    CRC extra unknown) is taken when its CRC fits one of the 256 extras, it ends where the
    datagram ends or another frame starts, and no frame of a known message whose CRC checks
    starts inside it and ends where the datagram ends or another whole frame that checks
    starts (pymavlink reads it as MAVLink_unknown); ``known_only``: it is not;
    ``look_inside`` False: the frames inside it are not searched (the frame after such a
    known one, checked: one level deep, whatever a stranger nests)."""
    c = data[i]
    if c == MAGIC_V2:
        if i + HEADER_LEN > n:
            return -1
        incompat = data[i + 2]
        if incompat & ~_SIGNED:
            return -1
        crc_end = i + HEADER_LEN + data[i + 1] + CRC_LEN
        end = crc_end + SIGNATURE_LEN if incompat else crc_end
        msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
    elif c == MAGIC_V1:
        if i + HEADER_LEN_V1 > n:
            return -1
        end = crc_end = i + HEADER_LEN_V1 + data[i + 1] + CRC_LEN
        msg_id = data[i + 5]
        if data[i + 1] > _V1_MAX_LEN.get(msg_id, 255):
            return -1
    else:
        return -1
    if end > n:
        return -1
    extra = _CRC_EXTRA.get(msg_id)
    if extra is None:               # is there a CRC extra its CRC fits (1 in 256 by chance)?
        if known_only or (end != n and data[end] != MAGIC_V2 and data[end] != MAGIC_V1) or (
                _CRC.unpack_from(data, crc_end - CRC_LEN)[0]
                ^ (_mcrf4xx(data[i + 1:crc_end - CRC_LEN], 0xFFFF) >> 8)) not in _LAST_STEP:
            return -1
        j = next_start(data, i + 1) if look_inside else end
        while j < end:      # and it does not swallow a frame that checks and is followed by
            inner = _other_frame(data, j, n, True)      # one that checks (or the end)
            if inner >= 0 and (inner == n or _other_frame(data, inner, n, False, False) >= 0):
                return -1
            j = next_start(data, j + 1)
        return end
    if _mcrf4xx(data[i + 1:crc_end - CRC_LEN] + extra, 0xFFFF) != _CRC.unpack_from(
            data, crc_end - CRC_LEN)[0]:
        return -1
    return end


def split(data: bytes, specs: dict[int, MessageSpec], check_signature=None,
          dropped=None, on_other=None, unused=None) -> tuple[list[Frame], list[bytes], int]:
    """Split one datagram into hot frames and whole frames for pymavlink.

    A datagram is a unit: what cannot be a good frame (garbage, a stray start byte, a frame
    whose CRC fails, one cut off by the datagram's end, unknown incompat flags) is skipped
    up to the next start byte after its first byte, never by the length it claims, so the
    good frames after it are still decoded; each run of such bytes between good frames
    counts once in ``bad_crc``. Nothing is left for pymavlink to wait on.

    Without ``check_signature`` a signed frame goes to pymavlink. With it (the link signs),
    a hot frame must be signed and ``check_signature(frame, src_system, src_component)``
    true, else it is dropped and counted in ``dropped["bad_signature"]``; other frames,
    signed or not, go to pymavlink whole (which checks them with the same signing state).
    ``on_other(bytes)``, if given, receives what would go to ``rest`` at once, in wire
    order: signing's replay check needs the frames of a stream in the order they were
    signed.

    Parameters
    ----------
    data : bytes
        One UDP datagram (any number of MAVLink packets).
    specs : dict
        Message id -> :class:`MessageSpec` for the messages to decode here.
    unused : dict, optional
        Message id -> CRC extra byte of messages nobody reads (PX4 streams GLOBAL_POSITION_INT
        at 50 Hz, SYS_STATUS, ...): their CRC is checked (a bad one counts) and they go
        nowhere, instead of through pymavlink's parser.

    Returns
    -------
    frames : list of Frame
        The hot messages, in arrival order, CRC checked.
    rest : list of bytes
        Every other frame, whole and CRC checked (MAVLink 1, signed, HEARTBEAT, ...), for
        pymavlink's ``parse_buffer``.
    bad_crc : int
        Runs of bytes dropped between good frames: a bad CRC, garbage, a cut-off frame.
    """
    frames: list[Frame] = []
    rest: list[bytes] = []
    other = rest.append if on_other is None else on_other
    checking = check_signature is not None
    new, crc, crc_at = tuple.__new__, _mcrf4xx, _CRC.unpack_from
    bad = resyncs = 0
    in_bad = False                          # inside a run of bad bytes (counted once)
    i, n = 0, len(data)
    while i < n:
        if data[i] != MAGIC_V2 or i + HEADER_LEN > n:
            end = _other_frame(data, i, n)
        else:
            plen, incompat = data[i + 1], data[i + 2]
            end = i + HEADER_LEN + plen + CRC_LEN
            signed = incompat == _SIGNED and checking
            if signed:
                end += SIGNATURE_LEN
            if (incompat and not signed) or end > n:    # signed (unchecked here), or not
                end = _other_frame(data, i, n)          # a frame
            else:
                msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                spec = specs.get(msg_id)
                if spec is None:
                    extra = unused.get(msg_id) if unused is not None and not signed else None
                    if extra is None:
                        end = _other_frame(data, i, n)
                    elif crc(data[i + 1:end - CRC_LEN] + extra,
                             0xFFFF) != crc_at(data, end - CRC_LEN)[0]:
                        end = -1
                    else:
                        i, in_bad = end, False
                        continue
                else:
                    crc_end = end - SIGNATURE_LEN if signed else end
                    if crc(data[i + 1:crc_end - CRC_LEN] + spec.crc_extra_byte,
                           0xFFFF) != crc_at(data, crc_end - CRC_LEN)[0]:
                        end = -1
                    elif checking and not (signed and check_signature(
                            data[i:end], data[i + 5], data[i + 6])):
                        dropped["bad_signature"] += 1   # unsigned, another key's, or replayed
                        if end == n or data[end] == MAGIC_V2 or data[end] == MAGIC_V1:
                            i, in_bad = end, False      # a whole frame
                        else:                           # its signature cut short: what
                            i = next_start(data, i + 1)     # follows is the next frame's
                        continue
                    else:
                        unpacker = spec.unpacker
                        if plen == unpacker.size:
                            values = unpacker.unpack_from(data, i + HEADER_LEN)
                        elif plen < unpacker.size:   # MAVLink 2 truncates trailing zeros
                            values = unpacker.unpack(data[i + HEADER_LEN:crc_end - CRC_LEN]
                                                     + bytes(unpacker.size - plen))
                        else:                        # a newer version with extensions
                            values = unpacker.unpack_from(data, i + HEADER_LEN)
                        frames.append(new(Frame, (msg_id, data[i + 5], data[i + 6], values)))
                        i, in_bad = end, False
                        continue
        if end < 0:                         # not a frame: resynchronise after its start
            if not in_bad:
                bad += 1
                in_bad = True
            resyncs += 1
            if resyncs > MAX_RESYNCS:       # the rest of a datagram of garbage: dropped
                break
            i = next_start(data, i + 1)
            continue
        other(data[i:end])
        i, in_bad = end, False
    return frames, rest, bad


def frame(spec: MessageSpec, payload: bytes, seq: int, src_system: int,
          src_component: int, signed: bool = False) -> bytes:
    """One MAVLink 2 frame for ``payload`` (packed in wire order with ``spec.unpacker``),
    trailing zero bytes truncated as MAVLink 2 requires. ``signed``: the signed flag is
    set; the caller appends the signature block (:func:`companion.adapters.signing.sign`)."""
    body = payload.rstrip(b"\0") or payload[:1]
    header = _HEADER.pack(MAGIC_V2, len(body), _SIGNED if signed else 0, 0, seq, src_system,
                          src_component, spec.msg_id & 0xFFFF, spec.msg_id >> 16)
    return header + body + _CRC.pack(_mcrf4xx(header[1:] + body + spec.crc_extra_byte, 0xFFFF))


#: a frame claimed longer than this is not waited for (the longest MAVLink 2 frame)
MAX_FRAME_LEN = HEADER_LEN + 255 + CRC_LEN + SIGNATURE_LEN


class StreamFramer:
    """Whole, CRC-checked MAVLink frames from a byte stream (TCP, serial).

    pymavlink's robust parser, after a bad CRC, skips the length the bad frame claimed: a
    bit flipped in a length byte, or a stray start byte in garbage, swallows the good frames
    after it. Here a frame that fails its CRC (or names a message this dialect does not
    know, so no CRC can be checked) costs one byte: the search for the next start byte
    resumes just after the bad frame's start, so only the bad frame is lost.
    """

    __slots__ = ("_buf", "bad")

    def __init__(self):
        self._buf = bytearray()
        #: frames dropped for a bad CRC, and bytes of garbage skipped (each run counted once)
        self.bad = 0

    def feed(self, data: bytes) -> bytes:
        """Append ``data``; return every complete good frame now available, concatenated
        (a unit, like a datagram: no partial frame in it)."""
        buf = self._buf
        buf += data
        out = bytearray()
        i, n = 0, len(buf)
        mavlink_map = M.mavlink_map
        while i < n:
            c = buf[i]
            if c != MAGIC_V2 and c != MAGIC_V1:
                j = i + 1                       # garbage: to the next start byte
                while j < n and buf[j] != MAGIC_V2 and buf[j] != MAGIC_V1:
                    j += 1
                self.bad += 1
                i = j
                continue
            v2 = c == MAGIC_V2
            head = HEADER_LEN if v2 else HEADER_LEN_V1
            if i + 3 > n:
                break                            # wait for the header
            end = i + head + buf[i + 1] + CRC_LEN
            if v2 and buf[i + 2] & _SIGNED:
                end += SIGNATURE_LEN
            if v2 and buf[i + 2] & ~_SIGNED:
                self.bad += 1                    # unknown incompat flags: not a frame
                i += 1
                continue
            if end > n:
                break                            # wait for the rest of it
            msg_id = (buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16) if v2 else buf[i + 5]
            cls = mavlink_map.get(msg_id)
            crc_end = end - (SIGNATURE_LEN if v2 and buf[i + 2] & _SIGNED else 0)
            if cls is None or _mcrf4xx(bytes(buf[i + 1:crc_end - CRC_LEN]) + bytes(
                    (cls.crc_extra,)), 0xFFFF) != _CRC.unpack_from(buf, crc_end - CRC_LEN)[0]:
                self.bad += 1
                i += 1                           # resynchronise just after its start
                continue
            out += buf[i:end]
            i = end
        if len(buf) - i > MAX_FRAME_LEN:         # cannot be one frame still to come
            i = len(buf) - MAX_FRAME_LEN
        del buf[:i]
        return bytes(out)
