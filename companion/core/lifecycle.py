# Charter: the companion's flight lifecycle as one explicit transition table. Every phase
# change goes through `Lifecycle.go`; a transition not in the table raises.
"""Flight lifecycle of the companion: wait, stream, OFFBOARD or GUIDED, arm, climb, transit
to the start, align, guide, hold on stale bearings, stalled, end."""

from __future__ import annotations

import enum


class Stage(enum.Enum):
    WAIT_HEARTBEAT = "wait_heartbeat"
    PRESTREAM = "prestream"
    REQUEST_CONTROL = "request_control"   # OFFBOARD (PX4) or GUIDED (ArduCopter)
    ARMING = "arming"
    CLIMB = "climb"          # to the start altitude, holding the horizontal position
    TRANSIT = "transit"      # to the configured start, at most the guidance speed
    ALIGN = "align"          # at the start, holding it: yaw to alpha_1i
    GUIDE = "guide"
    HOLD = "hold"            # bearings stale: position held, waiting for them
    STALLED = "stalled"      # the companion's own loop stalled: silent until a fresh HEARTBEAT
    END = "end"              # handing the vehicle back (hold or land)
    DONE = "done"
    STOPPED = "stopped"      # the autopilot took over or the link failed: no more commands


S = Stage
TRANSITIONS: dict[Stage, frozenset[Stage]] = {
    S.WAIT_HEARTBEAT: frozenset({S.PRESTREAM, S.STOPPED}),
    S.PRESTREAM: frozenset({S.REQUEST_CONTROL, S.END, S.STOPPED}),
    S.REQUEST_CONTROL: frozenset({S.ARMING, S.CLIMB, S.TRANSIT, S.END, S.STALLED, S.STOPPED}),
    S.ARMING: frozenset({S.CLIMB, S.TRANSIT, S.END, S.STALLED, S.STOPPED}),
    S.CLIMB: frozenset({S.TRANSIT, S.END, S.STALLED, S.STOPPED}),
    S.TRANSIT: frozenset({S.ALIGN, S.END, S.STALLED, S.STOPPED}),
    S.ALIGN: frozenset({S.GUIDE, S.END, S.STALLED, S.STOPPED}),
    S.GUIDE: frozenset({S.HOLD, S.END, S.STALLED, S.STOPPED}),
    S.HOLD: frozenset({S.GUIDE, S.END, S.STALLED, S.STOPPED}),
    S.STALLED: frozenset({S.END, S.STOPPED}),
    S.END: frozenset({S.DONE, S.STOPPED}),
    S.DONE: frozenset(),
    S.STOPPED: frozenset(),
}

#: stages in which the companion owns the vehicle (through OFFBOARD or GUIDED)
CONTROL_STAGES = frozenset({S.ARMING, S.CLIMB, S.TRANSIT, S.ALIGN, S.GUIDE, S.HOLD})
#: stages a stall of the companion's own loop ends (it may have lost the vehicle meanwhile)
STALL_STAGES = CONTROL_STAGES | {S.REQUEST_CONTROL}


class IllegalStage(RuntimeError):
    """A lifecycle transition not in :data:`TRANSITIONS` (a bug)."""


class Lifecycle:
    """Current stage and when it was entered (autopilot time, seconds)."""

    def __init__(self):
        self.stage = S.WAIT_HEARTBEAT
        self.since_s = 0.0

    def go(self, new: Stage, t_s: float) -> None:
        if new not in TRANSITIONS[self.stage]:
            raise IllegalStage(f"{self.stage.value} -> {new.value}")
        self.stage = new
        self.since_s = t_s
