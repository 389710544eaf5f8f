"""``simulate`` speed: sim_time_s / wall_time_s of a whole flight (start-up excluded).

Target: >= 100 x real time on ``config/paper_case1.yaml``. Runs the real command line as a
subprocess several times and reports the median and the worst run (this machine's timing
varies by tens of percent from run to run). Run:
``.venv/bin/python -m tests.benchmarks.bench_simulate [CONFIG] [RUNS]``
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

from tests.helpers import ROOT


def run_once(config: str) -> dict:
    out = subprocess.run([sys.executable, "-m", "companion", "simulate", config, "--json"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120, check=True)
    doc = json.loads(out.stdout)
    if doc["outcome"] != "completed":
        raise RuntimeError(f"flight did not complete: {doc['outcome']}")
    return doc


def main(config: str = "config/paper_case1.yaml", runs: int = 10) -> None:
    speeds, walls = [], []
    for _ in range(runs):
        doc = run_once(config)
        speeds.append(doc["sim_time_s"] / doc["wall_time_s"])
        walls.append(doc["wall_time_s"])
    print(f"simulate {config}: sim {doc['sim_time_s']:.2f} s, {doc['setpoints_sent']} setpoints; "
          f"over {runs} runs: median {statistics.median(speeds):.0f} x real time "
          f"(wall {statistics.median(walls) * 1e3:.0f} ms), worst {min(speeds):.0f} x, "
          f"best {max(speeds):.0f} x (target >= 100 x)")


if __name__ == "__main__":
    main(*(sys.argv[1:2] or ["config/paper_case1.yaml"]), *(int(a) for a in sys.argv[2:3]))
