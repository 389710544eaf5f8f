"""The companion's MAVLink adapter over a real loopback socket."""

import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.adapters.link import Ack, MavLink  # noqa: E402


def test_acks_addressed_to_someone_else_are_not_ours():
    """With a GCS on the same autopilot, its COMMAND_ACKs may reach us: only those for our
    system/component (or unaddressed ones) count."""
    link = MavLink("udpin:127.0.0.1:0", 1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_port}", source_system=1,
                                    source_component=1, dialect="common")
    try:
        for target in ((255, 190), (1, 191), (0, 0), (1, 0), (2, 191)):
            ap.mav.command_ack_send(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED, 0, 0, *target)
        acks = []
        end = time.monotonic() + 2.0
        while len(acks) < 3 and time.monotonic() < end:
            acks += [r for r in link.read(0.1) if isinstance(r, Ack)]
        time.sleep(0.05)
        acks += [r for r in link.read(0.0) if isinstance(r, Ack)]
        assert len(acks) == 3         # (1, 191), (0, 0), (1, 0)
    finally:
        ap.close()
        link.close()


def _attitude_after(ap, delay_s: float):
    import threading

    def send():
        time.sleep(delay_s)
        ap.mav.attitude_send(1000, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0)

    t = threading.Thread(target=send)
    t.start()
    return t


def test_a_tick_is_read_whether_it_comes_before_in_or_after_the_spin_window():
    """read(..., spin_in_s, spin_for_s): sleep, then busy-wait, then sleep again; a tick in
    any of the three phases is returned when it comes, and not before."""
    from companion.adapters.link import Attitude

    link = MavLink("udpin:127.0.0.1:0", 1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_port}", source_system=1,
                                    source_component=1, dialect="common")
    try:
        for delay_s in (0.01, 0.035, 0.07):     # sleeping, spinning, after the window
            t0 = time.monotonic()
            sender = _attitude_after(ap, delay_s)
            records = link.read(0.5, None, 0.03, 0.02)
            elapsed = time.monotonic() - t0
            sender.join()
            assert [type(r) for r in records] == [Attitude], delay_s
            assert records[0].yaw_rad == 0.25
            assert delay_s <= elapsed < delay_s + 0.2, delay_s
        t0 = time.monotonic()
        assert link.read(0.05, None, 0.01, 0.01) == []          # nothing came: the timeout
        assert 0.05 <= time.monotonic() - t0 < 0.3
    finally:
        ap.close()
        link.close()


def test_a_datagram_is_a_unit_for_the_parser():
    """A datagram that ends in the start of a frame (or holds garbage) loses its own bad part
    and nothing of the next datagram: no parser state crosses datagrams. (A HEARTBEAT cut in
    half used to stay in pymavlink's buffer and eat the next datagrams.)"""
    import random
    import socket

    from companion.adapters.link import Heartbeat

    link = MavLink("udpin:127.0.0.1:0", 1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
    frame = bytes(hb.pack(enc))
    rng = random.Random(7)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        got = 0
        for k in range(50):
            bad = bytearray(frame)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)           # one bit flipped
            junk = bytes(bad) + bytes(rng.randrange(256) for _ in range(rng.randrange(40)))
            cut = frame[: rng.randrange(1, len(frame) - 1)]                 # a frame's start
            for data in (junk, cut, frame):
                sock.sendto(data, ("127.0.0.1", link.local_port))
            end = time.monotonic() + 1.0
            seen = 0
            while time.monotonic() < end and not seen:
                seen = sum(isinstance(r, Heartbeat) for r in link.read(0.05))
            got += seen >= 1
            assert k < 3 or got > 0
        assert got == 50               # every good HEARTBEAT, after every bad datagram
    finally:
        sock.close()
        link.close()


def test_a_stream_link_resynchronises_after_a_bad_frame_and_loses_only_it():
    """TCP (and serial): a frame with a bad CRC, or garbage, costs that frame only; the parser
    finds the next frame start, whatever the chunks the bytes arrive in."""
    import random
    import socket
    import struct

    from companion.adapters.link import Attitude, Heartbeat

    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    link = MavLink(f"tcp:127.0.0.1:{server.getsockname()[1]}", 1, 191)
    peer, _ = server.accept()
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = random.Random(3)
    stream, want = b"", []
    for k in range(40):
        hb = bytes(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0,
                                               0, 4, 3).pack(enc))
        att = bytes(M.MAVLink_attitude_message(100 + 20 * k, 0, 0, 0.01 * k, 0, 0, 0).pack(enc))
        bad = bytearray(bytes(M.MAVLink_attitude_message(100 + 20 * k, 0, 0, 3.0, 0, 0, 0
                                                         ).pack(enc)))
        bad[rng.randrange(1, len(bad))] ^= 1 << rng.randrange(8)
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 30)))
        stream += hb + bytes(bad) + junk + att
        want.append(0.01 * k)
    try:
        i = 0
        while i < len(stream):                     # in chunks cut anywhere
            n = rng.randrange(1, 200)
            peer.sendall(stream[i:i + n])
            i += n
        recs = []
        end = time.monotonic() + 5.0
        while time.monotonic() < end and sum(isinstance(r, Attitude) for r in recs) < 40:
            recs += link.read(0.05)
        yaws = [r.yaw_rad for r in recs if isinstance(r, Attitude)]
        f32 = struct.Struct("<f")
        assert yaws == [f32.unpack(f32.pack(y))[0] for y in want]   # every good one, in order
        assert sum(isinstance(r, Heartbeat) for r in recs) == 40
        assert link.dropped["bad_crc"] >= 40 - 2    # a flipped length byte may read as garbage
    finally:
        peer.close()
        server.close()
        link.close()


def _read_all(link, until, timeout_s: float = 2.0) -> list:
    recs: list = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not until(recs):
        recs += link.read(0.05)
    return recs


def test_a_bad_part_of_a_datagram_loses_no_good_frame_after_it():
    """A stray start byte, a frame with a flipped length byte, a cut-off frame in front of
    good frames in one datagram: every good frame is decoded (hot ones and pymavlink's),
    and the bad part is counted once, in bad_crc and in the summary's figure alike."""
    import socket

    from companion.adapters.link import Attitude, Heartbeat, Position

    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)

    def att(t_ms, yaw):
        return bytes(M.MAVLink_attitude_message(t_ms, 0.1, 0.2, yaw, 0, 0, 0.01).pack(enc))

    def pos(t_ms):
        return bytes(M.MAVLink_local_position_ned_message(t_ms, 1, 2, 3, 0.1, 0.2, 0.3).pack(enc))

    hb = bytes(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4,
                                           3).pack(enc))

    def flipped(frame, bit):
        bad = bytearray(frame)
        bad[1] ^= bit
        return bytes(bad)

    link = MavLink("udpin:127.0.0.1:0", 1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    to = ("127.0.0.1", link.local_port)
    try:
        sock.sendto(hb, to)
        assert _read_all(link, lambda r: any(isinstance(x, Heartbeat) for x in r))
        t = 1000
        for name, bad in (("stray 0xFD", b"\xfd"), ("length +16", flipped(att(t, 0.4), 0x10)),
                          ("heartbeat length +32", flipped(hb, 0x20)),
                          ("cut off", att(t, 0.4)[:20])):
            before = link.bad_crc
            sock.sendto(bad + pos(t + 10) + hb + att(t + 20, 0.6), to)
            recs = _read_all(link, lambda r: any(isinstance(x, Attitude) for x in r))
            by_type = {type(r): r for r in recs}
            assert len(recs) == 3 and set(by_type) == {Position, Heartbeat, Attitude}, name
            assert by_type[Position].t_s == (t + 10) / 1e3, name
            assert by_type[Attitude].t_s == (t + 20) / 1e3, name
            assert link.bad_crc - before == 1 == link.dropped["bad_crc"] - before, name
            t += 100
    finally:
        sock.close()
        link.close()


def test_the_corrupt_frames_figure_counts_what_pymavlink_finds_too():
    """`run`'s summary says "N corrupt frames dropped" (link.bad_crc) and then "M bad_crc"
    (dropped): one figure, whichever decoder found the frame (pymavlink's BAD_DATA on a
    stream link's frame, say, was in the second only)."""
    link = MavLink("udpin:127.0.0.1:0", 1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    try:
        assert link._decode(M.MAVLink_bad_data(b"\xfd\x09", "invalid MAVLink CRC")) is None
        assert link.bad_crc == link.dropped["bad_crc"] == 1
    finally:
        link.close()


def test_the_udp_sockets_ask_for_a_receive_buffer_a_burst_cannot_fill():
    """A burst of small datagrams (a stranger's flood) costs the kernel a kilobyte or more
    each: the autopilot link and the camera socket ask for RX_BUFFER_BYTES, which the
    kernel grants up to net.core.rmem_max (Linux reports twice what it keeps)."""
    import socket

    from companion.adapters import link
    from companion.adapters.bearings import UdpJsonBearings
    from tests.helpers import free_udp_port

    try:
        with open("/proc/sys/net/core/rmem_max") as f:
            cap = int(f.read())
    except OSError:
        pytest.skip("no /proc/sys/net/core/rmem_max: not Linux")
    want = min(link.RX_BUFFER_BYTES, cap)
    lk = MavLink("udpin:127.0.0.1:0")
    cam = UdpJsonBearings(f"udp:127.0.0.1:{free_udp_port()}")
    try:
        for sock in (lk.conn.port, cam.sock):
            assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= want
    finally:
        lk.close()
        cam.close()
