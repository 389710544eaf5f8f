"""QGroundControl's connection sequence against the stub's ``--gcs`` link, performed as QGC
does it (src/Vehicle/InitialConnectStateMachine.cc and the managers it drives, read in
mavlink/qgroundcontrol; summarised in docs/stub-conformance.md): AUTOPILOT_VERSION by
MAV_CMD_REQUEST_MESSAGE (the message within 1 s of an ACCEPTED ack), the standard modes
and component metadata (refused: QGC moves on), the parameter download (PARAM_REQUEST_LIST,
then PARAM_REQUEST_READ by index for any missing), the mission, fence and rally downloads
(MISSION_REQUEST_LIST per type, MISSION_ACK on a count of 0), ArduPilot's stream requests;
then the vehicle on the map: GLOBAL_POSITION_INT at home, moving as the scenario flies."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time

import pytest
import yaml

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from tests.helpers import ROOT, free_udp_port  # noqa: E402
from tests.mavclient import VEL_YAWRATE, Client  # noqa: E402

HOME = {"px4": (47.397742, 8.545594), "ardupilot": (-35.363261, 149.165230)}
ACK_TO_MESSAGE_S = 1.0          # RequestMessageCoordinator: the message within 1 s of the ACK
#: messages QGC asks for that pymavlink's common dialect does not have yet (MAVLink
#: development.xml / common.xml of 2024-): AVAILABLE_MODES, COMPONENT_INFORMATION,
#: COMPONENT_METADATA
MSG_ID_AVAILABLE_MODES = 435
MSG_ID_COMPONENT_INFORMATION = 395
MSG_ID_COMPONENT_METADATA = 397


class Qgc:
    """QGC's side of the link, as its managers behave (sysid 255, compid 190)."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=M.MAV_COMP_ID_MISSIONPLANNER,
                                               dialect="common")
        self.log: list = []

    def recv(self, timeout_s: float, cond):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            self.log.append((time.monotonic(), msg))
            if msg.get_type() == "HEARTBEAT" or not hasattr(self, "_hb"):
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                             M.MAV_STATE_ACTIVE)
                self._hb = True
            if cond(msg):
                return msg
        return None

    def drain(self, mtype: str):
        """The newest ``mtype`` of what queued up while we did not read (None: none)."""
        got = None
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return got
            if msg.get_type() == mtype:
                got = msg

    def latest(self, mtype: str, timeout_s: float = 2.0):
        """The newest ``mtype`` after draining what queued up while we did not read."""
        return self.drain(mtype) or self.recv(timeout_s, lambda m: m.get_type() == mtype)

    def request_message(self, msg_id: int, *params: float):
        """MAV_CMD_REQUEST_MESSAGE as RequestMessageCoordinator does it: (ACK result, the
        message or None, s from the ACK to the message)."""
        self.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, *params,
                                        *(0,) * (6 - len(params)))
        ack = got = None
        t_ack = t_msg = None
        end = time.monotonic() + 5.0
        while time.monotonic() < end and (ack is None or (ack.result == M.MAV_RESULT_ACCEPTED
                                                           and got is None)):
            msg = self.recv(0.1, lambda m: (m.get_type() == "COMMAND_ACK"
                                             and m.command == M.MAV_CMD_REQUEST_MESSAGE)
                            or m.get_msgId() == msg_id)
            if msg is None:
                continue
            if msg.get_type() == "COMMAND_ACK":
                ack, t_ack = msg, time.monotonic()
            else:
                got, t_msg = msg, time.monotonic()
        dt = None if t_ack is None or t_msg is None else t_msg - t_ack
        return (None if ack is None else ack.result), got, dt


@pytest.fixture(params=["px4", "ardupilot"])
def stub_and_qgc(request, tmp_path):
    personality = request.param
    doc = yaml.safe_load((ROOT / "config" / "px4_sih.yaml").read_text())
    doc["sim"] = {"autopilot": personality, "start_airborne": True}
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(doc))
    companion = Client()                     # the companion's link, flying the scenario
    gcs_port = free_udp_port()
    qgc = Qgc(gcs_port)
    proc = subprocess.Popen([sys.executable, "-m", "sitl_stub", str(path), "--connect",
                             f"udpout:127.0.0.1:{companion.port}", "--gcs",
                             f"udpout:127.0.0.1:{gcs_port}"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        yield personality, qgc, companion
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
        qgc.conn.close()
        companion.close()


def test_qgroundcontrols_connection_sequence_completes(stub_and_qgc):
    personality, qgc, _companion = stub_and_qgc
    hb = qgc.recv(10.0, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
    assert hb is not None and hb.autopilot == (M.MAV_AUTOPILOT_PX4 if personality == "px4"
                                               else M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    # 0. AUTOPILOT_VERSION: ACCEPTED, and the message within 1 s of the ack
    result, version, dt = qgc.request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert result == M.MAV_RESULT_ACCEPTED and version is not None
    assert dt is not None and dt <= ACK_TO_MESSAGE_S
    cap = version.capabilities
    for need in (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2, M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                 M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT):
        assert cap & need
    assert bool(cap & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) == (personality == "px4")
    # 1-2. standard modes, component metadata: refused at once (QGC then goes on)
    for msg_id in (MSG_ID_AVAILABLE_MODES, MSG_ID_COMPONENT_METADATA,
                   MSG_ID_COMPONENT_INFORMATION):
        result, _msg, _dt = qgc.request_message(msg_id, 1)
        assert result in (M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED, M.MAV_RESULT_UNSUPPORTED)
    # 3. parameters: the list, every index once, then a read by index for one of them
    qgc.conn.mav.param_request_list_send(1, M.MAV_COMP_ID_ALL)
    values = {}
    count = None
    while True:
        msg = qgc.recv(3.0, lambda m: m.get_type() == "PARAM_VALUE")
        if msg is None:
            break
        count = msg.param_count
        values[msg.param_index] = msg.param_id
        if len(values) == count:
            break
    assert count and sorted(values) == list(range(count))
    qgc.conn.mav.param_request_read_send(1, 1, b"", 0)
    again = qgc.recv(3.0, lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == 0)
    assert again is not None and again.param_id == values[0]
    # 4-6. mission, fence, rally (PlanManager): a count of 0 of the asked type, then our ack
    for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                         M.MAV_MISSION_TYPE_RALLY):
        qgc.conn.mav.mission_request_list_send(1, 1, mission_type)
        count_msg = qgc.recv(1.5, lambda m: m.get_type() == "MISSION_COUNT")
        assert count_msg is not None and count_msg.count == 0
        assert count_msg.mission_type == mission_type
        qgc.conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    # ArduPilot: APMFirmwarePlugin asks for the stream groups, and home and landed state
    if personality == "ardupilot":
        for group in (M.MAV_DATA_STREAM_RAW_SENSORS, M.MAV_DATA_STREAM_EXTENDED_STATUS,
                      M.MAV_DATA_STREAM_RC_CHANNELS, M.MAV_DATA_STREAM_POSITION,
                      M.MAV_DATA_STREAM_EXTRA1, M.MAV_DATA_STREAM_EXTRA2,
                      M.MAV_DATA_STREAM_EXTRA3):
            qgc.conn.mav.request_data_stream_send(1, 1, group, 4, 1)
        for msg_id in (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
            qgc.conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                           1e6, 0, 0, 0, 0, 0)
    # the vehicle on the map, at home, and its home
    lat0, lon0 = HOME[personality]
    pos = qgc.recv(5.0, lambda m: m.get_type() == "GLOBAL_POSITION_INT")
    assert pos is not None
    assert pos.lat / 1e7 == pytest.approx(lat0, abs=1e-4)
    assert pos.lon / 1e7 == pytest.approx(lon0, abs=1e-4)
    home = qgc.recv(5.0, lambda m: m.get_type() == "HOME_POSITION")
    assert home is not None and home.latitude / 1e7 == pytest.approx(lat0, abs=1e-6)
    state = qgc.recv(5.0, lambda m: m.get_type() == "EXTENDED_SYS_STATE")
    assert state is not None and state.landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_the_map_shows_the_vehicle_flying_the_scenario(stub_and_qgc):
    """The companion's link flies a velocity north; QGC's GLOBAL_POSITION_INT follows it."""
    personality, qgc, companion = stub_and_qgc
    if personality == "ardupilot":
        qgc.recv(5.0, lambda m: m.get_type() == "HEARTBEAT")
        qgc.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1)
    first = qgc.recv(10.0, lambda m: m.get_type() == "GLOBAL_POSITION_INT")
    assert first is not None
    companion.answer = lambda att: dict(vx=1.0, type_mask=VEL_YAWRATE)
    # the companion answers ATTITUDE ticks; ArduPilot sends them only when asked (and a
    # udpin link knows where to send once it has heard the stub)
    assert companion.pump(5.0, lambda: companion.obs.last_hb is not None)
    companion.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20000)
    companion.pump(1.0)
    if personality == "px4":
        companion.set_mode("OFFBOARD")
    else:
        companion.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          {v: k for k, v in mavutil.mode_mapping_acm.items()}["GUIDED"], 0)
    last = first
    for _ in range(40):        # QGC reads all the time: a reader that waits 4 s finds its
        companion.pump(0.1)    # socket's buffer full of old datagrams, the new ones dropped
        last = qgc.drain("GLOBAL_POSITION_INT") or last
    north_m = (last.lat - first.lat) / 1e7 * math.pi / 180.0 * 6371000.0
    assert north_m > 1.5                     # flew north, on the map too
    assert last.vx > 50                      # cm/s


def test_simulate_sends_the_flight_to_a_ground_station(tmp_path):
    """``simulate --gcs URL``: the stub's second link (QGC's UDP 14550 in the README)."""
    gcs_port = free_udp_port()
    qgc = Qgc(gcs_port)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "companion", "simulate",
                                 str(ROOT / "config" / "paper_case1.yaml"), "--json", "--gcs",
                                 f"udpout:127.0.0.1:{gcs_port}"], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen = set()
        qgc.recv(60.0, lambda m: seen.add(m.get_type()) or {"HEARTBEAT", "GLOBAL_POSITION_INT",
                                                              "HOME_POSITION"} <= seen)
        out, _err = proc.communicate(timeout=120)
        assert proc.returncode == 0 and '"outcome": "completed"' in out
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "HOME_POSITION"} <= seen
    finally:
        qgc.conn.close()
