"""The hot-path MAVLink codecs against pymavlink: the stub's encoder must produce pymavlink's
bytes, and the companion's decoder must read what pymavlink reads (or hand it over)."""

import math
import os
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.adapters import link, wire  # noqa: E402
from sitl_stub.server import Stub  # noqa: E402
from sitl_stub.wire import FrameEncoder, split_setpoints  # noqa: E402
from tests.helpers import ByteSink  # noqa: E402

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
u8 = st.integers(0, 255)


def _pair(sysid=1, compid=1):
    """A pymavlink sender writing into a sink, and our encoder sharing its identity."""
    sink = ByteSink()
    mav = M.MAVLink(sink, sysid, compid)
    return mav, sink, FrameEncoder(mav)


def _pymavlink_decode(data: bytes):
    rx = M.MAVLink(None, 255, 0)
    return rx.parse_buffer(data) or []


# --- the stub's encoder --------------------------------------------------------------------
@given(u32, f32, f32, f32, f32, f32, f32, u8)
def test_attitude_frames_are_byte_identical_to_pymavlink(t, r, p, y, rr, pr, yr, seq):
    mav, sink, enc = _pair()
    mav.seq = seq
    mav.attitude_send(t, r, p, y, rr, pr, yr)
    mav.seq = seq
    assert enc.attitude(t, r, p, y, rr, pr, yr) == sink.data
    assert mav.seq == (seq + 1) % 256


@given(u32, f32, f32, f32, f32, f32, f32)
def test_local_position_frames_are_byte_identical_to_pymavlink(t, x, y, z, vx, vy, vz):
    mav, sink, enc = _pair(7, 9)
    mav.local_position_ned_send(t, x, y, z, vx, vy, vz)
    mav.seq = 0
    assert enc.local_position_ned(t, x, y, z, vx, vy, vz) == sink.data


@given(u64, u8, f32, f32)
def test_landing_target_frames_are_byte_identical_to_pymavlink(t, num, ax, ay):
    mav, sink, enc = _pair(1, M.MAV_COMP_ID_CAMERA)
    mav.landing_target_send(t, num, M.MAV_FRAME_BODY_FRD, ax, ay, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                            [1.0, 0.0, 0.0, 0.0], M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0)
    mav.seq = 0
    assert enc.landing_target_beacon(t, num, ax, ay) == sink.data


@given(st.lists(st.tuples(st.integers(-3, 300), st.floats(0.0, 1e6), f32, f32), max_size=8),
       u8, st.booleans())
def test_a_ticks_landing_targets_are_framed_as_pymavlink_frames_them_one_by_one(
        readings, seq, signed):
    """The stub frames a tick's camera readings in one loop: the bytes of pymavlink's
    frames one by one, ids outside LANDING_TARGET's byte left out, the sequence run on."""
    from sitl_stub.sensor import BeaconReading

    mav, sink, enc = _pair(1, M.MAV_COMP_ID_CAMERA)
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing = bytes(range(32)), True
        mav.signing.timestamp = 1
    mav.seq = seq
    rs = [BeaconReading(bid, ax, ay, t_s) for bid, t_s, ax, ay in readings]
    frames = enc.landing_target_beacons(rs)
    mav.seq, mav.signing.timestamp = seq, 1
    sent = []
    for bid, t_s, ax, ay in readings:
        if 0 <= bid <= 255:
            mav.landing_target_send(round(t_s * 1e6), bid, M.MAV_FRAME_BODY_FRD, ax, ay, 0.0,
                                    0.0, 0.0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                    M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0)
            sent.append(sink.data)
    assert frames == sent
    assert len(frames) == sum(0 <= bid <= 255 for bid, *_ in readings)
    assert mav.seq == (seq + len(frames)) % 256


def _slow_messages(t, x, v, q):
    from pymavlink.dialects.v20 import development as DEV
    return [M.MAVLink_sys_status_message(0, 0, 0, 100, 16000, -1, 100, 0, 0, 0, 0, 0, 0),
            M.MAVLink_global_position_int_message(t, 473977418, 85455938, 488000, 2000,
                                                  int(v * 100), -int(v * 50), 0, 35999),
            M.MAVLink_home_position_message(473977418, 85455938, 488000, x, v, 0.0,
                                            [q, 0.0, 0.0, 1.0], 0.0, 0.0, 0.0, t),
            M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR),
            M.MAVLink_position_target_local_ned_message(t, M.MAV_FRAME_LOCAL_NED, 0x0bc0, x, v,
                                                        -2.0, v, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                        math.nan, q),
            DEV.MAVLink_current_mode_message(0, 0x6040000, 0x6040000)]


@given(u32, f32, f32, f32, u8)
def test_any_streamed_message_is_framed_byte_identical_to_pymavlink(t, x, v, q, seq):
    """The slow streams (SYS_STATUS, GLOBAL_POSITION_INT, HOME_POSITION with its quaternion
    array, ..., CURRENT_MODE of the development dialect) framed by the encoder's generic
    path, as ``mav.send`` frames them."""
    mav, sink, enc = _pair()
    for msg in _slow_messages(t, x, max(-300.0, min(300.0, v)), q):
        mav.seq = seq
        mav.send(msg)
        mav.seq = seq
        assert enc.message(msg) == sink.data, msg.get_type()


@given(u32, f32, f32, f32, f32, st.integers(0, 65535), u8, u8, u8, u8, u8)
def test_setpoints_are_unpacked_like_pymavlink_and_the_rest_handed_over(t, z, vx, vy, r, mask,
                                                                       ts, tc, fr, sysid, cut):
    mav, sink, _ = _pair(sysid, 191)
    mav.set_position_target_local_ned_send(t, ts, tc, fr, mask, 0.0, 0.0, z, vx, vy, 0.0, 0.0,
                                           0.0, 0.0, 0.0, r)
    sp = sink.data
    mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb = sink.data
    want = _pymavlink_decode(sp)[0]
    parts = split_setpoints(hb + sp + hb)
    assert parts[0] == hb and parts[2] == hb and len(parts) == 3
    got = parts[1]
    assert got.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (got.get_srcSystem(), got.get_srcComponent()) == (sysid, 191)
    for name in want.fieldnames:
        a, b = getattr(got, name), getattr(want, name)
        assert a == b or (a != a and b != b), name
    bad = bytearray(sp)
    bad[10 + cut % (len(sp) - 12)] ^= 0x40                # a bit flipped in the payload
    parts = split_setpoints(bytes(bad) + hb)              # the bad part, then the good frame
    assert [_kind(p) for p in parts] == ["BAD_DATA", "bytes"] and parts[1] == hb
    assert [_kind(p) for p in split_setpoints(sp[:-1])] == ["BAD_DATA"]     # cut off


def _kind(part) -> str:
    """What the stub's splitter made of a part: bytes (a frame), or its message type."""
    return "bytes" if isinstance(part, bytes) else part.get_type()


def test_the_stub_reads_setpoints_the_same_fast_or_through_pymavlink():
    """What ``Stub.poll`` gets from a datagram of a setpoint, a command and a setpoint: the
    same messages in the same order on the fast path as from pymavlink alone (a signed link
    takes that path)."""
    mav, sink, _ = _pair(1, 191)
    data = b""
    for k in range(2):
        mav.set_position_target_local_ned_send(20 * k, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x05c7,
                                               0.0, 0.0, -2.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0,
                                               0.0, 0.1 * k)
        data += sink.data
        if not k:
            mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            data += sink.data
    fast = Stub._parse_datagram(M.MAVLink(None, 1, 1), data)
    slow = M.MAVLink(None, 1, 1).parse_buffer(data)
    assert [m.get_type() for m in fast] == [m.get_type() for m in slow] == [
        "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"]
    assert [m.yaw_rate for m in fast[::2]] == [m.yaw_rate for m in slow[::2]]
    assert fast[0].__class__ is not slow[0].__class__       # it did take the fast path


def test_an_all_zero_payload_keeps_one_byte():
    mav, sink, enc = _pair()
    mav.attitude_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    mav.seq = 0
    frame = enc.attitude(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert frame == sink.data and frame[1] == 1
    assert _pymavlink_decode(frame)[0].get_type() == "ATTITUDE"


# --- the companion's decoder ---------------------------------------------------------------
def _records_via_pymavlink(data: bytes) -> list:
    lk = link.MavLink.__new__(link.MavLink)      # only _decode, no socket
    lk.target_system = lk.target_component = 1
    lk.peer_ids, lk._want_ids, lk._datagrams, lk._rx_addr = None, (None, None), False, None
    lk.dropped = Counter()
    lk._clocks, lk.rx_age_ref_ns = {}, 0         # no time checks: one datagram, no history
    return [r for r in (lk._decode(m) for m in _pymavlink_decode(data)) if r is not None]


def _records_via_wire(data: bytes) -> tuple[list, list, int]:
    frames, rest, bad = wire.split(data, link._FAST)
    # None: a bad value, False: not understood; both dropped
    recs = [r for r in (link._FAST_DECODE[f.msg_id](f.values) for f in frames) if r]
    return recs, rest, bad


tick = st.tuples(u32, f32, f32, f32, f32, f32, f32,
                 st.lists(st.tuples(u64, u8, f32), max_size=6))


@given(tick)
def test_a_tick_datagram_decodes_like_pymavlink(t):
    ms, x, y, z, vx, yaw, rate, targets = t
    mav, sink, enc = _pair()
    data = b"".join([enc.landing_target_beacon(tu, n, ax, 0.1) for tu, n, ax in targets]
                    + [enc.local_position_ned(ms, x, y, z, vx, 0.0, 0.0),
                       enc.attitude(ms, 0.0, 0.0, yaw, 0.0, 0.0, rate)])
    recs, rest, bad = _records_via_wire(data)
    assert rest == [] and bad == 0
    assert recs == _records_via_pymavlink(data)
    # both paths drop the same unphysical values (companion.adapters.link: 40 pi rad/s, 1000 km, ...)
    physical = [abs(yaw) <= 2 * math.pi and abs(rate) <= link.MAX_YAW_RATE_RAD_S,
                max(abs(x), abs(y), abs(z)) <= link.MAX_POSITION_M
                and abs(vx) <= link.MAX_SPEED_M_S]
    assert len(recs) == sum(abs(ax) <= math.pi for _, _, ax in targets) + sum(physical)


def test_other_messages_are_handed_to_pymavlink_whole():
    mav, sink, enc = _pair()
    mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0)
    hb = sink.data
    mav.command_ack_send(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, 0, 0, 1, 191)
    ack = sink.data
    att = enc.attitude(1234, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
    recs, rest, bad = _records_via_wire(hb + att + ack)
    assert rest == [hb, ack]
    assert [type(r).__name__ for r in recs] == ["Attitude"]
    assert math.isclose(recs[0].yaw_rad, 0.5, rel_tol=1e-7)


def test_a_corrupt_frame_is_dropped_and_the_rest_still_decoded():
    mav, sink, enc = _pair()
    good = enc.attitude(20, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    bad = bytearray(enc.local_position_ned(20, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    bad[12] ^= 0x55
    recs, rest, nbad = _records_via_wire(bytes(bad) + good)
    assert nbad == 1 and rest == [] and [type(r).__name__ for r in recs] == ["Attitude"]


def test_signed_and_mavlink1_frames_go_to_pymavlink_whole_and_a_cut_off_one_nowhere():
    mav, sink, enc = _pair()
    att = enc.attitude(20, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    signer = M.MAVLink(None, 1, 1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    signed = bytes(M.MAVLink_attitude_message(20, 0, 0, 0.1, 0, 0, 0).pack(signer))
    v1 = M.MAVLink(None, 1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    old = bytes(M.MAVLink_attitude_message(20, 0, 0, 0.1, 0, 0, 0).pack(v1, force_mavlink1=True))
    assert old[0] == M.PROTOCOL_MARKER_V1
    for data in (signed, old):
        recs, rest, nbad = _records_via_wire(att + data + att)
        assert len(recs) == 2 and rest == [data] and nbad == 0
    recs, rest, nbad = _records_via_wire(att + att[:-1])     # nothing left to wait for
    assert len(recs) == 1 and rest == [] and nbad == 1


def test_non_beacon_landing_targets_are_ignored_like_pymavlink():
    """A radio beacon or another vision target is not a bearing to one of ours; a light
    beacon (the stub's) and a fiducial marker (beacon-camera's) are, by both decoders."""
    for kind, read in ((M.LANDING_TARGET_TYPE_RADIO_BEACON, False),
                       (M.LANDING_TARGET_TYPE_VISION_OTHER, False),
                       (M.LANDING_TARGET_TYPE_VISION_FIDUCIAL, True)):
        mav, sink, enc = _pair()
        mav.landing_target_send(5, 1, M.MAV_FRAME_BODY_FRD, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                0.0, [1.0, 0.0, 0.0, 0.0], kind, 0)
        recs, rest, nbad = _records_via_wire(sink.data)
        assert recs == _records_via_pymavlink(sink.data)
        assert len(recs) == (1 if read else 0), kind


@given(u32, f32, f32, f32, f32, st.integers(0, 65535), u8, u8, u8, u8)
def test_setpoint_frames_are_byte_identical_to_pymavlink(t, z, vx, vy, r, mask, ts, tc, fr, seq):
    mav, sink, _ = _pair(1, 191)
    mav.seq = seq
    mav.set_position_target_local_ned_send(t, ts, tc, fr, mask, 0.0, 0.0, z, vx, vy, 0.0, 0.0,
                                           0.0, 0.0, 0.0, r)
    spec = link._SP
    payload = spec.unpacker.pack(t, 0.0, 0.0, z, vx, vy, 0.0, 0.0, 0.0, 0.0, 0.0, r, mask, ts,
                                 tc, fr)
    assert wire.frame(spec, payload, seq, 1, 191) == sink.data


@given(st.lists(st.tuples(st.integers(0, 3), st.binary(max_size=40)), min_size=1, max_size=12),
       st.lists(st.integers(1, 120), min_size=1, max_size=30))
def test_the_stream_framer_loses_only_bad_frames_whatever_the_chunks(items, cuts):
    """Good frames (MAVLink 2, MAVLink 1, signed) between bad ones (a bit flipped anywhere,
    the length byte too) and garbage, cut into chunks anywhere: every good frame comes out,
    whole, in order, and nothing else."""
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    signer = M.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    stream, good = b"", []
    for k, (kind, junk) in enumerate(items):
        msg = M.MAVLink_attitude_message(k, 0.0, 0.0, 0.1 * k, 0.0, 0.0, 0.0)
        frame = bytes(msg.pack(signer if kind == 2 else mav, force_mavlink1=kind == 1))
        if kind == 3:                                   # a bad one: one bit flipped
            bad = bytearray(frame)
            bit = (7 * k + len(junk)) % (8 * (len(bad) - 1)) + 8
            bad[bit // 8] ^= 1 << (bit % 8)
            frame = bytes(bad)
        else:
            good.append(frame)
        stream += frame + junk.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
    stream += bytes(wire.MAX_FRAME_LEN)       # what a live link sends next pushes it through
    framer, out, i = wire.StreamFramer(), b"", 0
    for n in cuts * (len(stream) // max(1, sum(cuts)) + 1):
        out += framer.feed(stream[i:i + n])
        i += n
        if i >= len(stream):
            break
    out += framer.feed(stream[i:])
    assert out == b"".join(good)


# --- a datagram is a unit: a bad part loses itself only -------------------------------------
def _good_frames():
    """A position, an attitude and a HEARTBEAT (hot, hot, for pymavlink), as the stub
    sends them."""
    mav, sink, enc = _pair()
    mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4)
    return [enc.local_position_ned(100, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
            enc.attitude(110, 0.0, 0.0, 0.6, 0.0, 0.0, 0.01), sink.data]


def _flipped_length(frame: bytes, bit: int) -> bytes:
    bad = bytearray(frame)
    bad[1] ^= bit
    return bytes(bad)


def _bad_parts():
    """What the audit sent in front of good frames, in the same datagram: a stray start
    byte, frames with a flipped length byte (longer: it claims the good frames after it;
    shorter), a frame cut off, garbage."""
    mav, sink, enc = _pair()
    att = enc.attitude(90, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0)
    mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4)
    hb = sink.data
    return {"stray 0xFD": b"\xfd", "stray 0xFE": b"\xfe",
            "length +16": _flipped_length(att, 0x10), "length -1": _flipped_length(att, 0x01),
            "heartbeat length +32": _flipped_length(hb, 0x20), "cut off": att[:20],
            "garbage": b"\x01\x02garbage"}


def test_a_bad_part_in_front_of_good_frames_loses_itself_only():
    good = _good_frames()
    for name, bad in _bad_parts().items():
        recs, rest, nbad = _records_via_wire(bad + b"".join(good))
        assert [type(r).__name__ for r in recs] == ["Position", "Attitude"], name
        assert recs[1].t_s == 0.11 and rest == [good[2]], name
        assert nbad == 1, name                        # the bad part, counted once


def test_the_stubs_splitter_resynchronises_after_a_bad_part_too():
    mav, sink, _ = _pair(1, 191)
    mav.set_position_target_local_ned_send(40, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x05c7, 0.0, 0.0,
                                           -2.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1)
    sp = sink.data
    mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    cmd = sink.data
    bads = dict(_bad_parts(), **{"setpoint length +16": _flipped_length(sp, 0x10),
                                 "setpoint cut off": sp[:30]})
    for name, bad in bads.items():
        parts = split_setpoints(bad + sp + cmd)
        assert [_kind(p) for p in parts] == ["BAD_DATA", "SET_POSITION_TARGET_LOCAL_NED",
                                             "bytes"], name
        assert parts[0].data == bad and parts[2] == cmd, name
        msgs = Stub._parse_datagram(M.MAVLink(None, 1, 1), bad + sp + cmd)
        assert [m.get_type() for m in msgs] == ["BAD_DATA", "SET_POSITION_TARGET_LOCAL_NED",
                                                "COMMAND_LONG"], name
        assert msgs[1].yaw_rate == pytest.approx(0.1), name


@given(st.lists(st.tuples(st.integers(0, 2), st.binary(max_size=40)), min_size=1, max_size=8),
       st.binary(max_size=40))
def test_garbage_between_good_frames_never_costs_a_good_frame(pieces, tail):
    """Any bytes between valid frames (start bytes, headers, cut-off frames among them):
    every valid frame is still decoded, hot or handed over whole, in order."""
    good = _good_frames()
    alone = [wire.split(g, link._FAST) for g in good]
    hot = {k: (f[0].msg_id, f[0].values) for k, (f, _, _) in enumerate(alone) if f}
    data, want_hot, want_rest = b"", [], []
    for k, garbage in pieces:
        data += garbage + good[k]
        if k in hot:
            want_hot.append(hot[k])
        else:
            want_rest.append(good[k])
    frames, rest, _ = wire.split(data + tail, link._FAST)
    assert [(f.msg_id, f.values) for f in frames if (f.msg_id, f.values) in hot.values()
            ] == want_hot
    assert [r for r in rest if r in good] == want_rest


# --- what a stranger's datagram may cost, and a frame hidden in an unknown one -------------
def _v2(cls, payload: bytes) -> bytes:
    """An unsigned MAVLink 2 frame of ``cls`` (pymavlink's class) around ``payload``."""
    import struct
    body = payload.rstrip(b"\0") or payload[:1]
    head = struct.pack("<BBBBBBBHB", 0xFD, len(body), 0, 0, 0, 1, 1, cls.id & 0xFFFF,
                       cls.id >> 16)
    return head + body + struct.pack("<H", M.mcrf4xx(head[1:] + body + bytes((cls.crc_extra,)),
                                                     0xFFFF))


def _hidden_phantom(cls, payload: bytes) -> bytes:
    """ArduPilot's AHRS (a message the development dialect lacks) whose payload holds the
    start of a MAVLink 1 DEBUG frame that checks and ends 12 bytes into the next frame, a
    valid ``cls`` (its first two payload bytes chosen for that: any value is valid there).
    All of it is valid MAVLink; pymavlink reads AHRS, then ``cls``."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as A
    ahrs, at = A.MAVLink_ahrs_message, 4
    span_end = 10 + ahrs.unpacker.size + 2 + 12
    pay = bytearray(b"\x11" * ahrs.unpacker.size)
    pay[at:at + 6] = bytes((0xFE, span_end - (10 + at) - 8, 7, 7, 7, 254))
    outer = _v2(ahrs, bytes(pay))
    phantom = (outer + _v2(cls, payload))[10 + at:span_end]
    crc = M.mcrf4xx(phantom[1:-2] + bytes((M.mavlink_map[254].crc_extra,)), 0xFFFF)
    return outer + _v2(cls, struct.pack("<H", crc) + payload[2:])


def test_a_frame_that_checks_inside_an_unknown_one_does_not_swallow_the_next():
    """A chance MAVLink 1 frame that checks inside an unknown message's payload, running past
    its end, once vetoed the unknown frame and swallowed the hot frame after it (about 1
    in 65,536 per start byte in such a payload: a real ArduPilot stream has many). It vetoes
    only when it also ends where a frame starts or the datagram ends."""
    lt = M.MAVLink_landing_target_message(
        123456, 0, M.MAV_FRAME_BODY_FRD, 0.1, 0.0, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0],
        M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0)
    data = _hidden_phantom(M.MAVLink_landing_target_message, lt.unpacker.pack(
        lt.time_usec, lt.angle_x, lt.angle_y, lt.distance, lt.size_x, lt.size_y, lt.target_num,
        lt.frame, lt.x, lt.y, lt.z, *lt.q, lt.type, lt.position_valid))
    frames, rest, bad = wire.split(data, link._FAST, unused=link._UNUSED)
    assert [f.msg_id for f in frames] == [M.MAVLINK_MSG_ID_LANDING_TARGET] and bad == 0
    assert len(rest) == 1 and rest[0][7] == 163                      # AHRS, whole
    spc = M.MAVLink_set_position_target_local_ned_message
    data = _hidden_phantom(spc, spc.unpacker.pack(1000, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0,
                                                  0b110111111000, 1, 1, 1))
    out = split_setpoints(data)
    assert [type(p).__name__ for p in out] == ["bytes", "SetpointMessage"], out


@pytest.mark.parametrize("garbage", [b"\xfe" * 65507, b"\xfd" * 65507,
                                     (b"\xfd\xff\x00" + bytes(7)) * 6550])
def test_a_datagram_of_start_bytes_costs_a_bounded_search(monkeypatch, garbage):
    """64 KB of start bytes (or of headers claiming 255 bytes) from anyone: at most
    MAX_RESYNCS candidate starts are tried, and MAVLink 1 frames longer than their message
    (0xFE ... reads as a 254-byte DEBUG) cost no CRC; the datagram is one bad run. (It cost
    75-215 ms before: several ticks of a 50 Hz loop.)"""
    from sitl_stub import wire as swire
    calls = Counter()
    for mod, name in ((wire, "_mcrf4xx"), (swire, "_mcrf4xx"), (wire, "next_start"),
                      (swire, "_next_start")):
        real = getattr(mod, name)

        def counted(*a, _real=real, _key=(mod.__name__, name)):
            calls[_key] += 1
            return _real(*a)
        monkeypatch.setattr(mod, name, counted)
    good = _v2(M.MAVLink_attitude_message, M.MAVLink_attitude_message(
        1, 0, 0, 0.3, 0, 0, 0).pack(M.MAVLink(None))[10:-2])
    frames, _rest, bad = wire.split(garbage + good, link._FAST)
    assert bad == 1 and frames == []                   # the rest of it went with the garbage
    out = split_setpoints(garbage)
    assert len(out) == 1 and type(out[0]).__name__ == "MAVLink_bad_data"
    for mod in ("companion.adapters.wire", "sitl_stub.wire"):
        starts = calls[(mod, "next_start" if mod.startswith("companion") else "_next_start")]
        assert starts <= wire.MAX_RESYNCS + 1, (mod, starts)
        assert calls[(mod, "_mcrf4xx")] <= 2 * (wire.MAX_RESYNCS + 1), calls


def _phantom_at_a_start_byte() -> bytes:
    """ArduPilot's AHRS whose payload holds a MAVLink 1 DEBUG frame that checks and ends on
    a 0xFE inside the same payload (a start byte that begins no frame), then a
    LANDING_TARGET. All of it is valid MAVLink: pymavlink reads AHRS, then the target."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as A
    ahrs = A.MAVLink_ahrs_message
    debug = M.MAVLink_debug_message
    body = struct.pack("<IfB", 1234, 5.0, 1)
    head = bytes((0xFE, len(body), 7, 7, 7, debug.id))
    inner = head + body + struct.pack(
        "<H", M.mcrf4xx(head[1:] + body + bytes((debug.crc_extra,)), 0xFFFF))
    pay = bytearray(b"\x11" * ahrs.unpacker.size)
    pay[4:4 + len(inner)] = inner
    pay[4 + len(inner)] = 0xFE                  # where the phantom ends: a start byte
    lt = M.MAVLink_landing_target_message(
        123456, 0, M.MAV_FRAME_BODY_FRD, 0.1, 0.0, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0],
        M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0)
    return _v2(ahrs, bytes(pay)) + _v2(M.MAVLink_landing_target_message, lt.unpacker.pack(
        lt.time_usec, lt.angle_x, lt.angle_y, lt.distance, lt.size_x, lt.size_y, lt.target_num,
        lt.frame, lt.x, lt.y, lt.z, *lt.q, lt.type, lt.position_valid))


def test_a_frame_that_checks_inside_an_unknown_one_and_ends_at_a_stray_start_byte():
    """A chance frame that checks inside an unknown message and ends on a start byte that
    begins no frame that checks vetoes nothing (it once did: the unknown message was lost
    and the phantom DEBUG passed on to pymavlink); both ends agree."""
    data = _phantom_at_a_start_byte()
    frames, rest, bad = wire.split(data, link._FAST, unused=link._UNUSED)
    assert [f.msg_id for f in frames] == [M.MAVLINK_MSG_ID_LANDING_TARGET] and bad == 0
    assert len(rest) == 1 and rest[0][7] == 163                      # AHRS, whole
    out = split_setpoints(data)        # the stub passes what is not a setpoint on whole
    assert [(type(p).__name__, p[7]) for p in out] == [("bytes", 163), ("bytes", 149)], out
