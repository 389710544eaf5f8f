# Charter: the sans-IO guidance core. Fed bearing samples, it returns heading commands:
# sequential-beacon proportional navigation in its integrated form (eqs. 9, 12-14),
# switching beacons when the look angle reaches the field of view (eq. 7). It never reads
# a clock, a socket, a file or a logger; time comes in with each sample.
"""Sequential-beacon PN guidance (Suresh & Ratnoo 2020, Sections II-III).

In segment k the law is the integrated form of PN (eqs. 12-14)::

    alpha = alpha_ki + N_k (theta - theta_ki),  N_k = -alpha_ki / (-pi/2 - theta_ki)  (eq. 9)

with ``alpha_ki`` and ``theta_ki`` captured at the segment start. Because the commanded
heading is a function of the measured line of sight, not of its derivative, bearing noise
enters the heading once, scaled by ``N_k < 1``, instead of being differentiated.

The segment ends when the look angle to the active beacon, ``sigma = alpha - theta``
(eq. 11: the line of sight from the heading the law commands, as the paper's sensor on the
velocity sees it), reaches ``sigma_max``; the next beacon in sequence that is in view
becomes active, with ``alpha_k+1,i = alpha_kf`` (eq. 19). Samples come at ticks, so the
look angle is found past ``sigma_max`` up to a tick after it got there: the new segment
starts where it got there, ``alpha_k+1,i`` and ``theta_k+1,i`` interpolated between the
sample before and this one (across a corner and a step of the course too, in the new
beacon's frame), and its law gives this sample's heading (see
:meth:`SequentialPN._crossing`). A switch found a tick late would otherwise start the next
segment from wherever the tick fell, and the flight would end up to a centimetre from the
closed form, by the phase of the ticks; interpolated, within a few tenths of a millimetre.
A beacon missing from the samples for longer than ``beacon_timeout_s`` is
declared lost and handled the same way (the paper's Case 3 failed beacon). After the last
beacon the flight is complete.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from companion.core.corners import switch_heading_rad, switch_step_rad
from companion.core.geometry import WallFrame, wrap_pi

HALF_PI = 0.5 * math.pi
NAN = float("nan")
#: the course loop may steer the velocity at most this far from the law's course, rad
MAX_COURSE_CORRECTION_RAD = math.radians(30.0)
#: longest interval one course measurement is integrated over, s
MAX_COURSE_DT_S = 0.1
#: the flight loop gives a measured course only when the vehicle is at least this fraction
#: of its speed (slower, the direction of the velocity means little)
COURSE_MIN_SPEED_FRACTION = 0.5


class Phase(enum.Enum):
    """Where the guidance core is in a flight."""

    READY = "ready"            # no sample yet
    TRACKING = "tracking"      # flying PN on the active beacon
    COASTING = "coasting"      # active beacon briefly missing: heading held
    SEARCHING = "searching"    # no usable beacon in view: heading held
    COMPLETE = "complete"      # past the last beacon: heading held
    HALTED = "halted"          # the next beacon cannot be flown (a corner too sharp): held


class Trigger(enum.Enum):
    """What moves the core from one phase to another."""

    ACQUIRED = "acquired"      # a beacon became active
    MISSING = "missing"        # the active beacon is absent from a sample
    REACQUIRED = "reacquired"  # the active beacon is back before the timeout
    NONE_IN_VIEW = "none"      # no later beacon is in view
    FINISHED = "finished"      # the last beacon's segment ended
    UNFLYABLE = "unflyable"    # the next beacon, across a corner, is behind or past the wall


#: The one place that decides every phase transition. Anything else raises.
TRANSITIONS: dict[tuple[Phase, Trigger], Phase] = {
    (Phase.READY, Trigger.ACQUIRED): Phase.TRACKING,
    (Phase.READY, Trigger.NONE_IN_VIEW): Phase.SEARCHING,
    (Phase.TRACKING, Trigger.ACQUIRED): Phase.TRACKING,
    (Phase.TRACKING, Trigger.MISSING): Phase.COASTING,
    (Phase.TRACKING, Trigger.NONE_IN_VIEW): Phase.SEARCHING,
    (Phase.TRACKING, Trigger.FINISHED): Phase.COMPLETE,
    (Phase.COASTING, Trigger.REACQUIRED): Phase.TRACKING,
    (Phase.COASTING, Trigger.ACQUIRED): Phase.TRACKING,
    (Phase.COASTING, Trigger.NONE_IN_VIEW): Phase.SEARCHING,
    (Phase.COASTING, Trigger.FINISHED): Phase.COMPLETE,
    (Phase.SEARCHING, Trigger.ACQUIRED): Phase.TRACKING,
    (Phase.SEARCHING, Trigger.FINISHED): Phase.COMPLETE,
    (Phase.READY, Trigger.UNFLYABLE): Phase.HALTED,
    (Phase.TRACKING, Trigger.UNFLYABLE): Phase.HALTED,
    (Phase.COASTING, Trigger.UNFLYABLE): Phase.HALTED,
    (Phase.SEARCHING, Trigger.UNFLYABLE): Phase.HALTED,
}


class IllegalTransition(RuntimeError):
    """A phase change that :data:`TRANSITIONS` does not allow (a bug, never user input)."""


class EventKind(enum.Enum):
    """Things the core reports once, on the sample where they happen."""

    SEGMENT_START = "segment_start"    # first segment began
    SEGMENT_SWITCH = "segment_switch"  # look angle reached sigma_max, next beacon active
    BEACON_LOST = "beacon_lost"        # active beacon missing for beacon_timeout_s
    COMPLETE = "complete"              # past the last beacon
    CORNER = "corner"                  # a switch onto another piece: its wall frame rules
    UNFLYABLE = "unflyable"            # across a corner the next beacon cannot be flown


@dataclass(frozen=True, slots=True)
class GuidanceEvent:
    """One event.

    Attributes
    ----------
    kind : EventKind
    t_s : float
        Sample time, seconds.
    from_beacon, to_beacon : int or None
        Beacon ids before and after (None where there is none).
    segment : int
        Segment number after the event (1-based).
    """

    kind: EventKind
    t_s: float
    from_beacon: int | None
    to_beacon: int | None
    segment: int


@dataclass(frozen=True, slots=True)
class BearingSample:
    """What the core is fed.

    Attributes
    ----------
    t_s : float
        Sample time, seconds (any monotonic origin).
    yaw_rad : float
        Vehicle yaw at the sample, NED, clockwise from north, radians.
    bearings_rad : Mapping[int, float]
        Relative bearing of each beacon seen, by id, clockwise from the nose, radians.
        Any subset of the beacons.
    course_rad : float or None
        Measured course over ground, NED, radians, or None when the vehicle is too slow
        for it to mean anything. Used for alpha_1i when given (else the yaw); later
        segments start from the commanded heading (eq. 19). While tracking it closes the
        course loop (``course_ki_1_s``).
    """

    t_s: float
    yaw_rad: float
    bearings_rad: Mapping[int, float]
    course_rad: float | None = None


@dataclass(frozen=True, slots=True)
class GuidanceCommand:
    """What the core returns for each sample.

    Attributes
    ----------
    t_s : float
        Time of the sample this answers, seconds.
    course_rad : float
        Course to command (direction of the velocity setpoint), NED, radians: the law's
        course plus the course-loop correction.
    yaw_rate_rad_s : float
        Commanded heading rate keeping the nose on the course, rad/s (clockwise +).
    alpha_rad : float
        Commanded heading in the wall frame, radians.
    look_rad : float
        Look angle sigma = alpha - theta to the active beacon at this sample (nan when not
        seen), rad: the commanded heading's, which the camera on the nose sees within the
        yaw loop's error.
    active_beacon : int or None
        Id of the beacon being tracked.
    segment : int
        Segment number k (1-based; 0 before the first).
    gain : float
        Navigation gain N_k of the segment (eq. 9).
    phase : Phase
    events : tuple of GuidanceEvent
        Events that happened at this sample.
    """

    t_s: float
    course_rad: float
    yaw_rate_rad_s: float
    alpha_rad: float
    look_rad: float
    active_beacon: int | None
    segment: int
    gain: float
    phase: Phase
    events: tuple[GuidanceEvent, ...]
    course_rate_rad_s: float = 0.0      # rate of the law's course (filtered), rad/s
    #: at a switch found late with a step of the course: the step (rad) and how long after
    #: the crossing the old course was flown (s); the flight loop makes that up in the next
    #: held setpoint (:func:`held_course_rad`). 0 elsewhere
    course_step_rad: float = 0.0
    step_late_s: float = 0.0

    @property
    def done(self) -> bool:
        """True once the flight is past the last beacon."""
        return self.phase is Phase.COMPLETE


class SequentialPN:
    """The guidance core: one object per flight.

    Parameters
    ----------
    frame : WallFrame
        Wall frame of the beacon line.
    beacon_ids : sequence of int
        Beacons in flight order, unique (the flight loop gives places, 0..n-1).
    sigma_max_rad : float
        Field-of-view half-angle that ends a segment, radians.
    yaw_gain_1_s : float
        Proportional gain of the yaw-rate command on the yaw error, 1/s.
    beacon_timeout_s : float
        How long the active beacon may be missing before it is declared lost, s.
    rate_filter_tau_s : float
        Time constant of the low-pass filter on the course-rate feed-forward, s.
    course_ki_1_s : float
        Course-over-ground loop, integral gain (1/s): the commanded course is the law's
        course plus the integral of ``course_ki_1_s`` times (the law's course at the
        previous sample minus the measured course), limited to
        ``MAX_COURSE_CORRECTION_RAD``. Give ``BearingSample.course_rad`` only when it is a
        new measurement. The loop makes the course the law assumes the course flown when
        the velocity lags its command. Integral, not proportional: with a vehicle that
        follows at once the measured course is the last command, and a proportional gain
        above 1 would oscillate. 0 turns the loop off.
    frames : sequence of WallFrame, optional
        A broken beacon line: each beacon's piece's wall frame (same side). A switch onto a
        beacon of another piece is a corner: the heading is carried into the new frame
        (the course does not change but for its step at that switch), and
        that segment's gain (eq. 9) is taken there, so the heading converges to the new
        wall. A beacon across a corner that is behind the vehicle or past the wall in its
        frame (theta outside (-90, 0) deg) cannot be flown: the core halts
        (``Phase.HALTED``, an ``UNFLYABLE`` event) and holds its heading.
    initial_alpha_rad : float or None
        The heading the first segment starts from (alpha_1i). None: measured from the first
        sample (its course, else its yaw). A companion that starts guidance from rest gives
        the configured alpha_1i: from rest the velocity setpoint sets the course, and the
        nose, aligned only within a tolerance, does not.
    course_steps_rad : sequence of float, optional
        One per beacon: the course's step at the switch onto it, radians (a corner's share
        of its turn, at the corner's switch or the one after it;
        :func:`~companion.core.corners.course_steps_rad`, ``Scenario.place_course_steps``).
        The heading after a switch is
        :func:`~companion.core.corners.switch_heading_rad`. None: no steps (the course
        carried across every corner).
    skip_steps_rad : mapping, optional
        (from place, onto place) -> the step at a switch that passes over the one beacon
        between, radians (``Scenario.skip_course_steps``); other switches that pass over
        beacons take all their steps.
    after_skip_steps_rad : mapping, optional
        (place passed over, onto place) -> the step at a switch onto that place when the
        switch before it passed over that one beacon, radians
        (``Scenario.after_skip_course_steps``, :func:`~companion.core.corners.switch_step_rad`).
    """

    __slots__ = ("_frame", "_ids", "_sigma_max", "_yaw_gain", "_timeout", "_tau",
                 "_phase", "_index", "_segment", "_gain", "_alpha_ki", "_theta_ki",
                 "_alpha", "_last_seen_s", "_prev_t", "_prev_course", "_rate_ff", "_side",
                 "_azimuth", "_course_ki", "_course_fix", "_course_t", "_alpha_1i",
                 "_index_of", "_seen", "_skipped", "_next_seen_s", "_after_next_seen_s",
                 "_frames", "_cornered", "_steps", "_skip_steps", "_after_steps", "_passed",
                 "_last_step", "_first_t", "_look", "_look_t", "_cross", "_before",
                 "_step_late")

    def __init__(self, frame: WallFrame, beacon_ids, sigma_max_rad: float, *,
                 yaw_gain_1_s: float = 4.0, beacon_timeout_s: float = 0.2,
                 rate_filter_tau_s: float = 0.05, course_ki_1_s: float = 2.0,
                 initial_alpha_rad: float | None = None, frames=None,
                 course_steps_rad: Sequence[float] | None = None,
                 skip_steps_rad: Mapping[tuple[int, int], float] | None = None,
                 after_skip_steps_rad: Mapping[tuple[int, int], float] | None = None):
        if not 0.0 < sigma_max_rad < HALF_PI:
            raise ValueError("sigma_max_rad must be in (0, pi/2)")
        self._frame = frame
        self._side = frame.side
        self._azimuth = frame.azimuth_rad
        self._ids = tuple(beacon_ids)
        if len(set(self._ids)) != len(self._ids):
            raise ValueError("beacon ids must be unique: give places in the sequence "
                             "(companion.core.beacon_index maps a sensor's repeated ids to them)")
        self._sigma_max = sigma_max_rad
        self._yaw_gain = yaw_gain_1_s
        self._timeout = beacon_timeout_s
        self._tau = rate_filter_tau_s
        self._course_ki = course_ki_1_s
        steps = (0.0,) * len(self._ids) if course_steps_rad is None else tuple(
            map(float, course_steps_rad))
        if len(steps) != len(self._ids) or not all(abs(x) <= math.pi for x in steps):
            raise ValueError("course_steps_rad: one per beacon, each in [-pi, pi]")
        #: by beacon: the course's step at the switch onto it, rad
        self._steps = steps
        self._skip_steps = dict(skip_steps_rad or {})
        self._after_steps = dict(after_skip_steps_rad or {})
        self._passed = -1         # the place the last switch passed over, if only that one
        self._last_step = 0.0     # the course's step at the last switch, rad
        self._course_fix = 0.0    # course-loop correction, rad
        self._course_t = NAN      # time of the last course measurement used
        self._phase = Phase.READY
        self._index = -1          # index of the active beacon in self._ids
        self._segment = 0
        self._gain = NAN
        self._alpha_ki = NAN
        self._theta_ki = NAN
        self._alpha = NAN         # commanded wall-frame heading
        self._last_seen_s = NAN
        self._prev_t = NAN
        self._prev_course = NAN
        self._rate_ff = 0.0
        self._alpha_1i = initial_alpha_rad
        self._index_of = {bid: i for i, bid in reversed(list(enumerate(self._ids)))}
        self._seen: set[int] = set()          # indices ever seen in view
        self._skipped: list[int] = []         # indices passed over by a switch
        self._next_seen_s = NAN               # the next beacon last in view (time)
        self._after_next_seen_s = NAN         # the one after it, while the next is unseen
        self._first_t = NAN                   # the first sample's time
        #: the wall frame of each beacon's piece (a broken line), or None: one straight line
        self._frames = None if frames is None else tuple(frames)
        if self._frames is not None and (len(self._frames) != len(self._ids) or any(
                f.side != frame.side for f in self._frames)):
            raise ValueError("frames: one per beacon, all with the wall on the same side")
        self._cornered = False                # the last acquisition changed the frame
        self._look = NAN                      # the active beacon's look angle, rad...
        self._look_t = NAN                    # ...at this sample time, s
        #: at a switch: (the sample before's time, look angle and alpha, this sample's look)
        self._cross: tuple[float, float, float, float] | None = None
        #: at this sample's switch: (the course's step, rad; how late it was found, s)
        self._step_late = (0.0, 0.0)
        #: the sample before: (t_s, yaw_rad, {place: bearing_rad} of the next beacons)
        self._before: tuple[float, float, dict[int, float]] | None = None

    @property
    def phase(self) -> Phase:
        """Current phase."""
        return self._phase

    @property
    def active_beacon(self) -> int | None:
        """Id of the active beacon, or None."""
        return self._ids[self._index] if self._index >= 0 else None

    @property
    def last_step_rad(self) -> float:
        """The course's step at the last switch (a corner's share, or the share for a
        beacon passed over), radians: what the flight log reports."""
        return self._last_step

    @property
    def skipped(self) -> tuple[tuple[int, bool], ...]:
        """The beacons a switch passed over, in order, as (id, seen): seen is True when the
        beacon had been in view (inside the field of view) before it was passed over. The
        paper's Case 3 (a failed beacon) skips only beacons never seen; a beacon that was
        seen and still skipped means a bearing went missing or wrong at the switch."""
        return tuple((self._ids[i], i in self._seen) for i in self._skipped)

    def _go(self, trigger: Trigger) -> None:
        new = TRANSITIONS.get((self._phase, trigger))
        if new is None:
            raise IllegalTransition(f"{self._phase.value} --{trigger.value}-->")
        self._phase = new

    def _theta(self, yaw_rad: float, bearing_rad: float) -> float:
        # LOS azimuth lambda = yaw + b; theta = s (A - lambda), wrapped.
        return wrap_pi(self._side * (self._azimuth - yaw_rad - bearing_rad))

    def _acquire(self, start: int, sample: BearingSample) -> bool:
        """Make the first beacon at or after ``start`` that is in view active. Only the
        reported ids are looked at, in sequence order: the cost is the sample's, not the
        layout's. The next beacon, if it was in view within ``beacon_timeout_s``, is waited
        for rather than passed over: one sample without it (a dropout, a misread marker)
        must not skip it; nor the first beacon for ``beacon_timeout_s`` from the first
        sample (no history yet: a dropout in the first sample would fly a different flight
        from the second beacon, 1.2 m farther out in case 1). One not seen lately (the
        paper's Case 3, a failed beacon) is skipped at once, the first after that wait; and
        the one after a next beacon never seen, if it was in view within ``beacon_timeout_s``,
        is waited for too (a dropout of it as the failed one is passed over must not skip it
        as well)."""
        bearings, index_of = sample.bearings_rad, self._index_of
        nxt = start == self._index + 1
        wait = (nxt                                                       # nan: False
                and (sample.t_s - self._next_seen_s <= self._timeout
                     or (self._index < 0 and sample.t_s - self._first_t <= self._timeout)))
        wait2 = nxt and sample.t_s - self._after_next_seen_s <= self._timeout
        for i in sorted(i for bid in bearings
                        if (i := index_of.get(bid)) is not None and i >= start):
            b = bearings.get(self._ids[i])
            if b is not None and abs(self._side * b) < self._sigma_max:
                if (wait and i > start) or (wait2 and i > start + 1):
                    return False
                self._cornered = False
                frames = self._frames
                a_new = self._azimuth
                if frames is not None and frames[i].azimuth_rad != a_new:
                    a_new = frames[i].azimuth_rad
                    theta = wrap_pi(self._side * (a_new - sample.yaw_rad - b))
                    if not (-HALF_PI < theta < 0.0 and self._side * b > 0.0):
                        self._index = i
                        self._go(Trigger.UNFLYABLE)
                        return False
                    self._cornered = True
                # the heading in the new frame: the course carried on, but for its step at
                # this switch (a corner's share of its turn; those of beacons passed over)
                step = self._steps[i] if i == start and self._passed < 0 else switch_step_rad(
                    self._steps, self._skip_steps, start, i, self._after_steps, self._passed)
                self._last_step = step
                alpha_old = self._alpha             # the old frame's (for _crossing)
                if self._cornered or step != 0.0:
                    self._alpha = switch_heading_rad(self._alpha, self._side, self._azimuth,
                                                     a_new, step)
                    self._azimuth = a_new
                theta = self._theta(sample.yaw_rad, b)
                alpha_ki, theta_ki = self._alpha, theta
                crossed = self._crossing(i, sample, theta, alpha_old)
                if crossed is not None:
                    alpha_ki, theta_ki, late_s = crossed
                    if step != 0.0:     # the course steps by side * step (a corner alone:
                        self._step_late = (self._side * step, late_s)    # carried on)
                self._skipped.extend(range(start, i))
                self._passed = start if i == start + 1 else -1
                self._index = i
                self._segment += 1
                self._alpha_ki = alpha_ki
                self._theta_ki = theta_ki
                self._gain = -alpha_ki / (-HALF_PI - theta_ki)        # eq. 9
                self._alpha = alpha_ki + self._gain * (theta - theta_ki)
                self._last_seen_s = sample.t_s
                self._next_seen_s = NAN
                self._after_next_seen_s = NAN
                self._go(Trigger.ACQUIRED)
                return True
        return False

    def _crossing(self, i: int, sample: BearingSample, theta: float, alpha_old: float):
        """Where the segment that ends at this sample reached ``sigma_max``: (alpha,
        theta of beacon ``i``) there, linear between the sample before and this one, and
        how long before this sample that was (s); or None (a switch that did not come from
        the look angle, or no sample before with both beacons in it).

        The look angle was ``look0 < sigma_max`` at the sample before and is ``look1 >=
        sigma_max`` now: it got there ``f = (look1 - sigma_max) / (look1 - look0)`` of the
        way back. The old law's heading and the new beacon's line of sight are taken there
        (in the new beacon's frame: across a corner, or with a step of the course, the
        heading's change over that part of a tick, ``alpha_old - alpha0``, is the old
        frame's, and the step is added to both ends); the vehicle flew the old law's heading
        over that part of a tick, which moves it by a second-order amount only; with a step
        of the course, by that part of a tick's travel times the step, which the flight
        loop makes up in the next setpoint (``GuidanceCommand.step_late_s``)."""
        cross, before = self._cross, self._before
        if cross is None or before is None or before[0] != cross[0]:
            return None
        b0 = before[2].get(i)
        if b0 is None:
            return None
        t0, look0, alpha0, look1 = cross
        f = (look1 - self._sigma_max) / (look1 - look0)        # in [0, 1)
        theta0 = self._theta(before[1], b0)
        return (self._alpha - f * (alpha_old - alpha0),
                theta - f * wrap_pi(theta - theta0), f * (sample.t_s - t0))

    def _advance(self, sample: BearingSample, events: list, lost: bool) -> None:
        """End the active segment: next beacon in view, or searching, or complete."""
        prev = self.active_beacon
        if lost:
            events.append(GuidanceEvent(EventKind.BEACON_LOST, sample.t_s, prev, None,
                                        self._segment))
        if self._index == len(self._ids) - 1:
            self._go(Trigger.FINISHED)
            events.append(GuidanceEvent(EventKind.COMPLETE, sample.t_s, prev, None,
                                        self._segment))
        elif self._acquire(self._index + 1, sample):
            events.append(GuidanceEvent(EventKind.SEGMENT_SWITCH, sample.t_s, prev,
                                        self.active_beacon, self._segment))
            self._corner_event(sample, events, prev)
        elif not self._halted(sample, events, prev):
            self._go(Trigger.NONE_IN_VIEW)

    def _corner_event(self, sample: BearingSample, events: list, prev) -> None:
        if self._cornered:
            events.append(GuidanceEvent(EventKind.CORNER, sample.t_s, prev,
                                        self.active_beacon, self._segment))

    def _halted(self, sample: BearingSample, events: list, prev) -> bool:
        """Did the last acquisition halt on a beacon that cannot be flown? (Reports it.)"""
        if self._phase is not Phase.HALTED:
            return False
        events.append(GuidanceEvent(EventKind.UNFLYABLE, sample.t_s, prev,
                                    self._ids[self._index], self._segment))
        return True

    def step(self, sample: BearingSample) -> GuidanceCommand:
        """Process one sample and return the command that answers it.

        Parameters
        ----------
        sample : BearingSample

        Returns
        -------
        GuidanceCommand
        """
        events: list[GuidanceEvent] = []
        phase = self._phase
        look = NAN
        bearings, index_of, seen = sample.bearings_rad, self._index_of, self._seen
        nxt = self._index + 1
        # the one after the next too, while the next has never been in view (failed?)
        after = nxt + 1 if nxt not in seen else -1
        ahead: dict[int, float] = {}        # this sample's bearings of those two
        for bid in bearings:                # ids reported; a beacon is read once seen, but
            i = index_of.get(bid)           # the next one at every sample
            if i is not None and i > self._index and (i not in seen or i in (nxt, after)):
                b = bearings.get(bid)
                if b is not None and i in (nxt, after):
                    ahead[i] = b
                if b is not None and abs(self._side * b) < self._sigma_max:
                    seen.add(i)
                    if i == nxt:
                        self._next_seen_s = sample.t_s
                    elif i == after:
                        self._after_next_seen_s = sample.t_s
        if phase is Phase.READY:
            self._first_t = sample.t_s
            if self._alpha_1i is not None:
                self._alpha = self._alpha_1i
            else:
                course = sample.course_rad if sample.course_rad is not None else sample.yaw_rad
                self._alpha = wrap_pi(self._side * (self._azimuth - course))
            if self._acquire(0, sample):
                events.append(GuidanceEvent(EventKind.SEGMENT_START, sample.t_s, None,
                                            self.active_beacon, self._segment))
            elif not self._halted(sample, events, None):
                self._go(Trigger.NONE_IN_VIEW)
        elif phase is Phase.SEARCHING:
            prev = self.active_beacon
            if self._acquire(self._index + 1, sample):
                events.append(GuidanceEvent(EventKind.SEGMENT_SWITCH, sample.t_s, prev,
                                            self.active_beacon, self._segment))
                self._corner_event(sample, events, prev)
            else:
                self._halted(sample, events, prev)
        phase = self._phase
        if phase is Phase.TRACKING or phase is Phase.COASTING:
            b = sample.bearings_rad.get(self._ids[self._index])
            if b is None:
                if phase is Phase.TRACKING:
                    self._go(Trigger.MISSING)
                if sample.t_s - self._last_seen_s > self._timeout:
                    self._advance(sample, events, lost=True)
            else:
                if phase is Phase.COASTING:
                    self._go(Trigger.REACQUIRED)
                self._last_seen_s = sample.t_s
                theta = self._theta(sample.yaw_rad, b)
                alpha0, look0, t0 = self._alpha, self._look, self._look_t
                self._alpha = self._alpha_ki + self._gain * (theta - self._theta_ki)
                look = self._alpha - theta                            # eq. 11
                self._look, self._look_t = look, sample.t_s
                if look >= self._sigma_max:                           # eq. 7
                    if t0 == self._prev_t and look0 < self._sigma_max:   # the sample before
                        self._cross = (t0, look0, alpha0, look)
                    self._advance(sample, events, lost=False)
                    self._cross = None
            if events and self._phase is Phase.TRACKING:
                look = self._alpha - self._theta(
                    sample.yaw_rad, sample.bearings_rad[self._ids[self._index]])
                self._look, self._look_t = look, sample.t_s
        course = wrap_pi(self._azimuth - self._side * self._alpha)
        flown = course
        if self._phase is Phase.TRACKING or self._phase is Phase.COASTING:
            last = self._course_t if self._course_t == self._course_t else self._prev_t
            dt = min(sample.t_s - last, MAX_COURSE_DT_S)      # nan before any sample: skip
            if self._course_ki and sample.course_rad is not None and dt > 0.0:
                self._course_t = sample.t_s
                # the course measured now is the answer to the previous command: compare it
                # with the law's course then (with the vehicle following at once, no error)
                err = wrap_pi(self._prev_course - sample.course_rad)
                fix = self._course_fix + self._course_ki * dt * err
                self._course_fix = max(-MAX_COURSE_CORRECTION_RAD,
                                       min(MAX_COURSE_CORRECTION_RAD, fix))
            flown = wrap_pi(course + self._course_fix)
        self._before = (sample.t_s, sample.yaw_rad, ahead)
        yaw_rate = self._yaw_rate(sample, course)     # the nose follows the law's course
        step, late_s = self._step_late
        if step:                                  # reported once
            self._step_late = (0.0, 0.0)
        return GuidanceCommand(sample.t_s, flown, yaw_rate, self._alpha, look,
                               self.active_beacon, self._segment, self._gain, self._phase,
                               tuple(events), self._rate_ff, step, late_s)

    def _yaw_rate(self, sample: BearingSample, course: float) -> float:
        """Feed-forward of the commanded course's rate plus P on the yaw error."""
        t = sample.t_s
        dt = t - self._prev_t
        held = self._phase is Phase.COMPLETE or self._phase is Phase.HALTED
        if dt > 0.0 and not held:
            raw = wrap_pi(course - self._prev_course) / dt
            self._rate_ff += (raw - self._rate_ff) * (dt / (self._tau + dt))
        elif held:
            self._rate_ff = 0.0
        self._prev_t, self._prev_course = t, course
        return self._rate_ff + self._yaw_gain * wrap_pi(course - sample.yaw_rad)


def held_course_rad(course_rad: float, course_rate_rad_s: float, period_s: float,
                    course_step_rad: float = 0.0, step_late_s: float = 0.0) -> float:
    """The course to command for a setpoint held ``period_s`` (until the next one): the
    law's course half a period ahead, ``course + course_rate * period / 2``, plus, after a
    switch found ``step_late_s`` late with a step of the course, ``step * late / period``.

    The vehicle flies a held setpoint's course for the whole period while the law's course
    moves on: given the course at the period's middle it flies the chord of the law's path,
    and the hold's lag of half a period is gone (with it, a few millimetres of final
    clearance at 50 Hz). ``course_rate_rad_s`` is the law's filtered rate
    (``GuidanceCommand.course_rate_rad_s``); the cross-track hold's reference follows the
    course given here. A switch found late by a part of a tick flew the old course over that
    part where the law had stepped it (``GuidanceCommand.course_step_rad``, ``step_late_s``):
    the vehicle owes the sideways ``speed * late * step``, which this period makes up.
    """
    return (course_rad + 0.5 * period_s * course_rate_rad_s
            + course_step_rad * step_late_s / period_s)


def velocity_setpoint_ned(course_rad: float, course_rate_rad_s: float, speed_m_s: float,
                          velocity_tau_s: float) -> tuple[float, float]:
    """Horizontal velocity setpoint (north, east), m/s, for a course and its rate.

    A vehicle whose velocity follows its setpoint with a first-order lag ``tau`` flies the
    desired velocity ``v_d(t)`` exactly when it is commanded ``v_d + tau dv_d/dt``. For
    ``v_d = speed (cos c, sin c)`` the lead term is ``speed tau c_dot (-sin c, cos c)``.

    Parameters
    ----------
    course_rad : float
        Course to fly, NED, radians.
    course_rate_rad_s : float
        Its rate, rad/s.
    speed_m_s : float
    velocity_tau_s : float
        The vehicle's velocity time constant, s (0: no lead).
    """
    c, s = math.cos(course_rad), math.sin(course_rad)
    lead = velocity_tau_s * course_rate_rad_s
    return speed_m_s * (c - lead * s), speed_m_s * (s + lead * c)
