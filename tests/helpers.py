# Charter: small test helpers: scenario documents, writing them to files, running the CLIs.
"""Shared helpers for the tests."""

from __future__ import annotations

import copy
import json
import os
import random
import socket
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent

CASE1 = {
    "beacons": [{"id": i + 1, "north_m": 7.0 + 5.0 * i, "east_m": 0.0} for i in range(5)],
    "vehicle": {"start": {"north_m": 0.0, "east_m": -1.0, "altitude_m": 2.0}, "speed_m_s": 2.0},
    "guidance": {"fov_deg": 70, "initial_heading_deg": 20},
}


def case1(**sections) -> dict:
    """Case 1 with some sections replaced or added."""
    doc = copy.deepcopy(CASE1)
    doc.update(copy.deepcopy(sections))
    return doc


def write_yaml(tmp_path: Path, doc, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return path


def run_cli(*args: str, module: str = "companion", timeout: float = 120.0,
            path_first: Path | None = None, **kw) -> subprocess.CompletedProcess:
    """Run ``python -m <module> args`` from the repo root; text output. ``path_first``: a
    directory searched for modules before everything else (to hide an installed one)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(p) for p in (path_first, ROOT) if p is not None]))
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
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
