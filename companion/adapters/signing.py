# Charter: MAVLink 2 message signing's key and clock. Reads the 32-byte secret (refusing a
# key file others can read, as ssh refuses a private key), keeps the signing timestamp
# beside it so it never goes backwards across runs, signs a frame and checks one (as the
# MAVLink C library does, for the link and for pymavlink's parser: its MAVLinkSigning state).
"""MAVLink 2 signing: key files, the persisted timestamp, and frame signatures.

The MAVLink signing protocol (https://mavlink.io/en/guide/message_signing.html) appends 13
bytes to a frame whose ``incompat_flags`` has ``MAVLINK_IFLAG_SIGNED``: the link id, a
48-bit timestamp in 10 us units since 2015-01-01 00:00 UTC, and the first 6 bytes of
SHA-256(secret key + the frame + link id + timestamp). A receiver accepts a frame only if
its signature matches and its timestamp is newer than the last from the same (link id,
system, component).
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as M

from companion.adapters import files
from companion.errors import ConfigError

KEY_BYTES = 32
#: 2015-01-01T00:00:00Z, the signing clock's epoch (Unix seconds)
EPOCH_2015_S = 1420070400
#: the signing timestamp's unit, s (10 us)
TICK_S = 1e-5
#: the persisted timestamp is written this often while flying, s, and on close
PERSIST_EVERY_S = 10.0
#: and stored this far ahead (ticks of 10 us): the packets signed between two writes (at most
#: 1,000 a second for 10 s) cannot be signed again by the next run after a crash. Small on
#: purpose: a receiver (pymavlink, PX4, ArduPilot) refuses a new stream more than 60 s behind
#: its own timestamp, and its own follows ours, so ours must stay near the wall clock
PERSIST_MARGIN_TICKS = 10_000
_TS = struct.Struct("<Q")
#: a new stream's first timestamp may be this far behind ours (ticks: one minute), as in
#: pymavlink and the C library
NEW_STREAM_MAX_AGE_TICKS = 6000 * 1000
#: the signature block: link id, 6-byte timestamp, 6-byte signature
SIGNATURE_TAIL = M.MAVLINK_SIGNATURE_BLOCK_LEN


def _secret(data: bytes, where: str) -> bytes:
    """32 raw bytes, or 64 hex digits (with optional whitespace around them)."""
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ConfigError(where, f"must hold a {KEY_BYTES}-byte key: {KEY_BYTES} raw bytes or "
                      f"{2 * KEY_BYTES} hex digits (it holds {len(data)} bytes)")


@dataclass(frozen=True, slots=True)
class SigningKey:
    """A signing secret and where it came from. Its ``repr`` never shows the secret."""

    path: str
    link_id: int
    secret: bytes = field(repr=False)

    @property
    def timestamp_path(self) -> Path:
        """Where the last timestamp is kept: beside the key, ``KEY.timestamp``."""
        return Path(self.path + ".timestamp")


def load_key(path: str, key: str = "mavlink.signing_key_file", link_id: int = 0
             ) -> SigningKey:
    """Read a key file: one ConfigError (exit 2) for anything wrong with it.

    Parameters
    ----------
    path : str
    key : str
        The config key that named it, for the message.
    link_id : int
        The MAVLink signing link id (0-255) of this end.
    """
    where = f"{key} {path!r}"
    data = files.read_bytes(path, key, 4096)
    if os.name == "posix":            # refuse a key others may read, as ssh does
        mode = stat.S_IMODE(os.stat(path).st_mode)
        if mode & 0o077:
            raise ConfigError(where, f"is accessible by others (mode {mode:04o}); a signing "
                              "key must be private: chmod 600 it")
    return SigningKey(str(path), link_id, _secret(data, where))


def wall_timestamp(now_s: float) -> int:
    """The signing clock at Unix time ``now_s``, ticks of 10 us since 2015."""
    return max(0, int((now_s - EPOCH_2015_S) / TICK_S))


def read_timestamp(path: Path) -> int:
    """The persisted timestamp, or 0 when there is none (or it is unreadable)."""
    try:
        text = path.read_text(encoding="ascii").strip()
        value = int(text)
    except (OSError, ValueError, UnicodeDecodeError):
        return 0
    return value if 0 <= value < 2**48 else 0


def start_timestamp(key: SigningKey, now_s: float) -> int:
    """Where this run's signing clock starts: the wall clock, or past the last run's, which
    ever is later (a companion computer without a real-time clock may boot in 1970)."""
    return max(wall_timestamp(now_s), read_timestamp(key.timestamp_path) + 1)


def persist_timestamp(key: SigningKey, timestamp: int, margin: int = PERSIST_MARGIN_TICKS
                      ) -> bool:
    """Store ``timestamp + margin`` beside the key (atomically); False if it cannot be
    written (the flight goes on: the wall clock still moves the next run's start on)."""
    path = key.timestamp_path
    tmp = path.with_name(path.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(f"{min(timestamp + margin, 2**48 - 1)}\n")
        os.replace(tmp, path)
    except OSError:
        return False
    return True


def sign(frame: bytes, secret: bytes, link_id: int, timestamp: int) -> bytes:
    """``frame`` (a MAVLink 2 frame built with ``MAVLINK_IFLAG_SIGNED`` set, CRC included)
    with its 13-byte signature block appended."""
    tail = bytes((link_id,)) + _TS.pack(timestamp)[:6]
    return frame + tail + hashlib.sha256(secret + frame + tail).digest()[:6]


def check_signature(state, frame, src_system: int, src_component: int) -> bool:
    """Is ``frame`` (a whole signed MAVLink 2 frame) signed with the key and newer than the
    last of its stream? The order of the MAVLink C library's ``mavlink_signature_check``
    (PX4's and ArduPilot's): the signature first, and only a frame that passes it touches
    the stream's timestamp. pymavlink's ``MAVLink.check_signature`` stores the timestamp
    before it checks the signature, so one forged frame with a future timestamp under the
    autopilot's ids made every genuine frame after it look replayed.

    Parameters
    ----------
    state : pymavlink MAVLinkSigning
        ``secret_key``, ``timestamp`` (ours, moved on to the newest accepted) and
        ``stream_timestamps`` ((link id, system, component) -> the last accepted).
    frame : bytes or bytearray
    """
    if hashlib.sha256(state.secret_key + frame[:-6]).digest()[:6] != frame[-6:]:
        return False
    link_id = frame[-SIGNATURE_TAIL]
    timestamp = int.from_bytes(frame[-SIGNATURE_TAIL + 1:-6], "little")
    stream = (link_id, src_system, src_component)
    last = state.stream_timestamps.get(stream)
    if last is None:
        if timestamp + NEW_STREAM_MAX_AGE_TICKS < state.timestamp:
            return False                # a new stream more than a minute old
    elif timestamp <= last:
        return False                    # a replay
    state.stream_timestamps[stream] = timestamp
    if timestamp > state.timestamp:
        state.timestamp = timestamp
    return True


def install_check(mav) -> None:
    """Make pymavlink's parser ``mav`` check signatures with :func:`check_signature`."""
    state = mav.signing
    mav.check_signature = lambda msgbuf, sys_id, comp_id: check_signature(
        state, msgbuf, sys_id, comp_id)


def allow_unsigned(_mav, msg_id: int) -> bool:
    """What MAVLink's signing lets through unsigned: RADIO_STATUS (a radio's own report)."""
    return msg_id == M.MAVLINK_MSG_ID_RADIO_STATUS


def is_signed(frame: bytes) -> bool:
    """A MAVLink 2 frame with the signed flag."""
    return len(frame) > 2 and frame[0] == M.PROTOCOL_MARKER_V2 and bool(
        frame[2] & M.MAVLINK_IFLAG_SIGNED)

