"""Stub throughput in lockstep against a minimal client answering each tick at once.

Target: >= 2,000 simulated telemetry ticks per wall second. Run:
``.venv/bin/python -m tests.benchmarks.bench_stub``
"""

from __future__ import annotations

import re
import tempfile
import time
from pathlib import Path

from tests.helpers import case1, write_yaml
from tests.mavclient import Client, StubProcess, hold_answer


def main(sim_s: float = 60.0) -> None:
    c = Client()
    c.answer = hold_answer
    with tempfile.TemporaryDirectory() as d:
        path = write_yaml(Path(d), case1())
        proc = StubProcess(path, c.port, "--lockstep", "--duration-s", str(sim_s))
        c.pump(10.0, lambda: c.obs.last_att is not None)
        t_wall0, t_sim0 = time.monotonic(), c.t_s
        c.pump(120.0, lambda: proc.proc.poll() is not None or c.t_s >= sim_s - 0.05)
        wall = time.monotonic() - t_wall0
        sim = c.t_s - t_sim0
        summary = proc.stop()
    c.close()
    ticks = sim * 50.0
    timeouts = re.search(r"timed out (\d+)", summary)
    print(f"stub lockstep: {ticks:.0f} ticks in {wall:.2f} s wall = {ticks / wall:.0f} ticks/s "
          f"({sim / wall:.1f} x real time; waits timed out: "
          f"{timeouts.group(1) if timeouts else '?'}) (target >= 2000 ticks/s)")


if __name__ == "__main__":
    main()
