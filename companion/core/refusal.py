# Charter: why the autopilot refused something. Keeps its recent warnings (STATUSTEXT) and
# when each command was answered, and turns a refusal into one AutopilotRejected that
# carries the autopilot's own words, once they have had a moment to arrive. Pure: the wall
# clock comes in as an argument.
"""Refusals with reasons: a COMMAND_ACK first, its STATUSTEXT after (or before)."""

from __future__ import annotations

from collections import deque

from companion.errors import AutopilotRejected

REASON_MAX_AGE_S = 2.0           # a warning this long before a refusal still explains it
REASON_WAIT_S = 0.3              # after a refusal, wait this long for the autopilot's reason


class Refusals:
    """The autopilot's recent warnings, and at most one refusal waiting for its reason."""

    def __init__(self):
        self._warnings: deque[tuple[float, str]] = deque(maxlen=8)   # (wall s, text)
        self._acked_s: dict[int, float] = {}     # MAV_CMD -> wall time of its last ACK
        self._refused: tuple[float, str, str] | None = None    # (wall s, what, result)

    def warning(self, wall_s: float, text: str) -> None:
        """A STATUSTEXT of warning severity or worse."""
        self._warnings.append((wall_s, text))

    def acked(self, command: int, wall_s: float) -> None:
        """A COMMAND_ACK for ``command`` (MAV_CMD_*) came."""
        self._acked_s[command] = wall_s

    def refuse(self, what: str, result: str, wall_s: float, command: int | None = None) -> None:
        """The autopilot refused ``what`` (answering ``command`` with ``result``, or by not
        doing it). The first refusal counts; it dates from the ACK when there was one."""
        if self._refused is None:
            since = self._acked_s.get(command, wall_s) if command is not None else wall_s
            self._refused = (since, what, result)

    @property
    def pending(self) -> bool:
        """A refusal waits for its reason (cheap: the flight loop asks every iteration)."""
        return self._refused is not None

    def due(self, wall_s: float) -> AutopilotRejected | None:
        """The error to end the flight with, once a warning came after the refusal or
        ``REASON_WAIT_S`` passed, with every warning from ``REASON_MAX_AGE_S`` before it
        (each text once); None while there is no refusal, or it is still waiting."""
        if self._refused is None:
            return None
        since, what, result = self._refused
        if not any(w >= since for w, _ in self._warnings) and wall_s - since < REASON_WAIT_S:
            return None
        texts = dict.fromkeys(t for w, t in self._warnings if w >= since - REASON_MAX_AGE_S)
        return AutopilotRejected(what, result, "; ".join(texts))
