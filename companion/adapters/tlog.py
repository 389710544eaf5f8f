# Charter: the flight's telemetry log: every MAVLink frame in and out, each behind its
# 8-byte big-endian UTC microsecond stamp, as MAVProxy and QGroundControl write a .tlog, and
# the scenario it flew at the head of the file. Written as it flies, flushed every second;
# a disk that fails is one warning, never the flight's end. Also reads such a file back.
"""MAVLink telemetry logs (``.tlog``).

The format is MAVProxy's: a stream of entries, each an unsigned 64-bit big-endian count of
microseconds since the Unix epoch followed by one whole MAVLink frame (v1 or v2, signed or
not, as it crossed the wire). The companion writes:

* every frame it receives from the autopilot (as received, one entry per frame of a
  datagram, all with the datagram's arrival time) and every frame it sends;
* the bearings of a camera on its own socket (``sensor.url``, MAVLink or ``udp_json``) as
  LANDING_TARGET frames re-made with the companion's own ids (MAV_FRAME_BODY_FRD,
  ``angle_x`` the bearing, ``time_usec`` the camera's own, or the arrival for udp_json): the
  companion never sends a LANDING_TARGET, so a reader tells them from the autopilot's;
* first of all, the scenario file's text, zlib-compressed, in TUNNEL frames (payload type
  ``MAV_TUNNEL_PAYLOAD_TYPE_UNKNOWN``) from the companion's own ids, so that ``replay`` and
  ``report`` need nothing but the log. Other tools show them as TUNNEL messages.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import time
import zlib
from datetime import UTC, datetime
from pathlib import Path

from pymavlink.dialects.v20 import common as M

from companion.adapters.files import MAX_SCENARIO_BYTES

_STAMP = struct.Struct(">Q")
#: a flush at least this often, s
FLUSH_EVERY_S = 1.0
_TUNNEL_CHUNK = 128


def frames_of(data: bytes):
    """The MAVLink frames in ``data`` (v1 and v2, a v2 signature included), in order; bytes
    that start no frame, and a cut-off frame at the end, are skipped."""
    i, n = 0, len(data)
    out = []
    while i < n:
        stx = data[i]
        if stx == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif stx == 0xFE and i + 6 <= n:
            size = 8 + data[i + 1]
        else:
            i += 1
            continue
        if i + size > n:
            break
        out.append(data[i:i + size])
        i += size
    return out


def log_path(directory, scenario_path: str | None, now: datetime | None = None) -> Path:
    """``DIR/<UTC start>_<scenario stem>.tlog`` (a numbered one if it exists)."""
    now = now or datetime.now(UTC)
    stem = Path(scenario_path).stem if scenario_path else "scenario"
    base = Path(directory) / f"{now:%Y%m%dT%H%M%SZ}_{stem}"
    path, k = base.with_suffix(".tlog"), 1
    while path.exists():
        path = Path(f"{base}-{k}.tlog")
        k += 1
    return path


class TlogWriter:
    """Append frames to a ``.tlog``.

    Parameters
    ----------
    path : path-like
        The file (its directory is made).
    warn : callable(str)
        Told once, in one line, if the file cannot be opened or written; logging then stops
        and the flight goes on.
    system_id, component_id : int
        The companion's own ids (for the frames this writer makes itself).
    wall : callable
        UTC seconds (time.time).
    """

    def __init__(self, path, warn, system_id: int = 1, component_id: int = 191,
                 wall=time.time):
        self.path = Path(path)
        self._warn, self._wall = warn, wall
        self._last_flush = wall()
        self.entries = 0
        self._pending: tuple[bytes, float] | None = None     # see defer_data
        self._mav = M.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "xb", buffering=1 << 16)     # noqa: SIM115
        except OSError as exc:
            self._f = None
            warn(f"telemetry log off: cannot write {self.path} ({exc.strerror or exc})")

    @property
    def active(self) -> bool:
        return self._f is not None

    def _stamp(self) -> bytes:
        return _STAMP.pack(int(self._wall() * 1e6))

    def write_frames(self, frames, t_s: float | None = None) -> None:
        """Whole frames, all with one stamp (now, or ``t_s`` UTC seconds)."""
        f = self._f
        if f is None or not frames:
            return
        if self._pending is not None:
            self._write_pending()
        stamp = self._stamp() if t_s is None else _STAMP.pack(int(t_s * 1e6))
        try:
            f.write(stamp + stamp.join(frames))         # stamp, frame, stamp, frame ...
            self.entries += len(frames)
            now = self._wall()
            if now - self._last_flush >= FLUSH_EVERY_S:
                f.flush()
                self._last_flush = now
        except OSError as exc:
            self._fail(exc)

    def write_data(self, data: bytes, t_s: float | None = None) -> None:
        """A datagram (or a stream's whole frames), one entry per frame."""
        if self._f is not None:
            self.write_frames(frames_of(data), t_s)

    def defer_data(self, data: bytes, t_s: float) -> None:
        """:meth:`write_data` of a datagram that arrived at ``t_s``, done when anything
        else is written (or the log closed): the flight loop answers the tick it holds
        first, and the log still holds every entry in the order it happened."""
        if self._f is None:
            return
        if self._pending is not None:
            self._write_pending()
        self._pending = (data, t_s)

    def _write_pending(self) -> None:
        data, t_s = self._pending
        self._pending = None
        self.write_frames(frames_of(data), t_s)

    def scenario(self, text: str) -> None:
        """The scenario file's text, compressed, in TUNNEL frames (see the module)."""
        blob = zlib.compress(text.encode(), 9)
        frames = []
        for k in range(0, len(blob), _TUNNEL_CHUNK):
            chunk = blob[k:k + _TUNNEL_CHUNK]
            msg = M.MAVLink_tunnel_message(0, 0, M.MAV_TUNNEL_PAYLOAD_TYPE_UNKNOWN, len(chunk),
                                           list(chunk.ljust(_TUNNEL_CHUNK, b"\0")))
            frames.append(bytes(msg.pack(self._mav)))
            self._mav.seq = (self._mav.seq + 1) % 256
        self.write_frames(frames)

    def event(self, text: str) -> None:
        """A note of the companion's own in the log (a STATUSTEXT from its ids, severity
        DEBUG, never sent on the link): what a replay must know that no frame shows, such
        as a stall of the flight loop."""
        msg = M.MAVLink_statustext_message(M.MAV_SEVERITY_DEBUG, text.encode()[:50], 0, 0)
        self.write_frames([bytes(msg.pack(self._mav))])
        self._mav.seq = (self._mav.seq + 1) % 256

    def camera_bearings(self, items) -> None:
        """Bearings of a camera on its own socket, as LANDING_TARGET frames from the
        companion's own ids (a message it never sends: ``replay`` knows them by it).
        ``items``: (t_s, beacon id, bearing rad) with t_s the frame's own time (a MAVLink
        camera's time_usec) or, for udp_json, the autopilot time it arrived at."""
        if self._f is None:
            return
        frames = []
        for t_s, bid, b in items:
            if not 0 <= bid <= 255:
                continue
            usec = round(t_s * 1e6) if math.isfinite(t_s) and t_s > 0.0 else 0  # none yet
            msg = M.MAVLink_landing_target_message(usec, bid,
                                                   M.MAV_FRAME_BODY_FRD, b, 0.0, 0.0, 0.0, 0.0)
            frames.append(bytes(msg.pack(self._mav)))
            self._mav.seq = (self._mav.seq + 1) % 256
        self.write_frames(frames)

    def flush(self) -> None:
        if self._f is not None and self._pending is not None:
            self._write_pending()
        if self._f is not None:
            try:
                self._f.flush()
                os.fsync(self._f.fileno())
            except OSError as exc:
                self._fail(exc)

    def close(self) -> None:
        if self._f is not None:
            if self._pending is not None:
                self._write_pending()
            if self._f is None:        # that write failed (and warned)
                return
            try:
                self._f.close()
            except OSError as exc:
                self._warn(f"telemetry log {self.path}: {exc.strerror or exc}")
            self._f = None

    def _fail(self, exc: OSError) -> None:
        self._warn(f"telemetry log off: writing {self.path} failed ({exc.strerror or exc}); "
                   "the flight goes on")
        with contextlib.suppress(OSError):
            self._f.close()
        self._f = None


def read_tlog(path):
    """[(t_s UTC, frame bytes)] of a .tlog (a cut-off last entry is left out)."""
    return parse_tlog(Path(path).read_bytes())


def parse_tlog(data: bytes):
    """[(t_s UTC, frame bytes)] of a .tlog's contents (see :func:`read_tlog`)."""
    out, i, n = [], 0, len(data)
    while i + 8 < n:
        (t_us,) = _STAMP.unpack_from(data, i)
        frames = frames_of(data[i + 8:i + 8 + 280 + 13])
        if not frames:
            break
        fr = frames[0]
        out.append((t_us * 1e-6, fr))
        i += 8 + len(fr)
    return out


def decode(frame: bytes):
    """A frame as a pymavlink message (common dialect), or None when it does not decode."""
    try:
        return _DECODER.decode(bytearray(frame))
    except Exception:            # pymavlink raises its own and struct errors: not a message
        return None


_DECODER = M.MAVLink(None)
_DECODER.robust_parsing = True


def scenario_text(entries) -> str | None:
    """The scenario text a log begins with (its TUNNEL frames), or None."""
    blob = b""
    for _t, fr in entries:
        msg = decode(fr) if (fr[0] == 0xFD and (fr[7] | fr[8] << 8 | fr[9] << 16)
                             == M.MAVLINK_MSG_ID_TUNNEL) else None
        if msg is None:
            if blob:
                break
            continue
        blob += bytes(msg.payload[:msg.payload_length])
    if not blob:
        return None
    try:                # at most a scenario's size: a small blob may inflate to gigabytes
        text = zlib.decompressobj().decompress(blob, MAX_SCENARIO_BYTES + 1)
        if len(text) > MAX_SCENARIO_BYTES:
            return None
        return text.decode()
    except (zlib.error, UnicodeDecodeError):
        return None
