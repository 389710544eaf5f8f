# Charter: the stub's I/O loop. Owns the MAVLink socket and the clock (lockstep or real
# time), steps the vehicle, autopilot and sensor, sends telemetry, answers commands, writes
# the ground-truth CSV. Everything it decides is delegated to the pure modules.
"""The SITL stub's MAVLink endpoint and simulation loop."""

from __future__ import annotations

import collections
import contextlib
import json
import math
import os
import select
import socket
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402
from pymavlink.dialects.v20 import development as DEV  # noqa: E402  (CURRENT_MODE)

from sitl_stub.ardupilot import ArduCopter  # noqa: E402
from sitl_stub.autopilot import FORCE_DISARM_MAGIC, LOSS_ACTION_PARAM, Autopilot  # noqa: E402
from sitl_stub.config import StubScenario  # noqa: E402
from sitl_stub.errors import StubConfigError  # noqa: E402
from sitl_stub.estimator import Estimator  # noqa: E402
from sitl_stub.sensor import BeaconSensor  # noqa: E402
from sitl_stub.services import (  # noqa: E402
    ARDUPILOT_PARAMS,
    PX4_PARAMS,
    Home,
    Params,
    autopilot_version,
    extended_sys_state,
    global_position_fields,
    home_position,
    mission_ack,
    mission_count,
)
from sitl_stub.vehicle import PointMass, VelocityCommand  # noqa: E402
from sitl_stub.wire import FrameEncoder, check_signature, split_setpoints  # noqa: E402

SYSTEM_ID = 1
COMPONENT_ID = 1
SENSOR_COMPONENT_ID = M.MAV_COMP_ID_CAMERA
#: lockstep: how long a tick is waited for before the companion's answer period is known
UNKNOWN_PERIOD_GRACE_S = 0.005
#: lockstep: after this much wall time of grace waits in a row without an answer the
#: companion is taken to have stopped answering (an ArduCopter taking off: no setpoints
#: then), and time runs at ``speed`` until its next answer instead of a grace wait at every
#: tick. Long enough that a companion merely paused (by the machine: tens of ms) is waited
#: for, at a grace per tick, as before
DISENGAGE_AFTER_S = 0.5
#: the streams besides the tick's (ATTITUDE, LOCAL_POSITION_NED, set by sim.telemetry_rate_hz
#: and sim.position_rate_hz), by default rate (Hz) on the companion's link. PX4: its onboard
#: link (mavlink/mavlink_main.cpp configure_streams_to_default, MAVLINK_MODE_ONBOARD; PX4
#: SITL's 14540 link is "-m onboard"). ArduCopter: every SRn_ rate defaults to 0
#: (GCS_MAVLink/GCS_MAVLink_Parameters.cpp), so only HEARTBEAT comes unasked
SLOW_STREAMS_HZ = {
    "px4": {"SYS_STATUS": 5.0, "GLOBAL_POSITION_INT": 50.0, "HOME_POSITION": 0.5,
            "EXTENDED_SYS_STATE": 5.0, "POSITION_TARGET_LOCAL_NED": 10.0,
            "CURRENT_MODE": 0.5},
    "ardupilot": {"SYS_STATUS": 0.0, "GLOBAL_POSITION_INT": 0.0, "HOME_POSITION": 0.0,
                  "EXTENDED_SYS_STATE": 0.0, "POSITION_TARGET_LOCAL_NED": 0.0,
                  "CURRENT_MODE": 0.5},
}
#: ArduPilot does not know CURRENT_MODE (SET_MESSAGE_INTERVAL for it: DENIED)
PX4_ONLY_STREAMS = ("CURRENT_MODE",)
#: PX4's vehicle_status, which CURRENT_MODE reports, is published at 2 Hz and at once on a
#: mode change (Commander.cpp); the stream sends only when it was (CURRENT_MODE.hpp)
STATUS_PERIOD_S = 0.5
#: the slow streams framed with the tick in lockstep (the mode: a companion must know it
#: before it answers); the rest go out in a datagram after the tick's, framed while it
#: answers. In real time every stream rides in the tick's datagram: a reader that falls
#: behind (a loaded test client) must not have twice the datagrams to keep up with
WITH_TICK_STREAMS = ("CURRENT_MODE",)
TICK_STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED")
#: the type_mask of the autopilot's own target in POSITION_TARGET_LOCAL_NED: position and
#: velocity, no acceleration or yaw
MASK_OWN_TARGET = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                   | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
#: message id -> stream name, for MAV_CMD_SET_MESSAGE_INTERVAL and MAV_CMD_REQUEST_MESSAGE
STREAM_IDS = {getattr(DEV, f"MAVLINK_MSG_ID_{name}"): name
              for name in (*TICK_STREAMS, *SLOW_STREAMS_HZ["px4"])}
#: ArduPilot's stream groups, the stub's messages in them (GCS_MAVLink/GCS_Common.cpp and
#: ArduCopter/GCS_MAVLink_Copter.cpp STREAM_ tables: EXTENDED_STATUS has SYS_STATUS,
#: POSITION has LOCATION and LOCAL_POSITION, EXTRA1 has ATTITUDE)
DATA_STREAM_GROUPS = {M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
                      M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
                      M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",)}
TRUTH_FIELDS = ("t_s", "north_m", "east_m", "down_m", "yaw_deg", "vn_m_s", "ve_m_s", "vd_m_s",
                "mode", "armed", "sp_frame", "sp_type_mask", "sp_vx_m_s", "sp_vy_m_s",
                "sp_vz_m_s", "sp_z_m", "sp_yaw_rate_rad_s", "clearance_m", "heading_deg",
                # what the autopilot believes and reports (sim.vehicle's estimate errors)
                "est_north_m", "est_east_m", "est_vn_m_s", "est_ve_m_s", "est_yaw_deg",
                # the horizontal velocity its controller wants (NED), the setpoint's or its own
                "ap_vn_m_s", "ap_ve_m_s")
#: a truth row: time, truth, mode, armed, the setpoint's seven columns, then the rest
_TRUTH_ROW = "%.4f," + "%.9g," * 7 + "%s,%d,%s," + ",".join(["%.9g"] * 9) + "\r\n"


def parse_stream(mav, data: bytes) -> list:
    """pymavlink's parser on a byte stream (TCP, serial), resynchronised after a bad frame.

    pymavlink, robust or not, skips the length a frame claims when its CRC (or its length,
    or its flags) is bad: a flipped length byte or a stray start byte swallows the good
    frames after it. Here such a frame gives back all its bytes but the first, so the search
    for the next start byte resumes just after it and only the bad frame is lost (one
    BAD_DATA for it; garbage between frames is one "Bad prefix" BAD_DATA, as before).
    """
    out = []
    m = mav.parse_char(data)
    while m is not None:
        out.append(m)
        if m.get_type() == "BAD_DATA" and not m.reason.startswith("Bad prefix") and (
                "signature" not in m.reason):         # a bad signature: the length was good
            bad = bytes(m.data)
            mav.buf = bytearray(bad[1:]) + mav.buf[mav.buf_index:]
            mav.buf_index = 0
            mav.expected_length = M.HEADER_LEN_V1 + 2
        m = mav.parse_char(b"")
    return out


class _Datagram:
    """pymavlink's output file: collects packets and sends them as one UDP datagram.

    PX4 batches its UDP output the same way; a receiver must parse every packet of a
    datagram. ``flush`` sends what is pending (also when ``limit_bytes`` would be exceeded).
    """

    def __init__(self, conns, limit_bytes: int = 1200):
        self.conns = conns          # every peer link gets every datagram
        self.limit_bytes = limit_bytes
        self.parts: list[bytes] = []
        self.size = 0

    def write(self, buf: bytes) -> None:
        if self.size + len(buf) > self.limit_bytes:
            self.flush()
        self.parts.append(buf)
        self.size += len(buf)

    def flush(self) -> None:
        if self.parts:
            data = b"".join(self.parts)
            for conn in self.conns:
                conn.write(data)
            self.parts.clear()
            self.size = 0


@dataclass
class Stats:
    """Counters reported at exit."""

    ticks: int = 0
    setpoints: int = 0
    dropped_setpoints: int = 0
    bad_packets: int = 0
    unknown_messages: int = 0
    lockstep_timeouts: int = 0


class Stub:
    """One simulated vehicle on one MAVLink link.

    Parameters
    ----------
    scenario : StubScenario
    url : str
        pymavlink connection string (default udpout:127.0.0.1:14540).
    lockstep : bool
        Advance simulated time only once the companion has answered the latest tick.
    speed : float
        Real-time factor when not in lockstep (or before a stream exists).
    grace_s : float
        Lockstep: wall-clock wait for an answer before time advances anyway.
    truth_path : str or None
        CSV file for the ground truth.
    duration_s : float or None
        Stop after this much simulated time.
    spin_s : float
        Lockstep: busy-wait (yielding the CPU) this long for the answer before blocking.
    gcs_url : str or None
        A second link, for a ground station (PX4 SITL talks to 14540 and 14550): it gets
        everything the stub sends, and its commands are handled like the companion's.
    """

    def __init__(self, scenario: StubScenario, url: str, lockstep: bool = False,
                 speed: float = 1.0, grace_s: float = 0.05, truth_path: str | None = None,
                 duration_s: float | None = None, spin_s: float = 0.0,
                 gcs_url: str | None = None):
        self.sc = scenario
        self.spin_s = min(spin_s, grace_s)
        sim = scenario.sim
        self.lockstep = lockstep
        self.speed = speed
        self.grace_s = grace_s
        self.duration_s = duration_s
        self.dt = 1.0 / sim.physics_rate_hz
        self.tel_every = round(sim.physics_rate_hz / sim.telemetry_rate_hz)
        self.tel_dt = 1.0 / sim.telemetry_rate_hz
        self.pos_dt = 1.0 / (sim.position_rate_hz or sim.telemetry_rate_hz)
        self._next_pos_t = self.tel_dt       # the first tick
        self.sens_every = round(sim.physics_rate_hz / sim.sensor_rate_hz)
        self.personality = sim.autopilot
        #: slow streams: name -> [period_s (0: off), next due sim time]
        self.slow = {name: [1.0 / hz if hz > 0 else 0.0, 0.0]
                     for name, hz in SLOW_STREAMS_HZ[sim.autopilot].items()}
        # the same slots as (name, slot): all of them, and split by the datagram that
        # carries them in lockstep
        self._slow_all = list(self.slow.items())
        self._slow_with_tick = [(k, v) for k, v in self._slow_all if k in WITH_TICK_STREAMS]
        self._slow_after_tick = [(k, v) for k, v in self._slow_all
                                 if k not in WITH_TICK_STREAMS]
        self.home = Home(*sim.home)
        self.hb_every = round(sim.physics_rate_hz)
        start = list(scenario.start_ned_m)
        start[0] += sim.start_offset_ne_m[0]
        start[1] += sim.start_offset_ne_m[1]
        if not sim.start_airborne:
            start[2] = 0.0
        model = sim.vehicle
        self.vehicle = PointMass(start, scenario.start_yaw_rad,
                                 sim.velocity_tau_s or model.velocity_tau_s,
                                 math.radians(sim.max_yaw_rate_deg_s), model.max_accel_m_s2)
        self.est = Estimator(model, sim.seed)
        self._ap_vel_ne = (math.nan, math.nan)   # last horizontal velocity the autopilot wanted
        self._ideal = model.ideal         # then the truth is the estimate: no conversion
        #: the vehicle answers its commands this many physics steps late (its dead time)
        self._late = collections.deque([VelocityCommand((0.0, 0.0, 0.0), 0.0)]
                                       * round(model.dead_time_s / self.dt))
        personality = ArduCopter if sim.autopilot == "ardupilot" else Autopilot
        self.ap = personality(start if sim.start_airborne else scenario.start_ned_m,
                              sim.start_airborne, loss_timeout_s=sim.offboard_loss_timeout_s,
                              loss_action=sim.offboard_loss_action, resume=sim.offboard_resume,
                              refuse_arming=sim.refuse_arming)
        if not sim.start_airborne:
            self.ap.home = tuple(start)
            self.ap.hold_pos = list(start)
        self.sensor = BeaconSensor(scenario.beacons, math.radians(sim.sensor_fov_deg),
                                   math.radians(sim.bearing_noise_deg), sim.dropout,
                                   sim.failed_beacons, sim.beacon_failures,
                                   sim.sensor_latency_ms / 1000.0, sim.sensor_blackout, sim.seed,
                                   sim.sensor_range_m, sim.sensor_max_targets,
                                   sim.misread_probability)
        self.conn = mavutil.mavlink_connection(url, source_system=SYSTEM_ID,
                                               source_component=COMPONENT_ID, dialect="common")
        self.conn.mav.robust_parsing = True
        if sim.signing_key is not None:
            # signs all it sends on the companion's link; rejects what arrives unsigned
            # (but RADIO_STATUS), signed with another key, or replayed (BAD_DATA)
            self.conn.setup_signing(sim.signing_key, sign_outgoing=True, link_id=0,
                                    allow_unsigned_callback=lambda _mav, msg_id: (
                                        msg_id == M.MAVLINK_MSG_ID_RADIO_STATUS))
            state = self.conn.mav.signing     # the signature first, then the timestamp
            self.conn.mav.check_signature = lambda buf, sys_id, comp_id: check_signature(
                state, buf, sys_id, comp_id)
        self.links = [self.conn]
        if gcs_url:
            gcs = mavutil.mavlink_connection(gcs_url, source_system=SYSTEM_ID,
                                             source_component=COMPONENT_ID, dialect="common")
            gcs.mav.robust_parsing = True
            self.links.append(gcs)
        self._link_of = {link.port: link for link in self.links}
        self.out = _Datagram(self.links)
        self.conn.mav.file = self.out
        self.enc = FrameEncoder(self.conn.mav)
        self._side_kind, side_addr = scenario.bearings_to
        self._side = None
        self._side_pending = None
        if side_addr is not None:
            self._side = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM), side_addr)
        self.sock = self.conn.port
        self.step_n = 0
        self.stats = Stats()
        self.last_answer_ms = -1
        self._answered_t_s = -math.inf      # sim time of the companion's last setpoint
        self._missed_s = 0.0                # lockstep grace waited in vain since that answer
        self._gcs_heard = False             # a HEARTBEAT of type GCS came (see flush_text)
        self.streams_off = set(scenario.sim.streams_off)   # until a companion asks for them
        initial = ({"COM_OF_LOSS_T": sim.offboard_loss_timeout_s,
                    "COM_OBL_RC_ACT": LOSS_ACTION_PARAM[sim.offboard_loss_action]}
                   if self.personality == "px4" else {})
        self.params = Params(PX4_PARAMS if self.personality == "px4" else ARDUPILOT_PARAMS,
                             self.personality == "px4", self.ap.set_param, initial)
        self._side_seen_t: float | None = None   # last camera reading sent to its own socket
        self.answer_period_ms = 0       # interval between the companion's last two answers
        self._hb_state = (self.ap.mode, self.ap.armed)
        #: ArduCopter sends a HEARTBEAT at once on a mode change (ArduCopter/mode.cpp); PX4
        #: sends each link one at a fixed 1 Hz, and CURRENT_MODE on a change if asked
        self._hb_on_change = self.personality != "px4"
        self._mode_sent = (-math.inf, -1)     # CURRENT_MODE: (sim time, custom_mode) sent
        self.running = True
        try:
            self._truth_file = open(truth_path, "w", newline="") if truth_path else None  # noqa: SIM115
        except OSError as exc:                # not the links' fault: name --truth
            for link in self.links:
                with contextlib.suppress(OSError):
                    link.close()
            if self._side is not None:
                self._side[0].close()
            raise StubConfigError("--truth", f"cannot write: {exc.strerror or exc}",
                                  truth_path, True) from None
        self._truth = self._truth_file is not None
        if self._truth:
            self._truth_file.write(",".join(TRUTH_FIELDS) + "\r\n")

    @property
    def t_s(self) -> float:
        return self.step_n * self.dt

    @property
    def t_ms(self) -> int:
        return int(round(self.t_s * 1000.0))

    # --- receiving ----------------------------------------------------------------------
    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for datagrams on any link and handle all that arrived."""
        socks = list(self._link_of)
        try:
            ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return
        while ready:
            for sock in ready:
                link = self._link_of[sock]
                try:
                    data = link.recv()
                except OSError:
                    data = b""
                if not data:
                    continue
                try:
                    msgs = (self._parse_datagram(link.mav, data)
                            if isinstance(link, mavutil.mavudp) else parse_stream(link.mav, data))
                except Exception:
                    self.stats.bad_packets += 1
                    msgs = []
                for msg in msgs:
                    try:
                        self.handle(msg)
                    except Exception:
                        self.stats.bad_packets += 1
            self.out.flush()    # the ACKs; STATUSTEXT follows in a datagram of its own,
            ready, _, _ = select.select(socks, [], [], 0.0)    # as autopilots queue it
        if self.ap.messages:
            self.flush_text()
            self.out.flush()

    @staticmethod
    def _parse_datagram(mav, data: bytes) -> list:
        """A datagram's messages, a unit: split into whole good frames by ``wire`` (which
        unpacks the setpoints of an unsigned link, and resynchronises after a bad frame),
        the rest decoded one frame at a time by pymavlink's parser."""
        parts = split_setpoints(data, decode=mav.signing.secret_key is None)
        msgs = []
        for part in parts:
            if part.__class__ is not bytes:
                msgs.append(part)
                continue
            mav.buf, mav.buf_index, mav.have_prefix_error = bytearray(), 0, False
            mav.expected_length = M.HEADER_LEN_V1 + 2
            msgs.extend(mav.parse_buffer(part) or ())
        return msgs

    def handle(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.stats.bad_packets += 1
            return
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system not in (0, SYSTEM_ID):
                return
            # lockstep follows the companion's answers, used by the autopilot or not (an
            # ArduCopter ignores them outside GUIDED)
            self._answered_t_s = self.t_s
            self._missed_s = 0.0
            answered_ms = int(msg.time_boot_ms)
            if answered_ms > self.last_answer_ms:
                if self.last_answer_ms >= 0:
                    self.answer_period_ms = answered_ms - self.last_answer_ms
                self.last_answer_ms = answered_ms
            sp, why = self.ap.parse_setpoint(msg, self.t_s)
            if sp is None:
                self.stats.dropped_setpoints += 1
                if why is not None:
                    self.ap.reject(why, self.est_pos)
                return
            self.stats.setpoints += 1
            self.ap.on_setpoint(sp, self.est_pos)
        elif mtype == "COMMAND_LONG":
            self.command(msg)
        elif mtype == "HEARTBEAT":
            self._gcs_heard = self._gcs_heard or msg.type == M.MAV_TYPE_GCS
        elif mtype in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if msg.target_system in (0, SYSTEM_ID) and msg.target_component in (0, COMPONENT_ID):
                for out in self.params.handle(msg):
                    self.conn.mav.send(out)
        elif mtype in ("MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL", "MISSION_COUNT"):
            # an empty mission, fence and rally (mavlink/mavlink_mission.cpp
            # handle_mission_request_list: MISSION_COUNT 0, the type echoed); a clear or an
            # upload of nothing is accepted, an upload of items is not (no mission storage)
            if msg.target_system not in (0, SYSTEM_ID):
                return
            if mtype == "MISSION_REQUEST_LIST":
                self.conn.mav.send(mission_count(msg))
            elif mtype == "MISSION_CLEAR_ALL" or msg.count == 0:
                self.conn.mav.send(mission_ack(msg))
            else:
                self.conn.mav.send(mission_ack(msg, M.MAV_MISSION_NO_SPACE))
        elif mtype == "REQUEST_DATA_STREAM":
            if self.personality == "ardupilot" and msg.target_system in (0, SYSTEM_ID):
                self.request_data_stream(msg.req_stream_id, msg.req_message_rate,
                                         msg.start_stop)
        elif mtype in ("SYSTEM_TIME", "PING", "TIMESYNC", "MISSION_ACK"):
            return
        else:
            self.stats.unknown_messages += 1

    def command(self, msg) -> None:
        if msg.target_system not in (0, SYSTEM_ID) or msg.target_component not in (0, COMPONENT_ID):
            return
        if msg.get_srcSystem() == SYSTEM_ID and msg.get_srcComponent() == COMPONENT_ID:
            return   # PX4 drops commands that claim to come from itself
        cmd, t, pos = msg.command, self.t_s, self.est_pos
        target = None
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7]
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not math.isfinite(params[0]):
                result = M.MAV_RESULT_DENIED
            else:
                result = self.ap.arm(params[0] >= 0.5, params[1] == FORCE_DISARM_MAGIC, t)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if self.ap.ACKS_MODE_AT_ONCE:
                self.ack(cmd, M.MAV_RESULT_ACCEPTED, msg)   # PX4's MAVLink layer, at once
            target = None
            if all(math.isfinite(p) for p in params[:3]):
                target = self.ap.mode_for(int(params[0]), params[1], params[2])
            if target is None:
                self.ap.say(M.MAV_SEVERITY_WARNING,
                            f"mode {params[1]:g}/{params[2]:g} not supported")
                result = M.MAV_RESULT_UNSUPPORTED
            else:
                result = self.ap.request_mode(target, t, pos)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result = self.ap.takeoff(params[6] if math.isfinite(params[6]) else math.nan, t, pos)
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = self.ap.land(t, pos)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self.set_message_interval(params[0], params[1])
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                      if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else params[0])
            result = self.request_message(msg_id)
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        if (cmd == M.MAV_CMD_DO_SET_MODE and result != M.MAV_RESULT_ACCEPTED
                and target is not None and msg.get_srcComponent() == M.MAV_COMP_ID_MISSIONPLANNER):
            self.ap.reject_text(target)     # PX4: to QGC's component id only (see there)
        self.ack(cmd, result, msg)

    def set_message_interval(self, msg_id: float, interval_us: float) -> int:
        """A stream on at a rate (interval > 0), at its default (0), or off (-1).

        PX4 (mavlink_receiver.cpp set_message_interval): HEARTBEAT and an unknown id are
        FAILED. ArduPilot (GCS_Common.cpp set_message_interval): an unknown id is DENIED,
        HEARTBEAT is a message like the others. ATTITUDE stays at the tick
        (``sim.telemetry_rate_hz``, the stub's clock): only on/off is honoured for it."""
        px4 = self.personality == "px4"
        mid = int(msg_id) if math.isfinite(msg_id) else -1
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if px4 or not math.isfinite(interval_us):
                return M.MAV_RESULT_FAILED if px4 else M.MAV_RESULT_DENIED
            self.hb_every = (round(self.sc.sim.physics_rate_hz) if interval_us == 0 else
                             max(1, round(interval_us * 1e-6 * self.sc.sim.physics_rate_hz))
                             if interval_us > 0 else 0)
            return M.MAV_RESULT_ACCEPTED
        name = STREAM_IDS.get(mid)
        if name in PX4_ONLY_STREAMS and not px4:
            name = None
        if name is None or not math.isfinite(interval_us) or (interval_us < 0 and interval_us
                                                                 != -1):
            return M.MAV_RESULT_FAILED if px4 else M.MAV_RESULT_DENIED
        if name in TICK_STREAMS:
            if interval_us < 0:
                self.streams_off.add(name)
            else:
                self.streams_off.discard(name)
                if name == "LOCAL_POSITION_NED":
                    hz = (1e6 / interval_us if interval_us > 0 else
                          (self.sc.sim.position_rate_hz or self.sc.sim.telemetry_rate_hz))
                    self.pos_dt = max(self.tel_dt, 1.0 / hz)
                    self._next_pos_t = self.t_s + self.tel_dt
            return M.MAV_RESULT_ACCEPTED
        slot = self.slow[name]
        if interval_us < 0:
            slot[0] = 0.0
        else:
            hz = 1e6 / interval_us if interval_us > 0 else SLOW_STREAMS_HZ[self.personality][name]
            slot[0] = max(self.tel_dt, 1.0 / hz) if hz > 0 else 0.0
            slot[1] = self.t_s + self.tel_dt
        return M.MAV_RESULT_ACCEPTED

    def request_data_stream(self, stream_id: int, rate_hz: int, start_stop: int) -> None:
        """ArduPilot's REQUEST_DATA_STREAM (GCS_Param.cpp handle_request_data_stream): a
        stream group's rate, or 0 to stop it (start_stop 0). PX4 ignores the message."""
        if start_stop not in (0, 1):
            return
        names = [n for group, members in DATA_STREAM_GROUPS.items()
                 if stream_id in (group, M.MAV_DATA_STREAM_ALL) for n in members]
        interval_us = 1e6 / rate_hz if start_stop == 1 and rate_hz > 0 else -1
        for name in names:
            mid = next(k for k, v in STREAM_IDS.items() if v == name)
            self.set_message_interval(mid, interval_us)

    def request_message(self, msg_id: float) -> int:
        """MAV_CMD_REQUEST_MESSAGE: the message once, sent before the ACK (PX4
        mavlink_receiver.cpp handle_request_message_command; ArduPilot GCS_Common.cpp
        handle_command_request_message). One the stub cannot send: PX4 DENIED, ArduPilot
        FAILED."""
        mid = int(msg_id) if math.isfinite(msg_id) else -1
        out = None
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            out = autopilot_version(self.personality)
        elif mid in STREAM_IDS and STREAM_IDS[mid] not in TICK_STREAMS:
            out = self.slow_message(STREAM_IDS[mid])
        if out is None:
            return M.MAV_RESULT_DENIED if self.personality == "px4" else M.MAV_RESULT_FAILED
        self.conn.mav.send(out)
        return M.MAV_RESULT_ACCEPTED

    def _global_position(self) -> tuple[int, ...]:
        """GLOBAL_POSITION_INT's fields now (the estimate, as PX4 reports it)."""
        return global_position_fields(self.home, self.t_ms, self.est_pos,
                                      self.est.velocity(self.vehicle.vel), self.est_yaw,
                                      self.ap.home[2])

    def slow_message(self, name: str):
        """The current value of a slow stream, as a pymavlink message (None: none now)."""
        v, ap = self.vehicle, self.ap
        if name == "SYS_STATUS":
            return M.MAVLink_sys_status_message(0, 0, 0, 100, 16000, -1, 100, 0, 0, 0, 0, 0, 0)
        if name == "GLOBAL_POSITION_INT":
            return M.MAVLink_global_position_int_message(*self._global_position())
        if name == "HOME_POSITION":
            return home_position(self.home, ap.home, int(self.t_s * 1e6))
        if name == "EXTENDED_SYS_STATE":
            vd = v.vel[2]
            return extended_sys_state(ap.landed, ap.armed, ap.armed and vd < -0.2,
                                      ap.armed and vd > 0.2)
        if name == "POSITION_TARGET_LOCAL_NED":
            return self.echo_setpoint()
        if name == "CURRENT_MODE":
            mode, (t_last, mode_last) = ap.mode.custom_mode, self._mode_sent
            if mode == mode_last and self.t_s - t_last < STATUS_PERIOD_S - 0.5 * self.tel_dt:
                return None            # no vehicle_status since the last one
            self._mode_sent = (self.t_s, mode)
            return DEV.MAVLink_current_mode_message(0, mode, mode)
        return None

    def ack(self, cmd: int, result: int, msg) -> None:
        self.conn.mav.command_ack_send(cmd, result, 0, 0, msg.get_srcSystem(),
                                       msg.get_srcComponent())

    # --- sending ------------------------------------------------------------------------
    def heartbeat(self) -> None:
        ap = self.ap
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, ap.AUTOPILOT, base,
                                     ap.mode.custom_mode, status)

    @property
    def est_pos(self):
        """The autopilot's position estimate, NED m (the truth on the ideal vehicle)."""
        return self.vehicle.pos if self._ideal else self.est.position(self.vehicle.pos)

    @property
    def est_yaw(self) -> float:
        """The autopilot's yaw estimate, rad."""
        return self.vehicle.yaw if self._ideal else self.est.yaw(self.vehicle.yaw)

    def _fly_estimate(self, cmd: VelocityCommand) -> VelocityCommand:
        """What the true vehicle is asked for when the autopilot drives its *estimated*
        velocity to ``cmd`` (see :mod:`sitl_stub.estimator`): NED, rotated by the estimated
        yaw where ``cmd`` is in the body frame, minus the velocity error."""
        vx, vy, vz = cmd.vel_m_s
        if cmd.body:
            c, s = math.cos(self.est_yaw), math.sin(self.est_yaw)
            vx, vy = c * vx - s * vy, s * vx + c * vy
        self._ap_vel_ne = (vx, vy)
        en, ee = self.est.velocity_error_ne()
        return VelocityCommand((vx - en, vy - ee, vz), cmd.yaw_rate_rad_s)

    def telemetry(self) -> None:
        """This tick's bearings, position and attitude (fast framing, see ``wire``)."""
        enc, out = self.enc, self.out
        v = self.vehicle
        t_ms = self.t_ms
        readings = self.sensor.due(self.t_s)
        if readings:
            mav = self.conn.mav
            mav.srcComponent = SENSOR_COMPONENT_ID
            # LANDING_TARGET.target_num is one byte: a camera on MAVLink cannot report a
            # beacon with a larger id (a layout for udp_json or virtual bearings)
            frames = enc.landing_target_beacons(readings) if self._side_kind != "json" else []
            mav.srcComponent = COMPONENT_ID
            if self._side is None:
                for f in frames:
                    out.write(f)
            else:          # sent right after the tick's datagram (see run)
                self._side_pending = (readings, frames)
        off = self.streams_off
        if self.t_s >= self._next_pos_t - 0.5 * self.tel_dt:
            self._next_pos_t += self.pos_dt     # at position_rate_hz, on the nearest tick
            if "LOCAL_POSITION_NED" not in off:
                self.est.sample_noise()
                (pn, pe, pd), (vn, ve, vd) = self.est_pos, self.est.velocity(v.vel)
                out.write(enc.local_position_ned(t_ms, pn, pe, pd, vn, ve, vd))
        if "ATTITUDE" not in off:
            out.write(enc.attitude(t_ms, 0.0, 0.0, self.est_yaw, 0.0, 0.0, v.yaw_rate))

    def slow_streams(self, slots) -> None:
        """The slow streams of ``slots`` (name, [period, due]) due at this tick (on the
        nearest tick to their period)."""
        t = self.t_s
        for name, slot in slots:
            period, due = slot
            if period <= 0.0 or t < due - 0.5 * self.tel_dt:
                continue
            slot[1] = due + period if due + period > t else t + period
            if name == "GLOBAL_POSITION_INT":         # at the tick rate: packed directly
                self.out.write(self.enc.global_position_int(*self._global_position()))
                continue
            out = self.slow_message(name)
            if out is not None:
                self.out.write(self.enc.message(out))

    def _send_side(self, readings, frames) -> None:
        """The camera on its own socket (the companion's ``sensor.url``)."""
        sock, addr = self._side
        try:
            if self._side_kind == "mavlink":
                sock.sendto(b"".join(frames), addr)
            else:
                by_t: dict[float, dict[str, float]] = {}
                for r in readings:
                    by_t.setdefault(r.t_s, {})[str(r.beacon_id)] = math.degrees(r.bearing_rad)
                for t, bearings in by_t.items():
                    sock.sendto(json.dumps({"t_s": t, "bearings_deg": bearings}).encode(), addr)
        except OSError:
            pass           # nobody listening yet: a camera does not care either

    def echo_setpoint(self):
        """POSITION_TARGET_LOCAL_NED: what the controller flies, the companion's setpoint
        or, in any other mode, the autopilot's own target (PX4 streams its position
        controller's setpoint in every mode: mavlink/streams/POSITION_TARGET_LOCAL_NED.hpp)."""
        sp = self.ap.setpoint
        cmd = self.ap.command(self.est_pos, self.est_yaw)
        if sp is None or not self.ap.external:
            hn, he, hd = self.ap.hold_pos
            vx, vy, vz = cmd.vel_m_s
            return M.MAVLink_position_target_local_ned_message(
                self.t_ms, M.MAV_FRAME_LOCAL_NED, MASK_OWN_TARGET, hn, he, hd, vx, vy, vz,
                0.0, 0.0, 0.0, math.nan, cmd.yaw_rate_rad_s)
        vx, vy, vz = cmd.vel_m_s
        if cmd.body:
            c, s = math.cos(self.est_yaw), math.sin(self.est_yaw)
            vx, vy = c * vx - s * vy, s * vx + c * vy
        nan = math.nan
        px, py, pz = (nan if p is None else p for p in sp.pos)
        return M.MAVLink_position_target_local_ned_message(
            self.t_ms, M.MAV_FRAME_LOCAL_NED, sp.type_mask, px, py, pz, vx, vy, vz, 0.0, 0.0,
            0.0, nan if sp.yaw is None else sp.yaw, cmd.yaw_rate_rad_s)

    def flush_text(self) -> None:
        if self.ap.TEXT_TO_GCS_ONLY and not self._gcs_heard:
            self.ap.messages.clear()      # PX4 sends STATUSTEXT only to peers that are GCSs
            return
        for severity, text in self.ap.messages:
            self.conn.mav.statustext_send(severity, text.encode())
        self.ap.messages.clear()

    def truth_row(self) -> None:
        """One row of the ground truth CSV (``TRUTH_FIELDS``; floats to 9 significant
        digits, an absent setpoint field empty), formatted in one operation: it is written
        every tick."""
        v, ap = self.vehicle, self.ap
        (n, e, d), (vn, ve, vd) = v.pos, v.vel
        course = math.atan2(ve, vn) if math.hypot(vn, ve) > 1e-6 else v.yaw
        clearance, heading = self.sc.wall(n, e, course)
        sp = ap.setpoint if ap.external else None
        if sp is None:
            sp_cols = ",,,,,,"
        else:
            spv = sp.vel
            sp_cols = ",".join((str(sp.frame), str(sp.type_mask), *(
                "" if x is None else f"{x:.9g}" for x in (spv[0], spv[1], spv[2], sp.pos[2],
                                                          sp.yaw_rate))))
        est_n, est_e, _ = self.est_pos
        est_vn, est_ve, _ = self.est.velocity(v.vel)
        self._truth_file.write(_TRUTH_ROW % (
            self.t_s, n, e, d, math.degrees(v.yaw), vn, ve, vd, ap.mode.name, int(ap.armed),
            sp_cols, clearance, math.degrees(heading), est_n, est_e, est_vn, est_ve,
            math.degrees(self.est_yaw), self._ap_vel_ne[0], self._ap_vel_ne[1]))

    # --- the loop ------------------------------------------------------------------------
    def run(self) -> None:
        """Simulate until stopped (``running = False``) or ``duration_s`` is reached."""
        sim = self.sc.sim
        wall0 = time.monotonic()
        sim0 = 0.0
        self.heartbeat()
        self.out.flush()
        while self.running:
            if self.duration_s is not None and self.t_s >= self.duration_s:
                break
            ap, v = self.ap, self.vehicle
            est_pos = self.est_pos
            ap.supervise(self.t_s, est_pos, sim.pilot_takeover_s)
            cmd = ap.command(est_pos, self.est_yaw)
            flown = cmd if self._ideal else self._fly_estimate(cmd)
            if self._late:                # a dead time: the command of dead_time_s ago
                self._late.append(flown)
                flown = self._late.popleft()
            v.step(flown, self.dt)
            if not self._ideal:
                self.est.step(self.dt)
            self.step_n += 1
            n = self.step_n
            if n % self.sens_every == 0:
                self.sensor.measure(self.t_s, v.pos, v.yaw)
            if n % self.tel_every:
                continue
            self.stats.ticks += 1
            state = (ap.mode, ap.armed)
            if (self.hb_every and n % self.hb_every == 0) or (
                    state != self._hb_state and self._hb_on_change):
                self._hb_state = state      # ArduCopter: a change is announced at once
                self.heartbeat()
            self.telemetry()
            split = self.lockstep and self._stream_engaged()
            self.slow_streams(self._slow_with_tick if split else self._slow_all)
            if ap.messages:
                self.flush_text()
            self.out.flush()      # the tick goes out as one datagram
            side_readings = self._side_pending is not None
            if side_readings:
                # then the camera's readings: a companion answers them at once, stamped with
                # the autopilot time it has, which is this tick's
                self._send_side(*self._side_pending)
                self._side_pending = None
                self._side_seen_t = self.t_s
            elif self._side_seen_t is not None and self.t_s - self._side_seen_t >= (
                    1.0 / self.sc.sim.sensor_rate_hz - 0.5 * self.tel_dt):
                # the camera went blind: the companion answers the ATTITUDEs instead, at a
                # rate to learn again (with the short wait of an unknown period)
                self._side_seen_t = None
                self.answer_period_ms = 0
            if split:
                # in lockstep the other slow streams (GLOBAL_POSITION_INT, SYS_STATUS, ...)
                # go in a datagram of their own after the tick's: the companion answers the
                # tick while they are framed (PX4 packs whatever its streams have due; which
                # datagram carries what varies)
                self.slow_streams(self._slow_after_tick)
                self.out.flush()
            if self._truth:
                self.truth_row()
            if self.lockstep and self._stream_engaged():
                if side_readings or self._answer_due():
                    self._await_answer(self.t_ms)
                else:
                    self.poll(0.0)
                wall0, sim0 = time.monotonic(), self.t_s   # re-anchor real-time pacing
            else:
                # real time times speed: sleep until this tick's wall time, serving the socket
                due = wall0 + (self.t_s - sim0) / self.speed
                while True:
                    left = due - time.monotonic()
                    self.poll(max(0.0, left))
                    if left <= 0 or (self.lockstep and self.last_answer_ms >= self.t_ms
                                     and self._stream_engaged()):
                        break       # lockstep starts with the first answered tick
            if ap.messages:
                self.flush_text()
                self.out.flush()

    def _await_answer(self, target_ms: int) -> None:
        """Lockstep: serve the socket until the tick is answered or the grace runs out (a
        tenth of it, at most, until the companion's answer period is known: a companion
        that answers every other tick is not waited for at length on the first ones)."""
        grace = self.grace_s if self.answer_period_ms else min(self.grace_s,
                                                               UNKNOWN_PERIOD_GRACE_S)
        deadline = time.monotonic() + grace
        while self.last_answer_ms < target_ms and self.running:
            left = deadline - time.monotonic()
            if left <= 0:
                self.stats.lockstep_timeouts += 1
                self._missed_s += grace
                return
            if left > grace - self.spin_s:
                self.poll(0.0)          # spin first: the answer is usually close
                os.sched_yield()
            else:
                self.poll(left)

    def _answer_due(self) -> bool:
        """Lockstep: does the companion answer this tick? It may answer only every k-th
        (its setpoint rate below the telemetry rate): expect one when its last answer
        interval has passed, less half a tick. (A tick whose camera readings went to a
        separate socket is always waited for: the companion answers those at once.)"""
        tick_ms = 1000.0 / self.sc.sim.telemetry_rate_hz
        return self.t_ms - self.last_answer_ms >= self.answer_period_ms - 0.5 * tick_ms

    def _stream_engaged(self) -> bool:
        """Lockstep: the companion answers ticks (it did within offboard_loss_timeout_s, and
        has not let ``DISENGAGE_AFTER_S`` of waits in a row time out since)."""
        return (self.t_s - self._answered_t_s <= self.sc.sim.offboard_loss_timeout_s
                and self._missed_s < DISENGAGE_AFTER_S)

    def close(self) -> str:
        """Close files and the socket; return the one-line summary."""
        v = self.vehicle
        course = math.atan2(v.vel[1], v.vel[0]) if math.hypot(v.vel[0], v.vel[1]) > 1e-6 else v.yaw
        clearance, heading = self.sc.wall(v.pos[0], v.pos[1], course)
        if self._truth_file:
            self._truth_file.close()
        for link in self.links:
            with contextlib.suppress(OSError):
                link.close()
        if self._side is not None:
            self._side[0].close()
        s = self.stats
        return (f"sitl-stub: sim {self.t_s:.2f} s, {s.ticks} ticks, mode {self.ap.mode.name}, "
                f"{'armed' if self.ap.armed else 'disarmed'}, clearance {clearance:.3f} m, "
                f"heading {math.degrees(heading):.2f} deg, setpoints {s.setpoints} "
                f"(dropped {s.dropped_setpoints}), bad packets {s.bad_packets}, "
                f"unknown {s.unknown_messages}, lockstep waits timed out {s.lockstep_timeouts}")
