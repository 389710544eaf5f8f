# Charter: runs conformance scenarios against a target and keeps what a real autopilot
# answered. `python -m tests.conformance.run px4|ardupilot [SCENARIO...]` flies each
# scenario against a fresh real SITL (PX4_SITL_BIN / ARDUPILOT_SITL_BIN) and writes the
# facts to tests/conformance/traces/<personality>.json, the reference the stub is held to.
"""Run conformance scenarios; record real autopilots' traces."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from tests.conformance.scenarios import SCENARIOS
from tests.conformance.targets import target

TRACES = Path(__file__).resolve().parent / "traces"


def run_scenario(kind: str, personality: str, name: str, workdir: Path, **sim) -> dict:
    """One scenario against a fresh target (``stub`` or ``real``); its facts."""
    with target(kind, personality, workdir, **sim) as probe:
        return SCENARIOS[name](probe, personality)


def load_trace(personality: str) -> dict:
    """The recorded real autopilot's facts, by scenario (empty when none was recorded)."""
    path = TRACES / f"{personality}.json"
    return json.loads(path.read_text())["scenarios"] if path.exists() else {}


def record(personality: str, names: list[str]) -> Path:
    """Fly ``names`` against the real autopilot and merge the facts into its trace file."""
    path = TRACES / f"{personality}.json"
    doc = json.loads(path.read_text()) if path.exists() else {"scenarios": {}}
    doc["recorded"] = time.strftime("%Y-%m-%d", time.gmtime())
    doc["autopilot"] = {"px4": "PX4 SIH (PX4 main, sihsim_quadx)",
                        "ardupilot": "ArduCopter SITL (ArduPilot master, + frame, copter.parm)"
                        }[personality]
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            started = time.monotonic()
            try:
                facts = run_scenario("real", personality, name, Path(tmp))
            except Exception as exc:       # a scenario that broke is recorded as broken
                facts = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"{personality} {name} ({time.monotonic() - started:.0f} s): {facts}",
                  flush=True)
            doc["scenarios"][name] = facts
            TRACES.mkdir(exist_ok=True)
            path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.conformance.run", description=__doc__)
    p.add_argument("personality", choices=("px4", "ardupilot"))
    p.add_argument("scenarios", nargs="*", help=f"default: all of {', '.join(SCENARIOS)}")
    p.add_argument("--stub", action="store_true",
                   help="print the stub's facts instead of recording a real autopilot's")
    args = p.parse_intermixed_args(argv)
    names = args.scenarios or list(SCENARIOS)
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        p.error(f"unknown scenario(s): {', '.join(unknown)}")
    if args.stub:
        with tempfile.TemporaryDirectory() as tmp:
            for name in names:
                print(name, run_scenario("stub", args.personality, name, Path(tmp)), flush=True)
        return 0
    print(record(args.personality, names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
