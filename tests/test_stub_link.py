"""The stub over real UDP on loopback, driven by a scripted pymavlink client."""

import math
import os

import pytest
from pymavlink.dialects.v20 import common as M

from tests.helpers import case1, write_yaml
from tests.mavclient import VEL_YAWRATE, hold_answer, px4_mode_name

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def _start(tmp_path, stub_factory, client, sim=None, extra=("--lockstep", "--speed", "20")):
    path = write_yaml(tmp_path, case1(sim=sim or {}))
    proc = stub_factory(path, *extra)
    assert client.pump(10.0, lambda: client.obs.last_hb is not None), proc.stop()
    client.fast_modes()      # PX4's HEARTBEAT is 1 Hz: a mode change is seen in CURRENT_MODE
    # a GCS's heartbeat on the link: PX4 sends STATUSTEXT only to GCS peers
    client.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return proc


def _acks(client, cmd):
    return [r for c, r in client.obs.acks if c == cmd]


def test_heartbeat_identity_and_telemetry(tmp_path, stub_factory, mav_client):
    _start(tmp_path, stub_factory, mav_client)
    hb = mav_client.obs.last_hb
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert mav_client.armed and mav_client.mode == "LOITER"
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    mav_client.pump(0.5)
    pos = mav_client.obs.last_pos
    assert (pos.x, pos.y, pos.z) == pytest.approx((0.0, -1.0, -2.0), abs=1e-6)
    assert mav_client.obs.last_att.yaw == pytest.approx(-math.radians(20), abs=1e-6)
    comps = {c for c, _ in mav_client.obs.landing}
    lt = mav_client.obs.landing[-1][1]
    assert comps == {M.MAV_COMP_ID_CAMERA}
    assert lt.frame == M.MAV_FRAME_BODY_FRD and lt.type == M.LANDING_TARGET_TYPE_LIGHT_BEACON
    assert lt.position_valid == 0


def test_position_rate_below_the_attitude_rate(tmp_path, stub_factory, mav_client):
    """PX4's onboard link: ATTITUDE at 100 Hz, LOCAL_POSITION_NED at 30 Hz."""
    c = mav_client
    seen = {"ATTITUDE": [], "LOCAL_POSITION_NED": []}
    handle = c._on

    def record(msg):
        if msg.get_type() in seen:
            seen[msg.get_type()].append(msg.time_boot_ms)
        handle(msg)

    c._on = record
    _start(tmp_path, stub_factory, c, sim={"telemetry_rate_hz": 100, "position_rate_hz": 30},
           extra=("--speed", "10"))
    c.pump(1.0)
    att, pos = seen["ATTITUDE"], seen["LOCAL_POSITION_NED"]
    span_s = (att[-1] - att[0]) / 1e3
    assert len(att) / span_s == pytest.approx(100, rel=0.02)
    assert len(pos) / span_s == pytest.approx(30, rel=0.05)
    gaps = {b - a for a, b in zip(pos, pos[1:], strict=False)}
    assert gaps <= {30, 40}                 # on the nearest 10 ms tick


def test_a_ground_station_link_sees_the_vehicle_and_commands_it(tmp_path, stub_factory,
                                                                mav_client):
    from tests.mavclient import Client

    gcs = Client(sysid=255, compid=M.MAV_COMP_ID_MISSIONPLANNER)
    try:
        mav_client.answer = hold_answer          # the companion streams
        _start(tmp_path, stub_factory, mav_client,
               extra=("--speed", "2", "--gcs", f"udpout:127.0.0.1:{gcs.port}"))
        assert gcs.pump(5.0, lambda: gcs.obs.last_hb is not None and gcs.obs.last_att is not None)
        assert gcs.mode == "LOITER"
        def both(n):                             # both peers keep reading
            for _ in range(n):
                mav_client.pump(0.01)
                gcs.pump(0.01)

        both(60)
        gcs.set_mode("OFFBOARD")                 # a GCS may switch too, with the stream there
        both(60)
        assert len(_acks(gcs, M.MAV_CMD_DO_SET_MODE)) >= 2
        assert _acks(gcs, M.MAV_CMD_DO_SET_MODE)[:2] == [M.MAV_RESULT_ACCEPTED] * 2
        assert mav_client.pump(3.0, lambda: mav_client.mode == "OFFBOARD")
    finally:
        gcs.close()


def test_offboard_denied_without_stream_then_accepted_with_double_ack(tmp_path, stub_factory,
                                                                       mav_client):
    c = mav_client
    _start(tmp_path, stub_factory, c)
    c.set_mode("OFFBOARD")
    assert c.pump(3.0, lambda: len(_acks(c, M.MAV_CMD_DO_SET_MODE)) >= 2)
    assert _acks(c, M.MAV_CMD_DO_SET_MODE)[:2] == [M.MAV_RESULT_ACCEPTED,
                                                    M.MAV_RESULT_TEMPORARILY_REJECTED]
    c.pump(1.0)
    assert c.mode == "LOITER"
    # PX4 says why only to QGC's component id (190); the client here is an onboard computer
    assert not any("not available" in t for t in c.obs.texts)
    c.answer = hold_answer
    c.pump(1.5)
    c.obs.acks.clear()
    c.set_mode("OFFBOARD")
    assert c.pump(3.0, lambda: c.mode == "OFFBOARD")
    assert _acks(c, M.MAV_CMD_DO_SET_MODE)[:2] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]


def _into_offboard(c):
    c.answer = hold_answer
    c.pump(1.5)
    c.set_mode("OFFBOARD")
    assert c.pump(3.0, lambda: c.mode == "OFFBOARD")


@pytest.mark.parametrize(("action", "mode"), [("hold", "LOITER"), ("rtl", "RTL"), ("land", "LAND")])
def test_offboard_loss_failsafe_each_action(tmp_path, stub_factory, mav_client, action, mode):
    c = mav_client
    _start(tmp_path, stub_factory, c, {"offboard_loss_action": action})
    _into_offboard(c)
    c.answer = lambda att: dict(vx=2.0)     # leave home, so that RTL has somewhere to go
    c.pump(1.0)
    c.answer = None
    t_stop = c.t_s
    assert c.pump(10.0, lambda: c.mode == mode)
    assert c.t_s - t_stop == pytest.approx(1.0, abs=0.15)
    assert c.pump(2.0, lambda: any("Failsafe activated" in t for t in c.obs.texts))


@pytest.mark.parametrize("resume", [True, False])
def test_return_to_offboard_when_stream_resumes(tmp_path, stub_factory, mav_client, resume):
    c = mav_client
    # in real time once the stream stops (not 20 x): at 20 x the vehicle had landed and
    # disarmed within half a second of RTL, before a client slowed by a loaded machine
    # answered again (seen once in CI)
    _start(tmp_path, stub_factory, c, {"offboard_resume": resume},
           extra=("--lockstep", "--speed", "1"))
    _into_offboard(c)
    c.answer = None
    assert c.pump(10.0, lambda: c.mode == "RTL")     # PX4 SITL's default: Return (no RC)
    assert c.pump(1.5, lambda: px4_mode_name(c.obs.last_hb) == "RTL")   # its 1 Hz HEARTBEAT
    c.answer = hold_answer
    # (armed: PX4 also goes back to the intended OFFBOARD once RTL has landed and disarmed,
    # UserModeIntention::onDisarm; that is not a resumed flight)
    # (both from one HEARTBEAT: CURRENT_MODE, which has no arming, comes sooner)
    back = c.pump(3.0, lambda: px4_mode_name(c.obs.last_hb) == "OFFBOARD" and c.armed)
    assert back is resume


def test_arming_rules_on_the_ground(tmp_path, stub_factory, mav_client):
    c = mav_client
    # 5 x, not 20 x: at 20 x (1,000 datagrams a second) a client slowed by a loaded machine
    # fell behind its socket's buffer and lost a HEARTBEAT (seen once: disarm seen at 12 s)
    _start(tmp_path, stub_factory, c, {"start_airborne": False},
           extra=("--lockstep", "--speed", "5"))
    assert c.pump(2.0, lambda: c.obs.last_pos is not None)
    assert not c.armed and c.obs.last_pos.z == pytest.approx(0.0)
    c.set_mode("OFFBOARD")      # accepted on the ground even without a stream (PX4 does)
    assert c.pump(3.0, lambda: c.mode == "OFFBOARD")
    c.command(ARM, 1.0)
    assert c.pump(3.0, lambda: _acks(c, ARM) == [M.MAV_RESULT_TEMPORARILY_REJECTED])
    c.set_mode("POSCTL")
    assert c.pump(3.0, lambda: c.mode == "POSCTL")
    c.command(ARM, 1.0)
    assert c.pump(3.0, lambda: c.armed)
    t_arm = c.t_s
    assert c.pump(20.0, lambda: not c.armed)      # no takeoff: disarms after 10 s
    assert c.t_s - t_arm == pytest.approx(10.0, abs=1.2)


def test_takeoff_and_land_commands(tmp_path, stub_factory, mav_client):
    c = mav_client
    # 5 x, not 20 x: at 20 x (1,000 datagrams a second) a client slowed by a loaded machine
    # fell behind its socket's buffer and lost a HEARTBEAT (seen once: disarm seen at 12 s)
    _start(tmp_path, stub_factory, c, {"start_airborne": False},
           extra=("--lockstep", "--speed", "5"))
    c.command(ARM, 1.0)
    assert c.pump(3.0, lambda: c.armed and c.obs.last_pos is not None)
    c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 2.0)
    assert c.pump(10.0, lambda: c.mode == "LOITER" and c.obs.last_pos.z < -1.9)
    c.command(M.MAV_CMD_NAV_LAND)
    assert c.pump(15.0, lambda: not c.armed)
    assert c.obs.last_pos.z == pytest.approx(0.0, abs=0.02)
    c.command(31999)
    assert c.pump(2.0, lambda: (31999, M.MAV_RESULT_UNSUPPORTED) in c.obs.acks)


@pytest.mark.parametrize("frame", [M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED])
def test_velocity_and_yaw_rate_in_both_frames(tmp_path, stub_factory, mav_client, frame):
    c = mav_client
    _start(tmp_path, stub_factory, c)
    _into_offboard(c)
    # BODY_NED: 1 m/s forward along the nose (yaw -20 deg); LOCAL_NED: 1 m/s east.
    vx, vy = (1.0, 0.0) if frame == M.MAV_FRAME_BODY_NED else (0.0, 1.0)
    c.answer = lambda att: dict(vx=vx, vy=vy, vz=0.0, yaw_rate=0.0, frame=frame)
    c.pump(0.3)
    p0, t0 = c.obs.last_pos, c.t_s
    c.pump(2.0, lambda: c.t_s > t0 + 2.0)
    p1, t1 = c.obs.last_pos, c.t_s
    dn, de = p1.x - p0.x, p1.y - p0.y
    if frame == M.MAV_FRAME_BODY_NED:
        yaw = -math.radians(20)
        assert (dn, de) == pytest.approx(((t1 - t0) * math.cos(yaw), (t1 - t0) * math.sin(yaw)),
                                         abs=0.03)
    else:
        assert (dn, de) == pytest.approx((0.0, t1 - t0), abs=0.03)
    assert p1.z == pytest.approx(-2.0, abs=1e-6)
    # yaw rate honoured
    c.answer = lambda att: dict(vx=vx, vy=vy, yaw_rate=0.2, frame=frame)
    c.pump(0.3)
    y0, t0 = c.obs.last_att.yaw, c.t_s
    c.pump(2.0, lambda: c.t_s > t0 + 1.0)
    dyaw = (c.obs.last_att.yaw - y0 + math.pi) % (2 * math.pi) - math.pi
    assert dyaw / (c.t_s - t0) == pytest.approx(0.2, abs=0.01)
    assert c.pump(2.0, lambda: c.obs.last_echo is not None)
    assert c.obs.last_echo.coordinate_frame == M.MAV_FRAME_LOCAL_NED


def test_yaw_masked_is_ignored_and_yaw_rate_alone_is_dropped(tmp_path, stub_factory, mav_client):
    c = mav_client
    _start(tmp_path, stub_factory, c)
    _into_offboard(c)
    # yaw given but masked (and yaw rate masked too): the nose must not move
    mask = VEL_YAWRATE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    c.answer = lambda att: dict(yaw=1.5, yaw_rate=1.0, type_mask=mask)
    y0 = c.obs.last_att.yaw
    c.pump(1.0)
    assert c.obs.last_att.yaw == pytest.approx(y0, abs=1e-9)
    # yaw rate only: invalid, dropped, and does not count as proof of life
    only_rate = 0xFFF & ~M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    c.answer = lambda att: dict(yaw_rate=0.5, type_mask=only_rate)
    assert c.pump(10.0, lambda: c.mode == "RTL")
    assert c.pump(2.0, lambda: any("SET_POSITION_TARGET_LOCAL_NED invalid" in t
                                   for t in c.obs.texts))


def test_other_system_setpoints_ignored(tmp_path, stub_factory, mav_client):
    c = mav_client
    _start(tmp_path, stub_factory, c)
    _into_offboard(c)
    c.answer = lambda att: dict(vx=1.0, target_system=7)
    p0 = c.obs.last_pos
    assert c.pump(10.0, lambda: c.mode == "RTL")   # not proof of life: loss failsafe
    assert abs(c.obs.last_pos.x - p0.x) < 0.05


def test_garbage_on_the_socket_is_counted_not_fatal(tmp_path, stub_factory, mav_client):
    c = mav_client
    proc = _start(tmp_path, stub_factory, c)
    good = c.conn.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(
        c.conn.mav)
    rnd = os.urandom(300)
    for data in (rnd, good[:7], b"\xfd" * 40, good):
        c.send_raw(data)
    c.setpoint(0, vx=math.nan, vy=math.nan, vz=math.nan)   # NaN fields
    c.pump(1.0)
    assert proc.proc.poll() is None
    c.pump(0.5)
    summary = proc.stop()
    assert "bad packets" in summary and proc.proc.returncode == 0


def test_same_seed_same_truth(tmp_path, stub_factory, mav_client):
    sim = {"bearing_noise_deg": 1.0, "dropout": 0.1, "seed": 3}
    files = []
    for k in range(2):
        truth = tmp_path / f"truth{k}.csv"
        path = write_yaml(tmp_path, case1(sim=sim), f"s{k}.yaml")
        proc = stub_factory(path, "--lockstep", "--duration-s", "3", "--truth", str(truth))
        proc.proc.wait(timeout=60)
        proc.stop()
        files.append(truth.read_text())
    assert files[0] == files[1] and files[0].count("\n") > 100


def test_bad_sim_values_exit_2(tmp_path):
    from tests.helpers import run_cli

    for sim, key in (({"dropout": 2}, "sim.dropout"), ({"bogus": 1}, "sim.bogus"),
                     ({"offboard_loss_action": "explode"}, "sim.offboard_loss_action"),
                     ({"telemetry_rate_hz": 33}, "sim.telemetry_rate_hz")):
        r = run_cli(str(write_yaml(tmp_path, case1(sim=sim))), module="sitl_stub")
        assert r.returncode == 2 and key in r.stderr and "Traceback" not in r.stderr
    r = run_cli(str(write_yaml(tmp_path, "a: [", "bad.yaml")), module="sitl_stub")
    assert r.returncode == 2 and "not valid YAML" in r.stderr
    doc = case1(sensor={"source": "udp_json", "url": "tcp:127.0.0.1:5760"})
    r = run_cli(str(write_yaml(tmp_path, doc, "tcp.yaml")), module="sitl_stub")
    assert r.returncode == 2 and "sensor.url" in r.stderr and "Traceback" not in r.stderr


def test_streams_switched_off_start_on_a_set_message_interval(tmp_path, stub_factory, mav_client):
    """``sim.streams_off``: no ATTITUDE nor LOCAL_POSITION_NED until the client asks with
    MAV_CMD_SET_MESSAGE_INTERVAL (ACCEPTED), and ATTITUDE stops again on interval -1."""
    c = mav_client
    setint = M.MAV_CMD_SET_MESSAGE_INTERVAL
    _start(tmp_path, stub_factory, c, sim={"streams_off": ["ATTITUDE", "LOCAL_POSITION_NED"]},
           extra=("--speed", "10"))
    c.pump(0.3)
    assert c.obs.last_att is None and c.obs.last_pos is None and c.obs.landing
    c.command(setint, M.MAVLINK_MSG_ID_ATTITUDE, 20000)
    assert c.pump(2.0, lambda: c.obs.last_att is not None)
    assert c.obs.last_pos is None                    # asked for one only
    c.command(setint, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 33333)
    assert c.pump(2.0, lambda: c.obs.last_pos is not None)
    c.command(setint, M.MAVLINK_MSG_ID_ATTITUDE, -1)
    c.pump(0.3)
    last = c.obs.last_att.time_boot_ms
    c.pump(0.3)
    assert c.obs.last_att.time_boot_ms == last       # off again
    c.command(setint, 4242, 10000)                   # no message has that id
    c.command(setint, M.MAVLINK_MSG_ID_HEARTBEAT, 500000)
    c.pump(2.0, lambda: len(_acks(c, setint)) == 6)      # (a loaded machine answers late)
    # PX4 (mavlink_receiver.cpp set_message_interval): an unknown id and HEARTBEAT fail
    # (the first is _start's CURRENT_MODE)
    assert _acks(c, setint) == [M.MAV_RESULT_ACCEPTED] * 4 + [M.MAV_RESULT_FAILED] * 2


def test_lockstep_stops_waiting_for_a_companion_that_went_quiet(tmp_path, stub_factory,
                                                               mav_client):
    """A client answers every tick for 1 s of sim time, then nothing: the stub waits out
    DISENGAGE_AFTER_S of graces (10 of 50 ms), then runs at --speed (PX4's loss failsafe
    still fires). Waiting at every tick until the stream counted as lost would be about 50
    timeouts."""
    from sitl_stub.server import DISENGAGE_AFTER_S

    c = mav_client
    c.answer = lambda att: {} if att.time_boot_ms <= 1000 else None
    proc = _start(tmp_path, stub_factory, c)
    c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)   # OFFBOARD
    assert c.pump(20.0, lambda: c.t_s > 3.0)
    assert c.mode == "LOITER" and c.armed            # the failsafe fired: the stream stopped
    summary = proc.stop()
    timeouts = int(summary.rsplit("lockstep waits timed out ", 1)[1].split()[0])
    waits = round(DISENGAGE_AFTER_S / 0.05)          # the default --lockstep-grace-s
    assert waits <= timeouts <= waits + 5, summary


def test_a_datagram_is_a_unit_for_the_stub(tmp_path, stub_factory, mav_client):
    """A datagram ending in the start of a frame does not eat the next one: the command
    after it is answered."""
    c = mav_client
    _start(tmp_path, stub_factory, c)
    enc = M.MAVLink(None, srcSystem=42, srcComponent=191)
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
    frame = bytes(cmd.pack(enc))
    for k in range(5):
        c.send_raw(frame[: 5 + k])                  # the start of a frame, then nothing
        c.send_raw(frame)
    assert c.pump(3.0, lambda: len(_acks(c, M.MAV_CMD_USER_1)) == 5)


def test_in_lockstep_the_slow_streams_follow_the_tick_in_a_datagram_of_their_own(tmp_path):
    """In lockstep, while a companion answers, the tick's datagram carries the bearings,
    position, attitude and the mode (what it needs before it answers); GLOBAL_POSITION_INT,
    SYS_STATUS and the other slow streams follow in a datagram of their own, framed while
    it answers. Until it answers (and in real time) every stream rides in the tick's."""
    import socket

    from pymavlink.dialects.v20 import development as DEV

    from tests.mavclient import VEL_YAWRATE, StubProcess

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    proc = StubProcess(write_yaml(tmp_path, case1()), sock.getsockname()[1], "--lockstep",
                       "--speed", "5")
    parser = DEV.MAVLink(None)
    me = M.MAVLink(None, srcSystem=42, srcComponent=191)
    try:
        quiet, answered = [], []
        while len(answered) < 300:
            data, addr = sock.recvfrom(65535)
            if not quiet:                # CURRENT_MODE at the tick rate, as a companion asks
                sock.sendto(bytes(M.MAVLink_command_long_message(
                    1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, DEV.MAVLINK_MSG_ID_CURRENT_MODE,
                    20_000, 0, 0, 0, 0, 0).pack(me)), addr)
            msgs = parser.parse_buffer(data) or ()
            (quiet if len(quiet) < 150 else answered).append([m.get_type() for m in msgs])
            for m in msgs:
                if len(quiet) >= 150 and m.get_type() == "ATTITUDE":    # answer each tick
                    sock.sendto(bytes(M.MAVLink_set_position_target_local_ned_message(
                        m.time_boot_ms, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_YAWRATE, 0.0, 0.0,
                        0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(me)), addr)
    finally:
        proc.stop()
        sock.close()
    slow = {"GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION"}
    ticks = [g for g in quiet if "ATTITUDE" in g]
    assert sum("GLOBAL_POSITION_INT" in g for g in ticks) > 0.9 * len(ticks)
    grams = answered[50:]                # engaged by then
    ticks = [g for g in grams if "ATTITUDE" in g]
    assert len(ticks) > 100 and all("LANDING_TARGET" in g and "LOCAL_POSITION_NED" in g
                                    for g in ticks)
    assert not any(slow & set(g) for g in ticks)
    # CURRENT_MODE is sent when PX4's vehicle_status was (2 Hz): always with a tick
    modes = [g for g in grams if "CURRENT_MODE" in g]
    assert len(modes) >= 2 and all("ATTITUDE" in g for g in modes)
    after = [b for a, b in zip(grams, grams[1:], strict=False) if "ATTITUDE" in a]
    assert sum("GLOBAL_POSITION_INT" in g for g in after) > 0.9 * len(after)
