# Charter: the scenario YAML loader. It reads one file, validates every key against the
# schema and returns frozen, typed objects in SI units and radians. Every problem is a
# ConfigError naming the key path and the value. The only module here that opens a file.
"""Scenario loading and validation.

The schema (degrees in the file, radians in the objects)::

    beacons:  [{id, north_m, east_m}, ...]          # >= 2, ordered along the path
    vehicle:  {start: {north_m, east_m, altitude_m}, speed_m_s}
    guidance: {fov_deg, initial_heading_deg | desired_clearance_m,
               final_heading_fraction, yaw_gain_1_s, beacon_timeout_s}
    mavlink:  {...}   sensor: {...}                  # the companion's adapters
    sim:      {...}                                  # read by sitl_stub (and montecarlo)
    dispersion: {...}                                # montecarlo's draws about the base
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.adapters import files
from companion.core.analysis import ClearanceOutOfRange, Layout, design_initial_heading
from companion.core.beacon_index import BeaconIndex
from companion.core.corners import (
    CornerTurn,
    after_skip_steps_rad,
    corner_schedule,
    course_steps_rad,
    skip_steps_rad,
)
from companion.core.flight_model import Dispersion, FlightModel
from companion.core.geometry import WallFrame, wrap_pi
from companion.errors import ConfigError, InfeasibleGeometry

COLLINEAR_TOLERANCE = 1e-3  # lateral beacon offset allowed, as a fraction of line length


@dataclass(frozen=True, slots=True)
class Beacon:
    """One beacon: the id its sensor reports (LANDING_TARGET.target_num, 0..255, for
    ``sensor.source: mavlink``; ids may repeat along the path, see :func:`_check_ids`) and
    its NED position, metres. A beacon *is* its place in the sequence."""

    id: int
    north_m: float
    east_m: float
    #: the direction of the wall this beacon belongs to (``wall_deg``), NED azimuth of the
    #: direction of travel, rad; None: one straight line through all the beacons
    wall_rad: float | None = None


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """Start position (NED metres, altitude positive up) and constant speed (m/s).

    ``velocity_tau_s`` is the time constant of the autopilot's velocity response (first
    order); when set, the velocity setpoint leads the course by it (0: no lead).
    """

    start_north_m: float
    start_east_m: float
    start_altitude_m: float
    speed_m_s: float
    velocity_tau_s: float = 0.0


@dataclass(frozen=True, slots=True)
class GuidanceConfig:
    """Guidance parameters (radians inside).

    ``initial_heading_rad`` is always set: from ``initial_heading_deg``, or from
    Algorithm 1 when ``desired_clearance_m`` was given.
    """

    fov_rad: float
    initial_heading_rad: float
    desired_clearance_m: float | None
    final_heading_fraction: float = 0.01
    yaw_gain_1_s: float = 4.0
    beacon_timeout_s: float = 0.2
    course_ki_1_s: float = 0.0
    track_gain_1_s: float = 3.0
    track_ki_1_s2: float = 1.0
    min_clearance_m: float = 0.0
    bias_window_s: float = 1.0
    #: the share of a corner's turn the course takes at the switch onto the new piece
    #: (0: the course carries on, the heading turned by the corner, as the law per piece
    #: flies it; 1: the course snaps to the new wall); None ("auto"): chosen per corner in
    #: closed form (companion.core.corners), see docs/long-paths.md
    corner_turn_fraction: float | None = None


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    """The autopilot link (companion side)."""

    url: str = "udpin:127.0.0.1:14540"
    connect_timeout_s: float = 10.0
    setpoint_rate_hz: float = 50.0
    frame: str = "local_ned"
    arm: bool = False
    end_action: str = "hold"
    system_id: int = 1
    component_id: int = 191
    heartbeat_timeout_s: float = 3.0
    spin_ahead_s: float = 0.002
    position_timeout_s: float = 120.0
    stall_timeout_s: float = 1.0
    #: the autopilot to adopt (None: the first whose HEARTBEAT arrives)
    autopilot_system_id: int | None = None
    autopilot_component_id: int | None = None
    #: MAVLink 2 signing: the 32-byte key file (relative: to the scenario's folder), or None
    signing_key_file: str | None = None
    signing_link_id: int = 0


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Where bearings come from."""

    source: str = "mavlink"
    url: str | None = None
    timeout_s: float = 0.5
    hold_max_s: float = 3.0
    #: the camera's address on ``url`` (HOST:PORT); None: the first sender is locked
    allow_from: tuple[str, int] | None = None
    #: widest difference of a bearing from the one the map and the position estimate
    #: predict (None: no position check; see companion.core.gate)
    gate_rad: float | None = math.radians(25.0)
    #: the sensor's greatest range, m: no beacon farther is seen (and the stub's sensor,
    #: ``sim.sensor_range_m``, reports none by default)
    range_m: float = 30.0
    #: ids the virtual camera never sees (the paper's Case 3 on an autopilot's SITL)
    virtual_failed_beacons: tuple[int, ...] = ()


#: the ids of cv2.aruco's predefined dictionaries (the camera's marker id is the beacon id)
ARUCO_DICTIONARIES = {
    **{f"DICT_{n}X{n}_{k}": k for n in (4, 5, 6, 7) for k in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": 1024, "DICT_ARUCO_MIP_36H12": 250,
    "DICT_APRILTAG_16H5": 30, "DICT_APRILTAG_25H9": 35, "DICT_APRILTAG_36H10": 2320,
    "DICT_APRILTAG_36H11": 587,
}


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """The marker camera of ``beacon-camera`` (``camera:``): intrinsics (px) and distortion
    (pinhole: k1, k2, p1, p2, k3; fisheye: k1..k4), or an OpenCV calibration file
    (relative: to the scenario's folder); the optical axis's yaw from the nose (clockwise
    +, rad); the ArUco dictionary; the smallest marker it reports (px); the lens model,
    OpenCV's ``pinhole`` (``calibrateCamera``) or ``fisheye`` (``cv2.fisheye``)."""

    intrinsics: tuple[float, float, float, float, tuple[float, ...]] | None = None
    intrinsics_file: str | None = None
    mount_yaw_rad: float = 0.0
    dictionary: str = "DICT_4X4_50"
    min_marker_px: float = 30.0
    lens: str = "pinhole"


#: the lens models beacon-camera undistorts with, and their distortion coefficients
LENS_COEFFICIENTS = {"pinhole": ("k1", "k2", "p1", "p2", "k3"),
                     "fisheye": ("k1", "k2", "k3", "k4")}


def _camera(node: Any, source_path: str | None) -> CameraConfig | None:
    if node is None:
        return None
    path = "camera"
    node = _mapping(node, path)
    _check_keys(node, path, {"intrinsics", "intrinsics_file", "mount_yaw_deg", "dictionary",
                             "min_marker_px", "lens"})
    lens = _string(node, "lens", path, "pinhole")
    if lens not in LENS_COEFFICIENTS:
        raise ConfigError(f"{path}.lens", "must be pinhole or fisheye", lens)
    names = LENS_COEFFICIENTS[lens]
    has_k, has_file = "intrinsics" in node, "intrinsics_file" in node
    if has_k == has_file:
        raise ConfigError(f"{path}.intrinsics", "give exactly one of intrinsics or "
                          "intrinsics_file")
    intr, file = None, None
    if has_k:
        k = _mapping(node["intrinsics"], f"{path}.intrinsics")
        _check_keys(k, f"{path}.intrinsics", {"fx", "fy", "cx", "cy", "distortion"})
        where = f"{path}.intrinsics"
        fx, fy = (_number(k, n, where, lo=0.0) for n in ("fx", "fy"))
        cx, cy = (_number(k, n, where, lo=0.0, lo_open=False) for n in ("cx", "cy"))
        dist = k.get("distortion", [0.0] * len(names))
        shortest = 4 if lens == "pinhole" else len(names)       # OpenCV's 4 or 5 for a pinhole
        if not isinstance(dist, list) or not shortest <= len(dist) <= len(names):
            raise ConfigError(f"{where}.distortion", f"must be [{', '.join(names)}] for a "
                              f"{lens} lens", dist)
        dist = tuple(_number({"d": d}, "d", f"{where}.distortion[{i}]")
                     for i, d in enumerate(dist))
        intr = (fx, fy, cx, cy, dist + (0.0,) * (len(names) - len(dist)))
    else:
        file = _string(node, "intrinsics_file", path, None)
        if file is None:
            raise ConfigError(f"{path}.intrinsics_file", "must be a file name")
        if not Path(file).is_absolute() and source_path:
            file = str(Path(source_path).parent / file)
    dictionary = _string(node, "dictionary", path, "DICT_4X4_50")
    if dictionary not in ARUCO_DICTIONARIES:
        raise ConfigError(f"{path}.dictionary", "must be one of "
                          + ", ".join(sorted(ARUCO_DICTIONARIES)), dictionary)
    return CameraConfig(intr, file,
                        math.radians(_number(node, "mount_yaw_deg", path, 0.0, lo=-180.0,
                                             hi=180.0, lo_open=False)),
                        dictionary,
                        _number(node, "min_marker_px", path, 30.0, lo=0.0, lo_open=False),
                        lens)


def _check_camera_ids(beacons, camera: CameraConfig | None) -> None:
    """A marker camera reports ids its dictionary has: 0 .. size - 1."""
    if camera is None:
        return
    size = ARUCO_DICTIONARIES[camera.dictionary]
    for i, b in enumerate(beacons):
        if not 0 <= b.id < size:
            raise ConfigError(f"beacons[{i}].id", f"must be in [0, {size - 1}]: camera."
                              f"dictionary {camera.dictionary} has {size} markers", b.id)


@dataclass(frozen=True, slots=True)
class LogConfig:
    """The telemetry log (``log:``): a .tlog of every flight in ``dir`` (relative: to the
    working directory)."""

    enabled: bool = True
    dir: str = "logs"


class _ScheduleCache:
    """The corner schedules of the last few layouts: `plan`, the flight loop and the flight
    model each ask for one, and on a long path of many corners "auto" takes seconds to
    solve. A schedule without contingencies is served by the full one when that is here
    (its corners' own shares are the same)."""

    def __init__(self, size: int = 4):
        self._size = size
        self._got: collections.OrderedDict = collections.OrderedDict()

    def __call__(self, *args, contingencies: bool = True) -> tuple[CornerTurn, ...]:
        for key in ((args, True), (args, contingencies)):
            if key in self._got:
                self._got.move_to_end(key)
                return self._got[key]
        got = self._got[key] = corner_schedule(*args, contingencies=contingencies)
        while len(self._got) > self._size:
            self._got.popitem(last=False)
        return got

    def cache_clear(self) -> None:
        """Forget every schedule (a test that patches the solver)."""
        self._got.clear()


_corner_schedule = _ScheduleCache()


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole validated scenario."""

    beacons: tuple[Beacon, ...]
    vehicle: VehicleConfig
    guidance: GuidanceConfig
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    sim: Mapping[str, Any] = field(default_factory=dict)
    source_path: str | None = None
    #: the ``dispersion:`` section (montecarlo); all zero when absent
    dispersion: Dispersion = field(default_factory=Dispersion)
    log: LogConfig = field(default_factory=LogConfig)
    #: the marker camera (``beacon-camera``), or None
    camera: CameraConfig | None = None

    @property
    def stub_failed_beacons(self) -> frozenset[int]:
        """The beacon ids the stub fails (``sim.failed_beacons``): what `plan_scenario`
        leaves out to predict the flight `simulate` flies."""
        return frozenset(self.sim.get("failed_beacons", ()) or ())

    @property
    def signing_key_path(self) -> str | None:
        """``mavlink.signing_key_file``, a relative path taken from the scenario's folder."""
        key = self.mavlink.signing_key_file
        if key is None or Path(key).is_absolute() or self.source_path is None:
            return key
        return str(Path(self.source_path).parent / key)

    @property
    def frame(self) -> WallFrame:
        """The wall frame of the first piece (a straight layout: first to last beacon), the
        side from the start."""
        return self.frames[0]

    @property
    def frames(self) -> tuple[WallFrame, ...]:
        """One wall frame per piece of the beacon line (see :func:`pieces`)."""
        return _piece_frames(self.beacons, (self.vehicle.start_north_m,
                                            self.vehicle.start_east_m))

    def corner_schedule(self, contingencies: bool = True) -> tuple[CornerTurn, ...]:
        """Every corner's share of its turn and the switch where the course takes it
        (``guidance.corner_turn_fraction``, or chosen per corner when it is "auto"; see
        :func:`companion.core.corners.corner_schedule`); ``contingencies=False``: without
        the shares of flights that pass over a failed beacon (a plan with none failed)."""
        g = self.guidance
        return _corner_schedule(self.frames,
                                tuple(tuple((b.north_m, b.east_m) for b in self.beacons[a:z])
                                      for a, z in pieces(self.beacons)),
                                (self.vehicle.start_north_m, self.vehicle.start_east_m),
                                g.initial_heading_rad, g.fov_rad, g.corner_turn_fraction,
                                contingencies=contingencies)

    def place_course_steps(self, corners: tuple[CornerTurn, ...] | None = None
                           ) -> tuple[float, ...]:
        """The course's step at the switch onto each place, radians (of ``corners``, by
        default :meth:`corner_schedule`)."""
        return course_steps_rad(self.corner_schedule() if corners is None else corners,
                                len(self.beacons))

    def skip_course_steps(self, corners: tuple[CornerTurn, ...] | None = None
                          ) -> dict[tuple[int, int], float]:
        """The course's step at a switch that passes over one beacon of a corner, by (from
        place, onto place), radians (:func:`companion.core.corners.skip_steps_rad`)."""
        return skip_steps_rad(self.corner_schedule() if corners is None else corners)

    def after_skip_course_steps(self, corners: tuple[CornerTurn, ...] | None = None
                                ) -> dict[tuple[int, int], float]:
        """The course's step at a switch onto a place after one that passed over a failed
        beacon of a corner, by (place passed over, onto place), radians
        (:func:`companion.core.corners.after_skip_steps_rad`)."""
        return after_skip_steps_rad(self.corner_schedule() if corners is None else corners)

    def place_frames(self) -> tuple[WallFrame, ...]:
        """The wall frame of each beacon's piece, by place."""
        frames = self.frames
        return tuple(frames[k] for k, (a, b) in enumerate(pieces(self.beacons))
                     for _ in range(a, b))

    def virtual_failed_places(self) -> frozenset[int]:
        """The places of ``sensor.virtual_failed_beacons`` (every beacon with such an id)."""
        failed = set(self.sensor.virtual_failed_beacons)
        return frozenset(p for p, b in enumerate(self.beacons) if b.id in failed)

    def beacon_index(self) -> BeaconIndex:
        """Reported ids to places in the sequence, with the sensor's range."""
        return BeaconIndex([b.id for b in self.beacons],
                           [(b.north_m, b.east_m) for b in self.beacons], self.sensor.range_m)

    @property
    def layout(self) -> Layout:
        """The first piece's layout in its wall frame, for :mod:`companion.core.analysis` (a
        straight layout: all of it)."""
        first, end = pieces(self.beacons)[0]
        return _layout(self.beacons[first:end], self.vehicle, self.frame,
                       self.guidance.fov_rad)


def _layout(beacons, vehicle, frame: WallFrame, fov_rad: float) -> Layout:
    xs = tuple(frame.ned2wall(b.north_m, b.east_m)[0] for b in beacons)
    x0, y0 = frame.ned2wall(vehicle.start_north_m, vehicle.start_east_m)
    return Layout(tuple(b.id for b in beacons), xs, x0, y0, fov_rad)


# --- small typed readers ----------------------------------------------------------------
_MISSING = object()


def _mapping(node: Any, path: str) -> Mapping[str, Any]:
    if not isinstance(node, Mapping):
        raise ConfigError(path, f"must be a mapping, not {type(node).__name__}")
    return node


def _check_keys(node: Mapping[str, Any], path: str, allowed: set[str]) -> None:
    for key in node:
        if key not in allowed:
            where = f"{path}.{key}" if path else str(key)
            raise ConfigError(where, f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _number(node: Mapping[str, Any], key: str, path: str, default: Any = _MISSING, *,
            lo: float | None = None, hi: float | None = None, lo_open: bool = True,
            hi_open: bool = True, integer: bool = False) -> Any:
    where = f"{path}.{key}"
    if key not in node:
        if default is _MISSING:
            raise ConfigError(where, "is required")
        return default
    value = node[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(where, "must be a number", value)
    if integer and not isinstance(value, int):
        raise ConfigError(where, "must be an integer", value)
    if isinstance(value, int) and abs(value) > 2**53:     # math.isfinite would overflow
        raise ConfigError(where, "is too large")
    if not math.isfinite(value):
        raise ConfigError(where, "must be finite", value)
    if lo is not None or hi is not None:
        below = lo is not None and (value <= lo if lo_open else value < lo)
        above = hi is not None and (value >= hi if hi_open else value > hi)
        if below or above:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            lo_s = "-inf" if lo is None else f"{lo:g}"
            hi_s = "inf" if hi is None else f"{hi:g}"
            raise ConfigError(where, f"must be in {left}{lo_s}, {hi_s}{right}", value)
    return int(value) if integer else float(value)


def _choice(node: Mapping[str, Any], key: str, path: str, choices: tuple[str, ...],
            default: str) -> str:
    value = node.get(key, default)
    if value not in choices:
        raise ConfigError(f"{path}.{key}", f"must be one of {', '.join(choices)}", value)
    return value


def _bool(node: Mapping[str, Any], key: str, path: str, default: bool) -> bool:
    value = node.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{path}.{key}", "must be true or false", value)
    return value


#: pymavlink's network URL schemes, SCHEME:HOST:PORT (the rest are serial devices or files)
NETWORK_SCHEMES = ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin")


def url_problem(url: str) -> str | None:
    """What is wrong with a network URL's port (``udpin:HOST:PORT``...), or None: a port the
    socket layer would refuse with a traceback (``bind(): port must be 0-65535``) is caught
    where the URL is read. Serial devices and files are not looked at."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme.lower() not in NETWORK_SCHEMES:
        return None
    _host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        return f"must be {scheme}:HOST:PORT"
    if int(port) > 65535:
        return "port must be 0-65535"
    return None


def _url(node: Mapping[str, Any], key: str, path: str, default: str | None) -> str | None:
    """A pymavlink URL (or udp:HOST:PORT) whose port, if it has one, is a port."""
    value = _string(node, key, path, default)
    if value is not None and (problem := url_problem(value)) is not None:
        raise ConfigError(f"{path}.{key}", problem, value)
    return value


def _string(node: Mapping[str, Any], key: str, path: str, default: str | None) -> str | None:
    value = node.get(key, default)
    if value is not None and not isinstance(value, str):
        raise ConfigError(f"{path}.{key}", "must be a string", value)
    return value


# --- sections ---------------------------------------------------------------------------
def _beacons(node: Any) -> tuple[Beacon, ...]:
    if not isinstance(node, list):
        raise ConfigError("beacons", "must be a list of {id, north_m, east_m}")
    if len(node) < 2:
        raise ConfigError("beacons", "needs at least 2 beacons", len(node))
    out: list[Beacon] = []
    for i, item in enumerate(node):
        path = f"beacons[{i}]"
        item = _mapping(item, path)
        _check_keys(item, path, {"id", "north_m", "east_m", "wall_deg"})
        bid = _number(item, "id", path, integer=True)
        wall = (math.radians(_number(item, "wall_deg", path, lo=-360.0, hi=360.0,
                                     lo_open=False, hi_open=False))
                if "wall_deg" in item else None)
        out.append(Beacon(bid, _number(item, "north_m", path), _number(item, "east_m", path),
                          wall))
    given = [b.wall_rad is not None for b in out]
    if any(given) and not all(given):
        raise ConfigError(f"beacons[{given.index(not given[0])}].wall_deg",
                          "give wall_deg for every beacon or for none")
    return tuple(out)


def pieces(beacons) -> tuple[tuple[int, int], ...]:
    """The straight pieces of the beacon line: (first, end) places, end exclusive. Without
    ``wall_deg`` the whole line is one piece; with it, a piece is a run of consecutive
    beacons with one wall direction."""
    if beacons[0].wall_rad is None:
        return ((0, len(beacons)),)
    out, first = [], 0
    for i in range(1, len(beacons) + 1):
        if i == len(beacons) or abs(wrap_pi(beacons[i].wall_rad
                                            - beacons[first].wall_rad)) > 1e-9:
            out.append((first, i))
            first = i
    return tuple(out)


def _piece_frames(beacons, start_ne_m) -> tuple[WallFrame, ...]:
    """One wall frame per piece: along its wall direction (or, for a single straight line,
    first to last beacon), from its first beacon, the wall on the side the start puts it
    for the first piece and for every piece after it (the vehicle never crosses the line).

    Raises
    ------
    ValueError
        The start is on the first piece's line, or a straight line's ends coincide.
    """
    frames: list[WallFrame] = []
    for first, end in pieces(beacons):
        b0 = beacons[first]
        if b0.wall_rad is None:
            bn = beacons[end - 1]
            ahead = (bn.north_m, bn.east_m)
        else:
            ahead = (b0.north_m + math.cos(b0.wall_rad), b0.east_m + math.sin(b0.wall_rad))
        f = WallFrame.from_line((b0.north_m, b0.east_m), ahead,
                                start_ne_m if not frames else _beside(b0, ahead, frames[0]))
        frames.append(f)
    return tuple(frames)


def _beside(b0, ahead, first: WallFrame) -> tuple[float, float]:
    """A point on the first piece's side of the line b0 -> ahead (for a later piece)."""
    dn, de = ahead[0] - b0.north_m, ahead[1] - b0.east_m
    # the wall is on the vehicle's right (side +1) when the vehicle is left of the line
    s = -first.side
    return b0.north_m - s * de, b0.east_m + s * dn


#: the ids each bearing source can report (None: any integer)
ID_RANGE = {"mavlink": (0, 255, "LANDING_TARGET.target_num is one byte"),
            "udp_json": None, "virtual": None}


def _check_ids(beacons, sensor: SensorConfig) -> None:
    """Ids within what ``sensor.source`` reports, and a repeated id at least ``2 *
    sensor.range_m`` from every other beacon with it and never on the next beacon: then the
    sensor, which sees no farther than ``range_m``, never sees two of them from one place,
    and a reported id names one beacon (the nearest ahead with it,
    :class:`companion.core.beacon_index.BeaconIndex`)."""
    ids = {b.id for b in beacons}
    for k, bid in enumerate(sensor.virtual_failed_beacons):
        if bid not in ids:
            raise ConfigError(f"sensor.virtual_failed_beacons[{k}]", "is not a beacon id", bid)
    bounds = ID_RANGE[sensor.source]
    by_id: dict[int, list[int]] = {}
    for i, b in enumerate(beacons):
        if bounds is not None and not bounds[0] <= b.id <= bounds[1]:
            raise ConfigError(f"beacons[{i}].id", f"must be in [{bounds[0]}, {bounds[1]}] with "
                              f"sensor.source {sensor.source} ({bounds[2]})", b.id)
        by_id.setdefault(b.id, []).append(i)
    least_m = 2.0 * sensor.range_m
    for bid, where in by_id.items():
        for k, j in enumerate(where[1:], 1):
            if where[k - 1] == j - 1:
                raise ConfigError(f"beacons[{j}].id", f"repeats the id of beacons[{j - 1}], the "
                                  "beacon before it: the sensor's id could not say which it "
                                  "sees at the switch", bid)
            bj = beacons[j]
            for i in where[:k]:
                d = math.hypot(bj.north_m - beacons[i].north_m, bj.east_m - beacons[i].east_m)
                if d < least_m:
                    raise ConfigError(f"beacons[{j}].id", f"repeats the id of beacons[{i}] "
                                      f"only {d:.2f} m from it; beacons sharing an id must be "
                                      f"at least 2 * sensor.range_m = {least_m:g} m apart",
                                      bid)


def _vehicle(node: Any) -> VehicleConfig:
    node = _mapping(node, "vehicle")
    _check_keys(node, "vehicle", {"start", "speed_m_s", "velocity_tau_s"})
    if "start" not in node:
        raise ConfigError("vehicle.start", "is required")
    start = _mapping(node["start"], "vehicle.start")
    _check_keys(start, "vehicle.start", {"north_m", "east_m", "altitude_m"})
    return VehicleConfig(
        _number(start, "north_m", "vehicle.start"),
        _number(start, "east_m", "vehicle.start"),
        _number(start, "altitude_m", "vehicle.start", lo=0.0, hi=500.0),
        _number(node, "speed_m_s", "vehicle", lo=0.0, hi=30.0),
        _number(node, "velocity_tau_s", "vehicle", 0.0, lo=0.0, hi=5.0, lo_open=False),
    )


def _mavlink(node: Any) -> MavlinkConfig:
    node = _mapping(node, "mavlink")
    path = "mavlink"
    _check_keys(node, path, set(MavlinkConfig.__dataclass_fields__))
    d = MavlinkConfig()
    return MavlinkConfig(
        url=_url(node, "url", path, d.url),
        connect_timeout_s=_number(node, "connect_timeout_s", path, d.connect_timeout_s,
                                  lo=0.0, hi=3600.0),
        setpoint_rate_hz=_number(node, "setpoint_rate_hz", path, d.setpoint_rate_hz,
                                 lo=10.0, hi=500.0, lo_open=False),
        frame=_choice(node, "frame", path, ("local_ned", "body_ned"), d.frame),
        arm=_bool(node, "arm", path, d.arm),
        end_action=_choice(node, "end_action", path, ("hold", "land"), d.end_action),
        system_id=_number(node, "system_id", path, d.system_id, lo=1, hi=255,
                          lo_open=False, hi_open=False, integer=True),
        component_id=_number(node, "component_id", path, d.component_id, lo=1, hi=255,
                             lo_open=False, hi_open=False, integer=True),
        heartbeat_timeout_s=_number(node, "heartbeat_timeout_s", path, d.heartbeat_timeout_s,
                                    lo=0.0, hi=60.0),
        spin_ahead_s=_number(node, "spin_ahead_s", path, d.spin_ahead_s, lo=0.0, hi=0.05,
                             lo_open=False, hi_open=False),
        position_timeout_s=_number(node, "position_timeout_s", path, d.position_timeout_s,
                                   lo=0.0, hi=3600.0),
        stall_timeout_s=_number(node, "stall_timeout_s", path, d.stall_timeout_s,
                                lo=0.05, hi=60.0, lo_open=False),
        autopilot_system_id=_optional_id(node, "autopilot_system_id", path),
        autopilot_component_id=_optional_id(node, "autopilot_component_id", path),
        signing_key_file=_string(node, "signing_key_file", path, None),
        signing_link_id=_number(node, "signing_link_id", path, 0, lo=0, hi=255, lo_open=False,
                                hi_open=False, integer=True),
    )


def _optional_id(node: Mapping[str, Any], key: str, path: str) -> int | None:
    """A MAVLink system or component id (1-255), or null / absent: none."""
    if node.get(key) is None:
        return None
    return _number(node, key, path, lo=1, hi=255, lo_open=False, hi_open=False, integer=True)


def _sensor(node: Any) -> SensorConfig:
    node = _mapping(node, "sensor")
    path = "sensor"
    _check_keys(node, path, {"source", "url", "timeout_s", "hold_max_s", "allow_from",
                             "gate_deg", "range_m", "virtual_failed_beacons"})
    d = SensorConfig()
    source = _choice(node, "source", path, ("mavlink", "udp_json", "virtual"), d.source)
    failed = node.get("virtual_failed_beacons") or []
    if not isinstance(failed, list) or not all(
            isinstance(x, int) and not isinstance(x, bool) for x in failed):
        raise ConfigError("sensor.virtual_failed_beacons", "must be a list of beacon ids",
                          failed)
    if failed and source != "virtual":
        raise ConfigError("sensor.virtual_failed_beacons", "is only for sensor.source "
                          "virtual (a real sensor's failed beacon simply is not seen)", failed)
    url = _url(node, "url", path, d.url)
    if source == "udp_json" and url is None:
        raise ConfigError("sensor.url", "is required with source udp_json (e.g. udp:127.0.0.1:14600)")
    return SensorConfig(
        source=source, url=url,
        timeout_s=_number(node, "timeout_s", path, d.timeout_s, lo=0.0, hi=60.0),
        hold_max_s=_number(node, "hold_max_s", path, d.hold_max_s, lo=0.0, hi=600.0,
                           lo_open=False),
        allow_from=_address(node, "allow_from", path),
        gate_rad=(None if "gate_deg" in node and node["gate_deg"] is None else math.radians(
            _number(node, "gate_deg", path, 25.0, lo=0.0, hi=180.0, hi_open=False))),
        range_m=_number(node, "range_m", path, d.range_m, lo=0.0, hi=10000.0),
        virtual_failed_beacons=tuple(failed),
    )


def _address(node: Mapping[str, Any], key: str, path: str) -> tuple[str, int] | None:
    """HOST:PORT (an IPv4 address or a name, and a port 1-65535), or null / absent."""
    value = node.get(key)
    if value is None:
        return None
    host, sep, port = str(value).rpartition(":") if isinstance(value, str) else ("", "", "")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"{path}.{key}", "must be HOST:PORT, e.g. 127.0.0.1:14601", value)
    return host, int(port)


def _guidance(node: Any, beacons, vehicle) -> GuidanceConfig:
    path = "guidance"
    node = _mapping(node, path)
    _check_keys(node, path, {"fov_deg", "initial_heading_deg", "desired_clearance_m",
                             "final_heading_fraction", "yaw_gain_1_s", "beacon_timeout_s",
                             "course_ki_1_s", "track_gain_1_s", "track_ki_1_s2",
                             "min_clearance_m", "bias_window_s", "corner_turn_fraction"})
    fov_rad = math.radians(_number(node, "fov_deg", path, lo=0.0, hi=90.0))
    fraction = _number(node, "final_heading_fraction", path, 0.01, lo=0.0, hi=1.0)
    yaw_gain = _number(node, "yaw_gain_1_s", path, 4.0, lo=0.0, hi=100.0)
    beacon_timeout = _number(node, "beacon_timeout_s", path, 0.2, lo=0.0, hi=10.0,
                             lo_open=False)
    course_ki = _number(node, "course_ki_1_s", path, 0.0, lo=0.0, hi=20.0, lo_open=False)
    track = (_number(node, "track_gain_1_s", path, 3.0, lo=0.0, hi=20.0, lo_open=False),
             _number(node, "track_ki_1_s2", path, 1.0, lo=0.0, hi=20.0, lo_open=False))
    has_heading = "initial_heading_deg" in node
    has_clearance = "desired_clearance_m" in node
    if has_heading == has_clearance:
        raise ConfigError(f"{path}.initial_heading_deg",
                          "give exactly one of initial_heading_deg or desired_clearance_m")
    try:
        frames = _piece_frames(beacons, (vehicle.start_north_m, vehicle.start_east_m))
    except ValueError as exc:
        raise ConfigError("vehicle.start", str(exc),
                          f"({vehicle.start_north_m}, {vehicle.start_east_m})") from None
    for (first, end), f in zip(pieces(beacons), frames, strict=True):
        _check_line(beacons, f, first, end)
    first, end = pieces(beacons)[0]
    frame = frames[0]
    layout = _layout(beacons[first:end], vehicle, frame, fov_rad)
    min_clearance = _number(node, "min_clearance_m", path, 0.5 * layout.start_y_m, lo=0.0,
                            lo_open=False)
    if min_clearance >= layout.start_y_m:
        raise ConfigError(f"{path}.min_clearance_m", f"must be below the start clearance "
                          f"{layout.start_y_m:.3f} m", min_clearance)
    bias_window = _number(node, "bias_window_s", path, 1.0, lo=0.0, hi=30.0, lo_open=False)
    corner_turn = node.get("corner_turn_fraction", "auto")
    if corner_turn == "auto":
        corner_turn = None
    elif isinstance(corner_turn, str):
        raise ConfigError(f"{path}.corner_turn_fraction", 'must be "auto" or a number in '
                          '[0, 1]', corner_turn)
    else:
        corner_turn = _number(node, "corner_turn_fraction", path, lo=0.0, hi=1.0,
                              lo_open=False, hi_open=False)
    tail = (course_ki, *track, min_clearance, bias_window, corner_turn)
    if has_heading:
        heading_deg = _number(node, "initial_heading_deg", path, lo=-90.0, hi=90.0)
        alpha1 = math.radians(heading_deg)
        look_deg = math.degrees(alpha1 - layout.theta1_rad)
        if not 0.0 < look_deg < math.degrees(fov_rad):
            raise InfeasibleGeometry(
                f"{path}.initial_heading_deg",
                f"initial look angle to beacon {beacons[0].id} is {look_deg:.2f} deg, outside"
                f" (0, fov {math.degrees(fov_rad):g}) (eq. 1); the heading must be in"
                f" ({math.degrees(layout.theta1_rad):.2f}, {math.degrees(layout.alpha1_max_rad):.2f})",
                heading_deg)
        return GuidanceConfig(fov_rad, alpha1, None, fraction, yaw_gain, beacon_timeout,
                              *tail)
    clearance = _number(node, "desired_clearance_m", path, lo=0.0)
    try:
        design = design_initial_heading(layout, clearance, fraction)
    except ClearanceOutOfRange as exc:
        raise InfeasibleGeometry(f"{path}.desired_clearance_m", str(exc), clearance) from None
    return GuidanceConfig(fov_rad, design.alpha1_rad, clearance, fraction, yaw_gain,
                          beacon_timeout, *tail)


def _check_line(beacons, frame: WallFrame, first: int = 0, end: int | None = None) -> None:
    """The beacons ``first:end`` (a piece) on one straight line along ``frame``, in order."""
    end = len(beacons) if end is None else end
    pts = [frame.ned2wall(b.north_m, b.east_m) for b in beacons[first:end]]
    length = max(pts[-1][0] - pts[0][0], 1.0)
    piece = "its piece's wall_deg line" if beacons[first].wall_rad is not None else \
        "the first-last line"
    for k, (x, y) in enumerate(pts):
        i = first + k
        if abs(y) > COLLINEAR_TOLERANCE * length:
            raise ConfigError(f"beacons[{i}]", "beacons must lie on one straight line"
                              f" (this one is {abs(y):.3f} m off {piece})")
        if k and x <= pts[k - 1][0]:
            raise ConfigError(f"beacons[{i}]", "beacons must be ordered along the path"
                              " (each farther from the first than the one before)")


def parse_scenario(doc: Any, source_path: str | None = None) -> Scenario:
    """Validate a parsed YAML document into a :class:`Scenario`.

    Parameters
    ----------
    doc : object
        The result of ``yaml.safe_load``.
    source_path : str, optional
        Where it came from, kept for messages and for the simulator.

    Raises
    ------
    ConfigError
        On the first problem found, naming its key path.
    """
    doc = _mapping(doc, "(top level)")
    _check_keys(doc, "", {"beacons", "vehicle", "guidance", "mavlink", "sensor", "sim",
                          "dispersion", "log", "camera"})
    for key in ("beacons", "vehicle", "guidance"):
        if key not in doc:
            raise ConfigError(key, "section is required")
    beacons = _beacons(doc["beacons"])
    vehicle = _vehicle(doc["vehicle"])
    guidance = _guidance(doc["guidance"], beacons, vehicle)
    mav = _mavlink(doc.get("mavlink") or {})
    sensor = _sensor(doc.get("sensor") or {})
    _check_ids(beacons, sensor)
    sim = dict(_mapping(doc.get("sim") or {}, "sim"))
    dispersion = _dispersion(doc.get("dispersion") or {})
    log = _mapping(doc.get("log") or {}, "log")
    _check_keys(log, "log", {"enabled", "dir"})
    log_cfg = LogConfig(_bool(log, "enabled", "log", True), _string(log, "dir", "log", "logs"))
    camera = _camera(doc.get("camera"), source_path)
    _check_camera_ids(beacons, camera)
    return Scenario(beacons, vehicle, guidance, mav, sensor, sim, source_path, dispersion,
                    log_cfg, camera)


# --- the Monte Carlo sections -----------------------------------------------------------
#: dispersion keys: (YAML key, Dispersion field, scale to SI, upper bound, kind)
DISPERSION_KEYS = (
    ("start_position_m", "start_position_m", 1.0, 100.0, "sigma"),
    ("start_heading_deg", "start_heading_rad", math.radians(1.0), 90.0, "sigma"),
    ("speed_fraction", "speed_fraction", 1.0, 1.0, "sigma"),
    ("bearing_noise_deg", "bearing_noise_rad", math.radians(1.0), 90.0, "sigma"),
    ("bearing_bias_deg", "bearing_bias_rad", math.radians(1.0), 90.0, "sigma"),
    ("dropout", "dropout", 1.0, 1.0, "probability"),
    ("sensor_latency_ms", "sensor_latency_s", 1e-3, 5000.0, "sigma"),
    ("velocity_tau_s", "velocity_tau_s", 1.0, 60.0, "range"),
    ("yaw_lag_s", "yaw_lag_s", 1.0, 10.0, "sigma"),
    ("wind_m_s", "wind_m_s", 1.0, 30.0, "sigma"),
    ("beacon_survey_m", "beacon_survey_m", 1.0, 100.0, "sigma"),
    ("beacon_failure_probability", "beacon_failure_probability", 1.0, 1.0, "probability"),
)


def _dispersion(node: Any) -> Dispersion:
    path = "dispersion"
    node = _mapping(node, path)
    _check_keys(node, path, {k for k, *_ in DISPERSION_KEYS})
    values = {}
    for key, name, scale, hi, kind in DISPERSION_KEYS:
        if key not in node:
            continue
        if kind == "range" and isinstance(node[key], list):
            pair = node[key]
            if len(pair) != 2:
                raise ConfigError(f"{path}.{key}", "must be a number or [low, high]", pair)
            low = _number({"low": pair[0]}, "low", f"{path}.{key}", lo=0.0, hi=hi, lo_open=False)
            high = _number({"high": pair[1]}, "high", f"{path}.{key}", lo=0.0, hi=hi,
                           lo_open=False)
            if high < low:
                raise ConfigError(f"{path}.{key}", "must be [low, high] with low <= high", pair)
            values[name] = (low * scale, high * scale)
            continue
        v = _number(node, key, path, lo=0.0, hi=hi, lo_open=False,
                    hi_open=kind != "probability")
        values[name] = v * scale
    return Dispersion(**values)


def _ids_places(beacons, bid, where: str) -> list[int]:
    places = [p for p, b in enumerate(beacons) if b.id == bid]
    if not places:
        raise ConfigError(where, "is not a beacon id", bid)
    return places


#: ``sim`` keys the stub flies that the flight model of montecarlo does not model, each with
#: the value under which that makes no difference (docs/montecarlo.md); given another,
#: montecarlo and sweep --runs name the key in a warning
UNMODELLED_SIM_KEYS = {
    "misread_probability": 0, "vehicle": "ideal", "start_offset_ne_m": [0, 0],
    "start_airborne": True, "pilot_takeover_s": None, "refuse_arming": None,
    "telemetry_rate_hz": 50, "position_rate_hz": None, "autopilot": "px4",
}


def unmodelled_sim_keys(sc: Scenario) -> tuple[str, ...]:
    """The ``sim`` keys of a scenario that montecarlo flies as if absent
    (:data:`UNMODELLED_SIM_KEYS` given a value that changes the stub's flight)."""
    return tuple(k for k, same in UNMODELLED_SIM_KEYS.items()
                 if k in sc.sim and sc.sim[k] != same)


def flight_model(sc: Scenario, max_time_s: float | None = None) -> FlightModel:
    """The base flight of montecarlo (companion.core.flight_model) from a scenario: the
    companion's sections and the ``sim`` keys that describe the vehicle and the camera, with
    the stub's defaults. Times in ``sim`` (beacon failures, blackouts) count from the start
    of guidance here (the stub counts from its own start).

    Raises
    ------
    ConfigError
        A ``sim`` key out of range, or rates that do not divide (the physics rate must be a
        whole multiple of the setpoint rate and of the camera's).
    """
    sim, path = sc.sim, "sim"
    g, v = sc.guidance, sc.vehicle
    phys = _number(sim, "physics_rate_hz", path, 200.0, lo=0.0, hi=10000.0)
    rate = sc.mavlink.setpoint_rate_hz
    sens = _number(sim, "sensor_rate_hz", path, 50.0, lo=0.0, hi=1000.0)
    for where, r, name, of in (("mavlink.setpoint_rate_hz", rate, "sim.physics_rate_hz", phys),
                               ("sim.sensor_rate_hz", sens, "mavlink.setpoint_rate_hz", rate)):
        ratio = of / r
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(where, f"must divide {name} ({of:g}) for montecarlo", r)
    failed = sim.get("failed_beacons") or []
    if not isinstance(failed, list):
        raise ConfigError("sim.failed_beacons", "must be a list of beacon ids", failed)
    failed_places = frozenset(p for k, bid in enumerate(failed)
                              for p in _ids_places(sc.beacons, bid, f"sim.failed_beacons[{k}]"))
    failures = []
    for k, item in enumerate(sim.get("beacon_failures") or []):
        where = f"sim.beacon_failures[{k}]"
        item = _mapping(item, where)
        t = _number(item, "t_s", where, lo=0.0, lo_open=False)
        failures += [(p, t) for p in _ids_places(sc.beacons, item.get("id"), f"{where}.id")]
    blackouts = []
    for k, item in enumerate(sim.get("sensor_blackout") or []):
        where = f"sim.sensor_blackout[{k}]"
        item = _mapping(item, where)
        a = _number(item, "start_s", where, lo=0.0, lo_open=False)
        blackouts.append((a, _number(item, "end_s", where, lo=a)))
    if max_time_s is None:
        pts = [(v.start_north_m, v.start_east_m)] + [(b.north_m, b.east_m) for b in sc.beacons]
        length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:], strict=False))
        max_time_s = 3.0 * length / v.speed_m_s + 30.0
    frames = sc.frames
    corners = sc.corner_schedule()
    skips = sc.skip_course_steps(corners)
    after = sc.after_skip_course_steps(corners)
    return FlightModel(
        beacons_ne_m=tuple((b.north_m, b.east_m) for b in sc.beacons),
        beacon_frames=sc.place_frames(), frames=frames,
        start_ne_m=(v.start_north_m, v.start_east_m), alpha_1i_rad=g.initial_heading_rad,
        speed_m_s=v.speed_m_s, sigma_max_rad=g.fov_rad, yaw_gain_1_s=g.yaw_gain_1_s,
        beacon_timeout_s=g.beacon_timeout_s, course_ki_1_s=g.course_ki_1_s,
        track_gain_1_s=g.track_gain_1_s, track_ki_1_s2=g.track_ki_1_s2,
        min_clearance_m=g.min_clearance_m, bias_window_s=g.bias_window_s,
        course_steps_rad=sc.place_course_steps(corners),
        skip_steps_rad=tuple((a, b, x) for (a, b), x in sorted(skips.items())),
        after_skip_steps_rad=tuple((a, b, x) for (a, b), x in sorted(after.items())),
        lead_tau_s=v.velocity_tau_s,
        tick_s=1.0 / rate, substeps=round(phys / rate),
        sensor_ticks=round(rate / sens),
        sensor_fov_rad=math.radians(_number(sim, "sensor_fov_deg", path,
                                            math.degrees(g.fov_rad) + 10.0, lo=0.0, hi=180.0)),
        sensor_range_m=_number(sim, "sensor_range_m", path, sc.sensor.range_m, lo=0.0,
                               hi=10000.0),
        max_targets=_number(sim, "sensor_max_targets", path, 16, lo=0, hi=1000, integer=True),
        noise_rad=math.radians(_number(sim, "bearing_noise_deg", path, 0.0, lo=0.0, hi=90.0,
                                       lo_open=False)),
        dropout=_number(sim, "dropout", path, 0.0, lo=0.0, hi=1.0, lo_open=False,
                        hi_open=False),
        latency_s=1e-3 * _number(sim, "sensor_latency_ms", path, 0.0, lo=0.0, hi=5000.0,
                                 lo_open=False),
        failed_places=failed_places, failures=tuple(failures), blackouts=tuple(blackouts),
        velocity_tau_s=_number(sim, "velocity_tau_s", path, 0.0, lo=0.0, hi=60.0,
                               lo_open=False),
        max_yaw_rate_rad_s=math.radians(_number(sim, "max_yaw_rate_deg_s", path, 120.0,
                                                lo=0.0, hi=3600.0)),
        sensor_timeout_s=sc.sensor.timeout_s, hold_max_s=sc.sensor.hold_max_s,
        max_time_s=max_time_s)


def load_document(path: str | Path) -> Any:
    """The scenario file's YAML document, unvalidated (for tools that change a key and
    validate the result with :func:`parse_scenario`)."""
    text = files.read_text(path, str(path), files.MAX_SCENARIO_BYTES)
    return files.load_yaml(text, str(path))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Parameters
    ----------
    path : str or Path
        The YAML file.

    Raises
    ------
    ConfigError
        If the file is missing, is not YAML, or breaks the schema.
    """
    text = files.read_text(path, str(path), files.MAX_SCENARIO_BYTES)
    return parse_scenario(files.load_yaml(text, str(path)), str(path))
