# Charter: the companion's flight loop. Reads the link, feeds the bearing source and the
# guidance core, answers every due autopilot tick (or camera sample) with a setpoint, and
# walks the lifecycle table. Decisions live in lifecycle/guidance/pacing; this module owns
# time and sockets via the link object it is given, and logs the answer latency.
"""Companion flight: stream, OFFBOARD or GUIDED, arm, climb, transit, align, guide, end."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import common as M

from companion.adapters.link import (
    CURRENT_MODE_ID,
    MASK_POS_YAWRATE,
    MASK_VEL_XY_Z_YAWRATE,
    MASK_VEL_YAWRATE,
    Ack,
    Attitude,
    Bearing,
    Heartbeat,
    MavLink,
    ModeReport,
    Position,
    Reboot,
    StatusText,
)
from companion.config import Scenario
from companion.core.autopilot import PX4, Dialect, dialect_for
from companion.core.gate import BearingGate
from companion.core.geometry import BrokenLine, wrap_pi
from companion.core.guidance import (
    COURSE_MIN_SPEED_FRACTION,
    BearingSample,
    EventKind,
    Phase,
    SequentialPN,
    held_course_rad,
    velocity_setpoint_ned,
)
from companion.core.latency import LatencyLog
from companion.core.lifecycle import CONTROL_STAGES, STALL_STAGES, Lifecycle, Stage
from companion.core.pacing import AnswerBudget, SetpointClock, TickForecast
from companion.core.refusal import Refusals
from companion.core.track import BIAS_WINDOW_S, TrackHold, VelocityBias, reference_start
from companion.errors import (
    BadSetpoint,
    FlightAborted,
    LinkClosed,
    LinkTimeout,
    OffboardLost,
    UnsupportedAutopilot,
)

CONFIRM_TIMEOUT_S = 5.0        # autopilot time allowed for a mode or arming to show
ALIGN_TOLERANCE_RAD = math.radians(0.5)
ALIGN_GAIN_1_S = 2.0
ALIGN_MAX_RATE_RAD_S = 1.0
ALT_TOLERANCE_M = 0.1
Z_GAIN_1_S = 1.0
COURSE_MAX_AGE_S = 0.2           # nor when LOCAL_POSITION_NED is older than this
MAX_EXTRAPOLATION_S = 0.1        # autopilot time is extrapolated at most this far
KEEPALIVE_PERIODS = 1.5          # separate camera silent this long: answer ATTITUDE
STREAM_REQUEST_AFTER_S = 1.0     # heartbeat seen, needed telemetry missing: ask for it
POSITION_REQUEST_HZ = 30.0       # LOCAL_POSITION_NED when we ask (PX4's onboard default)
CLIMB_MIN_M_S = 0.25             # a climb slower than this (after 5 s): give up
#: guidance begins this close to the configured start (the issue's bound is 0.2 m; at 0.1 m a
#: PX4 SIH hold wandering 0.1-0.6 m about it once failed to come near enough in 30 s)
START_TOLERANCE_M = 0.15
START_KI_1_S = 0.2               # align: integral on the start's offset (see _hold_start)
START_MAX_TRIM_M = 1.0           # and its limit
START_TRIM_MAX_SPEED_M_S = 0.15  # and it integrates only this slow (position track, 1 s)
START_MAX_SPEED_M_S = 0.3        # and this slow over ground (its position track, last second)
START_RECENT_S = 0.3             # and, over this last span of the track,
#: not nearing the beacon line faster than this (PX4 SIH flights that began at 0.045-0.049
#: m/s toward it, allowed until 2026-12-17, dipped 0.016-0.021 m under the start clearance
#: while the velocity loop turned them; the margin is the position estimate's own jitter)
START_MAX_APPROACH_M_S = 0.01
SETTLE_TIMEOUT_S = 30.0          # transit plus align not done in this (after the transit)
POSITION_PROGRESS_S = 5.0        # waiting for a position estimate: a line this often
#: the telemetry log's note of a stall of the loop (adapters.tlog.TlogWriter.event)
STALL_EVENT = "loop stalled"
#: and of a SIGINT or SIGTERM that ended the flight
SIGNAL_EVENT = "stopped by signal"
#: and of a tick left unanswered because its datagram had waited too long
STALE_EVENT = "tick too old to answer"
POSITION_MAX_AGE_S = 0.3         # an older LOCAL_POSITION_NED is not the vehicle's position


#: a signing clock this far ahead of the wall clock (s) is named in a silent autopilot's
#: hint: a new stream's frames may be at most a minute behind ours
SIGNING_AHEAD_WARN_S = 60.0

@dataclass(frozen=True, slots=True)
class SwitchRecord:
    """A segment switch (or the completion), autopilot time."""

    t_s: float
    from_beacon: int | None
    to_beacon: int | None


@dataclass
class FlightResult:
    """How a flight ended."""

    outcome: str = "running"
    reason: str = ""
    switches: list[SwitchRecord] = field(default_factory=list)
    guide_start_t_s: float | None = None
    guide_start_off_m: float = math.nan          # distance from the configured start then
    end_t_s: float = 0.0
    setpoints_sent: int = 0
    final_alpha_rad: float = math.nan
    exit_code: int = 0
    first_heartbeat_wall_s: float | None = None   # wall clock when the autopilot was found
    #: beacons a switch passed over, as (id, seen in view before); see SequentialPN.skipped
    skipped: tuple[tuple[int, bool], ...] = ()
    answer_latency: LatencyLog = field(default_factory=LatencyLog)


def _step_notes(corners, ids) -> dict:
    """What the flight log says of the course at each corner: (event kind, place) -> the
    line's tail (the share taken at the corner's switch, or carried to the next one)."""
    notes = {}
    for c in corners:
        if c.deferred:
            now = (f"taking {c.early_share:+.3f} of the turn" if c.early_share
                   else "carried on")
            notes[(EventKind.CORNER, c.place)] = (
                f", the course {now}; {c.share:.3f} of the turn at the next switch")
            notes[(EventKind.SEGMENT_SWITCH, c.at_place)] = (
                f", the course taking {c.share:.3f} of the turn of the corner onto beacon "
                f"{ids[c.place]}")
        else:
            notes[(EventKind.CORNER, c.place)] = f", the course taking {c.share:.3f} of the turn"
    return notes


def _result_name(result: int) -> str:
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name if entry else str(result)


class Companion:
    """Fly one scenario over one link.

    Parameters
    ----------
    scenario : Scenario
    link : MavLink
    source : bearing source (see :mod:`companion.adapters.bearings`)
    log : callable
        Receives one line per phase change and segment switch.
    clock : callable
        Wall clock (seconds) for link timeouts and the tick forecast; flight timing uses
        autopilot time.
    spin_ahead_s : float or None
        Busy-wait from this long before the expected tick to this long after it (None:
        ``mavlink.spin_ahead_s``; ``simulate`` sets its own in lockstep).
    max_tick_age_s : float or None
        A tick whose datagram arrived longer ago than this (wall time) is not answered
        (None: one setpoint period; ``simulate`` in lockstep sets ``math.inf``, since the
        stub's time then waits for the answer).
    """

    def __init__(self, scenario: Scenario, link: MavLink, source, log: Callable[[str], None],
                 clock: Callable[[], float] = time.monotonic,
                 spin_ahead_s: float | None = None, max_tick_age_s: float | None = None):
        self.sc = scenario
        self.link = link
        self.source = source
        self.log = log
        self.clock = clock
        self.life = Lifecycle()
        self.result = FlightResult()
        self.hb: Heartbeat | None = None
        self.ap: Dialect = PX4          # set from the first HEARTBEAT (_check_autopilot)
        self._armed_by_us = False       # armed on the ground here: ArduCopter takes off
        self._taking_off = False        # CLIMB by MAV_CMD_NAV_TAKEOFF, without setpoints
        self._end_mode = ""             # the mode END hands over to
        self.refusals = Refusals()      # why the autopilot refused, when it does
        self.att: Attitude | None = None
        self.pos: Position | None = None
        self.acks: list[Ack] = []
        self.stop_signal: int | None = None
        self.frame = scenario.frame           # the first piece's (where guidance begins)
        self._line = BrokenLine.of(scenario.frames)     # the whole line, for the floor
        #: each corner's share of the turn, solved here (a few ms a corner), not in flight
        corners = scenario.corner_schedule()
        #: the course's step at the switch onto each place, and what the log says of it
        self._steps = scenario.place_course_steps(corners)
        self._skip_steps = scenario.skip_course_steps(corners)
        self._after_steps = scenario.after_skip_course_steps(corners)
        self._step_notes = _step_notes(corners, [b.id for b in scenario.beacons])
        self._passed_before = False     # did the last switch pass over a beacon (the log)
        self.core: SequentialPN | None = None
        self.alt_target_m = scenario.vehicle.start_altitude_m
        self.yaw_target_rad = self.frame.wall2ned_angle(scenario.guidance.initial_heading_rad)
        self._z_hold_m: float | None = None
        self._hold_ned: tuple[float, float, float] | None = None   # position held, NED m
        v = scenario.vehicle
        self.start_ned_m = (v.start_north_m, v.start_east_m, -v.start_altitude_m)
        self._carrot: list[float] | None = None   # the transit's moving target, NED m
        self._carrot_t = math.nan
        self._trim = [0.0, 0.0, math.nan]   # align: position-target trim (N, E, m; time, s)
        self.track: TrackHold | None = None
        # the velocity estimate's error: fed forward in guidance when bias_window_s > 0,
        # and always what the speed over ground is measured with (_speed_m_s)
        window_s = scenario.guidance.bias_window_s
        self.vbias = VelocityBias(window_s or BIAS_WINDOW_S)
        self._bias_feedforward = window_s > 0.0
        self._tick_age_ns = int(1e9 * (1.0 / scenario.mavlink.setpoint_rate_hz
                                       if max_tick_age_s is None else min(max_tick_age_s, 1e6)))
        self.stale_ticks = 0            # ticks not answered: their datagram was too old
        self._last_hb_wall: float | None = None
        self._loop_wall: float | None = None
        self._stall_s = 0.0             # the last stall of our own loop, s
        self._stall_t = 0.0             # autopilot time when it began (last ATTITUDE), s
        self._position_said = -math.inf  # waiting for a position estimate: last line
        self._end_reason = ("completed", "")
        self._clock = SetpointClock(scenario.mavlink.setpoint_rate_hz)
        #: how long a setpoint is held (the course is given half of it ahead)
        self._setpoint_period_s = 1.0 / scenario.mavlink.setpoint_rate_hz
        self._att_wall_s = 0.0          # wall time the last ATTITUDE came
        self._samples_used = 0          # bearing samples answered so far (separate sources)
        self._budget = AnswerBudget(2.0 * scenario.mavlink.setpoint_rate_hz)
        self._course_pos: Position | None = None
        self._trigger_ns: int | None = None  # arrival stamp of the datagram being answered
        self._forecast = TickForecast()
        self._spin_ahead_s = (scenario.mavlink.spin_ahead_s if spin_ahead_s is None
                              else spin_ahead_s)
        self._samples_seen = 0          # bearing samples forecast so far (separate sources)
        self._streams_requested = False  # MAV_CMD_SET_MESSAGE_INTERVAL sent (see _check_streams)
        sensor = scenario.sensor
        #: reported ids -> places in the sequence (the core, the gate and the logs' "beacon
        #: N" work in places; ids may repeat along a long path)
        self.index = scenario.beacon_index()
        # bearings computed from the position estimate need no check against it
        self.gate = None if sensor.source == "virtual" else BearingGate(
            dict(enumerate(self.index.ne_m)), sensor.gate_rad,
            scenario.vehicle.speed_m_s, scenario.guidance.min_clearance_m)

    def dropped(self) -> dict[str, int]:
        """What was dropped on the way in, by reason: the autopilot link's counts (see
        :class:`MavLink`), a camera's own link's, and the bearing gate's."""
        counts: dict[str, int] = {}
        camera = getattr(self.source, "_link", None)
        for part in (self.link.dropped, camera.dropped if camera is not None else {},
                     getattr(self.source, "dropped", {}), self.index.dropped,
                     self.gate.dropped if self.gate is not None else {}):
            for why, n in part.items():
                counts[why] = counts.get(why, 0) + n
        return {why: n for why, n in sorted(counts.items()) if n}

    # --- helpers --------------------------------------------------------------------
    def _go(self, stage: Stage, t_s: float, detail: str = "") -> None:
        self.life.go(stage, t_s)
        self.log(f"[t={t_s:9.3f} s] {stage.value}{': ' + detail if detail else ''}")

    def _stale(self) -> bool:
        """Is the datagram being answered older than ``max_tick_age_s`` (wall time)? Then
        the loop was held up (a machine pause, a SIGSTOP between reading it and answering
        it) and its answer would be a command from the past: it is not sent."""
        ref_ns = self._trigger_ns if self._trigger_ns is not None else self.link.rx_age_ref_ns
        if time.time_ns() - ref_ns <= self._tick_age_ns:
            return False
        self.stale_ticks += 1
        self._note(STALE_EVENT)                 # so that a replay leaves it unanswered too
        return True

    def _note(self, text: str) -> None:
        """A note in the flight's telemetry log (adapters.tlog.TlogWriter.event), if the
        link keeps one: what a replay must know that no frame shows."""
        tlog = getattr(self.link, "tlog", None)
        if tlog is not None:
            tlog.event(text)

    def _ms(self, t_s: float) -> int:
        # time_boot_ms echoes the latest ATTITUDE (PX4 ignores it; the stub's lockstep
        # matches answers to ticks with it), also for a bearing tick between ATTITUDEs
        return int(round((self.att.t_s if self.att is not None else t_s) * 1000.0))

    def _send(self, t_s: float, vel, z_m: float, yaw_rate: float, body: bool = False) -> None:
        """A velocity setpoint (guidance): xy velocity, the altitude held at ``z_m``."""
        if self._stale():
            return
        ms = self._ms(t_s)
        if body or self.ap.altitude_by_velocity:
            z = self.pos.pos_ned_m[2] if self.pos else z_m
            vz = Z_GAIN_1_S * (z_m - z)
            frame = M.MAV_FRAME_BODY_NED if body else M.MAV_FRAME_LOCAL_NED
            self._emit(t_s, ms, frame, MASK_VEL_YAWRATE, (0.0, 0.0, 0.0), (vel[0], vel[1], vz),
                       yaw_rate)
        else:
            self._emit(t_s, ms, M.MAV_FRAME_LOCAL_NED, MASK_VEL_XY_Z_YAWRATE, (0.0, 0.0, z_m),
                       (vel[0], vel[1], 0.0), yaw_rate)

    def _emit(self, t_s: float, ms: int, frame: int, mask: int, pos, vel, yaw_rate) -> None:
        """Hand a setpoint to the link; one that is not finite is refused there: a hold goes
        out instead, and the flight ends as a fault (exit 5)."""
        try:
            self.link.setpoint(ms, frame, mask, pos, vel, yaw_rate)
        except BadSetpoint as exc:
            if self.life.stage is Stage.END or self.pos is None:
                self.life.go(Stage.STOPPED, t_s)
                raise
            hold = self.pos.pos_ned_m
            self.link.setpoint(ms, M.MAV_FRAME_LOCAL_NED, MASK_POS_YAWRATE, hold,
                               (0.0, 0.0, 0.0), 0.0)
            self._begin_end(t_s, "fault", exc.one_line(), "hold")

    def _send_position(self, t_s: float, pos_ned_m, yaw_rate: float = 0.0) -> None:
        """A position setpoint (hold, climb, transit, align): type_mask 1528, which PX4 and
        ArduCopter both fly as a position target with a yaw rate."""
        if self._stale():
            return
        self._emit(t_s, self._ms(t_s), M.MAV_FRAME_LOCAL_NED, MASK_POS_YAWRATE, pos_ned_m,
                   (0.0, 0.0, 0.0), yaw_rate)

    def _hold_here(self) -> None:
        """Hold where the vehicle is now (or, before any position, where it next shows)."""
        self._hold_ned = self.pos.pos_ned_m if self.pos is not None else None

    def _hold(self, t_s: float, z_m: float | None = None, yaw_rate: float = 0.0) -> None:
        """Hold a position, not a velocity: a velocity of zero lets a vehicle whose
        velocity estimate is off drift (PX4 SIH: 0.45-1.14 m during climb and align)."""
        if self._hold_ned is None:
            if self.pos is None:
                return self._send(t_s, (0.0, 0.0), self._z_hold_m or 0.0, yaw_rate)
            self._hold_ned = self.pos.pos_ned_m
        n, e, d = self._hold_ned
        self._send_position(t_s, (n, e, d if z_m is None else z_m), yaw_rate)

    def _stamp(self) -> str:
        """A log line's time: the latest ATTITUDE's, or n/a before the first."""
        return f"[t={self.att.t_s:9.3f} s]" if self.att is not None else f"[t={'n/a':>9} s]"

    def _on_text(self, rec: StatusText) -> None:
        """The autopilot's warnings (and worse) go to the log, and to :class:`Refusals`."""
        if rec.severity > M.MAV_SEVERITY_WARNING:
            return
        self.refusals.warning(self.clock(), rec.text)
        self.log(f"{self._stamp()} autopilot says: {rec.text}")

    def _refuse(self, what: str, result: str, command: int | None = None) -> None:
        """The autopilot refused: the flight ends with its reason (see :class:`Refusals`);
        meanwhile the stage goes on holding."""
        self.refusals.refuse(what, result, self.clock(), command)

    def _rejected(self, command: int) -> Ack | None:
        for a in self.acks:
            if a.command == command and a.result not in (M.MAV_RESULT_ACCEPTED,
                                                         M.MAV_RESULT_IN_PROGRESS):
                return a
        return None

    @property
    def _altitude_m(self) -> float:
        return 0.0 - self.pos.pos_ned_m[2] if self.pos else 0.0     # never -0.0

    def _begin_end(self, t_s: float, outcome: str, reason: str, action: str) -> None:
        self._end_reason = (outcome, reason)
        self._hold_here()
        self._end_mode = self.ap.land_mode if action == "land" else self.ap.hold_mode
        if action == "land":
            self.link.command(M.MAV_CMD_NAV_LAND)
        else:
            self.link.set_mode(self.ap.set_mode_params(self.ap.hold_mode))
        self._go(Stage.END, t_s, f"{outcome}{' (' + reason + ')' if reason else ''}; "
                 f"handing over to {self._end_mode}")

    # --- the loop -------------------------------------------------------------------
    def run(self) -> FlightResult:
        """Fly until done; raises a :class:`CompanionError` on link loss or takeover."""
        mcfg = self.sc.mavlink
        wall0 = self.clock()
        last_own_hb = -math.inf
        wake_fd = self.source.fileno()      # a camera's own socket also wakes the loop
        self._loop_wall = wall0
        try:
            while self.life.stage not in (Stage.DONE, Stage.STOPPED):
                spin_in, spin_for = self._forecast.spin_window(self.clock(), self._spin_ahead_s)
                records = self.link.read(0.02, wake_fd, spin_in, spin_for)
                if self._stalled(self.clock()):
                    continue                      # what was read is the stall's backlog
                ticked = False
                feed = self.source.feed
                for rec in records:
                    feed(rec)
                    if rec.__class__ is Bearing:      # most records: the source's alone
                        continue
                    if isinstance(rec, Attitude):
                        self.att = rec
                        self._att_wall_s = self.clock()
                        ticked = True
                    elif isinstance(rec, Position):
                        self.pos = rec
                        self.vbias.feed(rec.t_s, rec.pos_ned_m, rec.vel_ned_m_s)
                    elif isinstance(rec, Heartbeat):
                        self.hb = rec
                        self._last_hb_wall = self.clock()
                        if self.result.first_heartbeat_wall_s is None:
                            self.result.first_heartbeat_wall_s = self._last_hb_wall
                            self._check_autopilot(rec)
                        self._supervise_mode()
                    elif isinstance(rec, ModeReport):
                        self._on_mode_report(rec)
                    elif isinstance(rec, Ack):
                        self.acks.append(rec)
                        self.refusals.acked(rec.command, self.clock())
                    elif isinstance(rec, StatusText):
                        self._on_text(rec)
                    elif isinstance(rec, Reboot):
                        self.log(f"{self._stamp()} the autopilot rebooted: its clock restarted "
                                 f"at {rec.t_s:.3f} s (was {rec.was_s:.3f} s)")
                        self.life.go(Stage.STOPPED, self.att.t_s if self.att else 0.0)
                        raise LinkClosed(self.link.url, f"the autopilot rebooted (its clock "
                                         f"restarted at {rec.t_s:.3f} s)")
                self.source.poll(self._autopilot_now())    # stamps what arrived
                if self.refusals.pending and (refused := self.refusals.due(self.clock())):
                    self.life.go(Stage.STOPPED, self.att.t_s if self.att else 0.0)
                    raise refused
                if self.stop_signal is not None:
                    self._on_signal()
                t = self._tick_time(ticked)
                self._observe_tick(t is not None)
                if t is not None and self._stale():
                    t = None
                if t is not None:
                    sent = self.link.sent_setpoints
                    self._tick(t)                 # answer first, housekeeping after
                    if self.link.sent_setpoints != sent and self._trigger_ns is not None:
                        self.result.answer_latency.add_ns(self._trigger_ns, self.link.tx_ns)
                now = self.clock()
                if now - last_own_hb >= 1.0:
                    self.link.heartbeat()
                    last_own_hb = now
                if self.life.stage is Stage.WAIT_HEARTBEAT:
                    if self.hb is None and now - wall0 > mcfg.connect_timeout_s:
                        raise LinkTimeout("heartbeat", mcfg.connect_timeout_s, self.link.url,
                                          self._no_heartbeat_hint())
                    if self.hb is not None:
                        self._check_streams(now - self.result.first_heartbeat_wall_s)
                elif (self._last_hb_wall is not None
                      and now - self._last_hb_wall > mcfg.heartbeat_timeout_s):
                    self.life.go(Stage.STOPPED, self.att.t_s if self.att else 0.0)
                    raise LinkTimeout("heartbeat", mcfg.heartbeat_timeout_s, self.link.url,
                                      self._no_heartbeat_hint())
        finally:
            self.result.setpoints_sent = self.link.sent_setpoints
        return self.result

    def _no_heartbeat_hint(self) -> str:
        """What the drop counts say about a silent autopilot (signing, a stranger's ids)."""
        dropped = self.link.dropped
        if dropped["bad_signature"]:
            hint = (f"{dropped['bad_signature']} packets dropped for a bad or missing "
                    "signature: does the autopilot sign with the key in "
                    "mavlink.signing_key_file?")
            ahead_s = self.link.signing_ahead_s()
            if ahead_s > SIGNING_AHEAD_WARN_S:
                hint += (f" Or is its clock right? Our signing timestamp is {ahead_s:.0f} s "
                         "ahead of this computer's clock (it never goes back: the "
                         f"{self.link.signing.timestamp_path.name} beside the key), so "
                         "frames stamped by the wall clock look over a minute old; if this "
                         "computer's clock is right, delete that file")
            return hint
        if dropped["foreign_ids"] and self.link.peer_ids is None:
            return (f"{dropped['foreign_ids']} packets dropped from other system ids than "
                    "mavlink.autopilot_system_id / autopilot_component_id")
        return ""

    def _stalled(self, now: float) -> bool:
        """Was our own loop stopped for longer than ``mavlink.stall_timeout_s`` (a machine
        pause, SIGSTOP, a swap storm)? Then the autopilot may have failed safe meanwhile,
        and what waits on the link is the stall's backlog (the kernel keeps the oldest
        datagrams and drops the rest once the buffer is full). Drop it all, forget the
        telemetry, and send nothing until a fresh HEARTBEAT says which mode the vehicle is
        in (see :meth:`_after_stall`)."""
        gap, self._loop_wall = now - self._loop_wall, now
        if gap <= self.sc.mavlink.stall_timeout_s:
            return False
        self._note(f"{STALL_EVENT} {gap:.6f}")  # so that a replay stalls here too
        dropped = self.link.drain()
        self._stall_s = gap
        self._stall_t = self.att.t_s if self.att is not None else 0.0
        self.att = self.pos = None
        self._att_wall_s = now
        self._forecast = TickForecast()
        if self._last_hb_wall is not None:
            self._last_hb_wall = now          # a fresh HEARTBEAT gets the whole timeout
        stage = self.life.stage
        self.log(f"[t={'n/a':>9} s] the companion's loop was stopped for {gap:.2f} s (over "
                 f"mavlink.stall_timeout_s {self.sc.mavlink.stall_timeout_s:g} s) in {stage.value}; "
                 f"dropped {dropped} bytes of backlog")
        if stage in STALL_STAGES:
            self.hb = None
            self.life.go(Stage.STALLED, self._stall_t)
            self.log(f"[t={'n/a':>9} s] stalled: no setpoint until a fresh HEARTBEAT")
        return True

    def _after_stall(self) -> None:
        """The first HEARTBEAT after a stall: if the autopilot already took over (PX4's
        offboard-loss failsafe), the flight is over; if it did not (ArduCopter has no such
        failsafe, only GUID_TIMEOUT), the companion hands the vehicle to the hold mode
        itself. Either way it never resumes a flight on data from before the stall."""
        why = (f"after the companion stalled for {self._stall_s:.2f} s")
        if self.hb.mode != self.ap.control_mode:
            self.life.go(Stage.STOPPED, self._stall_t)
            self.log(f"[t={'n/a':>9} s] stopped: autopilot switched to {self.hb.mode} {why}")
            self.result.outcome, self.result.reason = "offboard_lost", self.hb.mode
            raise OffboardLost(self.hb.mode, self._stall_t, self.ap.control_mode, why)
        self._begin_end(self._stall_t, "offboard_lost",
                        f"still in {self.hb.mode} {why}", "hold")

    def _needed_streams(self):
        """(msg id, name, last seen, rate to ask for, hint) of the telemetry a flight needs."""
        return ((M.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", self.att,
                 self.sc.mavlink.setpoint_rate_hz, ""),
                (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", self.pos,
                 POSITION_REQUEST_HZ, "does the autopilot have a local position estimate?"))

    def _request_streams(self, streams, why: str) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each stream, once per flight; ``why`` is the log
        line's lead, with ``{name}`` for the message."""
        self._streams_requested = True
        for msg_id, name, _seen, hz, _hint in streams:
            self.link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
            self.log(f"{self._stamp()} {why.format(name=name)}; asked for it at {hz:g} Hz "
                     f"(MAV_CMD_SET_MESSAGE_INTERVAL)")

    def _check_streams(self, waited_s: float) -> None:
        """The autopilot is there but a stream the flight needs is not (a link configured
        without it, or PX4 without a local position estimate): ask for it once with
        MAV_CMD_SET_MESSAGE_INTERVAL, then give up after ``mavlink.connect_timeout_s``."""
        missing = [s for s in self._needed_streams() if s[2] is None]
        if not missing:
            return
        if waited_s >= STREAM_REQUEST_AFTER_S and not self._streams_requested:
            self._request_streams(missing, "no {name} on this link after "
                                  f"{STREAM_REQUEST_AFTER_S:g} s")
        floor_s = STREAM_REQUEST_AFTER_S + 1.0
        position_only = missing[0][0] == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        if position_only and self.att is not None:
            # the autopilot is alive but has no position estimate yet (PX4: no local
            # position; ArduPilot: the EKF does not use GPS yet): wait for it, saying so
            timeout_s = self.sc.mavlink.position_timeout_s
            if waited_s - self._position_said >= POSITION_PROGRESS_S:
                first = self._position_said == -math.inf
                self._position_said = waited_s if not first else 0.0
                self.log(f"{self._stamp()} " + (
                    f"waiting for a position estimate ({self.ap.position_wait}): no "
                    f"LOCAL_POSITION_NED yet; up to {timeout_s:g} s (mavlink.position_timeout_s)"
                    if first else f"still no position estimate after {waited_s:.0f} s "
                    f"of {timeout_s:g} s"))
        else:
            timeout_s = self.sc.mavlink.connect_timeout_s
        if waited_s > max(timeout_s, floor_s):
            _msg_id, name, _seen, _hz, hint = missing[0]
            self.life.go(Stage.STOPPED, 0.0)
            self.result.outcome, self.result.reason = "error", f"no {name}"
            raise LinkTimeout(name, timeout_s, self.link.url, hint)

    def _observe_tick(self, answered: bool) -> None:
        """Feed the forecast with what drives the tick: the ATTITUDEs that are answered
        (every other one with PX4's 100 Hz onboard stream: no spinning before the others),
        or a camera's samples."""
        if self.source.separate:
            if self.source.samples == self._samples_seen:
                return
            self._samples_seen = self.source.samples
        elif not answered:
            return
        self._forecast.observe(self.clock())

    def _autopilot_now(self) -> float:
        """Autopilot time now: the last ATTITUDE's time plus the wall time since it came."""
        if self.att is None:
            return -math.inf
        return self.att.t_s + min(self.clock() - self._att_wall_s, MAX_EXTRAPOLATION_S)

    def _tick_time(self, ticked: bool) -> float | None:
        """The autopilot time of the tick to answer now, or None.

        Normally every due ATTITUDE (see :class:`SetpointClock`). With bearings on their own
        socket the camera is the guidance clock, in every stage: a new sample is answered at
        once, stamped with the extrapolated autopilot time, within a budget of twice
        ``setpoint_rate_hz`` (see :class:`AnswerBudget`; in practice the camera's rate);
        a sample over the budget waits for the next event. While the camera has been silent
        for ``KEEPALIVE_PERIODS`` periods the due ATTITUDEs are answered instead, at the
        setpoint rate, and no sample is answered once the last ATTITUDE is older than
        ``MAX_EXTRAPOLATION_S`` (the camera alone must not keep PX4's offboard stream alive).
        Times may step back a little when an ATTITUDE follows an extrapolated tick; the core
        ignores a dt <= 0.
        """
        if self.att is None:
            return None
        if self.source.separate:
            period = self._clock.period_s
            due = ticked and self._clock.due(self.att.t_s)    # the ATTITUDE keeps its phase
            if self.source.samples != self._samples_used:
                if self.link.pending():
                    return None     # read the autopilot first: its ATTITUDE may be newer
                if self.clock() - self._att_wall_s > MAX_EXTRAPOLATION_S:
                    return None     # no ATTITUDE: no yaw to steer by, and PX4 must fail safe
                t = self._autopilot_now()
                if self._budget.take(t, self.clock()):
                    self._samples_used = self.source.samples
                    self._trigger_ns = self.source.rx_ns
                    return t
                return None
            if due and self.source.sample(self.att.t_s, KEEPALIVE_PERIODS * period) is None:
                self._trigger_ns = self.link.rx_ns
                return self.att.t_s
            return None
        if ticked and self._clock.due(self.att.t_s):
            self._trigger_ns = self.link.rx_ns
            return self.att.t_s
        return None

    def _check_autopilot(self, hb: Heartbeat) -> None:
        """Pick the dialect (PX4 or ArduPilot Copter), or say at once that this autopilot
        cannot be flown, instead of failing on its mode later. ArduPilot is asked for the
        streams the flight needs straight away."""
        try:
            self.ap = dialect_for(hb.autopilot, hb.mav_type)
        except UnsupportedAutopilot:
            self.life.go(Stage.STOPPED, 0.0)
            self.result.outcome, self.result.reason = "error", "unsupported autopilot"
            raise
        self.log(f"{self._stamp()} autopilot: {self.ap.name} ({hb.mode}, "
                 f"{'armed' if hb.armed else 'disarmed'})")
        if self.ap.request_streams:
            self._request_streams(self._needed_streams(),
                                  "{name}: ArduPilot streams at the port's SRn_ rates")
        if self.ap.mode_report:
            hz = self.sc.mavlink.setpoint_rate_hz
            self.link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, CURRENT_MODE_ID, 1e6 / hz)
            self.log(f"{self._stamp()} CURRENT_MODE asked for at {hz:g} Hz: {self.ap.name}'s "
                     "HEARTBEAT comes at 1 Hz, a mode change is seen sooner in it")

    def _on_mode_report(self, rec: ModeReport) -> None:
        """A CURRENT_MODE from the adopted autopilot: its mode, sooner than its HEARTBEAT.
        Before the first HEARTBEAT (which picks the dialect) it means nothing yet."""
        if self.hb is None:
            return
        mode = self.ap.mode_name(rec.custom_mode)
        if mode != self.hb.mode:
            self.hb = replace(self.hb, mode=mode, custom_mode=rec.custom_mode)
            self._supervise_mode()

    def _on_signal(self) -> None:
        stage = self.life.stage
        t = self.att.t_s if self.att else 0.0
        if stage in (Stage.END, Stage.DONE, Stage.STOPPED):
            return
        self._note(f"{SIGNAL_EVENT} {self.stop_signal}")   # a replay is stopped here too
        if stage is Stage.WAIT_HEARTBEAT or self.att is None:
            self.life.go(Stage.STOPPED, t)
            self.result.outcome, self.result.reason = "interrupted", "signal before flight"
            self.result.exit_code = 128 + self.stop_signal
            return
        self._begin_end(t, "interrupted", f"signal {self.stop_signal}", "hold")

    def _supervise_mode(self) -> None:
        """Leaving OFFBOARD (GUIDED) while we fly it: stop commanding at once, never
        re-request. After a stall, the first HEARTBEAT decides (:meth:`_after_stall`)."""
        if self.life.stage is Stage.STALLED:
            return self._after_stall()
        if self.life.stage in CONTROL_STAGES and self.hb.mode != self.ap.control_mode:
            t = self.att.t_s if self.att else 0.0
            self.life.go(Stage.STOPPED, t)
            self.log(f"[t={t:9.3f} s] stopped: autopilot switched to {self.hb.mode}")
            self.result.outcome, self.result.reason = "offboard_lost", self.hb.mode
            raise OffboardLost(self.hb.mode, t, self.ap.control_mode)

    # --- one autopilot tick -------------------------------------------------------------
    def _tick(self, t: float) -> None:
        life, stage = self.life, self.life.stage
        if stage is Stage.WAIT_HEARTBEAT:
            if self.hb is None or self.pos is None:
                return
            self._z_hold_m = self.pos.pos_ned_m[2]
            self._hold_here()
            self._go(Stage.PRESTREAM, t, f"autopilot found ({self.hb.mode}, "
                     f"{'armed' if self.hb.armed else 'disarmed'}); streaming hold setpoints")
            stage = life.stage
        if stage is Stage.PRESTREAM:
            self._hold(t)
            if t - life.since_s >= self.ap.prestream_s:
                self.acks.clear()
                mode = self.ap.control_mode
                self.link.set_mode(self.ap.set_mode_params(mode))
                self._go(Stage.REQUEST_CONTROL, t, f"MAV_CMD_DO_SET_MODE {mode} sent")
        elif stage is Stage.REQUEST_CONTROL:
            self._hold(t)
            mode = self.ap.control_mode
            bad = self._rejected(M.MAV_CMD_DO_SET_MODE)
            if bad is not None:
                return self._refuse(mode, _result_name(bad.result), bad.command)
            if self.hb.mode == mode:
                if self.hb.armed:
                    self._climb_or_align(t)
                else:
                    if self.sc.mavlink.arm:
                        self.acks.clear()
                        self.link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
                    self._go(Stage.ARMING, t, f"{mode} confirmed by HEARTBEAT; " + (
                        "arming" if self.sc.mavlink.arm else "waiting for the pilot to arm"))
            elif t - life.since_s > CONFIRM_TIMEOUT_S:
                return self._refuse(mode, f"HEARTBEAT still shows {self.hb.mode} after "
                                    f"{CONFIRM_TIMEOUT_S:g} s")
        elif stage is Stage.ARMING:
            self._hold(t)
            bad = self._rejected(M.MAV_CMD_COMPONENT_ARM_DISARM)
            if bad is not None:
                return self._refuse("arming", _result_name(bad.result), bad.command)
            if self.hb.armed:
                self._armed_by_us = True
                self._climb_or_align(t)
            elif t - life.since_s > (CONFIRM_TIMEOUT_S if self.sc.mavlink.arm
                                     else self.sc.mavlink.connect_timeout_s):
                raise FlightAborted("vehicle not armed" + ("" if self.sc.mavlink.arm else
                                    " (mavlink.arm is false and nobody armed it)"))
        elif stage is Stage.CLIMB:
            if self._taking_off:
                bad = self._rejected(M.MAV_CMD_NAV_TAKEOFF)   # and no setpoint: it would
                if bad is not None:                           # end ArduCopter's takeoff
                    return self._refuse("takeoff", _result_name(bad.result), bad.command)
            else:
                self._hold(t, -self.alt_target_m)
            if t - life.since_s > CONFIRM_TIMEOUT_S + self.alt_target_m / CLIMB_MIN_M_S:
                raise FlightAborted(f"climb to {self.alt_target_m:g} m not done after "
                                    f"{t - life.since_s:.1f} s (at {self._altitude_m:.2f} m)")
            if abs(self._altitude_m - self.alt_target_m) < ALT_TOLERANCE_M:
                self._start_transit(t, f"at {self._altitude_m:.2f} m")
        elif stage is Stage.TRANSIT:
            self._transit(t)
        elif stage is Stage.ALIGN:
            err = wrap_pi(self.yaw_target_rad - self.att.yaw_rad)
            off_m = self._off_start_m()
            if (abs(err) < ALIGN_TOLERANCE_RAD and off_m < START_TOLERANCE_M
                    and self._settled()):
                self._start_guide(t, off_m)
                self._guide(t)
            elif t - life.since_s > SETTLE_TIMEOUT_S:
                raise FlightAborted(f"could not settle at the start within {SETTLE_TIMEOUT_S:g} s"
                                    f" ({off_m:.2f} m off it, yaw {math.degrees(err):+.1f} deg"
                                    " from alpha_1i)")
            else:
                rate = max(-ALIGN_MAX_RATE_RAD_S, min(ALIGN_MAX_RATE_RAD_S, ALIGN_GAIN_1_S * err))
                self._hold_start(t, rate)
        elif stage is Stage.GUIDE:
            self._guide(t)
        elif stage is Stage.HOLD:
            if self.source.sample(t, self.sc.sensor.timeout_s) is not None:
                self._go(Stage.GUIDE, t, "bearings back; resuming guidance")
                self._guide(t)
            elif t - life.since_s > self.sc.sensor.hold_max_s:
                self._hold(t)
                self._begin_end(t, "sensor_lost", f"no bearings for {self.sc.sensor.hold_max_s:g} s",
                                self.sc.mavlink.end_action)
            else:
                self._hold(t)
        elif stage is Stage.END:
            self._hold(t)
            if self.hb.mode == self._end_mode or t - life.since_s > CONFIRM_TIMEOUT_S:
                outcome, reason = self._end_reason
                self.result.outcome, self.result.reason = outcome, reason
                self.result.end_t_s = t
                if outcome == "interrupted":
                    self.result.exit_code = 128 + (self.stop_signal or 0)
                elif outcome == "offboard_lost":
                    self.result.exit_code = OffboardLost.exit_code
                elif outcome != "completed":
                    self.result.exit_code = FlightAborted.exit_code
                self._go(Stage.DONE, t, f"autopilot in {self.hb.mode}")

    def _climb_or_align(self, t: float) -> None:
        """Next stage once armed in OFFBOARD or GUIDED (this tick's hold setpoint is already
        sent). ArduCopter armed on the ground here takes off with MAV_CMD_NAV_TAKEOFF."""
        mode = self.ap.control_mode
        if self._altitude_m < self.alt_target_m - ALT_TOLERANCE_M:
            self._taking_off = self.ap.takeoff_by_command and self._armed_by_us
            if self._taking_off:
                self.acks.clear()
                # param 7: metres above home; the rest unused by ArduCopter
                self.link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.alt_target_m)
            self._hold_here()
            self._go(Stage.CLIMB, t, f"armed in {mode}; climbing to {self.alt_target_m:g} m"
                     + (" (MAV_CMD_NAV_TAKEOFF)" if self._taking_off else ""))
        else:
            self._start_transit(t, f"in {mode}, armed")

    # --- to the start -------------------------------------------------------------------
    def _start_transit(self, t: float, why: str) -> None:
        """Fly to the configured start at the start altitude, at most the guidance speed:
        a position target (the carrot) moves from where the vehicle is to the start."""
        n, e, _d = self.pos.pos_ned_m
        self._z_hold_m = -self.alt_target_m
        self._carrot = [n, e, -self.alt_target_m]
        self._carrot_t = t
        self._go(Stage.TRANSIT, t, f"{why}; to the start ({self._off_start_m():.2f} m away) "
                 f"at {self.sc.vehicle.speed_m_s:g} m/s")

    def _transit(self, t: float) -> None:
        c = self._carrot
        sn, se, sd = self.start_ned_m
        dn, de = sn - c[0], se - c[1]
        left_m = math.hypot(dn, de)
        step_m = min(left_m, self.sc.vehicle.speed_m_s * max(0.0, t - self._carrot_t))
        self._carrot_t = t
        if left_m > 0.0:
            c[0] += dn * step_m / left_m
            c[1] += de * step_m / left_m
        err = wrap_pi(self.yaw_target_rad - self.att.yaw_rad)   # yaw on the way
        rate = max(-ALIGN_MAX_RATE_RAD_S, min(ALIGN_MAX_RATE_RAD_S, ALIGN_GAIN_1_S * err))
        if left_m - step_m <= 0.0:            # the target is at the start: hold it there
            self._trim = [0.0, 0.0, math.nan]
            self._hold_start(t, rate)
            self._go(Stage.ALIGN, t, f"at the start ({self._off_start_m():.2f} m off); aligning "
                     f"yaw to {math.degrees(self.yaw_target_rad):.2f} deg")
            return
        if t - self.life.since_s > SETTLE_TIMEOUT_S + left_m / self.sc.vehicle.speed_m_s:
            raise FlightAborted(f"transit to the start not done after {t - self.life.since_s:.1f}"
                                f" s ({self._off_start_m():.2f} m off it)")
        self._send_position(t, (c[0], c[1], sd), rate)

    def _hold_start(self, t: float, yaw_rate: float) -> None:
        """Hold the configured start, trimmed by an integral of the offset from it: an
        autopilot whose position loop is proportional on its estimate, with a velocity
        estimate that is off, holds a little beside its target (PX4 SIH: MPC_XY_P 0.95
        against a velocity error of 0.2-0.3 m/s, a quarter of a metre). The trim integrates
        only while the vehicle is all but still: integrating the approach (PX4 answers a
        position target in a second or two) winds it up, and PX4 SIH then swung 0.1-0.6 m
        about the start for 16 s before guidance could begin."""
        trim = self._trim
        if self.pos is not None and self.pos.t_s > (trim[2] if trim[2] == trim[2] else -math.inf):
            dt = min(0.1, self.pos.t_s - trim[2]) if trim[2] == trim[2] else 0.0
            if self._speed_m_s() >= START_TRIM_MAX_SPEED_M_S:
                dt = 0.0
            trim[2] = self.pos.t_s
            for i in (0, 1):
                off = self.start_ned_m[i] - self.pos.pos_ned_m[i]
                trim[i] = max(-START_MAX_TRIM_M, min(START_MAX_TRIM_M, trim[i] + START_KI_1_S
                                                     * off * dt))
        sn, se, sd = self.start_ned_m
        self._send_position(t, (sn + trim[0], se + trim[1], sd), yaw_rate)

    def _off_start_m(self) -> float:
        """Horizontal distance from the configured start, m (inf without a position)."""
        if self.pos is None:
            return math.inf
        n, e, _d = self.pos.pos_ned_m
        return math.hypot(n - self.start_ned_m[0], e - self.start_ned_m[1])

    def _speed_m_s(self) -> float:
        """Horizontal speed over ground, m/s, from the position track over the last second:
        the reported velocity is what is wrong on a real vehicle (PX4 SIH began guidance
        moving at 0.33 m/s toward the wall, its velocity estimate less its error reading
        still)."""
        track = self.vbias.track_velocity()
        return math.inf if track is None or self.pos is None else math.hypot(*track)

    def _settled(self) -> bool:
        """Ready to begin guidance: slower than ``START_MAX_SPEED_M_S`` over the last second
        (the law starts from rest, and will ask for the full speed at once), and not nearing
        the beacon line faster than ``START_MAX_APPROACH_M_S`` over the last
        ``START_RECENT_S``: a vehicle that begins while moving toward the wall dips under the
        start's clearance before the autopilot has turned it (PX4 SIH, 0.29 m/s toward it in
        the last quarter second: 0.14 m). PX4 SIH's hold wanders 0.1-0.6 m about its target
        at 0.1-0.4 m/s, so a test for stillness (0.15 m/s over 1 s and over 0.3 s) let it
        begin only after tens of seconds, or not within the settle timeout."""
        if self._speed_m_s() >= START_MAX_SPEED_M_S:
            return False
        recent = self.vbias.track_velocity(START_RECENT_S)
        if recent is None:
            return False
        a = self.frame.azimuth_rad     # y (away from the wall) rate of the recent track
        y_rate_m_s = self.frame.side * (math.sin(a) * recent[0] - math.cos(a) * recent[1])
        return y_rate_m_s > -START_MAX_APPROACH_M_S

    def _start_guide(self, t: float, off_m: float) -> None:
        g = self.sc.guidance
        frames = self.sc.place_frames() if len(self._line.frames) > 1 else None
        self.core = SequentialPN(self.frame, range(len(self.index)), g.fov_rad, frames=frames,
                                 yaw_gain_1_s=g.yaw_gain_1_s, beacon_timeout_s=g.beacon_timeout_s,
                                 course_ki_1_s=g.course_ki_1_s,
                                 initial_alpha_rad=g.initial_heading_rad,   # from rest
                                 course_steps_rad=self._steps,
                                 skip_steps_rad=self._skip_steps,
                                 after_skip_steps_rad=self._after_steps)
        self.track = TrackHold(g.track_gain_1_s, g.track_ki_1_s2, start_ne_m=reference_start(
            self.frame, g.initial_heading_rad, self.start_ned_m[:2], self.pos.pos_ned_m[:2]))
        self.result.guide_start_t_s = t
        self.result.guide_start_off_m = off_m
        self._go(Stage.GUIDE, t, f"alpha_1i {math.degrees(g.initial_heading_rad):.3f} deg, "
                 f"speed {self.sc.vehicle.speed_m_s:g} m/s, {off_m:.3f} m from the start")

    def _too_close(self, t: float) -> bool:
        """The safety floor: estimated closer to the beacon line than
        ``guidance.min_clearance_m`` -> hold at once, and the flight ends as a fault."""
        pos = self.pos
        if pos is None or t - pos.t_s > POSITION_MAX_AGE_S:
            return False
        y_m = self._line.clearance_m(pos.pos_ned_m[0], pos.pos_ned_m[1])
        floor_m = self.sc.guidance.min_clearance_m
        if y_m >= floor_m:
            return False
        self._hold_here()
        self._hold(t)
        self._begin_end(t, "too_close", f"{y_m:.2f} m from the beacon line, under "
                        f"guidance.min_clearance_m {floor_m:g} m", "hold")
        return True

    def _guide(self, t: float) -> None:
        if self._too_close(t):
            return
        sample = self.source.sample(t, self.sc.sensor.timeout_s)
        if sample is None:
            self._hold_here()
            self._hold(t)
            self._go(Stage.HOLD, t, f"bearings older than {self.sc.sensor.timeout_s:g} s; holding")
            return
        # the yaw at t (a bearing tick comes between ATTITUDEs): extrapolated with its rate
        yaw = wrap_pi(self.att.yaw_rad + self.att.yaw_rate_rad_s * (t - self.att.t_s))
        anchor = self.core.active_beacon or 0
        bearings = self.index.places(sample[1], anchor)
        if self.gate is not None:
            pos = self.pos
            bearings = self.gate.check(sample[0], bearings, yaw, self.att.yaw_rate_rad_s, None
                                       if pos is None else (pos.t_s, pos.pos_ned_m[:2],
                                                            pos.vel_ned_m_s[:2]))
        cmd = self.core.step(BearingSample(t, yaw, bearings, self._course(t)))
        if cmd.events:
            self.source.anchor = self.core.active_beacon or 0
        for ev in cmd.events:
            was, now = self._id(ev.from_beacon), self._id(ev.to_beacon)
            if ev.kind in (EventKind.SEGMENT_SWITCH, EventKind.COMPLETE):
                self.result.switches.append(SwitchRecord(t, was, now))
            turn = ""
            if ev.kind in (EventKind.CORNER, EventKind.SEGMENT_SWITCH):
                turn = self._step_note(ev)
            self.log(f"[t={t:9.3f} s] {ev.kind.value}: beacon {was} -> {now}, segment "
                     f"{ev.segment}, N={cmd.gain:.4f}, alpha {math.degrees(cmd.alpha_rad):.3f} deg"
                     f"{turn}")
        self.result.final_alpha_rad = cmd.alpha_rad
        if cmd.done:
            self._hold_here()
            self._hold(t)
            self._begin_end(t, *self._completion(), self.sc.mavlink.end_action)
            return
        if cmd.phase is Phase.HALTED:      # never guess a corner the law cannot fly
            self._hold_here()
            self._hold(t)
            self._begin_end(t, "corner_too_sharp", f"beacon {self._id(cmd.active_beacon)} "
                            "across the corner is behind the vehicle, past the wall or on "
                            "the far side of the nose in its piece's frame: the law cannot "
                            "fly to it", "hold")
            return
        veh = self.sc.vehicle
        pos = self.pos
        course = self.track.step(t, held_course_rad(cmd.course_rad, cmd.course_rate_rad_s,
                                                    self._setpoint_period_s,
                                                    cmd.course_step_rad, cmd.step_late_s),
                                 veh.speed_m_s, *((pos.t_s, pos.pos_ned_m[:2]) if pos else ()))
        vn, ve = velocity_setpoint_ned(course, cmd.course_rate_rad_s, veh.speed_m_s,
                                       veh.velocity_tau_s)
        if self._bias_feedforward:     # the autopilot flies its velocity estimate: offset it
            bn, be = self.vbias.estimate()
            vn, ve = vn + bn, ve + be
        if self.sc.mavlink.frame == "body_ned":
            c, s = math.cos(yaw), math.sin(yaw)
            self._send(t, (c * vn + s * ve, -s * vn + c * ve), self._z_hold_m,
                       cmd.yaw_rate_rad_s, body=True)
        else:
            self._send(t, (vn, ve), self._z_hold_m, cmd.yaw_rate_rad_s)

    def _step_note(self, ev) -> str:
        """What the log line of a switch (or its corner) says of the course's step: the
        corner's plan (:func:`_step_notes`), or, where this switch or the one before it
        passed over a beacon (the schedule's shares for a failed beacon), the step taken."""
        passed = (ev.from_beacon is not None and ev.to_beacon is not None
                  and ev.to_beacon - ev.from_beacon >= 2)
        after = self._passed_before
        if ev.kind is EventKind.SEGMENT_SWITCH:
            self._passed_before = passed
        if not (passed or after):
            return self._step_notes.get((ev.kind, ev.to_beacon), "")
        step = self.core.last_step_rad
        if ev.kind is EventKind.CORNER or step == 0.0:
            return ""
        return (f", the course stepping {math.degrees(step):+.3f} deg (a beacon "
                f"{'passed over here' if passed else 'passed over at the switch before'})")

    def _id(self, place: int | None) -> int | None:
        """The id the sensor reports for the beacon at ``place`` (None for None)."""
        return None if place is None else self.index.ids[place]

    def _completion(self) -> tuple[str, str]:
        """The outcome of a flight past its last beacon: completed, naming any beacon
        skipped that was never seen in view (the paper's Case 3, a failed beacon), or
        ``beacon_skipped`` when a beacon that had been in view was passed over (its bearing
        went missing or wrong at the switch: not the flight the layout promises)."""
        skipped = self.result.skipped = tuple((self._id(i), seen)
                                              for i, seen in self.core.skipped)
        seen = [str(bid) for bid, was_seen in skipped if was_seen]
        if seen:
            return "beacon_skipped", (f"beacon{'s' if len(seen) > 1 else ''} {', '.join(seen)} "
                                      "passed over at a switch after being in view")
        if skipped:
            ids = ", ".join(str(bid) for bid, _ in skipped)
            return "completed", f"skipped beacon{'s' if len(skipped) > 1 else ''} {ids}, never seen"
        return "completed", ""

    def _course(self, t: float) -> float | None:
        """Measured course over ground (LOCAL_POSITION_NED), or None when the position is
        stale or already used, or the vehicle slower than ``COURSE_MIN_SPEED_FRACTION`` of
        its speed."""
        pos = self.pos
        if pos is None or t - pos.t_s > COURSE_MAX_AGE_S or pos is self._course_pos:
            return None           # none, stale, or already used (PX4 sends it at 30 Hz)
        self._course_pos = pos
        vn, ve = pos.vel_ned_m_s[0], pos.vel_ned_m_s[1]
        if math.hypot(vn, ve) < COURSE_MIN_SPEED_FRACTION * self.sc.vehicle.speed_m_s:
            return None
        return math.atan2(ve, vn)
