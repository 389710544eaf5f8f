# Charter: the real autopilots the `sitl` tests fly against. Starts a PX4 SIH or an
# ArduCopter SITL binary that the user built and points us at (nothing of theirs is in this
# repository), fresh for each flight, on loopback only; records the autopilot's own estimate
# on a second MAVLink link as a GCS would; runs the companion and stamps its log lines.
"""Real PX4 SIH and ArduCopter SITL, started fresh for each flight.

``PX4_SITL_BIN`` is PX4's ``build/px4_sitl_default/bin/px4``; ``ARDUPILOT_SITL_BIN`` is
ArduPilot's ``build/sitl/bin/arducopter`` (its ``Tools/autotest/default_params/copter.parm``
is found beside it, or named by ``ARDUPILOT_DEFAULTS``).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402
from pymavlink.dialects.v20 import development as DEV  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
#: PX4 sends CURRENT_MODE on a mode change (its HEARTBEAT is 1 Hz); ArduPilot has none
CURRENT_MODE_ID = DEV.MAVLINK_MSG_ID_CURRENT_MODE


@dataclass
class Recording:
    """What the GCS link saw: the autopilot's estimate and its modes, with wall times."""

    lpn: list[tuple[float, float, float, float, float, float, float]] = field(
        default_factory=list)                 # (wall_s, boot_s, n, e, d, vn, ve)
    modes: list[tuple[float, str]] = field(default_factory=list)   # (wall_s, mode) changes
    texts: list[tuple[float, int, str]] = field(default_factory=list)
    acks: list[tuple[float, int, int]] = field(default_factory=list)
    mode_asked: list[float] = field(default_factory=list)    # wall_s of our DO_SET_MODEs

    def at(self, boot_s: float):
        """The LOCAL_POSITION_NED row nearest to autopilot time ``boot_s``."""
        return min(self.lpn, key=lambda r: abs(r[1] - boot_s))

    def between(self, t0_s: float, t1_s: float):
        return [r for r in self.lpn if t0_s <= r[1] <= t1_s]

    def save(self, folder: Path, companion_log: str) -> None:
        """Keep the flight (``SITL_RECORD_DIR``): the estimate as CSV, the modes, the log."""
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / "estimate.csv", "w") as f:
            f.write("wall_s,boot_s,north_m,east_m,down_m,vn_m_s,ve_m_s\n")
            for row in self.lpn:
                f.write(",".join(f"{x:.6f}" for x in row) + "\n")
        (folder / "modes.txt").write_text("".join(f"{w:.3f} {m}\n" for w, m in self.modes))
        (folder / "companion.log").write_text(companion_log)


class Recorder(threading.Thread):
    """A GCS on the autopilot's second link: heartbeats as MAV_TYPE_GCS (PX4 sends its
    STATUSTEXT only to GCSs), asks for LOCAL_POSITION_NED at 20 Hz, records, and can send a
    mode change as a pilot's ground station would."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url = url
        self.rec = Recording()
        self.conn = None
        self._halt = threading.Event()
        self._lock = threading.Lock()
        self._outbox: list = []
        self.connected = threading.Event()

    def set_mode(self, params) -> None:
        with self._lock:
            self._outbox.append(("mode", params))

    def run(self) -> None:
        end = time.monotonic() + 60.0
        while self.conn is None and not self._halt.is_set() and time.monotonic() < end:
            try:
                self.conn = mavutil.mavlink_connection(self.url, source_system=255,
                                                       source_component=190,
                                                       dialect="development")
            except OSError:
                time.sleep(0.5)
        if self.conn is None:
            return
        self.connected.set()
        last_hb = asked = 0.0
        mode = None
        while not self._halt.is_set():
            now = time.time()
            if now - last_hb >= 1.0:
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                             M.MAV_STATE_ACTIVE)
                last_hb = now
            if now - asked >= 5.0:      # ArduPilot's SERIAL1 streams nothing until asked
                for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, CURRENT_MODE_ID):
                    self.conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                    msg_id, 20000 if msg_id == CURRENT_MODE_ID
                                                    else 50000, 0, 0, 0, 0, 0)
                asked = now      # (CURRENT_MODE: PX4's mode at once; ArduPilot has none)
            with self._lock:
                out, self._outbox = self._outbox, []
            for _kind, params in out:
                self.conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, *params,
                                                0, 0, 0, 0)
                self.rec.mode_asked.append(time.time())
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ConnectionError):
                break
            if msg is None:
                continue
            t = msg.get_type()
            if t == "LOCAL_POSITION_NED":
                self.rec.lpn.append((time.time(), msg.time_boot_ms / 1e3, msg.x, msg.y, msg.z,
                                     msg.vx, msg.vy))
            elif (t == "HEARTBEAT" and msg.autopilot != M.MAV_AUTOPILOT_INVALID) or (
                    t == "CURRENT_MODE"):
                name = (mavutil.mode_string_v10(msg) if t == "HEARTBEAT" else
                        mavutil.interpret_px4_mode(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                   msg.custom_mode))
                if name != mode:
                    self.rec.modes.append((time.time(), name))
                    mode = name
            elif t == "STATUSTEXT":
                self.rec.texts.append((time.time(), msg.severity, msg.text))
            elif t == "COMMAND_ACK":
                self.rec.acks.append((time.time(), msg.command, msg.result))

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout=5)
        if self.conn is not None:
            with contextlib.suppress(OSError):
                self.conn.close()


class Autopilot:
    """Base: a real autopilot process, fresh, with its recorder. A context manager."""

    name = ""
    companion_url = ""
    recorder_url = ""
    config = ""

    def __init__(self, binary: str):
        self.binary = Path(binary)
        self.proc: subprocess.Popen | None = None
        self.workdir = Path(tempfile.mkdtemp(prefix=f"sitl-{self.name}-"))
        self.log_path = self.workdir / "autopilot.log"
        self.recorder = Recorder(self.recorder_url)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        try:
            self.recorder.stop()
        finally:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=10)
            shutil.rmtree(self.workdir, ignore_errors=True)

    def spawn(self, argv: list[str], cwd: Path, **env: str) -> None:
        """Start the autopilot, its output to ``log_path``."""
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(argv, cwd=cwd, env=dict(os.environ, **env), stdout=log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def wait_log(self, pattern: str, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if re.search(pattern, self.log_text()):
                return
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited: {self.log_text()[-2000:]}")
            time.sleep(0.2)
        raise TimeoutError(f"{self.name}: no /{pattern}/ in {timeout_s:g} s")


class Px4Sih(Autopilot):
    """PX4 SIH quadrotor (no simulator GUI), fresh parameters, its own copy of the rootfs.
    The offboard link sends to UDP 14540, the GCS link to 14550, both on 127.0.0.1."""

    name = "px4"
    companion_url = "udpin:127.0.0.1:14540"
    recorder_url = "udpin:127.0.0.1:14550"
    config = "px4_sih.yaml"
    control_mode = "OFFBOARD"
    hold_mode = "LOITER"

    def start(self) -> None:
        rootfs = self.binary.parent.parent / "rootfs"
        shutil.copytree(rootfs, self.workdir / "rootfs", symlinks=True,
                        ignore=shutil.ignore_patterns("parameters*.bson", "log", "dataman"))
        self.spawn([str(self.binary), "-d"], self.workdir / "rootfs",
                   PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
        self.wait_log(r"Ready for takeoff", 60.0)
        self.recorder.start()
        time.sleep(5.0)             # the heading estimate settles (a preflight check)

    @staticmethod
    def mode_params(mode: str):
        return mavutil.px4_map[mode]


class ArduCopterSitl(Autopilot):
    """ArduCopter SITL (+ frame), copter.parm, wiped EEPROM (-w). SERIAL0 (tcp 5760) is the
    companion's: SITL waits for it before it starts; SERIAL1 (tcp 5762) is the recorder's."""

    name = "ardupilot"
    companion_url = "tcp:127.0.0.1:5760"
    recorder_url = "tcp:127.0.0.1:5762"
    config = "ardupilot_sitl.yaml"
    control_mode = "GUIDED"
    hold_mode = "BRAKE"

    def defaults(self) -> Path:
        given = os.environ.get("ARDUPILOT_DEFAULTS")
        if given:
            return Path(given)
        return self.binary.parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"

    def start(self) -> None:
        self.spawn([str(self.binary), "--model", "+", "--speedup", "1", "--defaults",
                    str(self.defaults()), "-w"], self.workdir)
        self.wait_log(r"Waiting for connection|bind port 5760", 30.0)

    def after_companion_connected(self) -> None:
        self.recorder.start()

    @staticmethod
    def mode_params(mode: str):
        number = {v: k for k, v in mavutil.mode_mapping_acm.items()}[mode]
        return (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, 0)


@dataclass
class Flight:
    """One companion flight: its exit code, stderr lines with wall times, stdout."""

    returncode: int
    lines: list[tuple[float, str]]
    stdout: str

    @property
    def stderr(self) -> str:
        return "\n".join(line for _t, line in self.lines)

    def boot_time(self, word: str) -> float | None:
        """Autopilot time of the first log line ``[t= ... s] word``."""
        for _w, line in self.lines:
            m = re.match(rf"\[t=\s*([\d.]+) s\] {word}", line)
            if m:
                return float(m.group(1))
        return None

    def wall_time(self, text: str) -> float | None:
        return next((w for w, line in self.lines if text in line), None)


def fly(ap: Autopilot, config_path: Path, timeout_s: float = 240.0, during=None) -> Flight:
    """Run ``beacon-companion run`` against ``ap``; ``during(proc, flight_lines)`` is called
    from a thread once the flight is under way (a mode change, a SIGSTOP)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    stdout = tempfile.TemporaryFile("w+")   # noqa: SIM115 (closed below, after the wait)
    proc = subprocess.Popen([sys.executable, "-m", "companion", "run", str(config_path),
                             "--connect", ap.companion_url], cwd=ROOT, env=env, text=True,
                            stdout=stdout, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
    lines: list[tuple[float, str]] = []

    def read():
        for line in proc.stderr:
            lines.append((time.time(), line.rstrip("\n")))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    if hasattr(ap, "after_companion_connected"):
        time.sleep(1.0)
        ap.after_companion_connected()
    actor = None
    if during is not None:
        actor = threading.Thread(target=during, args=(proc, lines), daemon=True)
        actor.start()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
    reader.join(timeout=5)
    stdout.seek(0)
    out = stdout.read()
    stdout.close()
    if actor is not None:
        actor.join(timeout=10)
    time.sleep(3.0)                 # what the autopilot does next (a failsafe, a resume)
    return Flight(proc.returncode, lines, out)


def wait_for(lines, text: str, timeout_s: float = 120.0) -> float:
    """Wall time of the first line holding ``text``, waiting for it."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for w, line in list(lines):
            if text in line:
                return w
        time.sleep(0.02)
    raise TimeoutError(text)
