"""Values checked at the edge, bearings checked against the map, and the outcome of a flight
that skipped beacons (issue: links that trust no one, items 3 and 4). Pure: no sockets."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from companion.adapters import link
from companion.core.gate import RATE_SLACK_RAD, BearingGate
from companion.core.geometry import WallFrame
from companion.core.guidance import BearingSample, SequentialPN
from companion.errors import BadSetpoint

BEACONS = {1: (7.0, 0.0), 2: (12.0, 0.0), 3: (17.0, 0.0)}


def _bearing(pos_ne, yaw, beacon_ne):
    los = math.atan2(beacon_ne[1] - pos_ne[1], beacon_ne[0] - pos_ne[0])
    return (los - yaw + math.pi) % (2 * math.pi) - math.pi


coord = st.floats(-30.0, 30.0)


@given(coord, st.floats(0.6, 20.0), st.floats(-math.pi, math.pi), st.floats(-3.0, 3.0),
       st.floats(-0.2, 0.2))
def test_the_gate_passes_every_bearing_the_map_predicts(n, e, yaw, rate, err):
    """A bearing within the gate of the one predicted from the position estimate passes,
    whatever the pose; with the error beyond the gate it is dropped as gated_position."""
    gate = BearingGate(BEACONS, math.radians(25.0), 2.0, 0.5)
    pos = (1.0, (n, e), (0.0, 0.0))
    true = {bid: _bearing((n, e), yaw, b) for bid, b in BEACONS.items()}
    assert set(gate.check(1.0, {k: v + err for k, v in true.items()}, yaw, rate, pos).keys()) \
        == set(true)
    far = {k: v + math.radians(30.0) for k, v in true.items()}
    assert gate.check(1.02, far, yaw, rate, pos) == {}
    assert gate.dropped["gated_position"] == len(BEACONS)


def test_the_gate_drops_unknown_ids_and_bearings_that_turn_too_fast():
    gate = BearingGate(BEACONS, None, 2.0, 0.5)             # no position check
    assert gate.check(0.0, {1: 0.3, 9: 0.1}, 0.0, 0.0) == {1: 0.3}
    assert gate.dropped["unknown_beacon"] == 1
    assert list(gate.check(0.01, {1: 0.3, 9: 0.1}, 0.0, 0.0)) == [1]     # never passed on
    # 20 ms later: at most 5 deg + (0 + 2 * 2 / 0.5 rad/s) * 0.02 s
    allowed = RATE_SLACK_RAD + 8.0 * 0.02
    assert gate.check(0.02, {1: 0.3 + 0.99 * allowed}, 0.0, 0.0) == {1: 0.3 + 0.99 * allowed}
    assert gate.check(0.04, {1: 0.3 + 0.99 * allowed + 1.01 * allowed}, 0.0, 0.0) == {}
    assert gate.dropped["gated_rate"] == 1
    # the vehicle's own yaw rate widens it
    assert gate.check(0.06, {1: 0.3 + 0.99 * allowed + 1.01 * allowed}, 0.0, 30.0) != {}


def test_a_bearing_is_checked_only_when_read():
    gate = BearingGate(BEACONS, math.radians(25.0), 2.0, 0.5)
    view = gate.check(1.0, {1: 2.0, 2: 0.0}, 0.0, 0.0, (1.0, (0.0, 1.0), (0.0, 0.0)))
    assert sorted(view) == [1, 2] and not gate.dropped        # nothing read, nothing judged
    assert view.get(1) is None and 1 not in view and gate.dropped["gated_position"] == 1
    with pytest.raises(KeyError):
        view[1]
    assert view.get(1) is None and gate.dropped["gated_position"] == 1   # judged once


def test_the_gate_judges_a_sample_once():
    gate = BearingGate(BEACONS, None, 2.0, 0.5)
    gate.check(0.0, {9: 0.1}, 0.0, 0.0)
    gate.check(0.0, {9: 0.1}, 0.0, 0.0)            # the same sample, answered again
    assert gate.dropped["unknown_beacon"] == 1


def test_a_stale_position_skips_the_position_check_only():
    gate = BearingGate(BEACONS, math.radians(25.0), 2.0, 0.5)
    old = (0.0, (0.0, 1.0), (0.0, 0.0))            # 1 s old: not the vehicle's position
    assert gate.check(1.0, {1: 1.5}, 0.0, 0.0, old) == {1: 1.5}


# --- the autopilot's clock -----------------------------------------------------------------
def _clock_at(t_s: float, wall_s: float) -> link.BootClock:
    """A clock on a confirmed timeline: two samples that agreed."""
    c = link.BootClock()
    assert c.check(t_s - 0.02, wall_s - 0.02) == 0
    assert c.check(t_s, wall_s) == 0
    return c


def test_time_boot_ms_may_not_go_back_or_run_ahead():
    c = _clock_at(10.0, 100.0)
    assert c.check(10.02, 100.02) == 0
    assert c.check(10.02, 100.03) == 0                 # the same time again: allowed
    assert c.check(9.0, 100.04) == 1                   # backwards (a replayed frame)
    assert c.check(500.0, 100.05) == 1                 # ahead of the arrival clock by 390 s
    assert c.check(10.04, 100.06) == 0                 # the real clock goes on
    assert c.check(12.0, 102.0) == 0                   # a 2 s gap, 2 s of arrival clock


def test_a_stray_first_stamp_is_replaced_by_two_that_agree():
    c = link.BootClock()
    assert c.check(9999.0, 1.0) == 0                   # a stray stamp first: taken
    assert c.check(5.00, 1.01) == 1                    # does not agree with it
    assert c.check(5.02, 1.03) == 0                    # but agrees with the one before
    assert c.check(5.04, 1.05) == 0 and c.t_s == 5.04
    assert c.check(9999.0, 1.06) == 1                  # now it is confirmed


def test_a_stray_first_stamp_is_replaced_even_with_strays_between_the_real_ones():
    """The fuzzed flight that lost its camera for good: a forged stamp came first and was
    taken, and between every two real samples came more forged ones, so no two real
    samples were ever in a row. Strays now start timelines of their own."""
    c = link.BootClock()
    assert c.check(9999.0, 1.0) == 0                   # a stray stamp first: taken
    verdicts = []
    for k in range(4):
        for j in range(3):                             # strays, each on its own time
            assert c.check(50_000.0 * (j + 1) + 777.0 * k, 1.01 + 0.02 * k) == 1
        verdicts.append(c.check(5.0 + 0.02 * k, 1.01 + 0.02 * k))
    assert verdicts == [1, 0, 0, 0] and c.t_s == 5.06


def test_a_stream_that_resumes_ahead_is_followed_after_a_few_samples():
    """Lockstep runs the autopilot's clock faster than the wall: a stream back from a 1 s
    gap is 1 s ahead after 20 ms of arrival time. Its first samples are dropped, then the
    clock follows it."""
    c = _clock_at(5.0, 100.0)
    verdicts = [c.check(6.5 + 0.02 * k, 100.02 + 0.0005 * k) for k in range(8)]
    assert verdicts == [1] * (link.TIMELINE_SAMPLES - 1) + [0] * (9 - link.TIMELINE_SAMPLES)


def test_a_clock_that_restarts_and_runs_on_is_a_reboot():
    """A reboot: the old clock stops, a new one from near zero runs on by itself for a
    second (at 50 Hz: 50 samples); until then its samples are dropped."""
    c = _clock_at(300.0, 1000.0)
    verdicts = [c.check(1.0 + 0.02 * k, 1000.1 + 0.02 * k) for k in range(60)]
    first = verdicts.index(2)
    assert set(verdicts[:first]) == {1} and first == round(link.REBOOT_CONFIRM_S / 0.02)
    assert set(verdicts[first + 1:]) == {0}                    # then it is the clock


def test_old_stamps_mixed_into_a_live_stream_are_never_a_reboot():
    c = _clock_at(300.0, 1000.0)
    for k in range(200):                   # a replay of an old, consistent stretch...
        assert c.check(1.0 + 0.02 * k, 1000.0 + 0.02 * k) == 1
        if k % 4 == 3:                     # ... between the live stream's samples
            assert c.check(300.0 + 0.02 * k, 1000.0 + 0.02 * k) == 0


def test_scattered_stamps_never_move_the_clock():
    c = _clock_at(300.0, 1000.0)
    for k in range(20):                    # replayed and future frames, between live ones
        assert c.check((7.0 * k) % 50.0, 1000.0 + 0.01 * k) == 1
        assert c.check(300.0 + 1e4 * (k + 1), 1000.0 + 0.01 * k) == 1
        assert c.check(300.0 + 0.01 * (k + 1), 1000.0 + 0.01 * k) == 0


@given(st.sampled_from([M.LANDING_TARGET_TYPE_VISION_FIDUCIAL, M.LANDING_TARGET_TYPE_LIGHT_BEACON,
                        M.LANDING_TARGET_TYPE_RADIO_BEACON, M.LANDING_TARGET_TYPE_VISION_OTHER]),
       st.sampled_from([M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_LOCAL_NED]),
       st.floats())
def test_a_landing_target_is_a_bearing_only_when_understood_and_on_the_circle(kind, frame, ax):
    msg = M.MAVLink_landing_target_message(1_000_000, 3, frame, ax, 0.0, 0.0, 0.0, 0.0, 0.0,
                                           0.0, 0.0, [1.0, 0.0, 0.0, 0.0], kind, 0)
    rec = link._fast_bearing(link._FAST[M.MAVLINK_MSG_ID_LANDING_TARGET].values_of(msg))
    understood = kind in (M.LANDING_TARGET_TYPE_LIGHT_BEACON,          # the stub's
                          M.LANDING_TARGET_TYPE_VISION_FIDUCIAL        # beacon-camera's
                          ) and frame in link.BODY_FRAMES
    if not understood:
        assert rec is False
    elif not abs(ax) <= math.pi:
        assert rec is None
    else:
        assert rec == link.Bearing(1.0, 3, ax)


@given(st.sampled_from([math.nan, math.inf, -math.inf, 1e308]), st.integers(0, 6))
def test_the_packer_refuses_a_non_finite_setpoint(bad, where):
    lk = link.MavLink("udpin:127.0.0.1:0")
    try:
        values = [0.0, 0.0, -2.0, 1.0, 0.5, 0.0, 0.1]
        values[where] = bad
        if bad == 1e308:
            values[(where + 1) % 7] = 1e308              # huge: their sum overflows
        with pytest.raises(BadSetpoint):
            lk.setpoint(0, M.MAV_FRAME_LOCAL_NED, link.MASK_VEL_YAWRATE, values[:3],
                        values[3:6], values[6])
        assert lk.sent_setpoints == 0
    finally:
        lk.close()


# --- skipped beacons (the paper's Case 3) -----------------------------------------------------
def _fly(skip_seen: bool):
    """A straight flight past three beacons on the line y = 0, the vehicle at y = 1 flying
    along the wall; beacon 2 is never reported (failed), or reported once, early, and then
    not at the switch (seen, then skipped)."""
    frame = WallFrame.from_line((7.0, 0.0), (17.0, 0.0), (0.0, 1.0))
    core = SequentialPN(frame, [1, 2, 3], math.radians(70.0), initial_alpha_rad=0.0)
    for k in range(400):
        t = 0.02 * k
        pos = (0.05 * k, 1.0)
        yaw = frame.wall2ned_angle(0.0)
        bearings = {bid: _bearing(pos, yaw, b) for bid, b in BEACONS.items()
                    if abs(_bearing(pos, yaw, b)) < math.radians(70.0) + 1e-9}
        if not skip_seen or k > 2:
            bearings.pop(2, None)
        if core.step(BearingSample(t, yaw, bearings)).done:
            return core
    raise AssertionError("never completed")


def test_a_failed_beacon_is_skipped_unseen_and_a_seen_one_is_named():
    assert _fly(skip_seen=False).skipped == ((2, False),)
    assert _fly(skip_seen=True).skipped == ((2, True),)


# --- the flight loop's answer to a non-finite setpoint ------------------------------------------
def test_a_non_finite_setpoint_becomes_a_hold_and_a_fault(tmp_path):
    """The packer refuses it; the loop sends a hold at the estimated position instead, and
    the flight ends as a fault (exit 5), over a real loopback socket."""
    import socket

    from companion.adapters.bearings import MavlinkBearings
    from companion.config import load_scenario
    from companion.core.lifecycle import Stage
    from companion.flight.runner import Companion
    from tests.helpers import case1, write_yaml

    sc = load_scenario(write_yaml(tmp_path, case1()))
    lk = link.MavLink("udpin:127.0.0.1:0", 1, 191)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lines: list[str] = []
    try:
        enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
        ap.sendto(bytes(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                                    0, 0, 4, 3).pack(enc)),
                  ("127.0.0.1", lk.local_port))
        for _ in range(40):
            lk.read(0.05)
            if lk.peer_addr:
                break
        comp = Companion(sc, lk, MavlinkBearings(), lines.append)
        comp.life.stage = Stage.GUIDE                  # mid-flight
        comp.pos = link.Position(1.0, (0.5, -1.0, -2.0), (2.0, 0.0, 0.0))
        comp.att = link.Attitude(1.0, 0.3, 0.0)
        comp._send(1.0, (math.nan, 1.0), -2.0, 0.0)
        ap.settimeout(1.0)
        data = ap.recv(1000)
        msg = M.MAVLink(None).parse_char(bytearray(data))
        assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        assert msg.type_mask == link.MASK_POS_YAWRATE and (msg.x, msg.y) == (0.5, -1.0)
        assert comp.life.stage is Stage.END and comp._end_reason[0] == "fault"
        assert "setpoint not finite" in comp._end_reason[1] and "fault" in lines[-1]
    finally:
        ap.close()
        lk.close()


def test_sensor_allow_from_names_the_camera_and_drops_the_rest():
    import select
    import socket

    from companion.adapters.bearings import UdpJsonBearings
    from tests.helpers import free_udp_port

    cam, other = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    cam.bind(("127.0.0.1", 0))
    src = UdpJsonBearings(f"udp:127.0.0.1:{free_udp_port()}", ("localhost", cam.getsockname()[1]))
    try:
        doc = b'{"t_s": 1.0, "bearings_deg": {"1": 12.5}}'
        other.sendto(doc, src.sock.getsockname())     # first, but not the one named
        cam.sendto(doc, src.sock.getsockname())
        for _ in range(20):
            select.select([src.sock], [], [], 0.2)
            src.poll(2.0)
            if src.samples:
                break
        assert src.samples == 1 and src.dropped["foreign_address"] == 1
        assert src.sample(2.0, 1.0)[1] == {1: math.radians(12.5)}
    finally:
        for s in (cam, other):
            s.close()
        src.close()


def _poll_until(src, done, timeout_s: float = 2.0) -> None:
    import select

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not done():
        select.select([src.sock], [], [], 0.05)
        src.poll(2.0)


def test_junk_from_a_stranger_first_does_not_lock_the_json_camera_on_it():
    """The first datagram is a stranger's junk: nothing is locked on it; the camera's first
    good document locks the socket on the camera, and the stranger's later datagrams (good
    documents too) are dropped as foreign_address."""
    import socket

    from companion.adapters.bearings import UdpJsonBearings
    from tests.helpers import free_udp_port

    cam, stranger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (cam, stranger):
        s.bind(("127.0.0.1", 0))
    src = UdpJsonBearings(f"udp:127.0.0.1:{free_udp_port()}")
    to = src.sock.getsockname()
    try:
        stranger.sendto(b"\x00junk{", to)
        _poll_until(src, lambda: src.dropped["bad_value"])
        assert src.dropped["bad_value"] == 1 and src.peer_addr is None
        cam.sendto(b'{"t_s": 1.0, "bearings_deg": {"1": 12.5}}', to)
        _poll_until(src, lambda: src.samples)
        assert src.samples == 1 and src.peer_addr == cam.getsockname()
        stranger.sendto(b'{"t_s": 1.1, "bearings_deg": {"1": -40.0}}', to)
        _poll_until(src, lambda: src.dropped["foreign_address"])
        assert src.dropped["foreign_address"] == 1 and src.samples == 1
        assert src.sample(2.0, 1.0)[1] == {1: math.radians(12.5)}
    finally:
        for s in (cam, stranger):
            s.close()
        src.close()


def test_json_bearings_off_the_circle_are_dropped_and_counted():
    """Bearings outside [-180, 180] deg (370, 1e300, -7200) are bad values, as a
    LANDING_TARGET's |angle_x| > pi is: dropped one by one and counted; the rest of the
    document is the sample; a document of nothing else is none."""
    import socket

    from companion.adapters.bearings import UdpJsonBearings
    from tests.helpers import free_udp_port

    cam = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    src = UdpJsonBearings(f"udp:127.0.0.1:{free_udp_port()}")
    to = src.sock.getsockname()
    try:
        cam.sendto(b'{"t_s": 1.0, "bearings_deg": {"1": 370, "2": 1e300, "3": -7200, '
                   b'"4": 12.5, "5": 180, "6": -180}}', to)
        _poll_until(src, lambda: src.samples)
        assert src.sample(2.0, 1.0)[1] == {4: math.radians(12.5), 5: math.pi, 6: -math.pi}
        assert src.dropped["bad_value"] == 3
        cam.sendto(b'{"t_s": 1.1, "bearings_deg": {"1": 180.5}}', to)
        _poll_until(src, lambda: src.dropped["bad_value"] == 4)
        assert src.dropped["bad_value"] == 4 and src.samples == 1
    finally:
        cam.close()
        src.close()


def test_junk_from_a_stranger_first_does_not_lock_the_mavlink_camera_on_it():
    """The camera socket (``sensor.url``, mavlink) locks on the first sender of a good frame:
    a stranger's junk first (a cut-off frame, garbage) locks nothing, the camera's
    LANDING_TARGETs are then read, and the stranger's later frames are foreign_address."""
    import socket

    def target(t_us, angle):
        enc = M.MAVLink(None, srcSystem=1, srcComponent=M.MAV_COMP_ID_CAMERA)
        return bytes(M.MAVLink_landing_target_message(
            t_us, 1, M.MAV_FRAME_BODY_FRD, angle, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0).pack(enc))

    lk = link.MavLink("udpin:127.0.0.1:0", 1, 191, lock_first_sender=True)
    cam, stranger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (cam, stranger):
        s.bind(("127.0.0.1", 0))
    to = ("127.0.0.1", lk.local_port)

    def read_until(done):
        recs, end = [], time.monotonic() + 2.0
        while time.monotonic() < end and not done(recs):
            recs += lk.read(0.05)
        return recs

    try:
        stranger.sendto(target(1_000_000, 0.3)[:20] + b"\x01junk", to)
        read_until(lambda r: lk.dropped["bad_crc"])
        assert lk.dropped["bad_crc"] == 1 and lk.peer_addr is None
        cam.sendto(target(1_000_000, 0.1), to)
        recs = read_until(lambda r: r)
        assert [(type(r), r.bearing_rad) for r in recs] == [(link.Bearing, pytest.approx(0.1))]
        assert lk.peer_addr == cam.getsockname()
        stranger.sendto(target(1_050_000, -0.5), to)
        assert read_until(lambda r: lk.dropped["foreign_address"]) == []
        assert lk.dropped["foreign_address"] == 1
    finally:
        for s in (cam, stranger):
            s.close()
        lk.close()


def test_a_reboot_reaches_the_flight_loop_as_a_record():
    """Over UDP: the autopilot's clock at 300 s, then restarted from 0.5 s and running on for
    over a second of arrival time: one Reboot record, the restarted stamps dropped till then."""
    import socket
    import time

    lk = link.MavLink("udpin:127.0.0.1:0", 1, 191)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)

    def att(ms):
        return bytes(M.MAVLink_attitude_message(ms, 0, 0, 0.1, 0, 0, 0).pack(enc))

    recs = []
    try:
        to = ("127.0.0.1", lk.local_port)
        for ms in (300_000, 300_020):
            ap.sendto(att(ms), to)
        for k in range(70):                          # 1.4 s on the new clock
            ap.sendto(att(500 + 20 * k), to)
            time.sleep(0.02)
            recs += lk.read(0.0)
        recs += lk.read(0.1)
        reboots = [r for r in recs if isinstance(r, link.Reboot)]
        assert len(reboots) == 1 and reboots[0].t_s < 2.0
        assert lk.dropped["bad_time"] >= 40
    finally:
        ap.close()
        lk.close()


def test_a_stray_far_future_bearing_first_does_not_hide_the_real_frames():
    """What blinded a fuzzed flight's camera for good: a forged LANDING_TARGET stamped 10
    hours ahead came first, and every real frame after it, being older, was taken for part
    of the past. The link's clock check drops what goes back; the source takes any other
    time as a new frame."""
    from companion.adapters.bearings import MavlinkBearings

    src = MavlinkBearings()
    src.feed(link.Bearing(36385.8, 5, 0.3))                   # the stray, first
    src.feed(link.Bearing(1234.70, 1, 0.50))
    src.feed(link.Bearing(1234.70, 2, 0.20))                   # the same frame
    assert src.sample(1234.70, 0.5) == (1234.70, {1: 0.50, 2: 0.20})
    src.feed(link.Bearing(1234.72, 1, 0.51))
    assert src.sample(1234.72, 0.5) == (1234.72, {1: 0.51}) and src.samples == 3
