# Charter: what the simulated autopilot believes, against the truth. A vehicle model
# (`sim.vehicle`: a preset, optionally with fields overridden) gives the velocity loop's
# response and the errors of the state estimate; `Estimator` draws those errors over time.
# Pure: time steps come in; the randomness is seeded; no I/O.
"""Vehicle presets and state-estimate errors for the stub.

A real autopilot flies its *estimate*. PX4 SIH's EKF velocity was 0.23-0.30 m/s RMS off the
truth for seconds at a time, its position 0.1-0.5 m (GPS keeps it near the truth) and its
yaw several degrees; ArduCopter SITL's velocity sat about 0.02 m/s off its own position
track (``../shared/sitl/README.md``). The model:

- the autopilot's controller asks for a velocity ``v_ap`` (the setpoint, or its position
  loop on the *estimated* position); it drives the *estimated* velocity there, so the true
  vehicle is asked for ``v_ap - e_v`` and answers ``dead_time_s`` late, through a
  first-order lag ``velocity_tau_s`` with a horizontal acceleration limit
  ``max_accel_m_s2`` (the yaw rate answers as late);
- estimated velocity = true + e_v, e_v = ``vel_bias_ne_m_s`` + a first-order Gauss-Markov
  process per axis (``vel_error_sigma_m_s``, ``vel_error_tau_s``) + white noise at each
  telemetry sample (``vel_noise_sigma_m_s``);
- estimated position = true + a Gauss-Markov process per axis (``pos_error_sigma_m``,
  ``pos_error_tau_s``);
- estimated yaw = true + ``yaw_offset_deg`` + a constant drawn once per flight
  (``yaw_error_sigma_deg``).

``ideal`` has every error zero and no lag: the vehicle does exactly what it is told, and
every test written against it keeps its meaning.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, fields, replace


@dataclass(frozen=True, slots=True)
class VehicleModel:
    """A multicopter and its estimator, as the stub simulates them (units in the names)."""

    name: str = "ideal"
    velocity_tau_s: float = 0.0
    max_accel_m_s2: float = math.inf
    dead_time_s: float = 0.0
    vel_bias_ne_m_s: tuple[float, float] = (0.0, 0.0)
    vel_error_sigma_m_s: float = 0.0
    vel_error_tau_s: float = 1.0
    vel_noise_sigma_m_s: float = 0.0
    pos_error_sigma_m: float = 0.0
    pos_error_tau_s: float = 10.0
    yaw_error_sigma_deg: float = 0.0
    yaw_offset_deg: float = 0.0

    @property
    def ideal(self) -> bool:
        """No lag and no estimate error at all."""
        return replace(self, name="ideal") == IDEAL


IDEAL = VehicleModel()

#: Calibrated against the recordings in ``../shared/sitl/flights`` with the metrics of
#: ``tests/recordings.py`` (docs/stub-vehicles.md has the table); tests/test_vehicle_presets.py
#: checks each against the recorded figures.
PRESETS: dict[str, VehicleModel] = {
    "ideal": IDEAL,
    # PX4 main (2026), SIH quadrotor, no RC, default parameters, 1 m/s flights. The true
    # velocity follows what the autopilot wants (setpoint less its velocity error) with
    # 0.6-0.9 s; no acceleration limit showed (peaks 0.9-2.2 m/s^2 scale with speed);
    # velocity error 0.20 m/s per axis, e-folding 2-3 s, no fixed bias (means scatter in
    # sign); position error 0.22 m per axis, lasting the whole flight; yaw -9.5..+6.4 deg.
    "px4_sih": VehicleModel("px4_sih", velocity_tau_s=0.75, max_accel_m_s2=3.0,
                            vel_error_sigma_m_s=0.20, vel_error_tau_s=3.0,
                            pos_error_sigma_m=0.22, pos_error_tau_s=30.0,
                            yaw_error_sigma_deg=7.0),
    # ArduCopter (master, July 2025) SITL, --model +, copter.parm: lag 0.43 s after a 0.2 s
    # dead time, acceleration limit 2.25 m/s^2 (the 2 m/s flight), a velocity
    # estimate 0.023 m/s off its own position track in every flight (on the ground too),
    # position within 1-2 cm, yaw +1.5 deg in every flight.
    "arducopter": VehicleModel("arducopter", velocity_tau_s=0.43, max_accel_m_s2=2.25,
                               dead_time_s=0.2,
                               vel_bias_ne_m_s=(-0.015, 0.018), pos_error_sigma_m=0.01,
                               pos_error_tau_s=10.0, yaw_offset_deg=1.5),
}

#: the longest dead time a vehicle may have, s
MAX_DEAD_TIME_S = 1.0

#: the fields ``sim.vehicle`` may override, with their bounds (lo, hi), for the loader
OVERRIDABLE = tuple(f.name for f in fields(VehicleModel) if f.name != "name")


class Estimator:
    """The estimate errors of one flight.

    Parameters
    ----------
    model : VehicleModel
    seed : int
        Seeds every draw: the same seed gives the same flight.
    """

    __slots__ = ("model", "_rng", "e_v", "e_p", "yaw_error_rad", "_noise")

    def __init__(self, model: VehicleModel, seed: int = 0):
        self.model = model
        self._rng = random.Random(f"estimator-{seed}")
        g = self._rng.gauss
        m = model
        self.e_v = [g(0.0, m.vel_error_sigma_m_s) if m.vel_error_sigma_m_s else 0.0
                    for _ in range(2)]
        self.e_p = [g(0.0, m.pos_error_sigma_m) if m.pos_error_sigma_m else 0.0
                    for _ in range(2)]
        self.yaw_error_rad = math.radians(m.yaw_offset_deg + (
            g(0.0, m.yaw_error_sigma_deg) if m.yaw_error_sigma_deg else 0.0))
        self._noise = (0.0, 0.0)

    def step(self, dt_s: float) -> None:
        """Advance the Gauss-Markov errors by ``dt_s`` (exact discretisation)."""
        m, g = self.model, self._rng.gauss
        for err, sigma, tau in ((self.e_v, m.vel_error_sigma_m_s, m.vel_error_tau_s),
                                (self.e_p, m.pos_error_sigma_m, m.pos_error_tau_s)):
            if sigma:
                phi = math.exp(-dt_s / tau)
                k = sigma * math.sqrt(1.0 - phi * phi)
                err[0] = err[0] * phi + k * g(0.0, 1.0)
                err[1] = err[1] * phi + k * g(0.0, 1.0)

    def sample_noise(self) -> None:
        """A new white-noise draw on the reported velocity (once per telemetry sample)."""
        s = self.model.vel_noise_sigma_m_s
        if s:
            self._noise = (self._rng.gauss(0.0, s), self._rng.gauss(0.0, s))

    def velocity_error_ne(self) -> tuple[float, float]:
        """e_v, the error the controller flies (bias + Gauss-Markov), m/s north, east."""
        b = self.model.vel_bias_ne_m_s
        return b[0] + self.e_v[0], b[1] + self.e_v[1]

    def position(self, true_ned_m) -> tuple[float, float, float]:
        """The estimated position, NED m (the altitude is taken as true)."""
        return true_ned_m[0] + self.e_p[0], true_ned_m[1] + self.e_p[1], true_ned_m[2]

    def velocity(self, true_ned_m_s) -> tuple[float, float, float]:
        """The reported velocity: true + e_v + the sample's white noise, NED m/s."""
        en, ee = self.velocity_error_ne()
        return (true_ned_m_s[0] + en + self._noise[0], true_ned_m_s[1] + ee + self._noise[1],
                true_ned_m_s[2])

    def yaw(self, true_yaw_rad: float) -> float:
        """The estimated yaw, rad, wrapped to [-pi, pi)."""
        return (true_yaw_rad + self.yaw_error_rad + math.pi) % (2.0 * math.pi) - math.pi


def model_from(node, path: str = "sim.vehicle") -> VehicleModel:
    """``sim.vehicle``: a preset name, or ``{preset: NAME, FIELD: VALUE, ...}``.

    Raises
    ------
    ValueError
        ``(key_path, problem)`` as its args, for the loader to report.
    """
    if node is None:
        return IDEAL
    if isinstance(node, str):
        node = {"preset": node}
    if not isinstance(node, dict):
        raise ValueError(path, "must be a preset name or a mapping with preset")
    name = node.get("preset", "ideal")
    if name not in PRESETS:
        raise ValueError(f"{path}.preset", f"must be one of {', '.join(PRESETS)}")
    changes = {}
    for key, value in node.items():
        if key == "preset":
            continue
        if key not in OVERRIDABLE:
            raise ValueError(f"{path}.{key}", f"unknown key (allowed: preset, "
                             f"{', '.join(OVERRIDABLE)})")
        if key == "vel_bias_ne_m_s":
            ok = (isinstance(value, list) and len(value) == 2
                  and all(isinstance(v, int | float) and not isinstance(v, bool)
                          and math.isfinite(v) and abs(v) <= 10.0 for v in value))
            if not ok:
                raise ValueError(f"{path}.{key}", "must be [north, east] in m/s, each within 10")
            changes[key] = (float(value[0]), float(value[1]))
            continue
        ok = (isinstance(value, int | float) and not isinstance(value, bool)
              and (math.isfinite(value) or (key == "max_accel_m_s2" and value == math.inf))
              and (value >= 0.0 or key == "yaw_offset_deg"))
        if not ok or (key.endswith("_tau_s") and key != "velocity_tau_s" and value <= 0.0) or (
                key == "max_accel_m_s2" and value <= 0.0) or (key == "dead_time_s"
                                                               and value > MAX_DEAD_TIME_S):
            raise ValueError(f"{path}.{key}", "must be a number >= 0 (yaw_offset_deg: any; "
                             "time constants of the errors and the acceleration limit > 0; "
                             f"dead_time_s at most {MAX_DEAD_TIME_S:g})")
        changes[key] = float(value)
    return replace(PRESETS[name], **changes)
