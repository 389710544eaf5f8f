"""MAVLink 2 message signing (issue: links that trust no one, item 5): the key file, the
persisted timestamp, the hot-path frames against pymavlink's own signing, the companion's
link and the stub over real UDP, and whole flights through ``simulate``."""

from __future__ import annotations

import json
import os
import socket
import time
from collections import Counter

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from companion.adapters import link as L
from companion.adapters import signing, wire
from companion.errors import ConfigError
from tests.helpers import (
    REALTIME,
    case1,
    companion_and_stub,
    simulate,
    stop,
    wait_for_line,
    write_yaml,
)

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def _key_file(tmp_path, secret=KEY, name="signing.key", mode=0o600, hexed=True):
    p = tmp_path / name
    p.write_bytes(secret.hex().encode() + b"\n" if hexed else secret)
    p.chmod(mode)
    return p


def _mav(secret=None, sys_id=1, comp_id=1, link_id=0, ts=None):
    mav = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
    mav.robust_parsing = True
    if secret is not None:
        mav.signing.secret_key = secret
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = ts if ts is not None else signing.wall_timestamp(time.time())
    return mav


# --- the key file ----------------------------------------------------------------------------
def test_a_key_file_is_hex_or_raw_and_private(tmp_path):
    assert signing.load_key(str(_key_file(tmp_path))).secret == KEY
    assert signing.load_key(str(_key_file(tmp_path, hexed=False, name="raw"))).secret == KEY
    for mode in (0o640, 0o604, 0o660):
        with pytest.raises(ConfigError, match="chmod 600"):
            signing.load_key(str(_key_file(tmp_path, mode=mode, name=f"k{mode:o}")))
    bad = tmp_path / "short"
    bad.write_text("abcd")
    bad.chmod(0o600)
    with pytest.raises(ConfigError, match="32-byte key"):
        signing.load_key(str(bad))
    with pytest.raises(ConfigError, match="no such file"):
        signing.load_key(str(tmp_path / "missing"))
    with pytest.raises(ConfigError, match="directory"):
        signing.load_key(str(tmp_path))


def test_the_secret_never_appears_in_a_repr_or_an_error(tmp_path):
    key = signing.load_key(str(_key_file(tmp_path)))
    assert KEY.hex() not in repr(key) and repr(KEY) not in repr(key)
    p = _key_file(tmp_path, mode=0o644, name="open")
    with pytest.raises(ConfigError) as err:
        signing.load_key(str(p))
    assert KEY.hex() not in str(err.value)


def test_the_timestamp_never_goes_back_across_runs(tmp_path):
    key = signing.load_key(str(_key_file(tmp_path)))
    now = time.time()
    first = signing.start_timestamp(key, now)
    assert first == signing.wall_timestamp(now)
    assert signing.persist_timestamp(key, first + 10)
    # the next run, on a machine whose clock went back a day (no real-time clock)
    second = signing.start_timestamp(key, now - 86400)
    assert second > first + 10
    assert oct(os.stat(key.timestamp_path).st_mode & 0o777) == oct(0o600)


# --- frames ----------------------------------------------------------------------------------
def test_a_signed_setpoint_is_accepted_by_pymavlink_with_the_key_only():
    payload = L._SP.unpacker.pack(1000, 0.0, 0.0, -2.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1,
                                  1479, 1, 1, M.MAV_FRAME_LOCAL_NED)
    ts = signing.wall_timestamp(time.time())
    frame = signing.sign(wire.frame(L._SP, payload, 7, 1, 191, signed=True), KEY, 3, ts)
    good = _mav(KEY, ts=ts - 1)
    msg = good.parse_char(bytearray(frame))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_signed()
    assert msg.get_link_id() == 3 and msg.vx == 1.0
    other = _mav(OTHER, ts=ts - 1)
    assert other.parse_char(bytearray(frame)).get_type() == "BAD_DATA"


def _att_frame(mav, t_ms=5000, yaw=0.25):
    return bytes(M.MAVLink_attitude_message(t_ms, 0, 0, yaw, 0, 0, 0.1).pack(mav))


def test_hot_frames_are_checked_like_pymavlink_checks_them():
    receiver = _mav(KEY)
    receiver.signing.allow_unsigned_callback = signing.allow_unsigned

    def check(f, s, c):
        return receiver.check_signature(bytearray(f), s, c)

    dropped = Counter()
    good = _att_frame(_mav(KEY))
    frames, rest, bad = wire.split(good, L._FAST, check, dropped)
    assert [f.values[3] for f in frames] == [0.25] and rest == [] and bad == 0
    # the same frame again (a replay), another key's, an unsigned one: all dropped
    for data in (good, _att_frame(_mav(OTHER)), _att_frame(_mav())):
        frames, rest, bad = wire.split(data, L._FAST, check, dropped)
        assert frames == [] and rest == []
    assert dropped["bad_signature"] == 3
    # without a key the link hands signed frames to pymavlink, as before
    frames, rest, _ = wire.split(good, L._FAST)
    assert frames == [] and rest == [good]


def _forger(ahead_ticks=10**10, sys_id=1, comp_id=1):
    """A sender under another's ids, with a key of its own and a timestamp ~28 h ahead."""
    return _mav(os.urandom(32), sys_id, comp_id, ts=signing.wall_timestamp(time.time())
                + ahead_ticks)


def test_a_forged_frame_moves_no_stream_timestamp():
    """The signature is checked before the timestamp, as MAVLink's C library does: a frame
    signed with another key and a future timestamp is refused and leaves the stream's
    timestamp where it was, so the genuine frames after it are still taken. (pymavlink's
    check_signature stored the forged timestamp first and refused every genuine frame after
    it as a replay.)"""
    rx = _mav(KEY)
    state = rx.signing
    good = _mav(KEY)
    first = _att_frame(good)
    assert signing.check_signature(state, first, 1, 1)
    stamps = dict(state.stream_timestamps)
    ours = state.timestamp
    assert not signing.check_signature(state, _att_frame(_forger()), 1, 1)
    assert state.stream_timestamps == stamps and state.timestamp == ours
    for k in range(3):
        assert signing.check_signature(state, _att_frame(good, 5100 + k), 1, 1)
    assert not signing.check_signature(state, first, 1, 1)              # a replay still is
    # and pymavlink's own parser, with the check installed
    signing.install_check(rx)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    assert rx.parse_char(bytearray(hb.pack(_forger()))).get_type() == "BAD_DATA"
    assert rx.parse_char(bytearray(hb.pack(good))).get_type() == "HEARTBEAT"


def test_one_forged_frame_under_the_autopilots_ids_does_not_lock_it_out(tmp_path):
    """Over UDP, from the autopilot's own address: a good HEARTBEAT and ATTITUDE, then a
    HEARTBEAT and an ATTITUDE under its ids signed with another key and a timestamp a day
    ahead, then good frames again: every good one is taken, the forged ones counted."""
    key = signing.load_key(str(_key_file(tmp_path)))
    lk = L.MavLink("udpin:127.0.0.1:0", 1, 191, signing=key)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    to = ("127.0.0.1", lk.local_port)
    good, forger = _mav(KEY), _forger()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                     M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0x03040000, 4, 3)

    def exchange(data, want):
        ap.sendto(data, to)
        recs, end = [], time.monotonic() + 1.0
        while time.monotonic() < end and len(recs) < want:
            recs += lk.read(0.05)
        if not want:
            recs += lk.read(0.1)
        return recs

    try:
        assert [type(r) for r in exchange(bytes(hb.pack(good)), 1)] == [L.Heartbeat]
        assert [type(r) for r in exchange(_att_frame(good, 1000), 1)] == [L.Attitude]
        assert exchange(bytes(hb.pack(forger)), 0) == []
        assert exchange(_att_frame(forger, 1010), 0) == []
        assert lk.dropped["bad_signature"] == 2
        for k in range(3):
            assert [type(r) for r in exchange(bytes(hb.pack(good)), 1)] == [L.Heartbeat], k
            recs = exchange(_att_frame(good, 1100 + 100 * k), 1)
            assert [r.t_s for r in recs] == [(1100 + 100 * k) / 1e3], k
        assert lk.dropped["bad_signature"] == 2
    finally:
        ap.close()
        lk.close()


def test_the_link_drops_unsigned_frames_from_the_autopilots_own_address(tmp_path):
    """What signing is for: a packet that looks like the autopilot's in every way (its ids,
    its address: a spoofed source, a wire tapped into) but is not signed with the key."""
    key = signing.load_key(str(_key_file(tmp_path)))
    lk = L.MavLink("udpin:127.0.0.1:0", 1, 191, signing=key)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    signed = _mav(KEY)
    unsigned = _mav()
    to = ("127.0.0.1", lk.local_port)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                     M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0x03040000, 4, 3)
    try:
        ap.sendto(bytes(hb.pack(signed)), to)
        recs = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end and lk.peer_ids is None:
            recs += lk.read(0.05)
        assert lk.peer_ids == (1, 1)
        posctl = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                             M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0x00030000, 4, 3)
        ap.sendto(bytes(posctl.pack(unsigned)), to)
        ap.sendto(_att_frame(unsigned, yaw=2.0), to)
        ap.sendto(_att_frame(signed, yaw=0.5), to)
        recs = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end and not any(isinstance(r, L.Attitude) for r in recs):
            recs += lk.read(0.05)
        assert [r.yaw_rad for r in recs if isinstance(r, L.Attitude)] == [0.5]
        assert not [r for r in recs if isinstance(r, L.Heartbeat)]
        assert lk.dropped["bad_signature"] == 2
        # and what the link sends is signed
        lk.setpoint(1, M.MAV_FRAME_LOCAL_NED, L.MASK_VEL_YAWRATE, (0, 0, 0), (1, 0, 0), 0.0)
        ap.settimeout(1.0)
        data = ap.recv(1000)
        assert signing.is_signed(data)
        checker = _mav(KEY, ts=0)
        assert checker.parse_char(bytearray(data)).get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    finally:
        ap.close()
        lk.close()
    assert signing.read_timestamp(key.timestamp_path) > 0


def test_the_stub_with_a_key_rejects_unsigned_commands(tmp_path, stub_factory, mav_client):
    _key_file(tmp_path)
    path = write_yaml(tmp_path, case1(sim={"signing_key_file": "signing.key"}))
    c = mav_client
    c.conn.setup_signing(KEY, sign_outgoing=True, link_id=1)
    proc = stub_factory(path, "--speed", "5")
    assert c.pump(10.0, lambda: c.obs.last_hb is not None), proc.stop()
    assert c.obs.last_hb.get_signed()
    c.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    # an unsigned mode change, from the very address the stub listens to
    raw = _mav(sys_id=42, comp_id=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    base, main, sub = mavutil.px4_map["POSCTL"]
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, float(
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | base), float(main), float(sub), 0, 0, 0, 0)
    c.send_raw(bytes(cmd.pack(raw)))
    c.pump(1.0)
    assert c.mode == "LOITER" and not c.obs.acks
    # the same command signed is obeyed
    c.set_mode("POSCTL")
    assert c.pump(3.0, lambda: c.mode == "POSCTL")
    assert c.obs.acks


# --- whole flights ---------------------------------------------------------------------------
def test_a_signed_flight_completes_and_a_wrong_key_flies_nothing(tmp_path):
    _key_file(tmp_path)
    _key_file(tmp_path, OTHER, name="other.key")
    doc = case1(mavlink={"signing_key_file": "signing.key", "connect_timeout_s": 3.0})
    proc, report = simulate(write_yaml(tmp_path, doc, "signed.yaml"), "--json")
    assert proc.returncode == 0, proc.stderr
    assert report["outcome"] == "completed" and len(report["switches"]) == 5
    assert report["dropped"].get("bad_signature", 0) == 0
    doc["sim"] = {"signing_key_file": "other.key"}
    proc, report = simulate(write_yaml(tmp_path, doc, "mismatch.yaml"), "--json")
    assert proc.returncode == 3, proc.stderr
    assert "signature" in proc.stderr.strip().splitlines()[-1]
    assert report["setpoints_sent"] == 0
    assert json.dumps(report).find(KEY.hex()) < 0
    assert "ahead of this computer's clock" not in proc.stderr    # the clocks agree


def test_a_signing_clock_far_ahead_is_named_when_the_autopilot_seems_silent(tmp_path):
    """The companion's persisted timestamp a day ahead (a clock set back since, or a corrupt
    file): it never goes back, so the stub's frames, stamped by the wall clock, are a new
    stream more than a minute old and dropped. The flight flies nothing, and its one line
    says which file holds the clock and what to do, not only "does it sign with the key"."""
    key = _key_file(tmp_path)
    day = signing.wall_timestamp(time.time()) + int(86400 / signing.TICK_S)
    (tmp_path / "signing.key.timestamp").write_text(f"{day}\n")
    doc = case1(mavlink={"signing_key_file": str(key), "connect_timeout_s": 3.0},
                sim={"signing_key_file": str(tmp_path / "stub.key")})
    _key_file(tmp_path, name="stub.key")
    proc, report = simulate(write_yaml(tmp_path, doc, "ahead.yaml"), "--json")
    assert proc.returncode == 3, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "signature" in line and "ahead of this computer's clock" in line, line
    assert "signing.key.timestamp" in line and "delete that file" in line, line
    assert report["setpoints_sent"] == 0


def _udp_ports_of(pid: int) -> list[int]:
    """The local ports of the UDP sockets process ``pid`` holds (Linux: /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = []
    with open("/proc/net/udp") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                ports.append(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


@REALTIME
@pytest.mark.skipif(not os.path.exists("/proc/net/udp"), reason="finds the stub's port in /proc")
def test_a_signed_flight_survives_a_forged_setpoint_stream(tmp_path):
    """Mid-flight, one datagram into the stub's port under the companion's ids (1, 191, link
    0) signed with another key and a timestamp a day ahead: the stub refuses it and goes on
    taking the companion's setpoints, and the flight completes (with pymavlink's check the
    stub's stream timestamp jumped a day ahead and every setpoint after it was refused)."""
    _key_file(tmp_path)
    doc = case1(mavlink={"signing_key_file": "signing.key"})
    comp, stub = companion_and_stub(tmp_path, doc)
    try:
        wait_for_line(comp, "autopilot: PX4", 30.0)
        time.sleep(1.0)                                  # setpoints are flowing
        ports = _udp_ports_of(stub.pid)
        assert ports
        forged = M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, L.MASK_VEL_YAWRATE, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for port in ports:
            sock.sendto(bytes(forged.pack(_forger(sys_id=1, comp_id=191))), ("127.0.0.1", port))
        sock.close()
        out, err = comp.communicate(timeout=180)
    finally:
        stop(comp, stub)
    assert comp.returncode == 0, err
    assert "outcome completed" in out, out


def test_a_signature_cut_short_loses_only_its_own_frame(tmp_path):
    """A signed ATTITUDE whose signature block is cut short mid-datagram (its CRC intact)
    fails the check; the signed LOCAL_POSITION_NED after it is still read (split once
    jumped by the length the cut frame claimed, into the next frame)."""
    import struct
    now = signing.wall_timestamp(time.time())

    def signed(cls, payload, ts):
        head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), M.MAVLINK_IFLAG_SIGNED, 0, 0, 1,
                           1, cls.id & 0xFFFF, cls.id >> 16)
        body = head + payload + struct.pack("<H", M.mcrf4xx(
            head[1:] + payload + bytes((cls.crc_extra,)), 0xFFFF))
        return signing.sign(body, KEY, 0, ts)

    att = signed(M.MAVLink_attitude_message, struct.pack("<Iffffff", 1000, 0, 0, 0.5, 0, 0,
                                                         0.1), now + 1)
    pos = signed(M.MAVLink_local_position_ned_message, struct.pack("<Iffffff", 1000, 1, 2, -3,
                                                                   0, 0, 0), now + 2)
    lk = L.MavLink("udpin:127.0.0.1:0", signing=signing.SigningKey(
        str(_key_file(tmp_path)), 0, KEY))
    try:
        lk.rx_age_ref_ns = time.time_ns()
        out: list = []
        lk._process(att[:-8] + pos, out)
        assert [type(r).__name__ for r in out] == ["Position"], out
        # (a start byte among the cut frame's own bytes, which the search resumes in, may
        # count once as a bad run: its timestamp and signature differ every run)
        assert lk.dropped["bad_signature"] == 1 and lk.dropped["bad_crc"] <= 1, lk.dropped
    finally:
        lk.close()
