# Charter: bearing sources behind one interface: LANDING_TARGET over MAVLink, JSON
# datagrams from a vision process, or virtual bearings computed from the autopilot's own
# position for flying a SITL with no beacon camera. Each yields {beacon id: bearing rad}.
"""Bearing sources.

Every source offers ``feed(record)`` for link records, ``poll(now_s)`` for its own socket
(``now_s``: the autopilot time now, to stamp what arrives), ``sample(now_s, max_age_s)``
returning ``(t_s, {id: bearing_rad})`` of the newest sample, or ``None`` when it is older
than ``max_age_s``, ``samples``, a count of the samples so far, and ``rx_ns``, the
kernel's arrival stamp of the newest sample's datagram (None where unknown). ``separate``
is True when bearings arrive on their own socket, not with the autopilot's ticks: the
companion then answers a new sample at once instead of waiting for the next ATTITUDE.
"""

from __future__ import annotations

import json
import math
import socket
import time
from collections import Counter

from companion.adapters.link import (
    Attitude,
    Bearing,
    Position,
    enable_rx_stamps,
    enlarge_rx_buffer,
    recv_stamped,
    resolve,
)


class MavlinkBearings:
    """LANDING_TARGET (LIGHT_BEACON) messages: angle_x is the bearing.

    Parameters
    ----------
    link : MavLink or None
        None: the bearings come on the autopilot link (the stub, or a camera PX4 forwards),
        and ``time_usec`` is taken as autopilot time. A link (``sensor.url``): a camera
        process on its own socket, on its own clock, so each sample is stamped with the
        autopilot time at which it was received; ``time_usec`` then only groups the targets
        of one frame. Bearings on the autopilot link are ignored in that case.
    """

    def __init__(self, link=None):
        self._link = link
        self.separate = link is not None
        self.samples = 0
        self.rx_ns: int | None = None
        self._t = -math.inf          # the current sample's own time (groups one frame)
        self._stamp = -math.inf      # its autopilot time
        self._bearings: dict[int, float] = {}
        #: the place (in the beacon sequence) guidance flies on, set by the flight loop:
        #: a virtual sensor looks only from there (a real one reports what it sees)
        self.anchor = 0
        self.tlog = None

    def attach_log(self, tlog) -> None:
        """Log the bearings of a camera on its own socket (see adapters.tlog); those on
        the autopilot link are in its log already."""
        self.tlog = tlog

    def _add(self, rec: Bearing, stamp_s: float) -> None:
        """A bearing into the current frame (the same time) or a new one (another time: the
        link's clock check has already dropped the times that go back, and moved to a new
        timeline when there was one; a stray far-future stamp taken first must not hide
        every real frame after it, as it once did for a whole fuzzed flight)."""
        if abs(rec.t_s - self._t) > 1e-9:
            self._t, self._stamp = rec.t_s, stamp_s
            self._bearings = {}
            self.samples += 1
        self._bearings[rec.beacon_id] = rec.bearing_rad

    def feed(self, rec) -> None:
        if isinstance(rec, Bearing) and self._link is None:
            self._add(rec, rec.t_s)

    def poll(self, now_s: float) -> None:
        if self._link is None:
            return
        before = self.samples
        for rec in self._link.read(0.0):
            if isinstance(rec, Bearing):
                self._add(rec, now_s)
                if self.tlog is not None:
                    self.tlog.camera_bearings(((rec.t_s, rec.beacon_id, rec.bearing_rad),))
        if self.samples != before:
            self.rx_ns = self._link.rx_ns

    def close(self) -> None:
        if self._link is not None:
            self._link.close()

    def fileno(self) -> int | None:
        """The socket to wake on (separate sources), else None."""
        return self._link.fileno() if self._link is not None else None

    def sample(self, now_s: float, max_age_s: float):
        if now_s - self._stamp > max_age_s:
            return None
        return self._stamp, self._bearings


#: a JSON bearing beyond this (either way) is not a bearing, deg
MAX_BEARING_DEG = 180.0


class UdpJsonBearings(MavlinkBearings):
    """JSON datagrams ``{"t_s": ..., "bearings_deg": {"1": 12.5}}`` from a vision process.

    The sample is stamped with the autopilot time at which it was received (the vision
    process's own ``t_s`` is on its clock, not the autopilot's). Only one sender is
    listened to: ``allow_from`` (HOST, PORT), or else the first that sends a good document
    (junk from a stranger first locks nothing); datagrams from anyone else are dropped and
    counted (``dropped["foreign_address"]``), and so are those that do not parse, and each
    bearing outside [-180, 180] deg or not finite (``dropped["bad_value"]``).
    """

    def __init__(self, url: str, allow_from: tuple[str, int] | None = None):
        super().__init__(None)
        self.separate = True
        _scheme, host, port = url.rsplit(":", 2)      # udp:HOST:PORT
        self.peer_addr = resolve(allow_from) if allow_from else None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host or "127.0.0.1", int(port)))
        self.sock.setblocking(False)
        self.dropped: Counter = Counter()
        self._stamps = enable_rx_stamps(self.sock)
        enlarge_rx_buffer(self.sock)

    def feed(self, rec) -> None:
        return None

    def close(self) -> None:
        self.sock.close()

    def fileno(self) -> int | None:
        return self.sock.fileno()

    def poll(self, now_s: float) -> None:
        while True:
            try:
                data, addr, rx_ns = recv_stamped(self.sock, 65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:       # e.g. ICMP port unreachable, reported on a later recv
                return
            if self.peer_addr is not None and addr != self.peer_addr:
                self.dropped["foreign_address"] += 1
                continue
            try:
                doc = json.loads(data)
                degrees = {int(k): float(v) for k, v in doc["bearings_deg"].items()}
            except (ValueError, KeyError, TypeError, AttributeError, RecursionError):
                self.dropped["bad_value"] += 1
                continue
            # a bearing off the circle (or not finite) is dropped, as the MAVLink path's
            # |angle_x| <= pi; a document of nothing but those is no sample
            bearings = {k: math.radians(v) for k, v in degrees.items()
                        if abs(v) <= MAX_BEARING_DEG}
            if len(bearings) != len(degrees):
                self.dropped["bad_value"] += len(degrees) - len(bearings)
                if not bearings:
                    continue
            if self.peer_addr is None:      # the first sender of a good document
                self.peer_addr = addr
            self._t = self._stamp = now_s
            self._bearings = bearings
            self.samples += 1
            self.rx_ns = (rx_ns or time.time_ns()) if self._stamps else None
            if self.tlog is not None:
                self.tlog.camera_bearings((now_s, k, b) for k, b in bearings.items())


#: the virtual camera extrapolates the position to the ATTITUDE's time at most this far
MAX_POSITION_EXTRAPOLATION_S = 0.1
#: and sees nothing from a position older than this (the estimate stopped): the companion's
#: stale-bearing hold takes over
MAX_POSITION_AGE_S = 0.3


class VirtualBearings(MavlinkBearings):
    """Bearings computed from LOCAL_POSITION_NED, ATTITUDE and the beacon map.

    The position is carried to each ATTITUDE's time with its velocity (PX4's onboard link
    sends LOCAL_POSITION_NED at 30 Hz, ATTITUDE at 100 Hz), by at most
    ``MAX_POSITION_EXTRAPOLATION_S``; a position older than ``MAX_POSITION_AGE_S`` gives
    no sample at all.

    Like a real sensor it sees no farther than the index's ``range_m``, and it reports ids;
    it looks only at the beacons that can be in view from the active one (``anchor`` to
    its reach), so its cost does not grow with the layout.

    Parameters
    ----------
    index : BeaconIndex
        The layout: ids, positions (north, east, m), range.
    half_fov_rad : float
        The virtual camera's half-angle (guidance fov + 10 deg, like the stub's camera).
    failed_places : frozenset of int
        Beacons it never sees (``sensor.virtual_failed_beacons``: the paper's Case 3).
    """

    def __init__(self, index, half_fov_rad: float, failed_places: frozenset[int] = frozenset()):
        super().__init__()
        self.index = index
        self.half_fov = half_fov_rad
        self.failed = failed_places
        self._pos: Position | None = None

    def feed(self, rec) -> None:
        if isinstance(rec, Position):
            self._pos = rec
        elif isinstance(rec, Attitude) and self._pos is not None:
            p = self._pos
            if rec.t_s - p.t_s > MAX_POSITION_AGE_S:
                return
            dt = min(max(rec.t_s - p.t_s, 0.0), MAX_POSITION_EXTRAPOLATION_S)
            n = p.pos_ned_m[0] + p.vel_ned_m_s[0] * dt
            e = p.pos_ned_m[1] + p.vel_ned_m_s[1] * dt
            out = {}
            index, range_m = self.index, self.index.range_m
            failed = self.failed
            for i in range(self.anchor, index.reach(self.anchor) + 1):
                if failed and i in failed:
                    continue
                bn, be = index.ne_m[i]
                if math.hypot(bn - n, be - e) > range_m:
                    continue
                b = (math.atan2(be - e, bn - n) - rec.yaw_rad + math.pi) % (2 * math.pi) - math.pi
                if abs(b) < self.half_fov:
                    out[index.ids[i]] = b
            self._t = self._stamp = rec.t_s
            self._bearings = out
            self.samples += 1
