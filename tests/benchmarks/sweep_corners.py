"""The sharpest corner the method flies, for a field of view and a spacing (issue 14).

Case 1's first five beacons (5 m apart, the wall on the right, alpha_1i 20 deg), then the
wall turns by each bend (positive: away from the vehicle) and five more beacons follow.
For each bend: the closed form (`plan`, per piece) and a flight against the stub
(`simulate`): the outcome, the heading left at the last beacon, and the least clearance.
"Flies" means completed, every beacon in order, never under the start's clearance; "across
corner" is the least clearance from beacon 4 on (the corner's transient);
"converged" that the heading at the end is within 10 % of the bend too (five segments
after the corner). Run:
``.venv/bin/python -m tests.benchmarks.sweep_corners [--turn FRACTION] [--bends LO:HI:STEP]
[FOV_DEG ...]`` (``--turn``: ``guidance.corner_turn_fraction``, a number or ``auto``, the
default; ``--bends``: every bend from LO to HI by STEP degrees instead of the default grid,
to find where the sharpest that flies is, to the step).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from companion.config import load_scenario
from companion.core.plan import plan_scenario
from tests.helpers import ROOT, bent_case

BENDS_DEG = (-40, -35, -30, -25, -20, -15, -10, -5, 5, 10, 15, 20, 30, 40, 45, 50, 55, 60, 70,
             80, 90)


def fly(bend_deg: float, fov_deg: float, folder: Path, turn: float | str = "auto") -> dict:
    doc = bent_case(bend_deg, guidance={"fov_deg": fov_deg, "initial_heading_deg": 20,
                                        "corner_turn_fraction": turn})
    path = folder / f"bend_{bend_deg:+g}_{fov_deg:g}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    plan = plan_scenario(load_scenario(path))
    truth = folder / "truth.csv"
    r = subprocess.run([sys.executable, "-m", "companion", "simulate", str(path), "--json",
                        "--truth", str(truth)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    d = json.loads(r.stdout)
    with truth.open(newline="") as f:
        rows = [row for row in csv.DictReader(f) if row["mode"] == "OFFBOARD"]
    least = min((float(row["clearance_m"]) for row in rows), default=float("nan"))
    # across the corner: from beacon 4 on (the corner is beacon 5, 5 m on, the wall north)
    corner_n = doc["beacons"][3]["north_m"]
    across = min((float(row["clearance_m"]) for row in rows
                  if float(row["north_m"]) >= corner_n), default=float("nan"))
    ids = [b["id"] for b in doc["beacons"]]
    flew = (d["outcome"] == "completed" and [s["from_beacon"] for s in d["switches"]] == ids
            and least > 0.99)
    return {"bend_deg": bend_deg, "fov_deg": fov_deg, "outcome": d["outcome"],
            "final_heading_deg": d["final_heading_deg"], "least_clearance_m": least,
            "least_across_corner_m": across,
            "final_clearance_m": d["final_clearance_m"],
            "plan": "closed form" if not plan.open_reason else "not in closed form",
            "plan_final_clearance_m": plan.final_clearance_m if not plan.open_reason else None,
            "flies": flew,
            "converged": flew and abs(d["final_heading_deg"]) < 0.1 * abs(bend_deg)}


def main(*fovs: float, turn: float | str = "auto", bends=BENDS_DEG) -> None:
    for fov in fovs or (70.0,):
        with tempfile.TemporaryDirectory() as d:
            results = [fly(b, fov, Path(d), turn) for b in bends]
        print(f"fov {fov:g} deg, beacons 5 m apart, alpha_1i 20 deg, 2 m/s,"
              f" corner_turn_fraction {turn}:")
        print("  bend deg  outcome            heading at end  least clearance  across corner"
              "  final (plan)       flies  converged")
        for x in results:
            plan = (f"{x['plan_final_clearance_m']:.2f}" if x["plan_final_clearance_m"]
                    is not None else "-")
            print(f"  {x['bend_deg']:+8g}  {x['outcome']:<17}  {x['final_heading_deg']:+9.2f} deg"
                  f"  {x['least_clearance_m']:10.2f} m  {x['least_across_corner_m']:10.2f} m"
                  f"  {x['final_clearance_m']:6.2f} ({plan:>5})"
                  f"  {'yes' if x['flies'] else 'no':>5}  {'yes' if x['converged'] else 'no'}")
        for key in ("flies", "converged"):
            away = [x["bend_deg"] for x in results if x[key] and x["bend_deg"] > 0]
            toward = [x["bend_deg"] for x in results if x[key] and x["bend_deg"] < 0]
            print(f"  sharpest that {key}: {max(away, default=0):g} deg away from the vehicle,"
                  f" {min(toward, default=0):g} deg toward it")


if __name__ == "__main__":
    args = sys.argv[1:]
    fraction: float | str = "auto"
    if args[:1] == ["--turn"]:
        fraction, args = (args[1] if args[1] == "auto" else float(args[1])), args[2:]
    grid = BENDS_DEG
    if args[:1] == ["--bends"]:
        lo, hi, step = (float(v) for v in args[1].split(":"))
        grid = tuple(b for b in (lo + k * step for k in range(int(round((hi - lo) / step)) + 1))
                     if b != 0.0)
        args = args[2:]
    main(*(float(a) for a in args), turn=fraction, bends=grid)
