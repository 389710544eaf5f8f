# Charter: read the scenario YAML the stub needs (beacons, vehicle start, the guidance
# heading and field of view, and its own `sim:` section) into frozen objects. Independent
# of companion's loader on purpose: neither may cheat on the other.
"""Scenario loading for the stub.

The stub reads ``beacons``, ``vehicle``, ``guidance.fov_deg`` and
``guidance.initial_heading_deg`` (the start yaw, measured from the beacon line) and its
own ``sim`` section; other sections belong to the companion and are ignored here.
"""

from __future__ import annotations

import math
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_stub import files
from sitl_stub.errors import StubConfigError
from sitl_stub.estimator import IDEAL, VehicleModel, model_from

#: a key file is 32 raw bytes or 64 hex digits and a newline: anything past this is not one
KEY_FILE_MAX_BYTES = 4096
LOSS_ACTIONS = ("hold", "rtl", "land")
AUTOPILOTS = ("px4", "ardupilot")


@dataclass(frozen=True, slots=True)
class SimConfig:
    """The ``sim:`` section (defaults as documented in the README)."""

    autopilot: str = "px4"                   # or "ardupilot": an ArduCopter in GUIDED
    telemetry_rate_hz: float = 50.0          # ATTITUDE (the tick)
    position_rate_hz: float | None = None    # LOCAL_POSITION_NED; default: every tick
    physics_rate_hz: float = 200.0
    velocity_tau_s: float = 0.0              # > 0: instead of the vehicle model's
    max_yaw_rate_deg_s: float = 120.0
    start_airborne: bool = True
    offboard_loss_timeout_s: float = 1.0     # PX4 COM_OF_LOSS_T (commander_params.c)
    #: PX4's COM_OBL_RC_ACT as the stub has it: PX4's default (0, position) falls back to
    #: Return without RC, as on PX4 SITL
    offboard_loss_action: str | None = None
    offboard_resume: bool = True             # PX4: the fallback clears with its condition
    sensor_fov_deg: float | None = None      # default: guidance.fov_deg + 10
    sensor_rate_hz: float = 50.0
    #: the camera's range, m (default: the companion's sensor.range_m, else 30): a beacon
    #: farther is not seen
    sensor_range_m: float = 30.0
    #: at most this many beacons reported a sample, the nearest in view: 16 LANDING_TARGETs
    #: (72 bytes each) at 50 Hz are 58 KB/s, inside a 921,600-baud link's 92 KB/s with the
    #: telemetry, for any layout
    sensor_max_targets: int = 16
    bearing_noise_deg: float = 0.0
    dropout: float = 0.0
    #: probability that a detection reports another id of the layout (a misread marker)
    misread_probability: float = 0.0
    failed_beacons: tuple[int, ...] = ()
    beacon_failures: tuple[tuple[int, float], ...] = ()   # (id, t_s)
    sensor_latency_ms: float = 0.0
    seed: int = 0
    pilot_takeover_s: float | None = None    # scripted RC switch to POSCTL at this time
    sensor_blackout: tuple[tuple[float, float], ...] = ()  # (start_s, end_s) windows
    #: telemetry not sent until a MAV_CMD_SET_MESSAGE_INTERVAL asks for it (a link
    #: configured without it): names among STREAMS; with autopilot ardupilot, both unless
    #: given in the YAML (ArduPilot streams at the port's SRn_ rates, often none on a
    #: companion's port)
    streams_off: tuple[str, ...] = ()
    #: arming refused with this STATUSTEXT (a pre-arm check that fails), or None
    refuse_arming: str | None = None
    #: the vehicle and its state estimate (``sim.vehicle``: ideal, px4_sih, arducopter)
    vehicle: VehicleModel = IDEAL
    #: the vehicle starts this far (north, east, m) from the scenario's start
    start_offset_ne_m: tuple[float, float] = (0.0, 0.0)
    #: the geodetic origin of the local frame (lat_deg, lon_deg, alt_m AMSL); default per
    #: autopilot, where its SITL starts (HOMES)
    home: tuple[float, float, float] | None = None
    #: MAVLink 2 signing secret (32 bytes) from ``sim.signing_key_file``, by default the
    #: companion's ``mavlink.signing_key_file``; None: unsigned
    signing_key: bytes | None = field(default=None, repr=False)


#: where each autopilot's SITL puts home by default: PX4 SIH (SIH_LOC_LAT0 / LON0 / H0 in
#: simulation/simulator_sih/sih_params.c: Zurich) and ArduPilot (Tools/autotest/
#: locations.txt CMAC, Canberra Model Aircraft Club)
HOMES = {"px4": (47.397742, 8.545594, 489.4), "ardupilot": (-35.363261, 149.165230, 584.0)}


#: the streams a scenario may switch off (sim.streams_off)
STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED")


@dataclass(frozen=True, slots=True)
class StubScenario:
    """What the stub simulates."""

    beacons: tuple[tuple[int, float, float], ...]     # (id, north_m, east_m)
    start_ned_m: tuple[float, float, float]           # north, east, down
    start_yaw_rad: float
    speed_m_s: float
    fov_rad: float
    sim: SimConfig
    line_azimuth_rad: float = 0.0
    side: int = 1                      # +1: wall on the vehicle's right
    #: where the camera's readings go: ("link", None) LANDING_TARGET on the MAVLink link;
    #: ("mavlink", (host, port)) LANDING_TARGET datagrams to the companion's sensor.url;
    #: ("json", (host, port)) the udp_json source's JSON datagrams
    bearings_to: tuple[str, tuple[str, int] | None] = ("link", None)
    #: the beacon line's straight pieces (beacons' wall_deg): (north0, east0, azimuth, x_lo,
    #: x_hi), each from its first beacon to the corners with its neighbours; () : one line
    pieces: tuple[tuple[float, float, float, float, float], ...] = ()
    #: grid cell -> the pieces to try for a point in it (see :func:`_piece_blocks`)
    piece_blocks: dict = field(default_factory=dict, compare=False, repr=False)

    def wall(self, north_m: float, east_m: float, azimuth_rad: float) -> tuple[float, float]:
        """Clearance from the beacon line (m) and wall-frame heading (rad) of a direction;
        on a broken line, from its nearest piece (a corner's point past a piece's end), the
        first of the nearest. It is asked every tick: the pieces tried are the point's grid
        block's, unless none of them is within ``PIECE_GRID_M / 2`` (then all are)."""
        pieces = self.pieces or ((*self.beacons[0][1:], self.line_azimuth_rad, -math.inf,
                                  math.inf),)
        if len(pieces) > 1:
            key = (math.floor(north_m / PIECE_GRID_M), math.floor(east_m / PIECE_GRID_M))
            best, a_best = self._nearest(pieces, self.piece_blocks.get(key, ()), north_m,
                                         east_m)
            if not abs(best) <= 0.5 * PIECE_GRID_M:
                best, a_best = self._nearest(pieces, range(len(pieces)), north_m, east_m)
        else:
            best, a_best = self._nearest(pieces, (0,), north_m, east_m)
        heading = (self.side * (a_best - azimuth_rad) + math.pi) % (2 * math.pi) - math.pi
        return best, heading

    def _along(self, piece, north_m: float, east_m: float) -> tuple[float, float]:
        """(along, away from the wall) of a point in a piece's frame, m."""
        n0, e0, a = piece[0], piece[1], piece[2]
        c, s_ = math.cos(a), math.sin(a)
        return (c * (north_m - n0) + s_ * (east_m - e0),
                self.side * (s_ * (north_m - n0) - c * (east_m - e0)))

    def _nearest(self, pieces, tried, north_m: float, east_m: float) -> tuple[float, float]:
        """(signed distance, azimuth) of the nearest of the pieces ``tried`` (ascending)."""
        best, a_best = math.inf, self.line_azimuth_rad
        for p in tried:
            x, y = self._along(pieces[p], north_m, east_m)
            _n0, _e0, a, lo, hi = pieces[p]
            if lo <= x <= hi:
                d = y
            else:        # to the corner; outside an outer corner still the vehicle's side
                q = p - 1 if x < lo else p + 1
                d = math.copysign(math.hypot(x - (lo if x < lo else hi), y), max(
                    y, self._along(pieces[q], north_m, east_m)[1])
                    if 0 <= q < len(pieces) else y)
            if abs(d) < abs(best):
                best, a_best = d, a
        return best, a_best


def _finite(v) -> bool:
    """Is ``v`` a number (not a bool, not a text) that a float holds, and finite?"""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    return abs(v) <= 2**1023 if isinstance(v, int) else math.isfinite(v)


def _not_finite(where: str, v) -> None:
    """Refuse ``v`` (a huge integer is not repeated: it may have thousands of digits)."""
    if isinstance(v, int) and not isinstance(v, bool):
        raise StubConfigError(where, "must be a finite number: too large for a float")
    raise StubConfigError(where, "must be a finite number", v, True)


def _num(node, key, path, default=None, lo=None, hi=None, lo_closed=False, integer=False):
    where = f"{path}.{key}"
    if key not in node or node[key] is None:
        if default is None and key not in node:
            raise StubConfigError(where, "is required")
        return default
    v = node[key]
    if not _finite(v):
        _not_finite(where, v)
    if integer and not isinstance(v, int):
        raise StubConfigError(where, "must be an integer", v, True)
    if (lo is not None and (v < lo if lo_closed else v <= lo)) or (hi is not None and v > hi):
        lo_s = f"{'[' if lo_closed else '('}{lo:g}" if lo is not None else "(-inf"
        hi_s = f"{hi:g}]" if hi is not None else "inf)"
        raise StubConfigError(where, f"must be in {lo_s}, {hi_s}", v, True)
    return v


def _real(node: dict, key: str, path: str, integer: bool = False) -> float:
    """A required finite number (``integer``: a whole one, returned as an int), named by
    its key path: ``1.0e+999``, ``.nan``, or a text such as ``1e999`` (YAML 1.1 reads it as
    one) is refused."""
    where = f"{path}.{key}"
    if key not in node:
        raise StubConfigError(where, "is required")
    v = node[key]
    if integer and not (isinstance(v, int) and not isinstance(v, bool)):
        raise StubConfigError(where, "must be an integer", v, True)
    if integer:
        return v
    if not _finite(v):
        _not_finite(where, v)
    return float(v)


def _pair(node: dict, key: str, path: str) -> tuple[float, float]:
    """An optional [north, east] in metres, each within 1 km; (0, 0) when absent."""
    value = node.get(key, [0.0, 0.0])
    ok = (isinstance(value, list) and len(value) == 2
          and all(_finite(v) and abs(v) <= 1000.0 for v in value))
    if not ok:
        raise StubConfigError(f"{path}.{key}", "must be [north_m, east_m], each within 1000",
                              value, True)
    return float(value[0]), float(value[1])


def _text(node: dict, key: str, path: str) -> str | None:
    """An optional short text (a STATUSTEXT carries 50 characters)."""
    value = node.get(key)
    if value is not None and (not isinstance(value, str) or not 0 < len(value) <= 50):
        raise StubConfigError(f"{path}.{key}", "must be a text of 1 to 50 characters", value,
                              True)
    return value


def _signing_key(path: str, where: str) -> bytes:
    """A 32-byte signing secret: 32 raw bytes, or 64 hex digits, in a regular file no one
    else may read (as ssh, and the companion's ``mavlink.signing_key_file``)."""
    data = files.read_bytes(path, where, KEY_FILE_MAX_BYTES)
    if os.name == "posix":
        mode = stat.S_IMODE(os.stat(path).st_mode)
        if mode & 0o077:
            raise StubConfigError(f"{where} {path!r}", f"is accessible by others (mode "
                                  f"{mode:04o}); a signing key must be private: chmod 600 it")
    if len(data) == 32:
        return data
    try:
        key = bytes.fromhex(data.strip().decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise StubConfigError(where, "must hold a 32-byte key (32 raw bytes or 64 hex digits)")
    return key


def _sim(node: Any, fov_deg: float, beacon_ids: set[int], key_path: str | None = None,
         range_m: float = 30.0) -> SimConfig:
    path = "sim"
    if not isinstance(node, dict):
        raise StubConfigError(path, "must be a mapping")
    allowed = set(SimConfig.__dataclass_fields__) - {"signing_key"} | {"signing_key_file"}
    for k in node:
        if k not in allowed:
            raise StubConfigError(f"{path}.{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    d = SimConfig()
    tel = float(_num(node, "telemetry_rate_hz", path, d.telemetry_rate_hz, 0, 1000))
    phys = float(_num(node, "physics_rate_hz", path, d.physics_rate_hz, 0, 10000))
    sens = float(_num(node, "sensor_rate_hz", path, d.sensor_rate_hz, 0, 1000))
    for key, rate in (("telemetry_rate_hz", tel), ("sensor_rate_hz", sens)):
        ratio = phys / rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise StubConfigError(f"{path}.{key}", f"must divide physics_rate_hz ({phys:g})", rate,
                                  True)
    action = node.get("offboard_loss_action", d.offboard_loss_action)
    if action is not None and action not in LOSS_ACTIONS:
        raise StubConfigError(f"{path}.offboard_loss_action",
                              f"must be one of {', '.join(LOSS_ACTIONS)}", action, True)
    for key in ("start_airborne", "offboard_resume"):
        if key in node and not isinstance(node[key], bool):
            raise StubConfigError(f"{path}.{key}", "must be true or false", node[key], True)
    failed = node.get("failed_beacons", [])
    if not isinstance(failed, list) or any(f not in beacon_ids for f in failed):
        raise StubConfigError(f"{path}.failed_beacons", "must be a list of beacon ids", failed,
                              True)
    failures = []
    for i, item in enumerate(node.get("beacon_failures", []) or []):
        p = f"{path}.beacon_failures[{i}]"
        if not isinstance(item, dict) or set(item) != {"id", "t_s"}:
            raise StubConfigError(p, "must be {id, t_s}")
        if item["id"] not in beacon_ids:
            raise StubConfigError(f"{p}.id", "is not a beacon id", item["id"], True)
        failures.append((int(item["id"]), float(_num(item, "t_s", p, lo=0, lo_closed=True))))
    blackouts = []
    for i, item in enumerate(node.get("sensor_blackout", []) or []):
        p = f"{path}.sensor_blackout[{i}]"
        if not isinstance(item, dict) or set(item) != {"start_s", "end_s"}:
            raise StubConfigError(p, "must be {start_s, end_s}")
        s0 = float(_num(item, "start_s", p, lo=0, lo_closed=True))
        s1 = float(_num(item, "end_s", p, lo=s0))
        blackouts.append((s0, s1))
    autopilot = node.get("autopilot", d.autopilot)
    if autopilot not in AUTOPILOTS:
        raise StubConfigError(f"{path}.autopilot", f"must be one of {', '.join(AUTOPILOTS)}",
                              autopilot, True)
    off = node.get("streams_off", list(STREAMS) if autopilot == "ardupilot" else []) or []
    if not isinstance(off, list) or any(x not in STREAMS for x in off):
        raise StubConfigError(f"{path}.streams_off", f"must be a list of {', '.join(STREAMS)}",
                              off, True)
    sensor_fov = _num(node, "sensor_fov_deg", path, fov_deg + 10.0, 0, 180)
    try:
        vehicle = model_from(node.get("vehicle"))
    except ValueError as exc:
        raise StubConfigError(exc.args[0], exc.args[1], node.get("vehicle"), True) from None

    pos_rate = float(_num(node, "position_rate_hz", path, tel, 0, tel))
    home = node.get("home", None)
    if home is None:
        home = HOMES[autopilot]
    else:
        where = f"{path}.home"
        if not isinstance(home, dict) or set(home) - {"lat_deg", "lon_deg", "alt_m"}:
            raise StubConfigError(where, "must be {lat_deg, lon_deg, alt_m}", home, True)
        home = (float(_num(home, "lat_deg", where, lo=-90, hi=90, lo_closed=True)),
                float(_num(home, "lon_deg", where, lo=-180, hi=180, lo_closed=True)),
                float(_num(home, "alt_m", where, 0.0, lo=-500, hi=9000, lo_closed=True)))
    return SimConfig(
        autopilot=autopilot, telemetry_rate_hz=tel, position_rate_hz=pos_rate, physics_rate_hz=phys,
        velocity_tau_s=float(_num(node, "velocity_tau_s", path, d.velocity_tau_s, 0, 60,
                                  lo_closed=True)),
        max_yaw_rate_deg_s=float(_num(node, "max_yaw_rate_deg_s", path, d.max_yaw_rate_deg_s,
                                      0, 3600)),
        start_airborne=node.get("start_airborne", d.start_airborne),
        offboard_loss_timeout_s=float(_num(node, "offboard_loss_timeout_s", path,
                                           d.offboard_loss_timeout_s, 0, 60)),
        offboard_loss_action=action,
        offboard_resume=node.get("offboard_resume", d.offboard_resume),
        sensor_fov_deg=float(sensor_fov),
        sensor_rate_hz=sens,
        sensor_range_m=float(_num(node, "sensor_range_m", path, range_m, 0, 10000)),
        sensor_max_targets=int(_num(node, "sensor_max_targets", path, d.sensor_max_targets, 0,
                                    1000, integer=True)),
        bearing_noise_deg=float(_num(node, "bearing_noise_deg", path, 0.0, 0, 90, lo_closed=True)),
        dropout=float(_num(node, "dropout", path, 0.0, 0, 1, lo_closed=True)),
        misread_probability=float(_num(node, "misread_probability", path, 0.0, 0, 1,
                                       lo_closed=True)),
        failed_beacons=tuple(int(f) for f in failed),
        beacon_failures=tuple(failures),
        sensor_latency_ms=float(_num(node, "sensor_latency_ms", path, 0.0, 0, 5000,
                                     lo_closed=True)),
        seed=int(_num(node, "seed", path, 0, integer=True)),
        pilot_takeover_s=(None if node.get("pilot_takeover_s") is None else
                          float(_num(node, "pilot_takeover_s", path, lo=0))),
        sensor_blackout=tuple(blackouts),
        streams_off=tuple(off),
        refuse_arming=_text(node, "refuse_arming", path),
        vehicle=vehicle,
        start_offset_ne_m=_pair(node, "start_offset_ne_m", path),
        home=home,
        signing_key=None if key_path is None else _signing_key(key_path, f"{path}.signing_key_file"),
    )


def load(path: str | Path) -> StubScenario:
    """Read a scenario file for the stub.

    Raises
    ------
    StubConfigError
        With the key path, on any problem.
    """
    text = files.read_text(path, str(path), files.MAX_SCENARIO_BYTES)
    doc = files.load_yaml(text, str(path))
    if not isinstance(doc, dict):
        raise StubConfigError("(top level)", "must be a mapping")
    try:
        beacons = tuple((_real(b, "id", f"beacons[{i}]", True), _real(b, "north_m", f"beacons[{i}]"),
                         _real(b, "east_m", f"beacons[{i}]")) for i, b in enumerate(doc["beacons"]))
        walls = [None if b.get("wall_deg") is None else
                 math.radians(_real(b, "wall_deg", f"beacons[{i}]"))
                 for i, b in enumerate(doc["beacons"])]
        start = doc["vehicle"]["start"]
        where = "vehicle.start"
        start_ned = (_real(start, "north_m", where), _real(start, "east_m", where),
                     -_real(start, "altitude_m", where))
        speed = _real(doc["vehicle"], "speed_m_s", "vehicle")
        guidance = doc["guidance"]
        fov_deg = _real(guidance, "fov_deg", "guidance")
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise StubConfigError("scenario", f"missing or malformed beacons/vehicle/guidance ({exc})"
                              ) from None
    if len(beacons) < 2:
        raise StubConfigError("beacons", "needs at least 2 beacons")
    n0, e0 = beacons[0][1:]
    n1, e1 = beacons[-1][1:]
    azimuth = math.atan2(e1 - e0, n1 - n0) if walls[0] is None else walls[0]
    # Side: wall on the right when the start is left of the line (cross product < 0).
    right = -math.sin(azimuth) * (start_ned[0] - n0) + math.cos(azimuth) * (start_ned[1] - e0)
    side = -1 if right > 0 else 1
    pieces = _pieces(beacons, walls)
    heading_deg = guidance.get("initial_heading_deg")
    # with desired_clearance_m the start yaw is along the beacon line
    if heading_deg is not None:
        heading_deg = _real(guidance, "initial_heading_deg", "guidance")
    start_yaw = azimuth - side * math.radians(heading_deg or 0.0)
    sim_node = doc.get("sim") or {}
    mav_node = doc.get("mavlink") if isinstance(doc.get("mavlink"), dict) else {}
    key = (sim_node.get("signing_key_file") if isinstance(sim_node, dict)
           and "signing_key_file" in sim_node else mav_node.get("signing_key_file"))
    if key is not None:                      # relative: to the scenario's folder
        key = str(Path(path).parent / str(key))
    sensor_node = doc.get("sensor") if isinstance(doc.get("sensor"), dict) else {}
    range_m = (SimConfig().sensor_range_m if sensor_node.get("range_m") is None
               else _real(sensor_node, "range_m", "sensor"))
    sim = _sim(sim_node, fov_deg, {b[0] for b in beacons}, key, range_m)
    return StubScenario(beacons, start_ned, start_yaw, speed, math.radians(fov_deg), sim,
                        azimuth, side, _bearings_to(doc.get("sensor") or {}), pieces,
                        _piece_blocks(pieces))


def _pieces(beacons, walls) -> tuple[tuple[float, float, float, float, float], ...]:
    """The straight pieces of a line whose beacons give ``wall_deg`` (runs of one
    direction), each bounded by the corners where its line meets its neighbours'; () for
    one straight line."""
    if any(w is None for w in walls):
        return ()
    starts = [i for i in range(len(walls))
              if i == 0 or abs(math.remainder(walls[i] - walls[i - 1], 2 * math.pi)) > 1e-9]
    lines = [(beacons[i][1], beacons[i][2], walls[i]) for i in starts]
    lo, hi = [-math.inf] * len(lines), [math.inf] * len(lines)
    for p in range(len(lines) - 1):
        (na, ea, aa), (nb, eb, ab) = lines[p], lines[p + 1]
        ca, sa, cb, sb = math.cos(aa), math.sin(aa), math.cos(ab), math.sin(ab)
        den = ca * sb - sa * cb
        if abs(den) < 1e-12:
            continue
        t = ((nb - na) * sb - (eb - ea) * cb) / den     # line a at t meets line b
        cn, ce = na + t * ca, ea + t * sa
        hi[p] = t
        lo[p + 1] = cb * (cn - nb) + sb * (ce - eb)
    return tuple((n, e, a, lo[k], hi[k]) for k, (n, e, a) in enumerate(lines))


#: the pieces' grid, m. A piece within PIECE_GRID_M / 2 of a point has a sample (they are
#: PIECE_GRID_M / 2 apart along it, ends included) within 3/4 of a cell of it, so in the
#: 3 x 3 cells around the point's: its block lists them all
PIECE_GRID_M = 20.0


def _piece_blocks(pieces) -> dict:
    """Grid cell -> the pieces (ascending) sampled in the 3 x 3 cells around it, and the
    unbounded ones (the two ends; a piece between parallel neighbours)."""
    if len(pieces) < 2:
        return {}
    unbounded = {p for p, piece in enumerate(pieces)
                 if not (math.isfinite(piece[3]) and math.isfinite(piece[4]))}
    sampled: dict = {}
    for p, (n0, e0, a, lo, hi) in enumerate(pieces):
        if p in unbounded:
            continue
        steps = max(1, math.ceil((hi - lo) / (0.5 * PIECE_GRID_M)))
        for k in range(steps + 1):
            x = lo + (hi - lo) * k / steps
            cell = (math.floor((n0 + x * math.cos(a)) / PIECE_GRID_M),
                    math.floor((e0 + x * math.sin(a)) / PIECE_GRID_M))
            sampled.setdefault(cell, set()).add(p)
    blocks: dict = {}
    for (i, j), found in sampled.items():
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                blocks.setdefault((i + di, j + dj), set(unbounded)).update(found)
    return {cell: tuple(sorted(found)) for cell, found in blocks.items()}


def _bearings_to(sensor: Any) -> tuple[str, tuple[str, int] | None]:
    """The companion's ``sensor`` section says where it listens for bearings."""
    if not isinstance(sensor, dict):
        return ("link", None)
    source, url = sensor.get("source", "mavlink"), sensor.get("url")
    if source not in ("mavlink", "udp_json") or not url:
        return ("link", None)
    parts = str(url).split(":")
    if len(parts) != 3 or parts[0] not in ("udp", "udpin") or not parts[2].isdigit():
        raise StubConfigError("sensor.url", "the stub can only send bearings to a UDP "
                              "listener (udp:HOST:PORT or udpin:HOST:PORT)", url, True)
    host = parts[1] if parts[1] not in ("", "0.0.0.0") else "127.0.0.1"
    return ("json" if source == "udp_json" else "mavlink", (host, int(parts[2])))
