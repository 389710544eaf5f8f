# Charter: where the stub and a real autopilot agree. Compares two scenario traces fact by
# fact (words exactly, times within the autopilots' heartbeat resolution, rates within a
# quarter) and names every difference the stub keeps on purpose, with its reason. The one
# table of deliberate differences lives here.
"""Fact-by-fact comparison of a stub trace with a real autopilot's."""

from __future__ import annotations

from dataclasses import dataclass

#: a time fact agrees within this, s: both autopilots announce a mode change on their next
#: HEARTBEAT, which comes at 1 Hz (PX4's per-link heartbeat; ArduPilot's SRx default)
TIME_TOLERANCE_S = 1.1
#: and within this fraction of the larger
TIME_TOLERANCE_FRACTION = 0.3
#: a rate fact agrees within this many Hz, or this fraction of the larger
RATE_TOLERANCE_HZ = 1.0
RATE_TOLERANCE_FRACTION = 0.25

#: (personality, scenario, fact) -> why the stub differs on purpose. A fact whose scenario
#: is ``*`` holds in every scenario.
DELIBERATE: dict[tuple[str, str, str], str] = {
    **{(personality, "setpoint_kinds", "acceleration_only"): (
        "the stub does not fly acceleration setpoints (it holds); the companion sends none. "
        "PX4 and ArduCopter fly them") for personality in ("px4", "ardupilot")},
    ("px4", "default_streams", "attitude_hz"): (
        "ATTITUDE is the stub's tick, the clock a companion answers (sim.telemetry_rate_hz, "
        "50 Hz by default); PX4's onboard link streams it at 100 Hz"),
    ("px4", "default_streams", "local_position_ned_hz"): (
        "LOCAL_POSITION_NED comes every tick unless sim.position_rate_hz says otherwise "
        "(the e2e tests' vehicle); PX4's onboard link: 30 Hz"),
}


@dataclass(frozen=True, slots=True)
class Row:
    """One fact of one scenario."""

    scenario: str
    fact: str
    stub: object
    real: object
    verdict: str          # "agree", "differ", "deliberate", "missing"
    note: str = ""


def agree(fact: str, stub, real) -> bool:
    """Do two observations of ``fact`` agree?"""
    if fact.endswith("_s") and isinstance(stub, int | float) and isinstance(real, int | float):
        return abs(stub - real) <= max(TIME_TOLERANCE_S, TIME_TOLERANCE_FRACTION
                                       * max(abs(stub), abs(real)))
    if fact.endswith("_hz") and isinstance(stub, int | float) and isinstance(real, int | float):
        return abs(stub - real) <= max(RATE_TOLERANCE_HZ, RATE_TOLERANCE_FRACTION
                                       * max(stub, real))
    return stub == real


def deliberate(personality: str, scenario: str, fact: str) -> str | None:
    return DELIBERATE.get((personality, scenario, fact)) or DELIBERATE.get(
        (personality, "*", fact))


def compare(personality: str, scenario: str, stub: dict, real: dict | None) -> list[Row]:
    """Every fact of the scenario, stub against real (``real`` None: never recorded)."""
    if real is None:
        return [Row(scenario, "*", "", "", "missing", "no recording of the real autopilot")]
    rows = []
    for fact in sorted(set(stub) | set(real)):
        s, r = stub.get(fact, "-"), real.get(fact, "-")
        if agree(fact, s, r):
            rows.append(Row(scenario, fact, s, r, "agree"))
            continue
        why = deliberate(personality, scenario, fact)
        rows.append(Row(scenario, fact, s, r, "deliberate" if why else "differ", why or ""))
    return rows
