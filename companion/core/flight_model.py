# Charter: what a simulated guided flight is made of, for the Monte Carlo tools: the base
# closed loop taken from a scenario (FlightModel), the dispersions drawn around it
# (Dispersion), one set of draws per flight (FlightParams) and the per-sample sensor draws
# (SampleDraws), all from numpy Generators handed in. Pure: no clock, file or logger.
"""The flight model shared by the scalar reference loop and the batch simulator.

The closed loop is the one ``simulate`` flies against the stub's ideal vehicle, from the
tick where guidance begins (the vehicle at rest at the start, its nose on alpha_1i's course):

* ticks at ``mavlink.setpoint_rate_hz``: the autopilot's LOCAL_POSITION_NED and ATTITUDE at
  the tick (the truth: the ideal estimate), the camera's newest sample that has arrived, and
  the companion's answer, held until the next tick;
* the vehicle is the stub's point mass, integrated exactly over each tick (the stub steps
  it at ``sim.physics_rate_hz``; the two differ only in the velocity lag's trapezoids): the
  velocity follows the command through a first-order lag ``velocity_tau_s``, the yaw rate
  is the command limited to ``sim.max_yaw_rate_deg_s`` (through a first-order lag of its own
  when dispersed), a constant wind drifts it, its speed can be scaled. While the flight loop
  holds a position (stale bearings) the stub's position loop is stepped at the physics rate;
* the camera sampled every ``setpoint_rate_hz / sensor_rate_hz`` ticks: the beacons within
  ``sim.sensor_range_m`` and inside ``sim.sensor_fov_deg`` of its axis, not failed, each lost
  with the dropout probability and given Gaussian noise, delivered after the latency. A
  sample with no beacon in it sends nothing (the companion keeps the last one, which ages);
* the companion's flight loop from there on: the core (:class:`SequentialPN`), the cross-track
  hold, the velocity bias fed forward, the velocity setpoint's lead, the stale-bearing hold
  (``sensor.timeout_s``, ended by ``sensor.hold_max_s``) and the safety floor
  (``guidance.min_clearance_m``).

Not modelled: the bearing gate (``sensor.gate_deg``: the dispersions never make a bearing
implausible), the autopilot's own estimate errors (``sim.vehicle`` presets; the dispersions
stand for them), and the lifecycle before guidance begins.

The camera reports the active beacon and those after it in sequence (at most
``sim.sensor_max_targets`` of them), not the nearest in the whole layout: the core reads no
beacon before the active one. (The stub's camera also reports a beacon just passed while it is
inside its wider field of view; that keeps its samples fresh when no beacon ahead is in view,
which this model does not.) Random draws are indexed by flight and by the beacon's slot in
that window, so the batch simulator and the scalar loop use the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core.geometry import BrokenLine, WallFrame
from companion.core.track import BIAS_WINDOW_S

#: the stub's position loop (sitl_stub.commander.POS_GAIN_1_S): a hold's velocity per metre
HOLD_GAIN_1_S = 1.0
#: the stub's horizontal speed limit (PX4 MPC_XY_VEL_MAX), m/s
MAX_XY_SPEED_M_S = 12.0
#: the sensor draws are made this many samples at a time (part of the random stream's
#: definition: changing it changes every flight)
DRAW_BATCH = 64


@dataclass(frozen=True, slots=True)
class Dispersion:
    """The ``dispersion:`` section: 1-sigma values (or probabilities), all optional.

    Attributes
    ----------
    start_position_m : float
        Where guidance begins, per horizontal axis (north, east), m.
    start_heading_rad : float
        The nose at the start, off alpha_1i's course, rad (guidance begins from rest: the
        velocity setpoint sets the course; the nose changes what the camera sees).
    speed_fraction : float
        The vehicle flies (1 + d) times the velocity it is told.
    bearing_noise_rad : float
        More noise on every bearing sample, rad (with ``sim.bearing_noise_deg``: their
        root sum square).
    bearing_bias_rad : float
        A constant error of the camera's axis per flight, rad.
    dropout : float
        More probability that a detection is missing (with ``sim.dropout``: either drops it).
    sensor_latency_s : float
        The camera's delay per flight, about ``sim.sensor_latency_ms``, s (never below 0).
    velocity_tau_s : float or (float, float)
        The vehicle's velocity time constant per flight: a 1-sigma about the base, or a
        uniform range, s (never below 0).
    yaw_lag_s : float
        A first-order lag of the yaw rate on its command per flight: |d|, s.
    wind_m_s : float
        A constant drift per flight, per horizontal axis (a random direction), m/s: the
        autopilot flies its velocity through the air, its position estimate sees the drift.
    beacon_survey_m : float
        Each beacon displaced from where the map has it, per axis, m.
    beacon_failure_probability : float
        Each beacon dead for the whole flight with this probability.
    """

    start_position_m: float = 0.0
    start_heading_rad: float = 0.0
    speed_fraction: float = 0.0
    bearing_noise_rad: float = 0.0
    bearing_bias_rad: float = 0.0
    dropout: float = 0.0
    sensor_latency_s: float = 0.0
    velocity_tau_s: float | tuple[float, float] = 0.0
    yaw_lag_s: float = 0.0
    wind_m_s: float = 0.0
    beacon_survey_m: float = 0.0
    beacon_failure_probability: float = 0.0


@dataclass(frozen=True, slots=True)
class FlightModel:
    """The base closed loop of every flight (see the module docstring).

    Attributes are SI and radians; ``place`` is a beacon's index in the sequence.
    """

    beacons_ne_m: tuple[tuple[float, float], ...]
    beacon_frames: tuple[WallFrame, ...]      # each beacon's piece's wall frame, by place
    frames: tuple[WallFrame, ...]             # one per piece
    start_ne_m: tuple[float, float]
    alpha_1i_rad: float
    speed_m_s: float
    sigma_max_rad: float
    yaw_gain_1_s: float
    beacon_timeout_s: float
    course_ki_1_s: float
    track_gain_1_s: float
    track_ki_1_s2: float
    min_clearance_m: float
    bias_window_s: float
    lead_tau_s: float                         # the companion's vehicle.velocity_tau_s
    tick_s: float
    substeps: int                             # physics steps per tick (position holds)
    sensor_ticks: int                         # ticks per camera sample
    sensor_fov_rad: float
    sensor_range_m: float
    max_targets: int
    noise_rad: float
    dropout: float
    latency_s: float
    failed_places: frozenset = frozenset()
    failures: tuple[tuple[int, float], ...] = ()     # (place, t_s from guidance start)
    blackouts: tuple[tuple[float, float], ...] = ()  # (start, end) s from guidance start
    velocity_tau_s: float = 0.0               # the vehicle's own
    max_yaw_rate_rad_s: float = math.inf
    sensor_timeout_s: float = 0.5
    hold_max_s: float = 3.0
    max_time_s: float = 600.0
    #: the course's step at the switch onto each place, rad (empty: none;
    #: companion.core.corners.course_steps_rad)
    course_steps_rad: tuple[float, ...] = ()
    #: (from place, onto place, rad): the step at a switch passing over one beacon of a
    #: corner (companion.core.corners.skip_steps_rad)
    skip_steps_rad: tuple[tuple[int, int, float], ...] = ()
    #: (place passed over, onto place, rad): the step at a switch onto that place after one
    #: that passed over that beacon alone (companion.core.corners.after_skip_steps_rad)
    after_skip_steps_rad: tuple[tuple[int, int, float], ...] = ()
    line: BrokenLine = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "line", BrokenLine.of(self.frames))

    @property
    def n_beacons(self) -> int:
        return len(self.beacons_ne_m)

    @property
    def window(self) -> int:
        """Beacon slots a camera sample has (from the active beacon on)."""
        return max(1, min(self.n_beacons, self.max_targets))

    @property
    def sliding(self) -> bool:
        """The camera's window starts at the active beacon (more beacons than it reports);
        else it holds every beacon, slot = place."""
        return self.n_beacons > self.max_targets

    @property
    def side(self) -> int:
        return self.frames[0].side

    @property
    def cornered(self) -> bool:
        """More than one piece: the core gets the frames."""
        return len(self.frames) > 1

    def first_sample_t_s(self, latency_s: float) -> float:
        """The time of the camera sample in hand when guidance begins (t = 0): the newest
        taken at least ``latency_s`` before, of the vehicle at rest at the start."""
        dt = self.sensor_ticks * self.tick_s
        return math.floor(-latency_s / dt + 1e-9) * dt


def lag_step(tau_s, dt_s):
    """The exact step of a first-order lag with a constant input over ``dt_s``: (E, Q) with
    ``x1 = u + (x0 - u) E`` and the integral of x over the step ``u dt + (x0 - u) Q``
    (E = exp(-dt/tau), Q = tau (1 - E); tau = 0: E = Q = 0, x follows u at once). Works on
    floats and arrays alike."""
    tau = np.asarray(tau_s, dtype=float)
    with np.errstate(divide="ignore", over="ignore"):     # a tau of 1e-310: E = 0
        e = np.where(tau > 0.0, np.exp(-dt_s / np.where(tau > 0.0, tau, 1.0)), 0.0)
    q = np.where(tau > 0.0, tau * (1.0 - e), 0.0)
    return e, q


def rest_times(model: FlightModel) -> list[float]:
    """The ticks before guidance begins (t < 0) at which the vehicle is fed to the velocity
    bias at rest at the start: one window's worth, as the hover before guidance fills it."""
    window = model.bias_window_s or BIAS_WINDOW_S
    m = math.ceil(window / model.tick_s) + 1
    return [-(m - q) * model.tick_s for q in range(m)]


@dataclass(frozen=True, slots=True)
class FlightParams:
    """One set of draws per flight (arrays of n, or (n, beacons))."""

    start_n_m: np.ndarray
    start_e_m: np.ndarray
    yaw0_rad: np.ndarray
    speed_gain: np.ndarray
    bias_rad: np.ndarray
    latency_s: np.ndarray
    tau_s: np.ndarray
    yaw_lag_s: np.ndarray
    wind_n_m_s: np.ndarray
    wind_e_m_s: np.ndarray
    beacon_n_m: np.ndarray
    beacon_e_m: np.ndarray
    failed: np.ndarray                # bool (n, beacons)

    def __len__(self) -> int:
        return len(self.start_n_m)

    def take(self, rows) -> FlightParams:
        """The flights ``rows`` (an index array or slice)."""
        return FlightParams(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))

    @staticmethod
    def concat(parts) -> FlightParams:
        parts = list(parts)
        return FlightParams(*(np.concatenate([getattr(p, f) for p in parts])
                              for f in FlightParams.__dataclass_fields__))


def noise_sigma_rad(model: FlightModel, disp: Dispersion) -> float:
    """Per-sample bearing noise, rad: the base and the dispersion's, root sum square."""
    return math.hypot(model.noise_rad, disp.bearing_noise_rad)


def dropout_probability(model: FlightModel, disp: Dispersion) -> float:
    """A detection is lost by the base dropout or by the dispersion's."""
    return 1.0 - (1.0 - model.dropout) * (1.0 - disp.dropout)


def draw_flights(model: FlightModel, disp: Dispersion, rng: np.random.Generator,
                 n: int) -> FlightParams:
    """Draw ``n`` flights from ``rng``, in a fixed order, each quantity only when its
    dispersion is set: with no dispersion every flight is the base flight."""
    b = model.n_beacons
    zeros = np.zeros(n)
    sn, se = model.start_ne_m
    start_n, start_e = zeros + sn, zeros + se
    if disp.start_position_m:
        start_n = start_n + disp.start_position_m * rng.standard_normal(n)
        start_e = start_e + disp.start_position_m * rng.standard_normal(n)
    frame = model.frames[0]
    yaw0 = zeros + frame.wall2ned_angle(model.alpha_1i_rad)
    if disp.start_heading_rad:
        yaw0 = (yaw0 + disp.start_heading_rad * rng.standard_normal(n) + math.pi) % (
            2.0 * math.pi) - math.pi
    gain = zeros + 1.0
    if disp.speed_fraction:
        gain = np.maximum(0.0, 1.0 + disp.speed_fraction * rng.standard_normal(n))
    bias = zeros.copy()
    if disp.bearing_bias_rad:
        bias = disp.bearing_bias_rad * rng.standard_normal(n)
    latency = zeros + model.latency_s
    if disp.sensor_latency_s:
        latency = np.maximum(0.0, latency + disp.sensor_latency_s * rng.standard_normal(n))
    tau = zeros + model.velocity_tau_s
    if isinstance(disp.velocity_tau_s, tuple):
        tau = rng.uniform(disp.velocity_tau_s[0], disp.velocity_tau_s[1], n)
    elif disp.velocity_tau_s:
        tau = np.maximum(0.0, tau + disp.velocity_tau_s * rng.standard_normal(n))
    lag = zeros.copy()
    if disp.yaw_lag_s:
        lag = np.abs(disp.yaw_lag_s * rng.standard_normal(n))
    wn, we = zeros.copy(), zeros.copy()
    if disp.wind_m_s:
        wn = disp.wind_m_s * rng.standard_normal(n)
        we = disp.wind_m_s * rng.standard_normal(n)
    bn = np.tile(np.array([p[0] for p in model.beacons_ne_m]), (n, 1))
    be = np.tile(np.array([p[1] for p in model.beacons_ne_m]), (n, 1))
    if disp.beacon_survey_m:
        bn = bn + disp.beacon_survey_m * rng.standard_normal((n, b))
        be = be + disp.beacon_survey_m * rng.standard_normal((n, b))
    failed = np.zeros((n, b), dtype=bool)
    for place in model.failed_places:
        failed[:, place] = True
    if disp.beacon_failure_probability:
        failed |= rng.random((n, b)) < disp.beacon_failure_probability
    return FlightParams(start_n, start_e, yaw0, gain, bias, latency, tau, lag, wn, we, bn, be,
                        failed)


def standard_normals(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normals of ``shape``, float32, by the Box-Muller transform of float32
    uniforms: r = sqrt(-2 ln(1 - u1)) times the cosine and the sine of 2 pi u2, each pair
    of uniforms giving two normals (the first half of the array and the second). Here a
    third of the cost of numpy's float32 ziggurat (33.5 M draws: 0.14 s against 0.46 s, a
    fifth of a 10,000-flight batch). The uniforms' 2**-24 steps cut the tails at 5.8 sigma
    (a draw beyond that has probability 8e-9)."""
    size = math.prod(shape)
    half = (size + 1) // 2
    u = rng.random(2 * half, dtype=np.float32)
    r, a = u[:half], u[half:]
    np.subtract(np.float32(1.0), r, out=r)          # (0, 1]: the logarithm is finite
    np.log(r, out=r)
    r *= np.float32(-2.0)
    np.sqrt(r, out=r)
    a *= np.float32(2.0 * math.pi)
    z = np.empty(2 * half, dtype=np.float32)
    np.cos(a, out=z[:half])
    np.sin(a, out=z[half:])
    z[:half] *= r
    z[half:] *= r
    return z[:size].reshape(shape)


class SampleDraws:
    """The camera's random numbers for a group of flights: for sample ``j`` and each
    flight, one standard normal (noise) and one uniform (dropout) per beacon slot, made
    :data:`DRAW_BATCH` samples at a time from one Generator per block of flights, so a
    flight's numbers depend on its block's seed and its row, never on who else is simulated
    with it. Ask for samples in increasing order.

    Parameters
    ----------
    rngs : sequence of numpy.random.Generator
        One per block, in order (after the block's :func:`draw_flights`).
    sizes : sequence of int
        The flights in each block.
    slots : int
        Beacon slots per sample.
    noise, dropout : bool
        Which draws are made (none when the sensor has no noise, or no dropout).
    """

    def __init__(self, rngs, sizes, slots: int, noise: bool, dropout: bool):
        self._rngs, self._sizes = list(rngs), list(sizes)
        self._slots, self._noise, self._dropout = slots, noise, dropout
        self._batch = -1
        self._z: np.ndarray | None = None
        self._u: np.ndarray | None = None

    def at(self, j: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(normals, uniforms) of sample ``j``, each (slots, flights) or None, in float32
        (half the cost to draw; a user converts them to float64 before any arithmetic)."""
        batch = j // DRAW_BATCH
        if batch != self._batch:
            if batch < self._batch:
                raise ValueError("SampleDraws: samples must be asked for in order")
            while self._batch < batch:
                self._batch += 1
                self._make()
        k = j - batch * DRAW_BATCH
        return (None if self._z is None else self._z[k],
                None if self._u is None else self._u[k])

    def _make(self) -> None:
        shape = (DRAW_BATCH,)
        zs, us = [], []
        for rng, n in zip(self._rngs, self._sizes, strict=True):
            if self._noise:
                zs.append(standard_normals(rng, shape + (self._slots, n)))
            if self._dropout:
                us.append(rng.random(shape + (self._slots, n), dtype=np.float32))
        self._z = (zs[0] if len(zs) == 1 else np.concatenate(zs, axis=2)) if zs else None
        self._u = (us[0] if len(us) == 1 else np.concatenate(us, axis=2)) if us else None
