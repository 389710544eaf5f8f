# Charter: small test helpers: scenario documents, writing them to files, running the CLIs.
"""Shared helpers for the tests."""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent

CASE1 = {
    "beacons": [{"id": i + 1, "north_m": 7.0 + 5.0 * i, "east_m": 0.0} for i in range(5)],
    "vehicle": {"start": {"north_m": 0.0, "east_m": -1.0, "altitude_m": 2.0}, "speed_m_s": 2.0},
    "guidance": {"fov_deg": 70, "initial_heading_deg": 20},
}


#: several processes flying in real time (or a relay under a flood): such tests run one at
#: a time, on one xdist worker (tests/conftest.py); two at once on the 2-core CI machine
#: starved each other (a fuzzed lockstep flight failed safe beside the closed-loop camera)
REALTIME = pytest.mark.xdist_group("realtime")


def case1(**sections) -> dict:
    """Case 1 with some sections replaced or added."""
    doc = copy.deepcopy(CASE1)
    doc.update(copy.deepcopy(sections))
    return doc


def long_case(n: int, id_cycle: int | None = None, speed_m_s: float = 5.0, **sections) -> dict:
    """Case 1's geometry extended to ``n`` beacons 5 m apart (a long tunnel or bridge), at
    ``speed_m_s``; with ``id_cycle`` the ids repeat 0..id_cycle-1 along the path."""
    doc = case1(**sections)
    doc["beacons"] = [{"id": (i % id_cycle) if id_cycle else i + 1, "north_m": 7.0 + 5.0 * i,
                       "east_m": 0.0} for i in range(n)]
    doc["vehicle"]["speed_m_s"] = speed_m_s
    return doc


def bent_case(bend_deg: float, before: int = 5, after: int = 5, speed_m_s: float = 2.0,
              **sections) -> dict:
    """Case 1's first ``before`` beacons (5 m apart, north, the wall on the right), then the
    wall turns by ``bend_deg`` (positive: clockwise, away from the vehicle) at the last of
    them and ``after`` more beacons follow 5 m apart along the new direction."""
    doc = case1(**sections)
    beacons = [{"id": i + 1, "north_m": 7.0 + 5.0 * i, "east_m": 0.0, "wall_deg": 0.0}
               for i in range(before)]
    a = math.radians(bend_deg)
    n0, e0 = beacons[-1]["north_m"], beacons[-1]["east_m"]
    beacons += [{"id": before + k, "north_m": round(n0 + 5.0 * k * math.cos(a), 9),
                 "east_m": round(e0 + 5.0 * k * math.sin(a), 9), "wall_deg": bend_deg}
                for k in range(1, after + 1)]
    doc["beacons"] = beacons
    doc["vehicle"]["speed_m_s"] = speed_m_s
    return doc


def curved_case(n: int, bend_deg: float, every: int = 5, speed_m_s: float = 5.0,
                **sections) -> dict:
    """Case 1's first beacon, then ``n`` beacons 5 m apart along a wall that turns by
    ``bend_deg`` (positive: away from the vehicle) every ``every`` beacons: a curved
    tunnel made of straight pieces; ids cycle through 0..49."""
    # each piece's direction summed as the wall turns (one addition a corner)
    dirs = list(itertools.accumulate([0.0] + [bend_deg] * ((n - 1) // every)))
    return _pieces_case(n, dirs.__getitem__, every, speed_m_s, **sections)


def winding_case(n: int, bend_deg: float, every: int = 5, speed_m_s: float = 5.0,
                 **sections) -> dict:
    """:func:`curved_case`'s layout, but the wall bends by ``bend_deg`` away from the
    vehicle and back, then toward it and back, every ``every`` beacons (a winding tunnel:
    half the corners away from the vehicle); ids cycle through 0..49."""
    return _pieces_case(n, lambda k: (0.0, bend_deg, 0.0, -bend_deg)[k % 4], every,
                        speed_m_s, **sections)


def _pieces_case(n: int, piece_deg, every: int, speed_m_s: float, **sections) -> dict:
    """Case 1 with ``n`` beacons 5 m apart from its first, ``every`` to a piece, piece k
    along ``piece_deg(k)`` (its wall direction, degrees)."""
    doc = case1(**sections)
    beacons, north, east = [], 7.0, 0.0
    for i in range(n):
        az = piece_deg(i // every)
        if i:
            north += 5.0 * math.cos(math.radians(az))
            east += 5.0 * math.sin(math.radians(az))
        beacons.append({"id": i % 50, "north_m": round(north, 9), "east_m": round(east, 9),
                        "wall_deg": az})
    doc["beacons"] = beacons
    doc["vehicle"]["speed_m_s"] = speed_m_s
    return doc


def write_yaml(tmp_path: Path, doc, name: str = "scenario.yaml") -> Path:
    """``doc`` (a mapping, or YAML text as it is) written to ``tmp_path / name``. A mapping
    without a ``log`` section gets one in ``tmp_path``: a test's flights leave their
    telemetry logs with the test, not in the checkout's ``logs/`` (a full run wrote 1.5 GB
    there)."""
    path = tmp_path / name
    if isinstance(doc, dict) and "log" not in doc:
        doc = {**doc, "log": {"dir": str(tmp_path / "logs")}}
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return path


def run_cli(*args: str, module: str = "companion", timeout: float = 120.0,
            path_first: Path | None = None, **kw) -> subprocess.CompletedProcess:
    """Run ``python -m <module> args`` from the repo root; text output. ``path_first``: a
    directory searched for modules before everything else (to hide an installed one)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(p) for p in (path_first, ROOT) if p is not None]))
    kw.setdefault("text", True)
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          timeout=timeout, cwd=ROOT, env=env, **kw)


def free_udp_port() -> int:
    """A loopback UDP port for a process to bind later. Taken below Linux's ephemeral range
    (32768-60999), so that no socket bound to port 0 meanwhile (every stub, client and
    relay here) can take it before the process binds it."""
    rng = random.SystemRandom()
    while True:
        port = rng.randrange(20000, 32000)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port


class ByteSink:
    """A file for a pymavlink ``MAVLink`` object: keeps the last frame it was given."""

    def __init__(self):
        self.data = b""

    def write(self, buf) -> None:
        self.data = bytes(buf)


def simulate(path, *extra: str) -> tuple[subprocess.CompletedProcess, dict]:
    """``beacon-companion simulate PATH --json``: the finished process and its JSON."""
    r = run_cli("simulate", str(path), "--json", *extra)
    assert r.stdout, r.stderr
    return r, json.loads(r.stdout)


def companion_and_stub(tmp_path, doc, *stub_args: str):
    """Start the companion (`run`) on a free port and the stub pointed at it (real time)."""
    port = free_udp_port()
    path = write_yaml(tmp_path, doc)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    comp = subprocess.Popen([sys.executable, "-m", "companion", "run", str(path), "--connect",
                             f"udpin:127.0.0.1:{port}"], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", str(path), "--connect",
                             f"udpout:127.0.0.1:{port}", *stub_args], cwd=ROOT, env=env,
                            text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    return comp, stub


def wait_for_line(proc, text, timeout=20.0):
    """Read ``proc``'s stderr until a line holds ``text``; what was read (else raise)."""
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        line = proc.stderr.readline()
        seen.append(line)
        if text in line:
            return "".join(seen)
    raise AssertionError("".join(seen))


def stop(*procs):
    """Kill whatever still runs and reap it."""
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)


def closed_form_least_m(sc, plan, from_segment: int, samples: int = 60) -> float:
    """The least distance from the broken line along the plan's closed-form path from
    segment ``from_segment`` on (each segment in its beacon's piece's frame), metres."""
    from companion.core.geometry import BrokenLine
    from companion.core.plan import closed_form_path

    frames = sc.place_frames()
    bx = {b.id: f.ned2wall(b.north_m, b.east_m)[0] for b, f in zip(sc.beacons, frames,
                                                                    strict=True)}
    xs, ys, _, _ = closed_form_path(plan, bx, sc.vehicle.speed_m_s, samples)
    place = {b.id: p for p, b in enumerate(sc.beacons)}
    line = BrokenLine.of(sc.frames)
    return min(line.clearance_m(*frames[place[plan.segments[j // samples].beacon_id]]
                                .wall2ned(x, y))
               for j, (x, y) in enumerate(zip(xs, ys, strict=True))
               if j // samples + 1 >= from_segment)


def extend_wall(doc: dict, *turns_deg: float) -> dict:
    """``doc`` (a scenario, changed in place and returned) with one more beacon 5 m on for
    each of ``turns_deg``, the wall turning by it (positive: away from the vehicle) at the
    beacon before: ``20, 0, 0, 0, 0`` is a 20 deg corner at the last beacon with five
    beacons beyond, ``4, 4, 4`` a curve. Every beacon gets its ``wall_deg``."""
    beacons = doc["beacons"]
    a = math.atan2(beacons[-1]["east_m"] - beacons[0]["east_m"],
                   beacons[-1]["north_m"] - beacons[0]["north_m"])
    for b in beacons:
        b["wall_deg"] = math.degrees(a)
    for turn in turns_deg:
        a += math.radians(turn)
        last = beacons[-1]
        beacons.append({"id": last["id"] + 1,
                        "north_m": round(last["north_m"] + 5.0 * math.cos(a), 9),
                        "east_m": round(last["east_m"] + 5.0 * math.sin(a), 9),
                        "wall_deg": math.degrees(a)})
    return doc
