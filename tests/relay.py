# Charter: a loopback UDP relay between the stub and a companion process, run in a thread.
# It forwards every datagram both ways, can rewrite what goes to the companion (to turn
# LANDING_TARGETs into a vision process's JSON), and timestamps tick-in / setpoint-out
# pairs for the latency benchmark. Real sockets and real processes on both sides.
"""UDP relay for end-to-end tests and the latency benchmark."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as M

from tests.helpers import ROOT, ByteSink
from tests.mavclient import StubProcess

CAMERA_CLOCK_OFFSET_S = 1234.5     # the camera process's clock is not the autopilot's
SO_TIMESTAMPNS = 35          # Linux (asm-generic); not exported by Python's socket module
_TIMESPEC = struct.Struct("@qq")


def frames(data: bytes) -> list[tuple[int, bytes]]:
    """Split a datagram of unsigned MAVLink 2 packets into (msg id, packet bytes)."""
    out, i = [], 0
    while i + 12 <= len(data) and data[i] == M.PROTOCOL_MARKER_V2:
        end = i + 12 + data[i + 1] + (13 if data[i + 2] & M.MAVLINK_IFLAG_SIGNED else 0)
        out.append((data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16, data[i:end]))
        i = end
    return out


def payload(packet: bytes, cls) -> tuple:
    """Unpack a MAVLink 2 packet's payload (zero-padding a truncated one)."""
    body = packet[10:10 + packet[1]]
    return cls.unpacker.unpack(body + bytes(cls.unpacker.size - len(body)))


def landing_targets_to_json(data: bytes) -> tuple[bytes, list[bytes]]:
    """Strip LANDING_TARGETs from a datagram; return the rest and one JSON document.

    The JSON is the ``udp_json`` source's format: ``{"t_s", "bearings_deg": {id: deg}}``.
    """
    keep, bearings, t_s = [], {}, None
    lt = M.MAVLink_landing_target_message
    for msg_id, packet in frames(data):
        if msg_id == lt.id:
            v = payload(packet, lt)
            t_s = v[0] / 1e6
            bearings[str(v[6])] = math.degrees(v[1])
        else:
            keep.append(packet)
    docs = [json.dumps({"t_s": t_s, "bearings_deg": bearings}).encode()] if bearings else []
    return b"".join(keep), docs


_CAMERA = M.MAVLink(ByteSink(), 1, M.MAV_COMP_ID_CAMERA)


def landing_targets_to_camera(data: bytes, clock_offset_s: float) -> tuple[bytes, list[bytes]]:
    """Strip LANDING_TARGETs from a datagram and re-send them as a camera process on its own
    link would: same bearings, ``time_usec`` on the camera's clock (shifted)."""
    keep, out = [], []
    lt = M.MAVLink_landing_target_message
    for msg_id, packet in frames(data):
        if msg_id == lt.id:
            v = payload(packet, lt)
            _CAMERA.landing_target_send(v[0] + int(clock_offset_s * 1e6), v[6], v[7], v[1], v[2],
                                        v[3], v[4], v[5], v[8], v[9], v[10], list(v[11:15]),
                                        v[15], v[16])
            out.append(_CAMERA.file.data)
        else:
            keep.append(packet)
    return b"".join(keep), [b"".join(out)] if out else []


@dataclass
class Record:
    """Forwarded ticks (sent time, tick ms, had bearings) and setpoints (arrival, ms)."""

    ticks: dict[int, tuple[int, bool]] = field(default_factory=dict)
    setpoints: list[tuple[int, int]] = field(default_factory=list)
    stripped: int = 0
    side_sent: int = 0
    #: (bearings sent to the side socket, the tick they came with forwarded), ns
    side_then_tick: list[tuple[int, int]] = field(default_factory=list)

    def latencies_s(self) -> list[float]:
        """Tick with bearings forwarded -> its answering setpoint arrived, once per tick."""
        out, seen = [], set()
        for arrival_ns, ms in self.setpoints:
            tick = self.ticks.get(ms)
            if tick is None or ms in seen or not tick[1]:
                continue
            seen.add(ms)
            out.append((arrival_ns - tick[0]) / 1e9)
        return out

    def bearing_answers_s(self) -> tuple[list[float], int]:
        """With ticks held back: for each bearing sample, the latency to the first setpoint
        that arrived after it (whatever prompted it), and how many samples had that
        setpoint only after their tick was forwarded (not answered from the bearing)."""
        arrivals = sorted(a for a, _ms in self.setpoints)
        out, late = [], 0
        j = 0
        for side_ns, tick_ns in self.side_then_tick:
            while j < len(arrivals) and arrivals[j] <= side_ns:
                j += 1
            if j == len(arrivals):
                break
            out.append((arrivals[j] - side_ns) / 1e9)
            late += arrivals[j] >= tick_ns
        return out, late

class Relay:
    """Stub <-> relay <-> companion, on 127.0.0.1.

    The stub sends to ``stub_port``; the companion connects with
    ``udpout:127.0.0.1:{companion_port}`` (the relay learns its address from its first
    datagram). ``bearings_to`` (a port) moves the LANDING_TARGETs to another socket, as a
    vision process would send them: ``bearings_as`` "json" (the ``udp_json`` format) or
    "mavlink" (LANDING_TARGET on the camera's own clock). ``hold_tick_s`` holds each tick
    back that long after its bearings went out, as a camera ahead of the autopilot would.
    ``drop_attitude_from_s``: from that autopilot time on, ATTITUDE never reaches the
    companion (the rest of the telemetry does). ``inject``: an object whose ``to_companion``,
    ``to_stub`` and ``to_camera`` each take a datagram about to be forwarded and return
    datagrams to send just before it, from the same socket (so from the address the
    receiver has locked on): a fuzzer inside the link.
    """

    def __init__(self, bearings_to: int | None = None, bearings_as: str = "json",
                 hold_tick_s: float = 0.0, drop_attitude_from_s: float | None = None,
                 inject=None):
        self.stub_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.stub_sock.bind(("127.0.0.1", 0))
        self.comp_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.comp_sock.bind(("127.0.0.1", 0))
        with contextlib.suppress(OSError):     # else _arrival_ns falls back to a looser bound
            self.comp_sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.side_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if bearings_to else None
        self.bearings_to = bearings_to
        self.bearings_as = bearings_as
        self.inject = inject
        self.hold_tick_s = hold_tick_s
        self.drop_attitude_from_ms = (None if drop_attitude_from_s is None
                                      else round(drop_attitude_from_s * 1000))
        self.dropped_attitudes = 0
        self.first_drop_ns = 0          # when the first ATTITUDE was dropped
        self._held: list[tuple[float, bytes, int | None, bool, int | None]] = []
        self.stub_port = self.stub_sock.getsockname()[1]
        self.companion_port = self.comp_sock.getsockname()[1]
        self.rec = Record()
        self._stub_addr = None
        self._comp_addr = None
        self._pending: list[bytes] = []
        self._run = True
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._run = False
        self._thread.join(timeout=5)
        for s in (self.stub_sock, self.comp_sock, self.side_sock):
            if s is not None:
                s.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- the thread ---------------------------------------------------------------------
    def _loop(self) -> None:
        att, sp = M.MAVLink_attitude_message, M.MAVLink_set_position_target_local_ned_message
        while self._run:
            wait = 0.05
            if self._held:
                wait = max(0.0, min(wait, self._held[0][0] - time.monotonic()))
            ready, _, _ = select.select([self.stub_sock, self.comp_sock], [], [], wait)
            while self._held and self._held[0][0] <= time.monotonic():
                _due, data, tick_ms, bearings, side_ns = self._held.pop(0)
                self._forward(data, tick_ms, bearings, side_ns)
            if self.comp_sock in ready:
                data, anc, _flags, addr = self.comp_sock.recvmsg(65536, 64)
                arrival = self._arrival_ns(anc)
                self._comp_addr = addr
                for msg_id, packet in frames(data):
                    if msg_id == sp.id:
                        self.rec.setpoints.append((arrival, payload(packet, sp)[0]))
                if self._stub_addr is not None:
                    for junk in self.inject.to_stub(data) if self.inject else ():
                        self.stub_sock.sendto(junk, self._stub_addr)
                    self.stub_sock.sendto(data, self._stub_addr)
                for held in self._pending:     # the stub spoke before the companion did
                    self.comp_sock.sendto(held, addr)
                self._pending.clear()
            if self.stub_sock in ready:
                data, self._stub_addr = self.stub_sock.recvfrom(65536)
                self._from_stub(data, att)

    def _from_stub(self, data: bytes, att) -> None:
        tick_ms, bearings = None, False
        for msg_id, packet in frames(data):
            if msg_id == att.id:
                tick_ms = payload(packet, att)[0]
            elif msg_id == M.MAVLINK_MSG_ID_LANDING_TARGET:
                bearings = True
        if tick_ms is not None and self.drop_attitude_from_ms is not None and (
                tick_ms >= self.drop_attitude_from_ms):
            data = b"".join(p for i, p in frames(data) if i != att.id)
            self.dropped_attitudes += 1
            self.first_drop_ns = self.first_drop_ns or time.time_ns()
        if self.bearings_to is not None:
            if self.bearings_as == "json":
                data, docs = landing_targets_to_json(data)
            else:
                data, docs = landing_targets_to_camera(data, CAMERA_CLOCK_OFFSET_S)
            self.rec.stripped += bool(docs)
            side_ns = None
            for doc in docs:
                for junk in self.inject.to_camera(doc) if self.inject else ():
                    self.side_sock.sendto(junk, ("127.0.0.1", self.bearings_to))
                side_ns = time.time_ns()
                self.side_sock.sendto(doc, ("127.0.0.1", self.bearings_to))
                self.rec.side_sent += 1
            if self.hold_tick_s > 0.0 and self._comp_addr is not None:
                self._held.append((time.monotonic() + self.hold_tick_s, data, tick_ms, bearings,
                                   side_ns))
                return
            self._forward(data, tick_ms, bearings, None)
            return
        self._forward(data, tick_ms, bearings, None)

    def _forward(self, data: bytes, tick_ms, bearings: bool, side_ns) -> None:
        if self._comp_addr is None:
            self._pending.append(data)
            del self._pending[:-50]
            return
        now = time.time_ns()
        if tick_ms is not None:
            self.rec.ticks.setdefault(tick_ms, (now, bearings))
        if side_ns is not None:
            self.rec.side_then_tick.append((side_ns, now))
        for junk in self.inject.to_companion(data) if self.inject else ():
            self.comp_sock.sendto(junk, self._comp_addr)
        self.comp_sock.sendto(data, self._comp_addr)

    def _arrival_ns(self, ancdata) -> int:
        for level, kind, raw in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = _TIMESPEC.unpack(raw[:_TIMESPEC.size])
                return sec * 1_000_000_000 + nsec
        return time.time_ns()       # no kernel stamp: a later (looser) bound


def fly_through(relay: Relay, path, stub_path, *stub_args: str,
                timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """Run ``beacon-companion run path`` and the stub (on ``stub_path``) through ``relay``;
    return the companion's exit code and output. Both processes are always stopped."""
    args = [sys.executable, "-m", "companion", "run", str(path), "--connect",
            f"udpout:127.0.0.1:{relay.companion_port}"]
    comp = subprocess.Popen(args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stub = StubProcess(stub_path, relay.stub_port, *stub_args)
    try:
        out, err = comp.communicate(timeout=timeout_s)
    finally:
        if comp.poll() is None:
            comp.kill()
            comp.communicate()
        stub.stop()
    return subprocess.CompletedProcess(args, comp.returncode, out, err)


_ANSWER_LATENCY = re.compile(r"answer latency median ([\d.]+) ms, p99 ([\d.]+) ms, max "
                             r"([\d.]+) ms over (\d+) setpoints")


def answer_latency(stdout: str) -> dict | None:
    """The companion's own answer-latency line from its run summary (ms, and the count)."""
    m = _ANSWER_LATENCY.search(stdout)
    if m is None:
        return None
    return {"median_ms": float(m[1]), "p99_ms": float(m[2]), "max_ms": float(m[3]),
            "n": int(m[4])}


_SETPOINTS_SENT = re.compile(r"segment ends, (\d+) setpoints")


def setpoints_sent(stdout: str) -> int:
    """The setpoint count from the companion's run summary."""
    m = _SETPOINTS_SENT.search(stdout)
    assert m is not None, stdout
    return int(m[1])
