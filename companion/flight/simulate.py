# Charter: `simulate`: start the SITL stub as a subprocess in lockstep on a free loopback
# port, fly the companion against it over real UDP, stop the stub, and join the flight
# record with the stub's ground truth. The only module that starts a process.
"""Simulated flight against the bundled SITL stub."""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.config import Scenario
from companion.core.latency import LatencySummary
from companion.errors import CompanionError, ConfigError

#: in lockstep both ends busy-wait (yielding the CPU) this long for the other's answer before
#: blocking: waking a sleeping process costs about 60 us here, as much as a tick's work
LOCKSTEP_SPIN_S = 0.002
#: the stub's exit code for bad input (sitl_stub.errors.StubConfigError), and how its one
#: line on stderr then begins
STUB_CONFIG_ERROR = 2
STUB_ERROR_PREFIX = "sitl-stub: error: "
#: lockstep: the stub's pace while the companion is not answering ticks (before its first
#: setpoint, or while an ArduCopter takes off by command), times real time
UNANSWERED_SPEED = 10.0


@dataclass(frozen=True, slots=True)
class SimReport:
    """What `simulate --json` prints (plus truth rows, thinned, for plotting)."""

    outcome: str
    switches: list[dict]
    final_clearance_m: float
    final_heading_deg: float
    sim_time_s: float
    wall_time_s: float
    setpoints_sent: int
    exit_code: int
    reason: str
    truth: list[dict]
    guide_start_t_s: float = 0.0
    answer_latency: LatencySummary | None = None    # not in the JSON (its keys are fixed)
    #: what the companion dropped on the way in, by reason (Companion.dropped)
    dropped: dict = field(default_factory=dict)
    #: the flight's .tlog (None: log.enabled false, or it could not be written)
    log_path: str | None = None

    def to_json(self) -> dict:
        return {"outcome": self.outcome, "switches": self.switches,
                "final_clearance_m": self.final_clearance_m,
                "final_heading_deg": self.final_heading_deg, "sim_time_s": self.sim_time_s,
                "wall_time_s": self.wall_time_s, "setpoints_sent": self.setpoints_sent,
                "dropped": dict(self.dropped)}


def _scan_truth(path: Path, times_s, keep_rows: int) -> tuple[list, dict | None, list[dict]]:
    """One pass over the stub's truth CSV, keeping what the report needs and no more (an
    hour of flight is 180,000 rows): the row of the last tick at or before each of
    ``times_s`` (None before the first row; a camera sample on its own socket is answered a
    little after its tick, and belongs to it), the last row, and at most about ``keep_rows``
    rows, evenly thinned, for a plot."""
    if not path.exists():
        return [None] * len(times_s), None, []
    with path.open("rb") as f:
        n_rows = max(0, sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b""))
                     - 1)
    stride = max(1, -(-n_rows // keep_rows)) if keep_rows else 0
    order = sorted(range(len(times_s)), key=lambda k: times_s[k])
    at: list = [None] * len(times_s)
    kept: list[dict] = []
    q, prev, last = 0, None, None
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return at, None, kept
        ti = header.index("t_s")
        for k, row in enumerate(reader):
            t = float(row[ti])
            while q < len(order) and t > times_s[order[q]] + 1e-6:
                at[order[q]] = prev
                q += 1
            prev = last = row
            if stride and k % stride == 0:
                kept.append(dict(zip(header, row, strict=True)))
    for k in order[q:]:
        at[k] = last
    def as_dict(row):
        return None if row is None else dict(zip(header, row, strict=True))

    return [as_dict(r) for r in at], as_dict(last), kept


def simulate(scenario: Scenario, make_companion, realtime: bool = False,
             truth_path: str | None = None, log=lambda line: None,
             gcs_url: str | None = None, keep_rows: int = 0) -> SimReport:
    """Fly ``scenario`` against ``sitl-stub`` and report.

    Parameters
    ----------
    scenario : Scenario
        Must have been loaded from a file (the stub reads the same file).
    make_companion : callable(url, spin_ahead_s, lockstep) -> (Companion, MavLink)
        Builds the companion on a fresh loopback link (``spin_ahead_s``: see
        :class:`companion.flight.runner.Companion`; None keeps the scenario's; lockstep: the
        stub waits for each answer, so a tick is never too old to answer).
    realtime : bool
        Run the stub in real time instead of lockstep.
    truth_path : str, optional
        Keep the stub's ground truth CSV there.
    gcs_url : str, optional
        The stub's second link, for a ground station (``sitl-stub --gcs``).
    keep_rows : int
        Keep about this many truth rows, evenly thinned, in the report (for a plot); 0:
        none. Nothing else of the truth is held in memory.
    """
    tmpdir = tempfile.TemporaryDirectory()
    truth = Path(truth_path) if truth_path else Path(tmpdir.name) / "truth.csv"
    companion, link = make_companion("udpin:127.0.0.1:0", None if realtime else LOCKSTEP_SPIN_S,
                                     not realtime)
    cmd = [sys.executable, "-m", "sitl_stub", str(scenario.source_path), "--connect",
           f"udpout:127.0.0.1:{link.local_port}", "--truth", str(truth)]
    if gcs_url:
        cmd += ["--gcs", gcs_url]
    if not realtime:
        cmd += ["--lockstep", "--lockstep-spin-s", str(LOCKSTEP_SPIN_S),
                "--speed", str(UNANSWERED_SPEED)]
    stub = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MAVLINK20="1"))
    flying = threading.Event()
    flying.set()

    def watch() -> None:
        """A stub that ends on its own (a scenario it refuses ends it at once) stops the
        flight now, not after connect_timeout_s of waiting for its heartbeat."""
        stub.wait()
        if flying.is_set():
            companion.stop_signal = signal.SIGTERM

    watcher = threading.Thread(target=watch, name="sitl-stub watcher", daemon=True)
    watcher.start()
    error: CompanionError | None = None
    wall0 = time.monotonic()
    try:
        result = companion.run()
    except CompanionError as exc:
        error = exc
        result = companion.result
    finally:
        flying.clear()
        # wall time of the flight itself: from the autopilot's first heartbeat (the stub
        # process start-up excluded) to the end
        wall = time.monotonic() - (companion.result.first_heartbeat_wall_s or wall0)
        link.close()
        companion.source.close()
        if stub.poll() is None:
            stub.send_signal(signal.SIGTERM)
        try:
            _, stub_err = stub.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            stub.kill()
            _, stub_err = stub.communicate()
    watcher.join()
    if stub.returncode not in (0, -signal.SIGTERM):
        tmpdir.cleanup()
        last = (stub_err.strip().splitlines() or ["?"])[-1]
        if stub.returncode == STUB_CONFIG_ERROR and last.startswith(STUB_ERROR_PREFIX):
            # the stub refused the scenario or a file it names: the user's, exit 2, in
            # the stub's own words
            raise ConfigError("sitl-stub", last[len(STUB_ERROR_PREFIX):])
        raise CompanionError(f"sitl-stub failed (exit {stub.returncode}): {last}")
    at, last, rows = _scan_truth(truth, [s.t_s for s in result.switches] + [result.end_t_s],
                                 keep_rows)
    t0 = result.guide_start_t_s or 0.0
    switches = []
    for s, r in zip(result.switches, at, strict=False):
        switches.append({"t_s": s.t_s - t0, "from_beacon": s.from_beacon,
                         "to_beacon": s.to_beacon,
                         "clearance_m": float(r["clearance_m"]) if r else math.nan,
                         "heading_deg": float(r["heading_deg"]) if r else math.nan})
    end = at[-1] or last
    tmpdir.cleanup()
    if error is not None:
        outcome, code, reason = (result.outcome if result.outcome != "running" else "error",
                                 error.exit_code, error.one_line())
    else:
        outcome, code, reason = result.outcome, result.exit_code, result.reason
    sim_time = (result.end_t_s - t0) if result.guide_start_t_s is not None else 0.0
    return SimReport(outcome, switches,
                     float(end["clearance_m"]) if end else math.nan,
                     float(end["heading_deg"]) if end else math.nan,
                     float(last["t_s"]) if last else sim_time, wall,
                     result.setpoints_sent, code, reason, rows, t0,
                     result.answer_latency.summary(), companion.dropped(),
                     str(link.tlog.path) if link.tlog is not None else None)
