# Charter: a scripted MAVLink peer for end-to-end tests: listens on a free loopback port,
# starts the stub as a subprocess pointed at it, answers ticks with setpoints on demand,
# and records what the stub says. Real UDP, real pymavlink; nothing mocked.
"""Scripted pymavlink client and stub-process fixture for the end-to-end tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402
from pymavlink.dialects.v20 import development as DEV  # noqa: E402  (CURRENT_MODE)

from tests.helpers import ROOT  # noqa: E402

VEL_YAWRATE = 1479          # velocity + yaw rate (DESIGN section 5)
VEL_Z_YAWRATE = 1507        # horizontal velocity + z position + yaw rate


def px4_mode_name(msg) -> str:
    """A HEARTBEAT's or CURRENT_MODE's PX4 mode name."""
    return mavutil.interpret_px4_mode(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, msg.custom_mode)


@dataclass
class Observed:
    modes: list[tuple[float, str]] = field(default_factory=list)
    acks: list[tuple[int, int]] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    targets: list = field(default_factory=list)
    landing: list = field(default_factory=list)
    last_hb = None
    mode: str | None = None     # from the last HEARTBEAT or CURRENT_MODE
    last_att = None
    last_pos = None
    last_echo = None


class Client:
    """The companion's end of the link, scripted."""

    def __init__(self, sysid: int = 42, compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=sysid,
                                               source_component=compid, dialect="development")
        self.conn.mav.robust_parsing = True
        self.port = self.conn.port.getsockname()[1]
        self.obs = Observed()
        self.answer = None          # callable(att) -> kwargs for setpoint, or None

    def close(self):
        self.conn.close()

    def send_raw(self, data: bytes):
        for addr in self.conn.clients:
            self.conn.port.sendto(data, addr)

    def setpoint(self, time_boot_ms: int, vx=0.0, vy=0.0, vz=0.0, z=0.0, yaw=0.0, yaw_rate=0.0,
                 type_mask=VEL_YAWRATE, frame=M.MAV_FRAME_LOCAL_NED, target_system=1):
        self.conn.mav.set_position_target_local_ned_send(
            time_boot_ms, target_system, 1, frame, type_mask, 0.0, 0.0, z, vx, vy, vz,
            0.0, 0.0, 0.0, yaw, yaw_rate)

    def command(self, cmd: int, *params: float):
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def set_mode(self, name: str):
        base, main, sub = mavutil.px4_map[name]
        self.command(M.MAV_CMD_DO_SET_MODE, float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | base),
                     float(main), float(sub))

    def fast_modes(self, hz: float = 50.0):
        """Ask for CURRENT_MODE at ``hz``, as the companion does: PX4's HEARTBEAT is 1 Hz."""
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, DEV.MAVLINK_MSG_ID_CURRENT_MODE, 1e6 / hz)

    def pump(self, seconds: float, until=None) -> bool:
        """Handle messages for up to ``seconds`` (wall); stop early when ``until()`` holds."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            if msg is not None:
                self._on(msg)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def _on(self, msg):
        t = msg.get_type()
        o = self.obs
        if t in ("HEARTBEAT", "CURRENT_MODE"):
            if t == "HEARTBEAT":
                o.last_hb = msg
            o.mode = name = px4_mode_name(msg)
            if not o.modes or o.modes[-1][1] != name:
                o.modes.append((o.last_att.time_boot_ms / 1e3 if o.last_att else 0.0, name))
        elif t == "ATTITUDE":
            o.last_att = msg
            if self.answer is not None:
                kw = self.answer(msg)
                if kw is not None:
                    self.setpoint(msg.time_boot_ms, **kw)
        elif t == "LOCAL_POSITION_NED":
            o.last_pos = msg
        elif t == "COMMAND_ACK":
            o.acks.append((msg.command, msg.result))
        elif t == "STATUSTEXT":
            o.texts.append(msg.text)
        elif t == "POSITION_TARGET_LOCAL_NED":
            o.last_echo = msg
        elif t == "LANDING_TARGET":
            o.landing.append((msg.get_srcComponent(), msg))

    @property
    def mode(self) -> str | None:
        return self.obs.mode

    @property
    def armed(self) -> bool:
        return bool(self.obs.last_hb and self.obs.last_hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def t_s(self) -> float:
        return self.obs.last_att.time_boot_ms / 1e3 if self.obs.last_att else 0.0


class StubProcess:
    """``sitl-stub`` as a subprocess pointed at a client's port; always stopped."""

    def __init__(self, config_path, port: int, *extra: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sitl_stub", str(config_path), "--connect",
             f"udpout:127.0.0.1:{port}", *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=dict(os.environ, PYTHONPATH=str(ROOT)))
        self.summary = ""
        self.stderr = ""

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        self.summary, self.stderr = out, err
        return out


def hold_answer(att):
    """Answer every tick with a zero-velocity hold setpoint."""
    return {}

