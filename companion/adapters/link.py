# Charter: the MAVLink adapter. Opens the pymavlink connection (MAVLink 2), decodes what
# the autopilot sends into small frozen records, and encodes what the companion sends
# (heartbeat, setpoints, commands). No decisions are taken here.
"""MAVLink link to a PX4 (or ArduPilot) autopilot."""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402
from pymavlink.dialects.v20 import development as _DEV  # noqa: E402  (CURRENT_MODE)

from companion.adapters import signing as _signing  # noqa: E402
from companion.adapters import wire  # noqa: E402
from companion.errors import BadSetpoint, LinkClosed  # noqa: E402

#: velocity + yaw rate, z position held (DESIGN section 5: 1507)
MASK_VEL_XY_Z_YAWRATE = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                         | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
                         | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                         | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                         | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                         | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
#: velocity + yaw rate (1479)
MASK_VEL_YAWRATE = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
#: position + yaw rate (1528): a hold or a transit target, flown by PX4 and ArduCopter alike
MASK_POS_YAWRATE = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)


@dataclass(frozen=True, slots=True)
class Heartbeat:
    mode: str          # pymavlink's mode name (PX4: OFFBOARD, LOITER; ArduCopter: GUIDED)
    armed: bool
    custom_mode: int
    autopilot: int = M.MAV_AUTOPILOT_PX4     # MAV_AUTOPILOT_*
    mav_type: int = M.MAV_TYPE_QUADROTOR     # MAV_TYPE_*


@dataclass(frozen=True, slots=True)
class ModeReport:
    """CURRENT_MODE: the mode the autopilot flies now. PX4 sends it within one stream
    interval of a change (its HEARTBEAT is a fixed 1 Hz per link), so the companion asks for
    it at the setpoint rate and learns a GCS's mode change within a setpoint period."""

    custom_mode: int   # as HEARTBEAT.custom_mode


@dataclass(frozen=True, slots=True)
class Attitude:
    t_s: float         # autopilot time (time_boot_ms), seconds
    yaw_rad: float
    yaw_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class Position:
    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Ack:
    command: int
    result: int


@dataclass(frozen=True, slots=True)
class StatusText:
    """A STATUSTEXT from the autopilot (why it refused something, usually)."""

    severity: int      # MAV_SEVERITY_*: 0 emergency .. 7 debug
    text: str


@dataclass(frozen=True, slots=True)
class Bearing:
    t_s: float         # sample time (LANDING_TARGET.time_usec), seconds
    beacon_id: int
    bearing_rad: float


#: bytes read at once from a stream link (serial, TCP); pymavlink's default is a few
STREAM_CHUNK = 4096

#: the kernel's arrival stamp of each datagram, as ancillary data (Linux: SO_TIMESTAMPNS and
#: its SCM_TIMESTAMPNS message, CLOCK_REALTIME; Python names neither)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_ANCILLARY_BYTES = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def enable_rx_stamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp each datagram arriving on ``sock`` (read them with
    :func:`recv_stamped`); False where it cannot (not Linux, not a datagram socket)."""
    if not sys.platform.startswith("linux") or not _ANCILLARY_BYTES:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


#: the receive buffer asked for on a UDP socket, bytes (the kernel caps it at
#: net.core.rmem_max: 212,992 by default on Linux, often raised): a burst of strangers'
#: datagrams (each costs a kernel buffer of a kilobyte or more, however small) must not
#: fill it and make the kernel drop the autopilot's
RX_BUFFER_BYTES = 4 * 1024 * 1024


def enlarge_rx_buffer(sock: socket.socket, size: int = RX_BUFFER_BYTES) -> int:
    """Ask for a receive buffer of ``size`` bytes on ``sock``; the size granted (Linux
    reports twice what it keeps for the data), or 0 when the socket refused."""
    try:
        if sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < size:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return 0


def recv_stamped(sock: socket.socket, size: int = 65535) -> tuple[bytes, tuple, int | None]:
    """One datagram, its sender and its arrival time (CLOCK_REALTIME ns) in one system call
    (``recvmsg``); the time is None when the kernel did not stamp it. Raises what
    ``recvfrom`` raises (BlockingIOError when none is waiting)."""
    data, ancillary, _flags, addr = sock.recvmsg(size, _ANCILLARY_BYTES)
    for level, kind, blob in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(blob) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(blob)
            return data, addr, sec * 1_000_000_000 + nsec
    return data, addr, None


_FAST = {cls.id: wire.MessageSpec.of(cls) for cls in (
    M.MAVLink_attitude_message, M.MAVLink_local_position_ned_message,
    M.MAVLink_landing_target_message, _DEV.MAVLink_current_mode_message)}
_SP = wire.MessageSpec.of(M.MAVLink_set_position_target_local_ned_message)
_I_ATT = _FAST[M.MAVLINK_MSG_ID_ATTITUDE].index
_I_POS = _FAST[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED].index
_I_LT = _FAST[M.MAVLINK_MSG_ID_LANDING_TARGET].index
_LT_ID = M.MAVLINK_MSG_ID_LANDING_TARGET
#: what pymavlink's parser is still needed for (the rest of an unsigned link's frames are
#: checked and dropped in companion.adapters.wire: nothing here reads them)
_PARSED = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_COMMAND_ACK, M.MAVLINK_MSG_ID_STATUSTEXT)
_UNUSED = {mid: bytes((cls.crc_extra,)) for mid, cls in M.mavlink_map.items()
           if mid not in _PARSED and mid not in _FAST}
_I_CM = _FAST[_DEV.MAVLINK_MSG_ID_CURRENT_MODE].index
#: CURRENT_MODE's id (in MAVLink's development dialect, which pymavlink's common lacks)
CURRENT_MODE_ID = _DEV.MAVLINK_MSG_ID_CURRENT_MODE


def resolve(address: tuple[str, int]) -> tuple[str, int]:
    """(HOST, PORT) with the host resolved to its IPv4 address, as ``recvfrom`` reports a
    sender. Raises OSError when it cannot be resolved."""
    return socket.gethostbyname(address[0]), int(address[1])


#: the LANDING_TARGET types of a beacon: a light (the stub's) or a fiducial marker
#: (beacon-camera's ArUco markers)
BEACON_KINDS = frozenset((M.LANDING_TARGET_TYPE_LIGHT_BEACON,
                          M.LANDING_TARGET_TYPE_VISION_FIDUCIAL))
#: the LANDING_TARGET frames whose angle_x is a bearing in the body frame
BODY_FRAMES = frozenset((M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_NED))


@dataclass(frozen=True, slots=True)
class Reboot:
    """The autopilot's clock restarted: it rebooted (treated as the link lost)."""

    t_s: float          # the new time_boot_ms, s
    was_s: float        # the time before it, s


#: time_boot_ms may run ahead of the arrival clock by at most this between two samples, s
MAX_TIME_JUMP_S = 1.0
#: a clock that went back to under this (s) is a candidate reboot...
REBOOT_MAX_UPTIME_S = 120.0
#: ...that becomes one when it has run on by itself (no sample on the old clock between)
#: for this long of arrival time, s
REBOOT_CONFIRM_S = 1.0
#: samples (of distinct times) a new timeline needs before the clock follows it
TIMELINE_SAMPLES = 5
#: new timelines followed at once (strays start their own and are forgotten first)
MAX_CANDIDATES = 4


class BootClock:
    """One stream's autopilot clock (``time_boot_ms``, or a bearing's ``time_usec``).

    A sample must not go backwards, nor run ahead of the arrival clock by more than
    ``MAX_TIME_JUMP_S`` since the last good one: else it is dropped (a replayed or corrupt
    frame). The clock follows a new timeline only when ``TIMELINE_SAMPLES`` samples agree
    with it (strays between them, on timelines of their own, are set aside: up to
    ``MAX_CANDIDATES`` timelines are followed at once) and none came on the old one
    between: a stream that resumes after a gap
    in a simulation faster than real time (forward), or an autopilot that rebooted
    (backward, to under ``REBOOT_MAX_UPTIME_S``, running on for ``REBOOT_CONFIRM_S``).
    Stray stamps mixed into a live stream never move it. The first sample is taken; while
    the timeline holds only that one, two samples that agree with each other replace it
    (a stray stamp that came first, even with more strays between the two).
    """

    __slots__ = ("t_s", "_wall_s", "_good", "_cands")

    def __init__(self):
        self.t_s = -math.inf
        self._wall_s = 0.0
        self._good = 0                # samples accepted on this timeline (counted to 2)
        #: candidate timelines, each [last time, first arrival, last arrival, samples of
        #: distinct times]: a sample extends the one it agrees with, so strays between
        #: the samples of a new timeline (a fuzzer's, a corrupt stamp) do not hide it
        self._cands: list[list[float]] = []

    def check(self, t_s: float, wall_s: float) -> int:
        """0: good; 1: bad, drop it; 2: a reboot (the clock has moved to ``t_s``)."""
        dt = t_s - self.t_s
        if 0.0 <= dt <= wall_s - self._wall_s + MAX_TIME_JUMP_S or not self._good:
            self.t_s, self._wall_s = t_s, wall_s
            if self._cands:
                self._cands.clear()
            if self._good < 2:
                self._good += 1
            return 0
        cands = self._cands
        for c in cands:
            step = t_s - c[0]
            if 0.0 <= step <= wall_s - c[2] + MAX_TIME_JUMP_S:
                if step > 0.0:
                    c[3] += 1
                c[0], c[2] = t_s, wall_s
                break
        else:
            if len(cands) >= MAX_CANDIDATES:
                cands.remove(min(cands, key=lambda c: c[2]))   # the longest silent goes
            c = [t_s, wall_s, wall_s, 1]
            cands.append(c)
        unconfirmed = self._good < 2
        if c[3] < (2 if unconfirmed else TIMELINE_SAMPLES):
            return 1
        verdict = 0
        if dt < 0.0 and t_s < REBOOT_MAX_UPTIME_S and not unconfirmed:
            if wall_s - c[1] < REBOOT_CONFIRM_S:
                return 1
            verdict = 2
        self.t_s, self._wall_s, self._good = t_s, wall_s, 1
        cands.clear()
        return verdict


#: a yaw rate beyond this is not a multicopter's (rad/s, 20 turns a second): a bad value
MAX_YAW_RATE_RAD_S = 40 * math.pi
#: a position or velocity beyond these is not this flight's (m, m/s): a bad value
MAX_POSITION_M = 1e6
MAX_SPEED_M_S = 1e3


def _fast_attitude(v, t=_I_ATT["time_boot_ms"], y=_I_ATT["yaw"], r=_I_ATT["yawspeed"],
                   lim_yaw=2 * math.pi, lim_rate=MAX_YAW_RATE_RAD_S):
    """An ATTITUDE's values as unpacked: an Attitude, or None when a value is not finite or
    not physical (a NaN fails every comparison, an infinity the bound: one comparison per
    value on the hot path)."""
    yaw, rate = v[y], v[r]
    if not (abs(yaw) <= lim_yaw and abs(rate) <= lim_rate):
        return None
    return Attitude(v[t] / 1e3, yaw, rate)


if (_I_POS["y"], _I_POS["z"], _I_POS["vx"], _I_POS["vy"], _I_POS["vz"]) != tuple(
        _I_POS["x"] + k for k in range(1, 6)):
    raise ImportError("LOCAL_POSITION_NED's wire order is not x, y, z, vx, vy, vz")


def _fast_position(v, t=_I_POS["time_boot_ms"], i=_I_POS["x"], lim=MAX_POSITION_M,
                   vlim=MAX_SPEED_M_S):
    """A LOCAL_POSITION_NED's values: a Position, or None when a value is not finite or not
    physical."""
    x, y, z, vx, vy, vz = v[i:i + 6]
    if not (abs(x) <= lim and abs(y) <= lim and abs(z) <= lim and abs(vx) <= vlim
            and abs(vy) <= vlim and abs(vz) <= vlim):
        return None
    return Position(v[t] / 1e3, (x, y, z), (vx, vy, vz))


def _fast_bearing(v, k=_I_LT["type"], f=_I_LT["frame"], a=_I_LT["angle_x"],
                  t=_I_LT["time_usec"], n=_I_LT["target_num"], kinds=BEACON_KINDS,
                  frames=BODY_FRAMES, lim=math.pi):
    """A LANDING_TARGET's values: a Bearing; ``False`` for one this companion does not
    understand (not a beacon, or not in a body frame); None for a bad value (a bearing off
    the circle, not finite)."""
    if v[k] not in kinds or v[f] not in frames:
        return False
    angle_x = v[a]
    if not abs(angle_x) <= lim:
        return None
    return Bearing(v[t] / 1e6, v[n], angle_x)     # ints and floats as unpacked


def _reset_parser(mav) -> None:
    """Forget what pymavlink's parser holds of earlier input: a UDP datagram that ended in
    the start of a frame (or in garbage) must not eat the datagrams after it, as it did
    (pymavlink's parser is built for byte streams and keeps a partial frame)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = M.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def _fast_mode(v, m=_I_CM["custom_mode"]):
    return ModeReport(v[m])


#: message id -> record builder for the frames :mod:`companion.adapters.wire` decodes
_FAST_DECODE = {M.MAVLINK_MSG_ID_ATTITUDE: _fast_attitude,
                M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _fast_position,
                M.MAVLINK_MSG_ID_LANDING_TARGET: _fast_bearing,
                CURRENT_MODE_ID: _fast_mode}


class MavLink:
    """One MAVLink connection.

    Parameters
    ----------
    url : str
        pymavlink URL, e.g. ``udpin:0.0.0.0:14540`` (PX4 SITL's offboard port).
    system_id, component_id : int
        Our identity (component 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    autopilot_system_id, autopilot_component_id : int, optional
        The autopilot to adopt; by default the first that sends a HEARTBEAT. Once adopted
        (its ids, and on UDP its address), no other is ever listened to or sent to.
    lock_first_sender : bool
        UDP: adopt the address of the first datagram that holds a good frame (a camera's
        socket, which sends no HEARTBEAT); junk locks nothing.
    allow_from : (str, int), optional
        UDP: listen to this address only, from the start (``sensor.allow_from``).
    signing : SigningKey, optional
        MAVLink 2 signing (``mavlink.signing_key_file``): everything sent is signed, and
        every packet that arrives unsigned (but RADIO_STATUS), signed with another key or
        replayed is dropped (``dropped["bad_signature"]``). The signing timestamp is kept
        beside the key (:mod:`companion.adapters.signing`).
    """

    def __init__(self, url: str, system_id: int = 1, component_id: int = 191,
                 autopilot_system_id: int | None = None,
                 autopilot_component_id: int | None = None, lock_first_sender: bool = False,
                 allow_from: tuple[str, int] | None = None,
                 signing: _signing.SigningKey | None = None):
        self.url = url
        self.conn = mavutil.mavlink_connection(url, source_system=system_id,
                                               source_component=component_id, dialect="common")
        self.conn.mav.robust_parsing = True
        self.target_system = 1
        self.target_component = 1
        self.sent_setpoints = 0
        #: what was dropped, by reason: foreign_address (UDP: not the adopted autopilot's),
        #: foreign_ids (a second autopilot, or telemetry under other ids), bad_crc,
        #: bad_signature (signing: unsigned, another key's, or replayed), bad_value (not
        #: finite, or not physical), bad_time (time_boot_ms back, or ahead of the clock),
        #: not_understood (a LANDING_TARGET not of a light beacon in a body frame)
        self.dropped: Counter = Counter()
        #: the autopilot's (system, component), once its first HEARTBEAT adopted it
        self.peer_ids: tuple[int, int] | None = None
        #: UDP: the adopted autopilot's address; nothing is sent before it is known
        #: (udpin), and from then on only there
        self.peer_addr: tuple[str, int] | None = resolve(allow_from) if allow_from else None
        self._want_ids = (autopilot_system_id, autopilot_component_id)
        self._lock_first = lock_first_sender
        self._rx_addr = None
        self._datagrams = isinstance(self.conn, mavutil.mavudp)
        self._framer = wire.StreamFramer()        # stream links (TCP, serial) only
        #: kernel arrival stamp (CLOCK_REALTIME ns) of the last datagram read, if known
        self.rx_ns: int | None = None
        #: when the last datagram (or stream chunk) arrived, CLOCK_REALTIME ns: the kernel's
        #: stamp where there is one, else the time it was read
        self.rx_age_ref_ns = 0
        #: CLOCK_REALTIME ns just after the last setpoint was handed to the kernel
        self.tx_ns = 0
        #: each telemetry stream's autopilot clock (time_boot_ms), checked on arrival
        self._clocks = {Attitude: BootClock(), Position: BootClock(), Bearing: BootClock(),
                        ModeReport: None}     # no time field: nothing to check
        self._stamps = self._datagrams and enable_rx_stamps(self.conn.port)
        if self._datagrams:
            enlarge_rx_buffer(self.conn.port)
        self._rx_stamp_ns: int | None = None
        #: the flight's telemetry log (adapters.tlog.TlogWriter), or None: every frame in
        #: and out is appended (see attach_log)
        self.tlog = None
        self._owns_log = False
        self._write = self.conn.write
        self.signing = signing
        self._check_sig = None
        self._persisted_wall = -math.inf
        if signing is not None:
            mav = self.conn.mav
            self.conn.setup_signing(signing.secret, sign_outgoing=True,
                                    allow_unsigned_callback=_signing.allow_unsigned,
                                    initial_timestamp=_signing.start_timestamp(
                                        signing, time.time()), link_id=signing.link_id)
            _signing.install_check(mav)           # the signature first, then the time
            self._check_sig = mav.check_signature
            self._persist()

    def signing_ahead_s(self) -> float:
        """How far our signing clock runs ahead of this computer's, s (0 unsigned): it
        never goes back (``KEY.timestamp``), so a clock set back, or a corrupt file, leaves
        it ahead, and an autopilot's frames on the wall clock then look over a minute old
        (the MAVLink signing rule for a new stream)."""
        if self.signing is None:
            return 0.0
        now = _signing.wall_timestamp(time.time())
        return max(0.0, (self.conn.mav.signing.timestamp - now) * _signing.TICK_S)

    @property
    def bad_crc(self) -> int:
        """Frames (and runs of garbage) dropped as corrupt: ``dropped["bad_crc"]``, whichever
        decoder found them."""
        return self.dropped["bad_crc"]

    @property
    def local_port(self) -> int:
        return self.conn.port.getsockname()[1]

    def fileno(self) -> int:
        return self.conn.port.fileno()

    def close(self) -> None:
        if self.signing is not None:
            self._persist()
        self.conn.close()
        if self._owns_log and self.tlog is not None:
            self.tlog.close()

    def attach_log(self, tlog, owns: bool = False) -> None:
        """Append every frame that arrives (from the adopted peer) and every frame sent to
        ``tlog``; ``owns``: close it with the link. What pymavlink sends itself (heartbeats,
        commands) is caught where it writes; a setpoint is logged after it is sent."""
        self.tlog, self._owns_log = tlog, owns
        raw = self._write

        def write(buf):
            raw(buf)
            tlog.write_data(bytes(buf))

        self.conn.write = write

    def _persist(self) -> None:
        """Keep the signing timestamp beside the key (see :mod:`companion.adapters.signing`)."""
        self._persisted_wall = time.monotonic()
        _signing.persist_timestamp(self.signing, self.conn.mav.signing.timestamp)

    # --- receive ------------------------------------------------------------------------
    def read(self, timeout_s: float, wake_fd: int | None = None, spin_in_s: float = 0.0,
             spin_for_s: float = 0.0) -> list:
        """Wait up to ``timeout_s`` and return the decoded records that arrived.

        Reads raw datagrams (or stream chunks). On UDP the telemetry that drives the tick
        is decoded by :mod:`companion.adapters.wire`; everything else goes through pymavlink's
        ``parse_buffer``. A datagram may carry several packets (PX4 batches its UDP output).
        Returns early after a datagram that holds an ATTITUDE (the tick to answer), and
        with nothing when ``wake_fd`` (another socket, e.g. a camera's) becomes readable.
        From ``spin_in_s`` after the call, for ``spin_for_s``, it busy-waits (yielding the
        CPU) instead of sleeping: a sleeping process pays for its wake-up and its cold
        caches when the tick comes (see :class:`companion.core.pacing.TickForecast`).
        """
        out: list = []
        if not self._wait(timeout_s, wake_fd, spin_in_s, spin_for_s):
            return out
        while True:
            if self._datagrams:
                data = self._recv_datagram()
                if data is None:
                    return out
                if not data:
                    continue       # a stranger's: dropped, counted
            else:
                data = self._recv_stream()
            if not data:
                return out
            if self._stamps:     # a datagram the kernel did not stamp: from the read
                self.rx_ns = self._rx_stamp_ns or time.time_ns()
            self.rx_age_ref_ns = self.rx_ns if self._stamps else time.time_ns()
            if self._process(data, out):
                return out        # a tick: answer it before reading on

    def _process(self, data: bytes, out: list) -> bool:
        """One datagram (or stream chunk) that arrived at ``rx_age_ref_ns``: logged,
        decoded into ``out``; True when it held an ATTITUDE (a tick: answered before the
        next datagram is read, wherever in the datagram the ATTITUDE was; the stub's and
        PX4's batches may end with something else, and a tick read on past is a tick never
        answered)."""
        first = len(out)
        if not self._datagrams:            # a stream: whole good frames, as a unit
            bad_before = self._framer.bad
            data = self._framer.feed(data)
            if self._framer.bad != bad_before:
                self.dropped["bad_crc"] += self._framer.bad - bad_before
        if self.tlog is not None:          # written once the tick is answered
            self.tlog.defer_data(data, self.rx_age_ref_ns * 1e-9)
        if self._check_sig is None:
            frames, rest, bad = wire.split(data, _FAST, unused=_UNUSED)
        else:           # signed: every frame checked in wire order (replays)
            frames, rest, bad = wire.split(data, _FAST, self._check_sig, self.dropped,
                                           lambda chunk: self._parse(chunk, out))
        if bad:
            self.dropped["bad_crc"] += bad
        self._take(frames, out)
        for chunk in rest:
            self._parse(chunk, out)
        if self.peer_addr is None and self._lock_first and self._datagrams and (
                frames or len(out) > first):
            self.peer_addr = self._rx_addr    # the first sender of a good frame, not of junk
        return any(out[k].__class__ is Attitude for k in range(len(out) - 1, first - 1, -1))

    def _take(self, frames, out: list) -> None:
        """The hot frames of one datagram into ``out``: from the adopted autopilot's ids
        (any component for a LANDING_TARGET), with good values, on a plausible clock."""
        peer, clocks = self.peer_ids, self._clocks
        wall_s = self.rx_age_ref_ns * 1e-9
        decode = _FAST_DECODE
        psys, pcomp = peer if peer is not None else (None, None)
        for msg_id, src_system, src_component, values in frames:   # the checks inline
            if psys is not None and (src_system != psys or (
                    src_component != pcomp and msg_id != _LT_ID)):
                self.dropped["foreign_ids"] += 1
                continue
            rec = decode[msg_id](values)
            if not rec:
                self._checked(rec)          # a bad value, or not understood: counted
                continue
            clock = clocks[rec.__class__]
            if clock is None:
                out.append(rec)
                continue
            if rec.t_s == clock.t_s:
                out.append(rec)
                continue
            verdict = clock.check(rec.t_s, wall_s)
            if verdict == 0 or (rec := self._off_clock(rec, verdict)) is not None:
                out.append(rec)

    def _parse(self, chunk: bytes, out: list) -> None:
        """Decode ``chunk`` with pymavlink's parser into ``out``."""
        mav = self.conn.mav
        _reset_parser(mav)       # a datagram (or a stream's whole frames) is a unit
        for msg in mav.parse_buffer(chunk) or ():
            rec = self._decode(msg)
            if rec is not None:
                out.append(rec)

    def _checked(self, rec):
        """A decoded record, or None (counted) when its values are bad, it is not
        understood, or its autopilot clock is implausible; a reboot becomes a
        :class:`Reboot` record."""
        if rec is None:
            self.dropped["bad_value"] += 1
            return None
        if rec is False:
            self.dropped["not_understood"] += 1
            return None
        clock = self._clocks.get(type(rec))
        if clock is None:
            return rec
        verdict = clock.check(rec.t_s, self.rx_age_ref_ns * 1e-9)
        return rec if verdict == 0 else self._off_clock(rec, verdict)

    def _off_clock(self, rec, verdict: int):
        """A record whose clock check failed (1: dropped, counted) or saw a reboot (2)."""
        if verdict == 1:
            self.dropped["bad_time"] += 1
            return None
        return Reboot(rec.t_s, self._last_t(type(rec)))

    def _last_t(self, kind) -> float:
        """The other streams' newest time (the clock before a reboot), s."""
        return max((c.t_s for k, c in self._clocks.items() if k is not kind and c is not None),
                   default=math.nan)

    def _recv_datagram(self) -> bytes | None:
        """The next datagram: None when none is waiting, b"" when it came from anyone but
        the adopted autopilot (dropped, counted as foreign_address)."""
        try:
            if self._stamps:
                data, addr, self._rx_stamp_ns = recv_stamped(self.conn.port)
            else:
                data, addr = self.conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:       # e.g. ICMP port unreachable, reported on a later recv
            return None
        if self.peer_addr is not None and addr != self.peer_addr:
            self.dropped["foreign_address"] += 1
            return b""
        self._rx_addr = addr
        return data

    def _adopt(self, ids: tuple[int, int]) -> bool:
        """A HEARTBEAT from an autopilot: adopt it (the first, or the one configured), or
        is it the adopted one? Anything else is a second autopilot: dropped, counted."""
        if self.peer_ids is None:
            want_sys, want_comp = self._want_ids
            if (want_sys is not None and ids[0] != want_sys) or (
                    want_comp is not None and ids[1] != want_comp):
                self.dropped["foreign_ids"] += 1
                return False
            self.peer_ids = ids
            self.target_system, self.target_component = ids
            if self._datagrams and self._rx_addr is not None:
                self.peer_addr = self._rx_addr
                if self.conn.udp_server:          # from now on, send there and only there
                    self.conn.clients = {self.peer_addr}
                    self.conn.clients_last_alive = {self.peer_addr: math.inf}
            return True
        if ids != self.peer_ids:
            self.dropped["foreign_ids"] += 1
            return False
        return True

    def _from_autopilot(self, ids: tuple[int, int], any_component: bool) -> bool:
        """Telemetry under the adopted autopilot's ids (any component of its system for a
        camera's LANDING_TARGET)? Before adoption, anything goes: nothing flies on it."""
        peer = self.peer_ids
        if peer is None or ids == peer or (any_component and ids[0] == peer[0]):
            return True
        self.dropped["foreign_ids"] += 1
        return False

    def _recv_stream(self) -> bytes:
        """Up to ``STREAM_CHUNK`` bytes from a TCP or serial link; b"" when none are waiting.
        Raises :class:`LinkClosed` when the other end closed it (pymavlink would print and
        go on reading an EOF)."""
        conn = self.conn
        try:
            if isinstance(conn, mavutil.mavtcp):
                data = conn.port.recv(STREAM_CHUNK)
                if not data:
                    raise LinkClosed(self.url, "end of stream")
                return data
            return conn.recv(STREAM_CHUNK)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:      # serial: "device reports readiness ... but no data"
            raise LinkClosed(self.url, str(exc)) from None

    def drain(self) -> int:
        """Read and discard everything waiting on the link (the backlog of a stall, which
        the kernel kept while it dropped what came after it); returns the bytes dropped."""
        dropped = 0
        while self.pending():
            try:
                if self._datagrams:
                    data, _addr = self.conn.port.recvfrom(65535)
                else:
                    data = self._recv_stream()
            except OSError:
                break
            if not data:
                break
            dropped += len(data)
        return dropped

    def pending(self) -> bool:
        """Is a datagram waiting on the link (without reading it)?"""
        return bool(select.select([self.conn.port], [], [], 0.0)[0])

    def _wait(self, timeout_s: float, wake_fd: int | None, spin_in_s: float,
              spin_for_s: float) -> bool:
        """Block until readable (True) or ``wake_fd`` is (False), or ``timeout_s`` passed;
        busy-wait (``sched_yield`` between polls) in the window ``spin_in_s`` +
        ``spin_for_s``."""
        port = self.conn.port
        fds = [port] if wake_fd is None else [port, wake_fd]
        if spin_for_s > 0.0 and spin_in_s < timeout_s:
            t0 = time.perf_counter()
            if spin_in_s > 0.0:
                ready = select.select(fds, [], [], spin_in_s)[0]
                if ready:
                    return port in ready
            until = t0 + min(spin_in_s + spin_for_s, timeout_s)
            while True:
                ready = select.select(fds, [], [], 0.0)[0]
                if ready:
                    return port in ready
                if time.perf_counter() >= until:
                    break
                os.sched_yield()
            timeout_s -= time.perf_counter() - t0
        return port in select.select(fds, [], [], max(0.0, timeout_s))[0]

    def _decode(self, msg):
        t = msg.get_type()
        if t == "BAD_DATA":           # pymavlink's robust parser: a bad CRC or garbage,
            reason = getattr(msg, "reason", "")   # or (signing) a bad signature
            self.dropped["bad_signature" if "signature" in reason else "bad_crc"] += 1
            return None
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        if t == "HEARTBEAT":
            if msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return None     # another companion or a GCS, not the autopilot
            if not self._adopt(ids):
                return None
        elif t in ("ATTITUDE", "LOCAL_POSITION_NED", "LANDING_TARGET"):
            if not self._from_autopilot(ids, t == "LANDING_TARGET"):
                return None
            mid = msg.get_msgId()       # the same decoders as the fast path's frames
            return self._checked(_FAST_DECODE[mid](_FAST[mid].values_of(msg)))
        if t == "HEARTBEAT":
            return Heartbeat(mavutil.mode_string_v10(msg),
                             bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), msg.custom_mode,
                             msg.autopilot, msg.type)
        if t == "STATUSTEXT":
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.target_system,
                                                                  self.target_component):
                return None     # another component's, or a GCS's
            return StatusText(msg.severity, msg.text.rstrip("\0"))
        if t == "COMMAND_ACK":
            if self.peer_ids is not None and ids != self.peer_ids:
                self.dropped["foreign_ids"] += 1
                return None
            mav = self.conn.mav       # an ACK addressed to someone else (a GCS) is not ours
            if msg.target_system not in (0, mav.srcSystem) or msg.target_component not in (
                    0, mav.srcComponent):
                return None
            return Ack(msg.command, msg.result)
        return None

    # --- send ---------------------------------------------------------------------------
    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                     M.MAV_STATE_ACTIVE)
        if self.signing is not None and (time.monotonic() - self._persisted_wall
                                         >= _signing.PERSIST_EVERY_S):
            self._persist()

    def setpoint(self, time_boot_ms: int, frame: int, type_mask: int, pos_ned_m, vel_m_s,
                 yaw_rate_rad_s: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (time_boot_ms echoes the sample it answers).

        ``pos_ned_m`` and ``vel_m_s`` are (x, y, z); what ``type_mask`` ignores is sent as
        given (0 by convention). Packed by :func:`companion.adapters.wire.frame`. Raises
        :class:`BadSetpoint`, sending nothing, when a value is not finite (or so large
        that their sum is not).
        """
        x, y, z = pos_ned_m
        vx, vy, vz = vel_m_s
        if not math.isfinite(x + y + z + vx + vy + vz + yaw_rate_rad_s):  # one test for all
            raise BadSetpoint((x, y, z), (vx, vy, vz), yaw_rate_rad_s)
        mav = self.conn.mav
        payload = _SP.unpacker.pack(
            time_boot_ms, pos_ned_m[0], pos_ned_m[1], pos_ned_m[2], vel_m_s[0], vel_m_s[1],
            vel_m_s[2], 0.0, 0.0, 0.0, 0.0, yaw_rate_rad_s, type_mask, self.target_system,
            self.target_component, frame)
        sig = self.signing
        if sig is None:
            buf = wire.frame(_SP, payload, mav.seq, mav.srcSystem, mav.srcComponent)
        else:
            state = mav.signing
            buf = _signing.sign(wire.frame(_SP, payload, mav.seq, mav.srcSystem,
                                           mav.srcComponent, signed=True),
                                sig.secret, state.link_id, state.timestamp)
            state.timestamp += 1
        peer = self.peer_addr
        if peer is not None and getattr(self.conn, "udp_server", False):  # the adopted only
            try:                # noqa: SIM105 (a with block costs a tick more)
                self.conn.port.sendto(buf, peer)
            except OSError:
                pass            # as pymavlink's write: a lost datagram is the link's
        else:
            self._write(buf)
        self.tx_ns = time.time_ns()
        if self.tlog is not None:
            self.tlog.write_frames((bytes(buf),))
        mav.seq = (mav.seq + 1) % 256
        self.sent_setpoints += 1

    def command(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)

    def set_mode(self, params: tuple[float, float, float]) -> None:
        """MAV_CMD_DO_SET_MODE with params 1-3 (see :meth:`Dialect.set_mode_params`)."""
        self.command(M.MAV_CMD_DO_SET_MODE, *params)
