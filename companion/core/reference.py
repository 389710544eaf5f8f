# Charter: the scalar reference of the Monte Carlo tools: one flight of the model in
# companion.core.flight_model, flown by the companion's own guidance objects (SequentialPN,
# TrackHold, VelocityBias, velocity_setpoint_ned) in a plain Python loop. It is what the
# batch simulator must reproduce, flight by flight. Pure: draws in, a record out.
"""One flight of the flight model, in plain Python, with the real guidance core."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.core.flight_model import (
    HOLD_GAIN_1_S,
    MAX_XY_SPEED_M_S,
    Dispersion,
    FlightModel,
    FlightParams,
    SampleDraws,
    dropout_probability,
    lag_step,
    noise_sigma_rad,
    rest_times,
)
from companion.core.geometry import wrap_pi
from companion.core.guidance import (
    COURSE_MIN_SPEED_FRACTION,
    BearingSample,
    EventKind,
    Phase,
    SequentialPN,
    held_course_rad,
    velocity_setpoint_ned,
)
from companion.core.track import BIAS_WINDOW_S, TrackHold, VelocityBias, reference_start

#: how a flight ends (the names of ``run``'s outcomes where there is one)
OUTCOMES = ("completed", "beacon_skipped", "too_close", "sensor_lost", "corner_too_sharp",
            "timeout")


@dataclass(slots=True)
class FlightRecord:
    """How one flight went.

    Attributes
    ----------
    outcome : str
        One of :data:`OUTCOMES`.
    end_t_s : float
        Time from guidance start to the tick the flight ended, s.
    final_clearance_m, final_heading_rad : float
        The truth at that tick: distance from the beacon line, and the course over ground
        in the nearest piece's wall frame.
    min_clearance_m : float
        The least clearance at any tick of the flight.
    segments : int
        Segments begun.
    switches : list of (t_s, from_place, to_place, north_m, east_m, alpha_rad)
        Every segment switch and the completion (to_place None), with the vehicle's
        position and the commanded heading at that tick.
    track : list of (north_m, east_m)
        The position at every tick (only when asked for).
    """

    outcome: str = "timeout"
    end_t_s: float = math.nan
    final_clearance_m: float = math.nan
    final_heading_rad: float = math.nan
    min_clearance_m: float = math.inf
    segments: int = 0
    switches: list = field(default_factory=list)
    track: list = field(default_factory=list)


class CachedDraws:
    """A :class:`SampleDraws` whose samples can be read again, by any flight's row (for the
    reference loop, which flies one flight at a time through the same numbers)."""

    def __init__(self, draws: SampleDraws):
        self._draws = draws
        self._cache: list = []

    def row(self, i: int):
        """A function j -> (normals, uniforms) of flight ``i`` (each per slot, or None)."""
        def at(j: int):
            while len(self._cache) <= j:
                z, u = self._draws.at(len(self._cache))
                self._cache.append((None if z is None else z.copy(),
                                    None if u is None else u.copy()))
            z, u = self._cache[j]
            return (None if z is None else z[:, i], None if u is None else u[:, i])
        return at


def _heading(model: FlightModel, n: float, e: float, vn: float, ve: float, yaw: float):
    clearance, piece = model.line.nearest(n, e)
    course = math.atan2(ve, vn) if math.hypot(vn, ve) > 1e-6 else yaw
    return clearance, wrap_pi(model.side * (model.frames[piece].azimuth_rad - course))


def fly_reference(model: FlightModel, disp: Dispersion, params: FlightParams, i: int,
                  draw, keep_track: bool = False) -> FlightRecord:
    """Fly flight ``i`` of ``params``.

    Parameters
    ----------
    model, disp : FlightModel, Dispersion
    params : FlightParams
    i : int
        The flight's row.
    draw : callable
        j -> (normals, uniforms) of camera sample ``j`` for this flight (see
        :meth:`CachedDraws.row`).
    keep_track : bool
        Keep the position at every tick.
    """
    rec = FlightRecord()
    h = model.tick_s / model.substeps
    sigma_n = noise_sigma_rad(model, disp)
    p_drop = dropout_probability(model, disp)
    bn, be, failed = params.beacon_n_m[i], params.beacon_e_m[i], params.failed[i]
    n_b, slots = model.n_beacons, model.window
    range2 = model.sensor_range_m ** 2
    bias, latency = float(params.bias_rad[i]), float(params.latency_s[i])
    tau, lag, gain = float(params.tau_s[i]), float(params.yaw_lag_s[i]), float(params.speed_gain[i])
    wind = (float(params.wind_n_m_s[i]), float(params.wind_e_m_s[i]))
    e_v, q_v = (float(x) for x in lag_step(tau, model.tick_s))       # a tick
    e_y, q_y = (float(x) for x in lag_step(lag, model.tick_s))
    e_vh, q_vh = (float(x) for x in lag_step(tau, h))                # a physics step
    e_yh, q_yh = (float(x) for x in lag_step(lag, h))
    failures = dict(model.failures)

    core = SequentialPN(model.frames[0], range(n_b), model.sigma_max_rad,
                        frames=model.beacon_frames if model.cornered else None,
                        yaw_gain_1_s=model.yaw_gain_1_s, beacon_timeout_s=model.beacon_timeout_s,
                        course_ki_1_s=model.course_ki_1_s, initial_alpha_rad=model.alpha_1i_rad,
                        course_steps_rad=model.course_steps_rad or None,
                        skip_steps_rad={(a, b): x for a, b, x in model.skip_steps_rad},
                        after_skip_steps_rad={(a, b): x
                                              for a, b, x in model.after_skip_steps_rad})
    start = (float(params.start_n_m[i]), float(params.start_e_m[i]))
    track = TrackHold(model.track_gain_1_s, model.track_ki_1_s2, start_ne_m=reference_start(
        model.frames[0], model.alpha_1i_rad, model.start_ne_m, start))
    vbias = VelocityBias(model.bias_window_s or BIAS_WINDOW_S)
    for t_rest in rest_times(model):       # the hover before guidance: the window is full
        vbias.feed(t_rest, start, (0.0, 0.0))

    pos = list(start)
    vel = [0.0, 0.0]                   # the vehicle's own (through the air)
    yaw, rate = float(params.yaw0_rad[i]), 0.0
    queue: list = []                   # (deliver_t, t_measured, bearings) not yet delivered
    current = None                     # (stamp, bearings): the newest sample that arrived

    def measure(j: int, t_meas: float) -> None:
        if any(a <= t_meas < b for a, b in model.blackouts):
            return
        z, u = draw(j)
        first = core.active_beacon or 0        # nothing before the active beacon
        anchor = first if model.sliding else 0  # slot s is place anchor + s
        out = {}
        for s in range(first - anchor, slots):
            q = anchor + s
            if q >= n_b:
                break
            dn, de = bn[q] - pos[0], be[q] - pos[1]
            if dn * dn + de * de > range2 or failed[q] or (q in failures
                                                           and t_meas >= failures[q]):
                continue
            b = (math.atan2(de, dn) - yaw + math.pi) % (2.0 * math.pi) - math.pi + bias
            if not abs(b) < model.sensor_fov_rad:
                continue
            if u is not None and float(u[s]) < p_drop:
                continue
            if z is not None:
                b += sigma_n * float(z[s])
            out[q] = float(b)
        if out:
            queue.append((t_meas + latency, t_meas, out))

    def move(cn, ce, r_cmd, dt, e_v, q_v, e_y, q_y, rate, yaw):
        """The vehicle over dt with a constant command (exact: see lag_step)."""
        sp = math.hypot(cn, ce)
        if sp > MAX_XY_SPEED_M_S:
            cn, ce = cn * MAX_XY_SPEED_M_S / sp, ce * MAX_XY_SPEED_M_S / sp
        cn, ce = cn * gain, ce * gain
        pos[0] += cn * dt + (vel[0] - cn) * q_v + wind[0] * dt
        pos[1] += ce * dt + (vel[1] - ce) * q_v + wind[1] * dt
        vel[0], vel[1] = cn + (vel[0] - cn) * e_v, ce + (vel[1] - ce) * e_v
        r_c = max(-model.max_yaw_rate_rad_s, min(model.max_yaw_rate_rad_s, r_cmd))
        yaw = (yaw + (r_c * dt + (rate - r_c) * q_y) + math.pi) % (2.0 * math.pi) - math.pi
        return r_c + (rate - r_c) * e_y, yaw

    measure(0, model.first_sample_t_s(latency))
    j = 0
    stage, since, hold_ne = "guide", 0.0, None
    setpoint = (0.0, 0.0)
    yaw_cmd = 0.0
    k = 0
    while True:
        t = k * model.tick_s
        while queue and queue[0][0] <= t + 1e-9:
            _due, stamp, bearings = queue.pop(0)
            current = (stamp, bearings)
        ground = (vel[0] + wind[0], vel[1] + wind[1])
        vbias.feed(t, (pos[0], pos[1]), ground)
        clearance, heading = _heading(model, pos[0], pos[1], ground[0], ground[1], yaw)
        rec.min_clearance_m = min(rec.min_clearance_m, clearance)
        if keep_track:
            rec.track.append((pos[0], pos[1]))
        end = None
        if stage == "hold":
            if current is not None and t - current[0] <= model.sensor_timeout_s:
                stage = "guide"
            elif t - since > model.hold_max_s:
                end = "sensor_lost"
        if stage == "guide" and end is None:
            if clearance < model.min_clearance_m:
                end = "too_close"
            elif current is None or t - current[0] > model.sensor_timeout_s:
                stage, since, hold_ne = "hold", t, (pos[0], pos[1])
            else:
                speed = math.hypot(*ground)
                course_meas = (math.atan2(ground[1], ground[0])
                               if speed >= COURSE_MIN_SPEED_FRACTION * model.speed_m_s else None)
                yaw_now = wrap_pi(yaw + rate * 0.0)
                cmd = core.step(BearingSample(t, yaw_now, current[1], course_meas))
                for ev in cmd.events:
                    if ev.kind in (EventKind.SEGMENT_SWITCH, EventKind.COMPLETE):
                        rec.switches.append((t, ev.from_beacon, ev.to_beacon, pos[0], pos[1],
                                             cmd.alpha_rad))
                rec.segments = cmd.segment
                if cmd.done:
                    end = ("beacon_skipped" if any(seen for _p, seen in core.skipped)
                           else "completed")
                elif cmd.phase is Phase.HALTED:
                    end = "corner_too_sharp"
                else:
                    course = track.step(t, held_course_rad(cmd.course_rad, cmd.course_rate_rad_s,
                                                           model.tick_s, cmd.course_step_rad,
                                                           cmd.step_late_s),
                                        model.speed_m_s, t, (pos[0], pos[1]))
                    vn, ve = velocity_setpoint_ned(course, cmd.course_rate_rad_s,
                                                   model.speed_m_s, model.lead_tau_s)
                    if model.bias_window_s > 0.0:
                        b_n, b_e = vbias.estimate()
                        vn, ve = vn + b_n, ve + b_e
                    setpoint, yaw_cmd = (vn, ve), cmd.yaw_rate_rad_s
        if end is None and t >= model.max_time_s:
            end = "timeout"
        if end is not None:
            rec.outcome, rec.end_t_s = end, t
            rec.final_clearance_m, rec.final_heading_rad = clearance, heading
            return rec
        # --- the vehicle, until the next tick ---
        if stage == "hold":        # the stub's position loop, at its physics rate
            for _ in range(model.substeps):
                cn, ce = ((hold_ne[0] - pos[0]) * HOLD_GAIN_1_S,
                          (hold_ne[1] - pos[1]) * HOLD_GAIN_1_S)
                rate, yaw = move(cn, ce, 0.0, h, e_vh, q_vh, e_yh, q_yh, rate, yaw)
        else:
            rate, yaw = move(*setpoint, yaw_cmd, model.tick_s, e_v, q_v, e_y, q_y, rate, yaw)
        if (k + 1) % model.sensor_ticks == 0:
            j += 1
            measure(j, (k + 1) * model.tick_s)
        k += 1


def fly_references(model: FlightModel, disp: Dispersion, params: FlightParams,
                   draws: SampleDraws, keep_track: bool = False) -> list[FlightRecord]:
    """Every flight of ``params`` through :func:`fly_reference`, one after another."""
    cached = CachedDraws(draws)
    return [fly_reference(model, disp, params, i, cached.row(i), keep_track)
            for i in range(len(params))]


def as_arrays(records) -> dict[str, np.ndarray]:
    """The per-flight figures of ``records`` as arrays (the batch simulator's keys)."""
    return {"outcome": np.array([OUTCOMES.index(r.outcome) for r in records]),
            "end_t_s": np.array([r.end_t_s for r in records]),
            "final_clearance_m": np.array([r.final_clearance_m for r in records]),
            "final_heading_rad": np.array([r.final_heading_rad for r in records]),
            "min_clearance_m": np.array([r.min_clearance_m for r in records]),
            "segments": np.array([r.segments for r in records])}
