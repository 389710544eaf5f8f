"""How a curved wall moves the clearance: `plan` (the closed form, corner by corner) of a
200-beacon curve of straight pieces, a bend every fifth beacon, against the straight line,
with the course carried on at each corner, with 0.75 of each turn taken at the switch, and
with each corner's own share (`guidance.corner_turn_fraction`: 0, 0.75, auto).

The table of docs/long-paths.md ("On a curve the clearance is not held"). Run:
``.venv/bin/python -m tests.benchmarks.sweep_curves [N_BEACONS]``
"""

from __future__ import annotations

import math
import sys

from companion.config import parse_scenario
from companion.core.plan import plan_scenario
from tests.helpers import curved_case, long_case

BENDS_DEG = (2.0, 1.0, 0.5, -0.5, -1.0, -2.0)
#: the course carried on at a corner (the law per piece), 0.75 of the turn at the switch,
#: each corner's own share (the default)
FRACTIONS = (0.0, 0.75, "auto")


def main(n: int = 200) -> None:
    straight = plan_scenario(parse_scenario(long_case(n))).final_clearance_m
    print(f"{n} beacons 5 m apart, a bend every 5: straight line {straight:.3f} m")
    for fraction in FRACTIONS:
        print(f"guidance.corner_turn_fraction {fraction}:")
        guidance = {"fov_deg": 70, "initial_heading_deg": 20,
                    "corner_turn_fraction": fraction}
        for bend in BENDS_DEG:
            p = plan_scenario(parse_scenario(curved_case(n, bend, guidance=guidance)))
            flown = len(p.segments)
            turn = bend * ((flown - 1) // 5)
            final = p.final_clearance_m
            per_deg = (final - straight) / turn if turn else math.nan
            note = "" if flown == n else f" (closed form stops after segment {flown})"
            print(f"  bend {bend:+.1f} deg: total turn {turn:+.1f} deg, final clearance "
                  f"{final:.3f} m, {per_deg:+.3f} m per degree of turn{note}")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:2]))
