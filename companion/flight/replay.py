# Charter: `replay`: a recorded flight fed back through the companion's own flight loop
# (Companion, with the guidance core, the gate, the holds) as if the autopilot were
# talking, and every setpoint it answers compared, to the last bit, with the one it sent.
"""Replay a ``.tlog`` through the flight loop and compare the setpoints."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as M

from companion.adapters import files
from companion.adapters import tlog as T
from companion.adapters.bearings import MavlinkBearings, VirtualBearings
from companion.adapters.link import Bearing, MavLink
from companion.config import Scenario, parse_scenario
from companion.errors import CompanionError, ConfigError
from companion.flight.runner import SIGNAL_EVENT, STALE_EVENT, STALL_EVENT

#: a log larger than this is refused (it is read whole): an hour's flight writes ~110 MB
MAX_LOG_BYTES = 1 << 30
_SP_ID = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_LT_ID = M.MAVLINK_MSG_ID_LANDING_TARGET
_TUNNEL_ID = M.MAVLINK_MSG_ID_TUNNEL
#: SET_POSITION_TARGET_LOCAL_NED's fields as packed, without the target ids
_SP_FIELDS = ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "yaw_rate", "type_mask",
              "coordinate_frame")


class _ReplayEnd(Exception):
    """The log has no more of the autopilot's datagrams."""


def _ids(fr: bytes) -> tuple[int, int, int]:
    """(system, component, message id) of a frame."""
    if fr[0] == 0xFD:
        return fr[5], fr[6], fr[7] | fr[8] << 8 | fr[9] << 16
    return fr[3], fr[4], fr[5]


def _setpoint_key(values: dict) -> tuple:
    """A setpoint's fields as float32 / int bits: equal keys, equal bytes on the wire."""
    f32 = struct.Struct("<f")
    return tuple(v if isinstance(v, int) else f32.pack(v) for v in
                 (values[k] for k in _SP_FIELDS))


@dataclass
class Divergence:
    index: int
    t_s: float
    recorded: dict
    replayed: dict | None


@dataclass
class ReplayReport:
    log: str
    recorded: int = 0
    replayed: int = 0
    identical: int = 0
    first_divergence: Divergence | None = None
    outcome: str = ""
    notes: list = field(default_factory=list)
    #: the replayed flight (companion.flight.runner.FlightResult), and the scenario
    result: object = None
    scenario: object = None
    #: the autopilot's LOCAL_POSITION_NED: (t_s autopilot, north, east, v_north, v_east)
    positions: list = field(default_factory=list)
    #: every setpoint the replay answered (its fields)
    replayed_setpoints: list = field(default_factory=list)

    @property
    def same(self) -> bool:
        return (self.first_divergence is None and self.recorded == self.replayed
                and self.recorded > 0)

    def to_json(self) -> dict:
        d = self.first_divergence
        return {"log": self.log, "setpoints_recorded": self.recorded,
                "setpoints_replayed": self.replayed, "identical": self.identical,
                "same": self.same, "outcome": self.outcome,
                "first_divergence": None if d is None else {
                    "index": d.index, "t_s": d.t_s, "recorded": d.recorded,
                    "replayed": d.replayed}}


class _ReplayLink(MavLink):
    """A MavLink whose datagrams come from the log and whose sends are kept."""

    def __init__(self, sc: Scenario, datagrams, offset_s: float, stalls=None):
        ml = sc.mavlink
        super().__init__("udpin:127.0.0.1:0", ml.system_id, ml.component_id,
                         ml.autopilot_system_id, ml.autopilot_component_id)
        self._stamps = False
        self._datagrams_left = list(datagrams)          # [(t_s UTC, bytes)]
        self._next = 0
        self._offset = offset_s
        self.now_s = datagrams[0][0] + offset_s if datagrams else 0.0
        self._stalls = stalls or {}
        self.on_datagram = lambda k: None
        self.last_datagram = -1
        self.sent: list[dict] = []
        self.conn.write = lambda buf: None              # heartbeats, commands: not sent
        self._write = self._keep                        # setpoints: kept

    def clock(self) -> float:
        return self.now_s

    def _wait(self, timeout_s, wake_fd, spin_in_s, spin_for_s) -> bool:
        return True

    def pending(self) -> bool:
        return False

    def drain(self) -> int:
        return 0

    def read(self, timeout_s, wake_fd=None, spin_in_s=0.0, spin_for_s=0.0) -> list:
        out: list = []
        while True:
            if self._next >= len(self._datagrams_left):
                raise _ReplayEnd
            t_s, data = self._datagrams_left[self._next]
            self._next += 1
            self.now_s = t_s + self._offset
            self.rx_ns = self.rx_age_ref_ns = round(self.now_s * 1e9)
            ticked = self._process(data, out)
            self.last_datagram = self._next - 1
            self.on_datagram(self._next - 1)
            stall_t = self._stalls.get(self._next - 1)
            if stall_t is not None:       # the loop found itself stalled after this read
                self.now_s = stall_t + self._offset
                return out
            if ticked or out:      # a tick, as live; or what came before one (answered
                return out         # the same whether read with it or before it)

    def _keep(self, buf) -> None:
        msg = T.decode(bytes(buf))
        if msg is not None:
            self.sent.append({k: getattr(msg, k) for k in _SP_FIELDS})


class _ReplayCamera(MavlinkBearings):
    """A camera on its own socket, from the log's LANDING_TARGETs under our own ids."""

    def __init__(self, entries, link: _ReplayLink, offset_s: float):
        super().__init__(None)
        self.separate = True
        self._items = entries                  # [(t_s UTC, Bearing)]
        self._k = 0
        self._rlink = link
        self._offset = offset_s

    def feed(self, rec) -> None:
        return None

    def poll(self, now_s: float) -> None:
        before = self.samples
        now = self._rlink.now_s - self._offset
        while self._k < len(self._items) and self._items[self._k][0] <= now + 1e-9:
            self._add(self._items[self._k][1], now_s)
            self._k += 1
        if self.samples != before:
            self.rx_ns = self._rlink.rx_ns

    def fileno(self):
        return None

    def close(self) -> None:
        return None


def load_log(path) -> tuple[Scenario, list]:
    """The scenario a log begins with, and its entries. Anything wrong with the file (not
    a regular file, too large, unreadable) or with the scenario in it (not YAML, nested or
    expanding without end) is one ConfigError."""
    entries = T.parse_tlog(files.read_bytes(path, str(path), MAX_LOG_BYTES))
    text = T.scenario_text(entries)
    if text is None:
        raise ConfigError(str(path), "no scenario in this log (not written by "
                                     "beacon-companion, or cut before its start)")
    return parse_scenario(files.load_yaml(text, f"{path} (its scenario)"), str(path)), entries


def replay(path) -> ReplayReport:
    """Replay the log at ``path``; see the module docstring."""
    from companion.flight.runner import Companion

    sc, entries = load_log(path)
    ours = (sc.mavlink.system_id, sc.mavlink.component_id)
    recorded, camera, datagrams, positions = [], [], [], []
    stalls: dict[int, float] = {}      # datagram index -> when the live loop found a stall
    signals: dict[int, int] = {}       # datagram index -> the signal handled after it
    stale: set[int] = set()            # datagrams whose tick live found too old
    last_t = None
    for t_s, fr in entries:
        sysid, comp, msg_id = _ids(fr)
        if (sysid, comp) == ours:
            if msg_id == M.MAVLINK_MSG_ID_STATUSTEXT and datagrams:
                msg = T.decode(fr)
                text = msg.text if msg is not None else ""
                if text.startswith(STALL_EVENT):     # the live loop stalled right after it
                    stalls[len(datagrams) - 1] = t_s
                elif text.startswith(SIGNAL_EVENT):  # and here a signal ended the flight
                    signals[len(datagrams) - 1] = int(text.split()[-1])
                elif text.startswith(STALE_EVENT):   # its tick was not answered live
                    stale.add(len(datagrams) - 1)
            if msg_id == _SP_ID:
                msg = T.decode(fr)
                if msg is not None:
                    recorded.append((t_s, {k: getattr(msg, k) for k in _SP_FIELDS}))
            elif msg_id == _LT_ID:
                msg = T.decode(fr)
                if msg is not None:
                    camera.append((t_s, Bearing(msg.time_usec / 1e6, int(msg.target_num),
                                                float(msg.angle_x))))
            continue
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED and (
                sc.mavlink.autopilot_system_id in (None, sysid)):
            msg = T.decode(fr)
            if msg is not None:
                positions.append((msg.time_boot_ms / 1e3, msg.x, msg.y, msg.vx, msg.vy))
        if datagrams and t_s == last_t:
            datagrams[-1] = (t_s, datagrams[-1][1] + fr)
        else:
            datagrams.append((t_s, fr))
        last_t = t_s
    import time

    offset = time.time() - (datagrams[0][0] if datagrams else 0.0) - 10.0
    link = _ReplayLink(sc, datagrams, offset, stalls)
    src = sc.sensor
    if src.source == "virtual":
        source = VirtualBearings(sc.beacon_index(), sc.guidance.fov_rad + math.radians(10.0),
                                 sc.virtual_failed_places())
    elif src.source == "udp_json" or src.url:
        source = _ReplayCamera(camera, link, offset)
    else:
        source = MavlinkBearings()
    notes: list[str] = []
    companion = Companion(sc, link, source, notes.append, clock=link.clock,
                          max_tick_age_s=math.inf)
    link.on_datagram = lambda k: (setattr(companion, "stop_signal", signals[k])
                                  if k in signals else None)
    # a tick live left unanswered (its datagram waited too long) is left so here: the
    # clock of the log cannot tell it, the note can
    companion._stale = lambda: link.last_datagram in stale
    try:
        companion.run()
    except _ReplayEnd:
        pass
    except CompanionError as exc:
        notes.append(f"the replayed flight ended: {exc.one_line()}")
    finally:
        link.conn.close()
    rep = ReplayReport(str(path), len(recorded), len(link.sent),
                       outcome=companion.result.outcome, notes=notes, result=companion.result,
                       scenario=sc, positions=positions, replayed_setpoints=link.sent)
    for k, (_t, want) in enumerate(recorded):
        got = link.sent[k] if k < len(link.sent) else None
        if got is not None and _setpoint_key(got) == _setpoint_key(want):
            rep.identical += 1
            continue
        rep.first_divergence = Divergence(k, want["time_boot_ms"] / 1e3, want, got)
        break
    if rep.first_divergence is None and len(link.sent) > len(recorded):
        k = len(recorded)
        rep.first_divergence = Divergence(k, link.sent[k]["time_boot_ms"] / 1e3, {}, link.sent[k])
    return rep


#: report: the course over ground from the position track over this either side, s
TRACK_HALF_SPAN_S = 0.25


@dataclass
class FlownReport:
    """A logged flight in the shape ``plot_flight`` draws (as ``simulate``'s report): the
    autopilot's position estimate for truth, the replayed switches."""

    truth: list
    switches: list
    guide_start_t_s: float | None


def flown_report(rep: ReplayReport) -> FlownReport:
    """The guided part of a replayed log: the autopilot's LOCAL_POSITION_NED from the start
    of guidance to its end, with the clearance and wall-frame heading of each, and the
    replayed flight's switches (their clearance from the position nearest in time)."""
    from companion.core.geometry import BrokenLine, wrap_pi

    sc, result = rep.scenario, rep.result
    t0 = result.guide_start_t_s if result is not None else None
    if t0 is None:
        return FlownReport([], [], None)
    t1 = result.end_t_s if result.end_t_s else math.inf
    line = BrokenLine.of(sc.frames)
    rows = []
    import bisect
    pos = [p for p in rep.positions if t0 - TRACK_HALF_SPAN_S <= p[0] <= t1 + TRACK_HALF_SPAN_S]
    ts = [p[0] for p in pos]
    for t, n, e, _vn, _ve in pos:
        if not t0 <= t <= t1:
            continue
        clearance, piece = line.nearest(n, e)
        # the course over ground from the position track (a real autopilot's velocity
        # estimate is off by tenths of a m/s: PX4 SIH, 15-20 deg at 1 m/s)
        a = pos[max(0, bisect.bisect_left(ts, t - TRACK_HALF_SPAN_S))]
        b = pos[min(len(pos) - 1, bisect.bisect_right(ts, t + TRACK_HALF_SPAN_S) - 1)]
        dn, de, dt = b[1] - a[1], b[2] - a[2], b[0] - a[0]
        moving = (dt > 0 and a[0] >= t0           # not across the start: a hold before it
                  and math.hypot(dn, de) / dt >= 0.1 * sc.vehicle.speed_m_s)
        heading = (wrap_pi(sc.frame.side * (sc.frames[piece].azimuth_rad - math.atan2(de, dn)))
                   if moving else math.nan)
        rows.append({"t_s": f"{t:.4f}", "north_m": n, "east_m": e, "mode": "OFFBOARD",
                     "clearance_m": clearance, "heading_deg": math.degrees(heading)})
    times = [float(r["t_s"]) for r in rows]
    switches = []
    for s in result.switches:
        k = min(bisect.bisect_left(times, s.t_s), len(rows) - 1) if rows else -1
        r = rows[k] if k >= 0 else None
        switches.append({"t_s": s.t_s - t0, "from_beacon": s.from_beacon,
                         "to_beacon": s.to_beacon,
                         "clearance_m": r["clearance_m"] if r else math.nan,
                         "heading_deg": r["heading_deg"] if r else math.nan})
    return FlownReport(rows, switches, t0)
