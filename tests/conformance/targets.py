# Charter: what a conformance scenario runs against, fresh for each scenario: the stub (a
# subprocess, in either personality, on a free loopback port) or a real PX4 SIH /
# ArduCopter SITL the user built (tests.sitl.autopilots starts them). Each target gives
# a connected Probe on the link a companion uses, once the autopilot is ready to fly.
"""Conformance targets: the stub, PX4 SIH, ArduCopter SITL."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from tests.conformance.probe import Probe
from tests.helpers import ROOT

#: the scenario the stub flies for conformance: the shipped SITL layouts, from the ground
STUB_CONFIG = {"px4": "px4_sih.yaml", "ardupilot": "ardupilot_sitl.yaml"}
#: a real autopilot's env var, and the tests.sitl.autopilots class name
REAL = {"px4": ("PX4_SITL_BIN", "Px4Sih"), "ardupilot": ("ARDUPILOT_SITL_BIN", "ArduCopterSitl")}


#: the stub flies conformance scenarios this many times faster than real time, its probe's
#: clock sped up alike (every fact is a time, rate or word on the autopilot's clock; the
#: stub's every timeout is on its simulated clock): a quarter of the suite's wall time
STUB_SPEED = 4.0


class StubTarget:
    """``sitl-stub`` as a subprocess in one personality (``px4`` or ``ardupilot``), from
    the ground, ideal vehicle, at ``speed`` x real time (:data:`STUB_SPEED`); the probe
    listens on a free port."""

    kind = "stub"

    def __init__(self, personality: str, workdir: Path, speed: float = STUB_SPEED, **sim):
        self.personality = personality
        self.speed = speed
        doc = yaml.safe_load((ROOT / "config" / STUB_CONFIG[personality]).read_text())
        doc.setdefault("sim", {}).update({"autopilot": personality, "start_airborne": False,
                                          **sim})
        self.path = workdir / f"conformance_{personality}.yaml"
        self.path.write_text(yaml.safe_dump(doc, sort_keys=False))
        self.proc: subprocess.Popen | None = None
        self.probe: Probe | None = None

    def __enter__(self) -> Probe:
        self.probe = Probe("udpin:127.0.0.1:0", self.speed)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", str(self.path), "--connect",
             f"udpout:127.0.0.1:{self.probe.port}", "--speed", repr(self.speed)], cwd=ROOT,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if self.probe.wait_for("HEARTBEAT", 10.0 * self.speed) is None:   # 10 s of wall
            self.__exit__()
            raise RuntimeError("the stub sent no HEARTBEAT in 10 s")
        self.probe.pump(1.0)            # as the real ones: a second of telemetry first
        return self.probe

    def __exit__(self, *exc) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate(timeout=10)
        if self.probe is not None:
            self.probe.close()


class RealTarget:
    """A real autopilot, fresh: PX4 SIH (the probe on the offboard link, UDP 14540) or
    ArduCopter SITL (SERIAL0, TCP 5760), waited for until it has a position estimate."""

    kind = "real"

    def __init__(self, personality: str):
        from tests.sitl import autopilots

        var, cls = REAL[personality]
        binary = os.environ.get(var, "")
        if not Path(binary).is_file():
            raise FileNotFoundError(f"{var} does not name a built {personality} SITL binary")
        self.personality = personality
        self.ap = getattr(autopilots, cls)(binary)
        self.probe: Probe | None = None

    @staticmethod
    def available(personality: str) -> bool:
        return Path(os.environ.get(REAL[personality][0], "")).is_file()

    def __enter__(self) -> Probe:
        ap = self.ap
        if self.personality == "px4":
            ap.start()                  # returns once PX4 said "Ready for takeoff", +5 s
            ap.recorder.stop()          # its GCS-link recorder is not ours
            self.probe = Probe(ap.companion_url)
            self.probe.wait_for("HEARTBEAT", 10.0)
            self.probe.pump(1.0)
        else:
            ap.start()
            self.probe = Probe(ap.companion_url)
            self.probe.wait_for("HEARTBEAT", 30.0)
            # ArduCopter: ready once its EKF uses GPS (it says so); its SERIAL0 streams
            # what copter.parm's SR0_ rates ask for
            end = time.monotonic() + 120.0
            while time.monotonic() < end:
                msg = self.probe.wait_for("STATUSTEXT", 5.0)
                if msg is not None and "is using GPS" in msg.text:
                    break
            self.probe.pump(3.0)
        return self.probe

    def __exit__(self, *exc) -> None:
        if self.probe is not None:
            with contextlib.suppress(OSError):
                self.probe.close()
        self.ap.__exit__(*exc)


def target(kind: str, personality: str, workdir: Path, **sim):
    return StubTarget(personality, workdir, **sim) if kind == "stub" else RealTarget(personality)
