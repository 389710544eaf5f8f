# Charter: `python -m tests.conformance.report`: flies every scenario against the stub in
# both personalities (under a minute: the stub at its conformance speed, two at once) and
# prints, as a Markdown table, where each fact agrees with the recorded PX4 SIH /
# ArduCopter SITL trace.
"""Print the conformance table: the stub against the recorded real autopilots."""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tests.conformance.compare import Row, compare
from tests.conformance.run import load_trace, run_scenario
from tests.conformance.scenarios import SCENARIOS

NAMES = {"px4": "PX4 SIH", "ardupilot": "ArduCopter SITL"}


def rows_for(personality: str, names: list[str], workers: int = 2) -> list[Row]:
    real = load_trace(personality)
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(workers) as pool:
        stub = list(pool.map(lambda n: run_scenario("stub", personality, n, Path(tmp)), names))
    rows: list[Row] = []
    for name, facts in zip(names, stub, strict=True):
        rows += compare(personality, name, facts, real.get(name))
    return rows


def table(personality: str, rows: list[Row]) -> str:
    out = [f"| {NAMES[personality]}: scenario | fact | stub | real | |", "| --- | --- | --- | --- | --- |"]
    for r in rows:
        mark = {"agree": "agree", "deliberate": f"deliberate: {r.note}", "differ": "**DIFFER**",
                "missing": "not recorded"}[r.verdict]
        out.append(f"| {r.scenario} | {r.fact} | {r.stub} | {r.real} | {mark} |")
    counts = {v: sum(1 for r in rows if r.verdict == v) for v in ("agree", "deliberate", "differ")}
    out.append(f"\n{counts['agree']} facts agree, {counts['deliberate']} differ on purpose, "
               f"{counts['differ']} differ unexplained.")
    return "\n".join(out)


def summary(rows_by: dict[str, list[Row]]) -> str:
    """One line per scenario, one column per autopilot: how many facts agree, and which
    differ (deliberately or not)."""
    names = list(dict.fromkeys(r.scenario for rows in rows_by.values() for r in rows))
    head = "| scenario | " + " | ".join(NAMES[p] for p in rows_by) + " |"
    out = [head, "| --- |" + " --- |" * len(rows_by)]
    for name in names:
        cells = []
        for rows in rows_by.values():
            mine = [r for r in rows if r.scenario == name]
            agree = sum(1 for r in mine if r.verdict == "agree")
            other = [f"{r.fact} {'(deliberate)' if r.verdict == 'deliberate' else '**differs**'}"
                     for r in mine if r.verdict != "agree"]
            cells.append(f"{agree} of {len(mine)} agree" + (": " + ", ".join(other) if other
                                                             else ""))
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.conformance.report", description=__doc__)
    p.add_argument("--personality", choices=("px4", "ardupilot"), action="append")
    p.add_argument("scenarios", nargs="*")
    args = p.parse_intermixed_args(argv)
    names = args.scenarios or list(SCENARIOS)
    rows_by = {p: rows_for(p, names) for p in args.personality or ["px4", "ardupilot"]}
    print(summary(rows_by) + "\n")
    for personality, rows in rows_by.items():
        print(table(personality, rows) + "\n")
    return 1 if any(r.verdict == "differ" for rows in rows_by.values() for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
