# Charter: the batch simulator: the flight model of companion.core.flight_model for many
# flights at once, as numpy arrays, step for step the loop of companion.core.reference
# (and so of SequentialPN, TrackHold, VelocityBias and the velocity setpoint's lead). Pure:
# draws in, per-flight results out.
"""N flights at once.

Every operation of the scalar loop is done here on arrays, in the same order, so that each
flight comes out as :func:`companion.core.reference.fly_reference` flies it (the tests hold
them to 1e-9). Flights that end are taken out of the arrays from time to time, so a batch
costs what its live flights cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.corners import switch_step_rad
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
from companion.core.geometry import PIECE_CELL_M, PIECE_REACH_M, PIECE_TIE_M
from companion.core.guidance import (
    COURSE_MIN_SPEED_FRACTION,
    HALF_PI,
    MAX_COURSE_CORRECTION_RAD,
    MAX_COURSE_DT_S,
    held_course_rad,
)
from companion.core.reference import OUTCOMES
from companion.core.track import (
    BIAS_WINDOW_S,
    MAX_BIAS_M_S,
    MAX_INTEGRAL_M_S,
    MAX_TRACK_CORRECTION_RAD,
    reference_start,
)

PI, TWO_PI = math.pi, 2.0 * math.pi
# the core's phases (companion.core.guidance.Phase), as small integers
READY, TRACKING, COASTING, SEARCHING, COMPLETE, HALTED = range(6)
# the flight loop's stages
GUIDE, HOLD = 0, 1
#: the rate filter's time constant (SequentialPN's default, as the flight loop builds it)
RATE_FILTER_TAU_S = 0.05
#: compact the arrays when this share of their flights has ended
COMPACT_SHARE = 0.2
#: a broken line of more pieces than this is searched through its grid (see _Line)
GRID_MIN_PIECES = 6
OUTCOME = {name: k for k, name in enumerate(OUTCOMES)}
#: the core's state (the last two are only read)
CORE_KEYS = ("phase", "index", "segment", "gain", "alpha_ki", "theta_ki", "alpha",
             "last_seen", "next_seen", "next2_seen", "first_t", "az", "seen", "skipped_seen",
             "passed", "look", "look_t", "prev_t",
             "bf_t", "bf_yaw", "bf_p1", "bf_b1", "bf_p2", "bf_b2", "step_course", "step_late",
             "cur_b", "cur_anchor")
#: the camera's ring of samples: (depth, flights, ...) arrays
BUFFERS = ("buf_t", "buf_tm", "buf_anchor", "buf_b", "buf_full")


def _wrap(a):
    """a wrapped into [-pi, pi), as Python's (a + pi) % (2 pi) - pi: ``a`` itself when
    every value is inside already (the usual case; Python's expression may differ from it
    in the last bit), else to the last bit, for a + pi in (-2 pi, 4 pi) with two masked
    adds instead of a modulo (a quarter of the cost), beyond with the modulo. ``a`` must be
    the caller's own (a fresh array)."""
    lo = np.fmin.reduce(a, axis=None, initial=math.inf)            # nan: skipped
    hi = np.fmax.reduce(a, axis=None, initial=-math.inf)
    if lo >= -PI and hi < PI:
        return a
    x = a + PI
    lo, hi = lo + PI, hi + PI
    if not (lo > -TWO_PI and hi < 2.0 * TWO_PI):
        return x % TWO_PI - PI
    if hi >= TWO_PI:                    # (most calls wrap nothing: no masked pass)
        np.subtract(x, TWO_PI, out=x, where=x >= TWO_PI)
    if lo < 0.0:
        np.add(x, TWO_PI, out=x, where=x < 0.0)
    x -= PI
    return x


#: the largest turn whose cosine and sine _turned carries over by its Taylor series (to d^6
#: and d^7: truncated by under 2e-17); a larger one (a corner, a fast turn, the first) is
#: worked out with numpy's cosine and sine
TURN_SERIES_MAX_RAD = 0.03


def _turned(angle, c, s, d):
    """The cosine and sine of ``angle``, which is an angle of cosine ``c`` and sine ``s``
    turned by ``d`` (arrays): by the rotation through d, its cosine and sine from their
    series, at a third of numpy's cost for the small turns of a tick; exactly where
    ``|d|`` is larger than :data:`TURN_SERIES_MAX_RAD` (or not finite). Equal to ~1e-16
    a step (the carried pair drifts by as much in a flight: far under the 1e-9 the batch is
    held to)."""
    d2 = d * d
    cd = ((d2 * (-1.0 / 720.0) + 1.0 / 24.0) * d2 - 0.5) * d2 + 1.0
    sd = (((d2 * (-1.0 / 5040.0) + 1.0 / 120.0) * d2 - 1.0 / 6.0) * d2 + 1.0) * d
    c_new = c * cd - s * sd
    s_new = s * cd + c * sd
    with np.errstate(invalid="ignore"):
        big = ~(np.abs(d) <= TURN_SERIES_MAX_RAD)
    if big.any():
        c_new[big] = np.cos(angle[big])
        s_new[big] = np.sin(angle[big])
    return c_new, s_new


def _at(a, place, rows):
    """a[place, rows] for a (places, flights) array and rows = arange(flights): as one
    take on the flat array (half the cost of the fancy index)."""
    return a.reshape(-1).take(place * a.shape[-1] + rows)


@dataclass
class BatchResult:
    """Per-flight results (arrays of n), as :func:`companion.core.reference.as_arrays`,
    plus, when asked for, each flight's switches and the tracks of the first flights."""

    outcome: np.ndarray
    end_t_s: np.ndarray
    final_clearance_m: np.ndarray
    final_heading_rad: np.ndarray
    min_clearance_m: np.ndarray
    segments: np.ndarray
    switches: list | None = None      # per flight: [(t, from, to, n, e, alpha), ...]
    #: per kept flight: array (ticks, 6) of t, north, east, ground velocity north and east,
    #: and the active beacon's place (-1 before the first) at every tick
    tracks: list | None = None


class _Line:
    """BrokenLine.nearest on arrays: clearance and the nearest piece's azimuth. With more
    pieces than :data:`GRID_MIN_PIECES`, each flight tries only the pieces its grid cell
    lists (the line's own grid: the same pieces, in the same order, as the scalar
    ``BrokenLine.nearest``), and the flights nearer no piece than ``PIECE_REACH_M`` every
    piece: the cost follows the cell, not the line's length."""

    def __init__(self, model: FlightModel):
        line = model.line
        self.side = model.side
        self.pieces = [(f.origin_ned_m[0], f.origin_ned_m[1], math.cos(f.azimuth_rad),
                        math.sin(f.azimuth_rad), f.azimuth_rad, lo, hi)
                       for f, (lo, hi) in zip(line.frames, line.bounds, strict=True)]
        self.grid = None
        if len(self.pieces) > GRID_MIN_PIECES:
            cells = line._cells
            i0 = min(i for i, _ in cells)
            j0 = min(j for _, j in cells)
            shape = (max(i for i, _ in cells) - i0 + 1, max(j for _, j in cells) - j0 + 1)
            k = max(len(line._unbounded), *(len(v) for v in cells.values()))
            table = np.full(shape + (k,), -1)
            table[:, :, :len(line._unbounded)] = line._unbounded     # a cell not listed
            for (i, j), near in cells.items():
                table[i - i0, j - j0] = -1
                table[i - i0, j - j0, :len(near)] = near
            cols = np.array(self.pieces).T          # (7, pieces): n0, e0, un, ue, az, lo, hi
            self.grid = (i0, j0, table, cols, np.array(line._unbounded + (-1,) * (
                k - len(line._unbounded))))

    def nearest(self, n, e):
        if len(self.pieces) == 1 and self.pieces[0][5:] == (-math.inf, math.inf):
            n0, e0, un, ue, az, _lo, _hi = self.pieces[0]      # one straight wall
            d = self.side * (ue * (n - n0) - un * (e - e0))
            return np.where(np.isnan(d), math.inf, d), np.full(n.shape, az)
        if self.grid is None:
            return self._scan(n, e)
        i0, j0, table, (n0, e0, un, ue, az_p, lo_p, hi_p), unbounded = self.grid
        s, last = self.side, len(self.pieces) - 1
        ci = np.floor(n / PIECE_CELL_M).astype(int) - i0
        cj = np.floor(e / PIECE_CELL_M).astype(int) - j0
        on = (ci >= 0) & (ci < table.shape[0]) & (cj >= 0) & (cj < table.shape[1])
        cand = np.where(on[:, None], table[np.clip(ci, 0, table.shape[0] - 1),
                                           np.clip(cj, 0, table.shape[1] - 1)], unbounded)
        best = np.full(n.shape, math.inf)
        az = np.full(n.shape, self.pieces[0][4])
        for k in range(table.shape[2]):
            p = cand[:, k]
            valid = p >= 0
            p = np.maximum(p, 0)
            rn, re = n - n0[p], e - e0[p]
            x, y = un[p] * rn + ue[p] * re, s * (ue[p] * rn - un[p] * re)
            lo, hi = lo_p[p], hi_p[p]
            below = x < lo
            q = np.where(below, p - 1, p + 1)
            has_q = (q >= 0) & (q <= last)
            q = np.clip(q, 0, last)
            y_q = s * (ue[q] * (n - n0[q]) - un[q] * (e - e0[q]))
            with np.errstate(invalid="ignore"):
                d_out = np.copysign(np.hypot(x - np.where(below, lo, hi), y),
                                    np.where(has_q, np.maximum(y, y_q), y))
            d = np.where((lo <= x) & (x <= hi), y, d_out)
            closer = valid & (np.abs(d) < np.abs(best) - PIECE_TIE_M)
            best = np.where(closer, d, best)
            az = np.where(closer, az_p[p], az)
        far = ~(np.abs(best) <= PIECE_REACH_M)
        if far.any():                       # nearer no piece than the reach: every piece
            best[far], az[far] = self._scan(n[far], e[far])
        return best, az

    def _scan(self, n, e):
        s = self.side
        xy = []
        for n0, e0, un, ue, _a, _lo, _hi in self.pieces:
            rn, re = n - n0, e - e0
            xy.append((un * rn + ue * re, s * (ue * rn - un * re)))
        best = np.full(n.shape, math.inf)
        az = np.full(n.shape, self.pieces[0][4])
        last = len(self.pieces) - 1
        for p, ((x, y), (*_, a, lo, hi)) in enumerate(zip(xy, self.pieces, strict=True)):
            if lo == -math.inf and hi == math.inf:
                d = y
            else:
                inside = (lo <= x) & (x <= hi)
                below = x < lo
                q_y = np.where(below, xy[p - 1][1] if p > 0 else y,
                               xy[p + 1][1] if p < last else y)
                end = np.where(below, lo, hi)
                d_out = np.copysign(np.hypot(x - end, y), np.maximum(y, q_y))
                if p == 0:          # no piece before: below its start, the sign is its own
                    d_out = np.where(below, np.copysign(np.hypot(x - end, y), y), d_out)
                if p == last:
                    d_out = np.where(~below, np.copysign(np.hypot(x - end, y), y), d_out)
                d = np.where(inside, y, d_out)
            closer = np.abs(d) < np.abs(best) - PIECE_TIE_M
            best = np.where(closer, d, best)
            az = np.where(closer, a, az)
        return best, az


def fly_batch(model: FlightModel, disp: Dispersion, params: FlightParams, draws: SampleDraws,
              record: bool = False, keep_tracks: int = 0) -> BatchResult:
    """Fly every flight of ``params``.

    Parameters
    ----------
    model, disp : FlightModel, Dispersion
    params : FlightParams
        n flights.
    draws : SampleDraws
        Their camera draws (rows in the order of ``params``).
    record : bool
        Keep every flight's switches (time, places, position and heading).
    keep_tracks : int
        Keep the position at every tick of the first this many flights.
    """
    _warm_allocator()
    return _Batch(model, disp, params, draws, record, keep_tracks).run()


#: the block :func:`_warm_allocator` takes and gives back, bytes
WARM_BLOCK_BYTES = 16 << 20


def _warm_allocator() -> None:
    """Take and give back one large block. glibc's malloc maps every block over its mmap
    threshold afresh (128 KB in a new process) and raises the threshold to the size of a
    mapped block when it is freed, the trim threshold to twice that. Until then a batch's
    temporaries (400 KB a (5, 10,000) array) are mapped or trimmed and faulted in again
    every tick: in a fresh process, until the first draw batch (13 MB) was freed, 64
    samples in, some 35,000 page faults and 0.2-0.3 s of 10,000 flights. With this, the
    heap serves them from the first tick (and keeps up to 32 MB free). Elsewhere: a
    no-op."""
    np.empty(WARM_BLOCK_BYTES, dtype=np.uint8)


class _Batch:
    def __init__(self, model, disp, params, draws, record, keep_tracks):
        self.m, self.draws, self.record = model, draws, record
        n = len(params)
        self.n_all = self.n = n
        self.ended = np.zeros(n, dtype=bool)
        self.out = {k: np.full(n, np.nan) for k in ("end_t_s", "final_clearance_m",
                                                    "final_heading_rad", "min_clearance_m")}
        self.out["outcome"] = np.full(n, OUTCOME["timeout"])
        self.out["segments"] = np.zeros(n, dtype=int)
        self.switches = [[] for _ in range(n)] if record else None
        self.keep = min(keep_tracks, n)
        self.tracks = [[] for _ in range(self.keep)]
        self.line = _Line(model)
        self.sigma_n = noise_sigma_rad(model, disp)
        self.p_drop = dropout_probability(model, disp)
        self.sigma_n64 = np.float64(self.sigma_n)
        b = model.n_beacons
        self.n_b, self.w = b, model.window
        self.slot = np.arange(self.w)
        self.h = model.tick_s / model.substeps
        fail_t = np.full(b, np.inf)
        for place, t in dict(model.failures).items():
            fail_t[place] = t
        self.fail_t = fail_t
        self.az_place = np.array([f.azimuth_rad for f in model.beacon_frames])
        self.steps = model.course_steps_rad or (0.0,) * b        # by place, rad
        self.skip_steps = {(p, q): x for p, q, x in model.skip_steps_rad}
        self.after_steps = {(p, q): x for p, q, x in model.after_skip_steps_rad}
        self.step_place = np.array(self.steps, dtype=float)
        self.any_steps = bool(np.any(self.step_place != 0.0))
        self.any_failures = bool(model.failures)       # a beacon that fails at a time
        self.zero_anchor = np.zeros(n, dtype=int)
        self.cornered = model.cornered
        self.tan_track_max = math.tan(MAX_TRACK_CORRECTION_RAD)

        s = {}                                     # the state, one array per quantity
        s["id"] = np.arange(n)
        # beacon-by-flight arrays are (beacons or slots, flights): the flight axis is last in
        # every array of the state, and the camera's arithmetic runs on contiguous rows
        s["bn"], s["be"] = params.beacon_n_m.T.copy(), params.beacon_e_m.T.copy()
        s["failed"] = params.failed.T.copy()
        s["bias"], s["lat"] = params.bias_rad.astype(float), params.latency_s.astype(float)
        s["tau"], s["lag"] = params.tau_s.astype(float), params.yaw_lag_s.astype(float)
        s["gain_v"] = params.speed_gain.astype(float)
        s["wn"], s["we"] = params.wind_n_m_s.astype(float), params.wind_e_m_s.astype(float)
        s["e_v"], s["q_v"] = lag_step(s["tau"], model.tick_s)
        s["e_y"], s["q_y"] = lag_step(s["lag"], model.tick_s)
        s["e_vh"], s["q_vh"] = lag_step(s["tau"], self.h)
        s["e_yh"], s["q_yh"] = lag_step(s["lag"], self.h)
        s["pn"], s["pe"] = params.start_n_m.astype(float), params.start_e_m.astype(float)
        s["vn"], s["ve"] = np.zeros(n), np.zeros(n)
        s["yaw"], s["rate"] = params.yaw0_rad.astype(float), np.zeros(n)
        s["cy"], s["sy"] = np.cos(s["yaw"]), np.sin(s["yaw"])      # carried (see _turned)
        # the core (SequentialPN)
        nan = np.full(n, np.nan)
        s["phase"] = np.full(n, READY)
        s["index"] = np.full(n, -1)
        s["segment"] = np.zeros(n, dtype=int)
        for k in ("gain", "alpha_ki", "theta_ki", "alpha", "last_seen", "prev_t",
                  "prev_course", "course_t", "next_seen", "next2_seen", "first_t",
                  "look", "look_t"):
            s[k] = nan.copy()
        # the sample before (SequentialPN._before): its time and yaw, and the bearings of
        # the next beacon and (while that one was never in view) the one after, by place
        s["bf_t"], s["bf_yaw"] = nan.copy(), nan.copy()
        s["bf_p1"], s["bf_p2"] = np.full(n, -1), np.full(n, -1)
        s["bf_b1"], s["bf_b2"] = nan.copy(), nan.copy()
        s["rate_ff"], s["course_fix"] = np.zeros(n), np.zeros(n)
        # at this tick's switch found late with a step of the course: the course's step and
        # how late (GuidanceCommand.course_step_rad, step_late_s); 0 elsewhere
        s["step_course"], s["step_late"] = np.zeros(n), np.zeros(n)
        self.stepped_late = False
        s["az"] = np.full(n, model.frames[0].azimuth_rad)
        s["seen"] = np.zeros((b, n), dtype=bool)     # ever in view (see _core)
        s["skipped_seen"] = np.zeros(n, dtype=bool)
        s["passed"] = np.full(n, -1)                 # the place the last switch passed over
        # the cross-track hold (TrackHold, started by track.reference_start)
        s["ref_n"], s["ref_e"] = reference_start(model.frames[0], model.alpha_1i_rad,
                                                 model.start_ne_m, (s["pn"], s["pe"]))
        s["ref_t"] = nan.copy()
        s["tvn"], s["tve"] = np.zeros(n), np.zeros(n)
        s["terr"], s["tint"] = np.zeros(n), np.zeros(n)
        s["tpos_t"] = np.full(n, -np.inf)
        # the course flown the last tick, and its cosine and sine (carried, see _turned)
        s["c_prev"], s["cc"], s["sc"] = nan.copy(), nan.copy(), nan.copy()
        # the flight loop
        s["stage"] = np.full(n, GUIDE)
        s["since"] = np.zeros(n)
        s["hold_n"], s["hold_e"] = np.zeros(n), np.zeros(n)
        s["sp_n"], s["sp_e"], s["yaw_cmd"] = np.zeros(n), np.zeros(n), np.zeros(n)
        s["min_cl"] = np.full(n, np.inf)
        # the camera: samples measured, not yet delivered (a ring), and the one in hand
        depth = int(math.ceil((float(np.max(s["lat"], initial=0.0)) + 1e-9)
                              / (model.sensor_ticks * model.tick_s))) + 2
        self.depth = depth
        # every bearing the camera can report is ahead of the vehicle (see _measure)
        self.narrow_fov = model.sensor_fov_rad + float(np.max(np.abs(s["bias"]), initial=0.0)
                                                       ) < HALF_PI - 1e-6
        if self.narrow_fov:     # the field of view as bounds on right / ahead (see _measure)
            s["tan_hi"] = np.tan(model.sensor_fov_rad - s["bias"])
            s["tan_lo"] = -np.tan(model.sensor_fov_rad + s["bias"])
        # a dropout is u < p_drop in float64; for a float32 u, as u < the least float32 at
        # or above p_drop (exactly the same test, in float32)
        p32 = np.float32(self.p_drop)
        self.p_drop32 = p32 if float(p32) >= self.p_drop else np.nextafter(p32, np.float32(2))
        s["buf_t"] = np.full((depth, n), np.inf)
        s["buf_tm"] = np.full((depth, n), np.inf)
        s["buf_anchor"] = np.zeros((depth, n), dtype=int)
        s["buf_b"] = np.full((depth, self.w, n), np.nan)
        s["buf_full"] = np.zeros((depth, n), dtype=bool)
        s["next_j"] = np.zeros(n, dtype=int)
        s["cur_t"] = np.full(n, -np.inf)           # the sample in hand: its time (none: -inf)
        s["cur_anchor"] = np.zeros(n, dtype=int)
        s["cur_b"] = np.full((self.w, n), np.nan)
        s["has_cur"] = np.zeros(n, dtype=bool)
        self.s = s
        self.places_at = None                      # see _places_at
        # the bounding box of the beacons from each place on, over every flight: north low,
        # high, east low, high (see _all_in_range)
        box = [s["bn"].min(axis=1, initial=np.inf), s["bn"].max(axis=1, initial=-np.inf),
               s["be"].min(axis=1, initial=np.inf), s["be"].max(axis=1, initial=-np.inf)]
        box = [np.minimum.accumulate(x[::-1])[::-1] if k % 2 == 0 else
               np.maximum.accumulate(x[::-1])[::-1] for k, x in enumerate(box)]
        self.beacon_box = [tuple(float(x[p]) for x in box) for p in range(b)] + [
            (math.inf, -math.inf, math.inf, -math.inf)]
        self.any_dead = bool(s["failed"].any())      # a beacon failed from the start
        self.windy = bool(np.any(s["wn"]) or np.any(s["we"]))
        self.same_latency = bool(n) and float(s["lat"].min()) == float(s["lat"].max())
        self.next_j = 0
        # the velocity bias (VelocityBias): every flight is fed at the same times, so the
        # window is the same for all; its samples are a ring of columns
        self.vb_w = model.bias_window_s or BIAS_WINDOW_S
        self.vb_t: list[float] = []
        self.vb_cols: list = []                    # per sample: (n, e, v_n dt, v_e dt)
        s["vb_sn"], s["vb_se"] = np.zeros(n), np.zeros(n)
        self.ff = model.bias_window_s > 0.0
        for t_rest in rest_times(model):
            self._vb_feed(t_rest, s["pn"], s["pe"], np.zeros(n), np.zeros(n))
        self.j = 0                                 # the last sample measured
        self._measure(0, np.array([model.first_sample_t_s(x) for x in s["lat"]]))

    # --- helpers on the state -------------------------------------------------------
    def _compact(self) -> None:
        keep = ~self.ended
        s = self.s
        for k, v in s.items():                 # the flight axis is last in every array
            s[k] = v[..., keep]
        self.vb_cols = [tuple(c[keep] for c in col) for col in self.vb_cols]
        self.n = int(keep.sum())
        self.ended = np.zeros(self.n, dtype=bool)
        self.places_at = None

    def _vb_feed(self, t, pn, pe, vn, ve) -> None:
        """VelocityBias.feed for every flight at time t."""
        s = self.s
        dt = t - self.vb_t[-1] if self.vb_t else 0.0
        dn, de = vn * dt, ve * dt
        self.vb_t.append(t)
        self.vb_cols.append((pn.copy(), pe.copy(), dn, de))
        s["vb_sn"] = s["vb_sn"] + dn
        s["vb_se"] = s["vb_se"] + de
        while len(self.vb_t) > 2 and t - self.vb_t[1] >= self.vb_w:
            self.vb_t.pop(0)
            self.vb_cols.pop(0)
            first = self.vb_cols[0]
            s["vb_sn"] = s["vb_sn"] - first[2]
            s["vb_se"] = s["vb_se"] - first[3]

    def _vb_estimate(self):
        q_t = self.vb_t
        n = self.n
        if len(q_t) < 2 or q_t[-1] - q_t[0] < 0.5 * self.vb_w:
            return np.zeros(n), np.zeros(n)
        first, last = self.vb_cols[0], self.vb_cols[-1]
        span = q_t[-1] - q_t[0]
        bn = (self.s["vb_sn"] - (last[0] - first[0])) / span
        be = (self.s["vb_se"] - (last[1] - first[1])) / span
        if not np.any(bn * bn + be * be > MAX_BIAS_M_S ** 2 * (1.0 - 1e-9)):
            return bn, be                   # none near the limit (a cheap test first)
        size = np.hypot(bn, be)
        big = size > MAX_BIAS_M_S
        if big.any():
            size = np.where(big, size, 1.0)
            bn = np.where(big, bn * MAX_BIAS_M_S / size, bn)
            be = np.where(big, be * MAX_BIAS_M_S / size, be)
        return bn, be

    def _measure(self, j: int, t_meas) -> None:
        """Camera sample j of every live flight, taken now (t_meas: scalar or per flight)."""
        m, s = self.m, self.s
        n = self.n
        slot = j % self.depth
        t_arr = np.broadcast_to(np.asarray(t_meas, dtype=float), (n,))
        z, u = self.draws.at(j)
        lo = 0
        if m.sliding:
            anchor = np.maximum(s["index"], 0)
            places = anchor + self.slot[:, None]
            inside = places < self.n_b
            pc = np.minimum(places, self.n_b - 1)
            cols = np.arange(n)
            bn, be, failed, fail_t = s["bn"][pc, cols], s["be"][pc, cols], s["failed"][
                pc, cols], self.fail_t[pc]
        else:                   # slot = place; only from the first live flight's active one
            anchor = self.zero_anchor[:n]
            lo = max(int(s["index"].min(initial=0)), 0)
            inside = self.slot[lo:, None] >= s["index"]
            bn, be, failed, fail_t = (s["bn"][lo:], s["be"][lo:], s["failed"][lo:],
                                      self.fail_t[lo:, None])
            if u is not None:
                u = u[lo:]
            if z is not None:
                z = z[lo:]
        dn = bn - s["pn"]
        de = be - s["pe"]
        ok = inside & ~failed if self.any_dead else inside      # (inside: a fresh mask)
        if not self._all_in_range(lo):
            ok &= ~(dn * dn + de * de > m.sensor_range_m ** 2)
        if self.any_failures:
            ok &= ~(t_arr >= fail_t)
        # the bearing, wrap(atan2(de, dn) - yaw), as the angle of the line of sight in the
        # body frame: already wrapped, and (a field of view narrower than a right angle)
        # an arctan, under half an arctan2's cost; equal to ~1e-15 rad
        c, sn = s["cy"], s["sy"]                # cos and sin of the yaw
        ahead = dn * c
        ahead += de * sn
        right = de * c
        right -= dn * sn
        ids = None if self.n == self.n_all else s["id"]       # compacted: by id
        if u is not None:                       # the dropout: u < p_drop (see __init__)
            ok &= (u if ids is None else u[:, ids]) >= self.p_drop32
        if m.blackouts:
            blind = np.zeros(n, dtype=bool)
            for a, bb in m.blackouts:
                blind |= (a <= t_arr) & (t_arr < bb)
            ok &= ~blind
        s["buf_t"][slot] = t_arr + s["lat"]       # when it arrives
        s["buf_tm"][slot] = t_arr                 # when it was taken
        s["buf_anchor"][slot] = anchor
        buf = s["buf_b"][slot]
        buf[:lo] = np.nan
        b = buf[lo:]
        if self.narrow_fov:                 # what is not ahead is not in view
            ok &= ahead > 0.0
            with np.errstate(divide="ignore", invalid="ignore"):
                x = np.divide(right, ahead, out=right)
            # |atan(x) + bias| < fov as bounds on x (equal but for the last bit), so that
            # the arctan is taken only of what is kept: the others stay nan
            ok &= x < s["tan_hi"]
            ok &= x > s["tan_lo"]
            b.fill(np.nan)
            np.arctan(x, out=b, where=ok)
            b += s["bias"]
        else:
            np.arctan2(right, ahead, out=b)
            b += s["bias"]
            ok &= np.abs(b) < m.sensor_fov_rad
            np.copyto(b, np.nan, where=~ok)
        if z is not None:
            b += np.multiply(z if ids is None else z[:, ids], self.sigma_n64)   # in float64
        s["buf_full"][slot] = ok.any(axis=0)

    def _all_in_range(self, lo: int) -> bool:
        """Is every beacon from place ``lo`` in the sensor's range of every live flight
        (so the range test can be skipped)? From the bounding boxes of the beacons (as
        surveyed, each place over the flights) and of the flights' positions."""
        s = self.s
        pn, pe = s["pn"], s["pe"]
        if not len(pn):
            return True
        bn_lo, bn_hi, be_lo, be_hi = self.beacon_box[lo]
        far_n = max(bn_hi - float(pn.min()), float(pn.max()) - bn_lo)
        far_e = max(be_hi - float(pe.min()), float(pe.max()) - be_lo)
        # with room for the rounding of the test itself
        return (far_n * far_n + far_e * far_e) * (1.0 + 1e-9) < self.m.sensor_range_m ** 2

    def _deliver(self, t: float) -> None:
        s = self.s
        if self.same_latency:            # every flight's samples arrive at the same ticks
            while self.next_j <= self.j:
                slot = self.next_j % self.depth
                if not s["buf_t"][slot, 0] <= t + 1e-9:
                    return
                take = s["buf_full"][slot]
                where = True if take.all() else take      # the usual case: a plain copy
                np.copyto(s["cur_t"], s["buf_tm"][slot], where=where)
                if self.m.sliding:              # (else every anchor is place 0)
                    np.copyto(s["cur_anchor"], s["buf_anchor"][slot], where=where)
                if where is True:           # the sample's own row of the ring (it is not
                    s["cur_b"] = s["buf_b"][slot]     # written again before it is replaced)
                else:
                    self._own_cur_b()
                    np.copyto(s["cur_b"], s["buf_b"][slot], where=where)
                s["has_cur"] |= take
                self.next_j += 1
            return
        cols = np.arange(self.n)
        while True:
            slot = s["next_j"] % self.depth
            due = (s["next_j"] <= self.j) & (s["buf_t"][slot, cols] <= t + 1e-9)
            if not due.any():
                return
            take = due & s["buf_full"][slot, cols]
            if take.any():
                sl = slot[take]
                ct = cols[take]
                s["cur_t"][take] = s["buf_tm"][sl, ct]
                s["cur_anchor"][take] = s["buf_anchor"][sl, ct]
                self._own_cur_b()
                s["cur_b"][:, take] = s["buf_b"][sl, :, ct].T
                s["has_cur"][take] = True
            s["next_j"] = s["next_j"] + due

    def _own_cur_b(self) -> None:
        """The sample in hand as an array of its own (not a row of the ring), before it
        is written in place."""
        s = self.s
        if np.may_share_memory(s["cur_b"], s["buf_b"]):
            s["cur_b"] = s["cur_b"].copy()

    # --- the core, on the flights in g -------------------------------------------------
    def _acquire(self, g, start, t, yaw, inview, places, b_all, events, cross=None):
        """SequentialPN._acquire for the flights in g (bool), from places ``start``;
        ``cross``: at a switch the look angle found past sigma_max, (mask, t0, look0,
        alpha0, look1) as SequentialPN._cross (see _crossing). Returns (acquired, halted) masks."""
        s, m = self.s, self.m
        cand = inview & (places >= start) & g
        has = cand.any(axis=0)
        first = np.argmax(cand, axis=0)
        rows = np.arange(self.n)
        i = s["cur_anchor"] + first
        b = b_all[first, rows]
        wait = g & (start == s["index"] + 1) & (
            (t - s["next_seen"] <= m.beacon_timeout_s)
            | ((s["index"] < 0) & (t - s["first_t"] <= m.beacon_timeout_s)))   # the first
        # the one after a next beacon never seen, in view lately: waited for too
        wait2 = g & (start == s["index"] + 1) & (t - s["next2_seen"] <= m.beacon_timeout_s)
        ok = has & ~(wait & (i > start)) & ~(wait2 & (i > start + 1))
        halted = np.zeros(self.n, dtype=bool)
        side = m.side
        alpha_old = s["alpha"]      # the old frames' headings (for _crossing)
        step = None                 # the course's step at this switch, rad
        if (self.cornered or self.any_steps) and ok.any():
            place = np.minimum(i, self.n_b - 1)
            a_new = self.az_place[place]
            turn = ok & (a_new != s["az"])
            if turn.any():
                theta_c = _wrap(side * (a_new - yaw - b))
                fine = (theta_c > -HALF_PI) & (theta_c < 0.0) & (side * b > 0.0)
                halted = turn & ~fine
                s["index"] = np.where(halted, i, s["index"])
                s["phase"] = np.where(halted, HALTED, s["phase"])
                ok = ok & ~halted
                turn = turn & ~halted
            # the course's step at the switch (those of beacons passed over too)
            step = np.where(ok, self.step_place[place], 0.0)
            for r in np.nonzero(ok & (i > start))[0]:
                step[r] = switch_step_rad(self.steps, self.skip_steps, int(start[r]), int(i[r]))
            if self.after_steps:            # after a switch that passed over one beacon
                for r in np.nonzero(ok & (i == start) & (s["passed"] >= 0))[0]:
                    step[r] = switch_step_rad(self.steps, self.skip_steps, int(start[r]),
                                              int(i[r]), self.after_steps, int(s["passed"][r]))
            move = ok & (turn | (step != 0.0))
            if move.any():
                # as companion.core.corners.switch_heading_rad
                a_to = np.where(move, a_new, s["az"])
                s["alpha"] = np.where(move, _wrap(s["alpha"] + side * _wrap(a_to - s["az"])
                                                  - step), s["alpha"])
                s["az"] = a_to
        if not ok.any():
            return ok, halted
        theta = _wrap(side * (s["az"] - yaw - b))
        for r in np.nonzero(ok & (i > start))[0]:          # beacons passed over (rare)
            if s["seen"][start[r]:i[r], r].any():
                s["skipped_seen"][r] = True
        alpha_ki, theta_ki = s["alpha"], theta
        if cross is not None:
            alpha_ki, theta_ki, late = self._crossing(ok, i, theta, alpha_old, cross, t)
            if step is not None and late is not None:
                owed = late * (step != 0.0) > 0.0
                if owed.any():
                    s["step_course"] = np.where(owed, side * step, s["step_course"])
                    s["step_late"] = np.where(owed, late, s["step_late"])
                    self.stepped_late = True
        s["passed"] = np.where(ok, np.where(i == start + 1, start, -1), s["passed"])
        s["index"] = np.where(ok, i, s["index"])
        s["segment"] = s["segment"] + ok
        s["alpha_ki"] = np.where(ok, alpha_ki, s["alpha_ki"])
        s["theta_ki"] = np.where(ok, theta_ki, s["theta_ki"])
        with np.errstate(divide="ignore", invalid="ignore"):
            gain = -alpha_ki / (-HALF_PI - theta_ki)                    # eq. 9
            s["gain"] = np.where(ok, gain, s["gain"])
            s["alpha"] = np.where(ok, alpha_ki + gain * (theta - theta_ki), s["alpha"])
        s["last_seen"] = np.where(ok, t, s["last_seen"])
        s["next_seen"] = np.where(ok, np.nan, s["next_seen"])
        s["next2_seen"] = np.where(ok, np.nan, s["next2_seen"])
        s["phase"] = np.where(ok, TRACKING, s["phase"])
        return ok, halted

    def _crossing(self, ok, i, theta, alpha_old, cross, t):
        """SequentialPN._crossing for the flights acquiring place ``i`` (theta: its line
        of sight now; alpha_old: the heading before a corner's or a step's change of it):
        (alpha_ki, theta_ki), interpolated to where the look angle reached sigma_max where
        the sample before holds beacon ``i``, else this sample's; and how long before ``t``
        that was (0 where not interpolated; None: nowhere)."""
        s, m = self.s, self.m
        mask, t0, look0, alpha0, look1 = cross
        b0 = np.where(i == s["bf_p1"], s["bf_b1"], np.where(i == s["bf_p2"], s["bf_b2"],
                                                              np.nan))
        use = ok & mask & (s["bf_t"] == t0) & ~np.isnan(b0)
        alpha = s["alpha"]
        if not use.any():
            return alpha, theta, None
        with np.errstate(invalid="ignore", divide="ignore"):
            f = (look1 - m.sigma_max_rad) / (look1 - look0)
            theta0 = _wrap(m.side * (s["az"] - s["bf_yaw"] - b0))
            alpha_c = alpha - f * (alpha_old - alpha0)
            theta_c = theta - f * _wrap(theta - theta0)
        return (np.where(use, alpha_c, alpha), np.where(use, theta_c, theta),
                np.where(use, f * (t - t0), 0.0))

    def _advance(self, g, t, yaw, inview, places, b_all, events, cross=None) -> None:
        s = self.s
        last = g & (s["index"] == self.n_b - 1)
        s["phase"] = np.where(last, COMPLETE, s["phase"])
        events.append(("complete", last, s["index"].copy()))
        rest = g & ~last
        if rest.any():
            prev = s["index"].copy()
            ok, halted = self._acquire(rest, s["index"] + 1, t, yaw, inview, places, b_all,
                                       events, cross)
            events.append(("switch", ok, prev))
            s["phase"] = np.where(rest & ~ok & ~halted, SEARCHING, s["phase"])

    def _core(self, g, t, yaw, course_meas):
        """SequentialPN.step for the flights in g; returns (flown, yaw_rate, events). The
        flights that only track (the active beacon seen, inside the field of view) take a
        short path on the whole arrays; the rest (a start, a switch, a beacon missing, a
        search) the full one, on their own rows."""
        s, m = self.s, self.m
        side, sig = m.side, m.sigma_max_rad
        events: list = []
        b_all = s["cur_b"]
        with np.errstate(invalid="ignore"):
            inview = np.abs(b_all) < sig           # |side b|; nan: False
        index = s["index"]
        if m.sliding:
            rows = np.arange(self.n)
            nxt = index + 1
            # the next beacon never in view (before this sample): the one after it is
            # tracked too
            unseen = (nxt < self.n_b) & ~_at(s["seen"], np.minimum(nxt, self.n_b - 1), rows)
            places = s["cur_anchor"] + self.slot[:, None]
            upd = g & inview & (places > index)
            if upd.any():
                c, r = np.nonzero(upd)
                s["seen"][places[c, r], r] = True
                hit = (upd & (places == nxt)).any(axis=0)
                np.copyto(s["next_seen"], t, where=hit)       # (rare: in place)
                hit2 = unseen & (upd & (places == nxt + 1)).any(axis=0)
                np.copyto(s["next2_seen"], t, where=hit2)
            k_act = index - s["cur_anchor"]
            in_win = (k_act >= 0) & (k_act < self.w)
            b_act = _at(b_all, np.clip(k_act, 0, self.w - 1), rows)
            if not in_win.all():
                b_act[~in_win] = np.nan
            ahead = []                          # SequentialPN.step's ahead: next, after
            for k, has in ((k_act + 1, nxt < self.n_b), (k_act + 2, unseen & (nxt + 1 < self.n_b))):
                inside = has & (k >= 0) & (k < self.w)
                ahead.append((np.where(inside, index + (k - k_act), -1),
                              np.where(inside, _at(b_all, np.clip(k, 0, self.w - 1), rows),
                                       np.nan)))
        else:                                   # slot = place
            at = self._places_at()
            seen = s["seen"]
            unseen = at["has_nxt"] & ~seen.reshape(-1).take(at["nxt"])     # (see above)
            # "ever in view" stands for SequentialPN's "in view while after the active
            # beacon": a beacon is only passed over while it is after the active one, and
            # the active beacon only moves on, so the two agree on every beacon passed over
            if (g | self.ended).all():
                np.logical_or(seen, inview, out=seen)
            else:
                np.logical_or(seen, inview, out=seen, where=g)
            flat = inview.reshape(-1)
            hit = g & at["has_nxt"] & flat.take(at["nxt"])
            np.copyto(s["next_seen"], t, where=hit)       # (rare: in place)
            hit2 = g & unseen & at["has_nxt2"] & flat.take(at["nxt2"])
            np.copyto(s["next2_seen"], t, where=hit2)
            b_act = b_all.reshape(-1).take(at["act"])
            if at["out_win"] is not None:
                b_act[at["out_win"]] = np.nan
            flat_b = b_all.reshape(-1)          # SequentialPN.step's ahead: next, after
            two = unseen & at["has_nxt2"]
            ahead = [(np.where(at["has_nxt"], index + 1, -1),
                      np.where(at["has_nxt"], flat_b.take(at["nxt"]), np.nan)),
                     (np.where(two, index + 2, -1),
                      np.where(two, flat_b.take(at["nxt2"]), np.nan))]
        phase0 = s["phase"]
        tracking = g & ((phase0 == TRACKING) | (phase0 == COASTING))
        absent = np.isnan(b_act)
        theta = _wrap(side * (s["az"] - yaw - b_act))
        alpha = s["alpha_ki"] + s["gain"] * (theta - s["theta_ki"])
        look = alpha - theta                                  # eq. 11
        with np.errstate(invalid="ignore"):
            steady = tracking & (look < sig)                  # (nan: absent, not steady)
        # the active beacon missing a while (a dropout): coast, the heading held
        coast = tracking & absent & ~(t - s["last_seen"] > m.beacon_timeout_s)
        if coast.any() or (steady & (phase0 == COASTING)).any():
            s["phase"] = np.where(steady, TRACKING, np.where(coast, COASTING, phase0))
        s["last_seen"] = np.where(steady, t, s["last_seen"])
        s["alpha"] = np.where(steady, alpha, s["alpha"])
        s["look"] = np.where(steady, look, s["look"])
        s["look_t"] = np.where(steady, t, s["look_t"])
        odd = g & ~steady & ~coast
        if odd.any():
            self._core_rows(np.nonzero(odd)[0], t, yaw, inview, events)
            self.places_at = None               # (their indices may have moved on)
        course = _wrap(s["az"] - side * s["alpha"])
        flown = course
        ph = s["phase"]
        tc = g & ((ph == TRACKING) | (ph == COASTING))
        if tc.any():
            last = np.where(s["course_t"] == s["course_t"], s["course_t"], s["prev_t"])
            dt = np.minimum(t - last, MAX_COURSE_DT_S)
            if m.course_ki_1_s:
                with np.errstate(invalid="ignore"):
                    upd = tc & ~np.isnan(course_meas) & (dt > 0.0)
                s["course_t"] = np.where(upd, t, s["course_t"])
                err = _wrap(s["prev_course"] - course_meas)
                fix = np.clip(s["course_fix"] + m.course_ki_1_s * dt * err,
                              -MAX_COURSE_CORRECTION_RAD, MAX_COURSE_CORRECTION_RAD)
                s["course_fix"] = np.where(upd, fix, s["course_fix"])
            flown = np.where(tc, _wrap(course + s["course_fix"]), course)
        # the yaw rate: the law's course rate, filtered, plus P on the yaw error
        dty = t - s["prev_t"]
        held = (ph == COMPLETE) | (ph == HALTED)
        with np.errstate(invalid="ignore"):
            upd = g & (dty > 0.0) & ~held
        pick = self._pick(upd)
        with np.errstate(invalid="ignore", divide="ignore"):
            raw = _wrap(course - s["prev_course"]) / dty
        s["rate_ff"] = pick(s["rate_ff"] + (raw - s["rate_ff"]) * (
            dty / (RATE_FILTER_TAU_S + dty)), s["rate_ff"])
        if (g & held).any():
            s["rate_ff"] = np.where(g & held, 0.0, s["rate_ff"])
        pick = self._pick(g)
        s["prev_t"] = pick(t, s["prev_t"])
        s["prev_course"] = pick(course, s["prev_course"])
        s["bf_t"] = pick(t, s["bf_t"])
        s["bf_yaw"] = pick(yaw, s["bf_yaw"])
        (p1, b1), (p2, b2) = ahead
        s["bf_p1"], s["bf_b1"] = pick(p1, s["bf_p1"]), pick(b1, s["bf_b1"])
        s["bf_p2"], s["bf_b2"] = pick(p2, s["bf_p2"]), pick(b2, s["bf_b2"])
        yaw_rate = s["rate_ff"] + m.yaw_gain_1_s * _wrap(course - yaw)
        return flown, yaw_rate, events

    def _core_rows(self, rows, t, yaw, inview, events) -> None:
        """The full SequentialPN.step (after the seen-bookkeeping) for the flights ``rows``:
        their state is taken out, stepped, and put back."""
        s = self.s
        full_s, full_n = s, self.n
        sub = {k: s[k][..., rows] for k in CORE_KEYS}
        self.s, self.n = sub, len(rows)
        sub_events: list = []
        try:
            self._core_full(t, yaw[rows], inview[:, rows], sub_events)
        finally:
            self.s, self.n = full_s, full_n
        for k in CORE_KEYS[:-2]:
            s[k][..., rows] = sub[k]
        for kind, mask, prev in sub_events:
            full_mask = np.zeros(full_n, dtype=bool)
            full_mask[rows] = mask
            full_prev = np.zeros(full_n, dtype=int)
            full_prev[rows] = prev
            events.append((kind, full_mask, full_prev))

    def _core_full(self, t, yaw, inview, events) -> None:
        s, m = self.s, self.m
        side, sig = m.side, m.sigma_max_rad
        g = np.ones(self.n, dtype=bool)
        b_all = s["cur_b"]
        places = s["cur_anchor"] + self.slot[:, None]
        phase0 = s["phase"].copy()
        seg0 = s["segment"].copy()
        ready = phase0 == READY
        if ready.any():
            s["alpha"] = np.where(ready, m.alpha_1i_rad, s["alpha"])
            s["first_t"] = np.where(ready, t, s["first_t"])
            ok, halted = self._acquire(ready, np.zeros(self.n, dtype=int), t, yaw, inview,
                                       places, b_all, events)
            s["phase"] = np.where(ready & ~ok & ~halted, SEARCHING, s["phase"])
        srch = phase0 == SEARCHING
        if srch.any():
            prev = s["index"].copy()
            ok, _halted = self._acquire(srch, s["index"] + 1, t, yaw, inview, places, b_all,
                                        events)
            events.append(("switch", ok, prev))
        ph = s["phase"]
        trk = g & ((ph == TRACKING) | (ph == COASTING))
        if trk.any():
            rows = np.arange(self.n)
            k_act = s["index"] - s["cur_anchor"]
            in_win = (k_act >= 0) & (k_act < self.w)
            b_act = np.where(in_win, b_all[np.clip(k_act, 0, self.w - 1), rows], np.nan)
            absent = trk & np.isnan(b_act)
            s["phase"] = np.where(absent & (ph == TRACKING), COASTING, s["phase"])
            lost = absent & (t - s["last_seen"] > m.beacon_timeout_s)
            present = trk & ~absent
            s["phase"] = np.where(present, TRACKING, s["phase"])
            s["last_seen"] = np.where(present, t, s["last_seen"])
            theta = _wrap(side * (s["az"] - yaw - b_act))
            alpha0, look0, t0 = s["alpha"], s["look"], s["look_t"]
            s["alpha"] = np.where(present, s["alpha_ki"] + s["gain"] * (theta - s["theta_ki"]),
                                  s["alpha"])
            look = s["alpha"] - theta                          # eq. 11
            s["look"] = np.where(present, look, s["look"])
            s["look_t"] = np.where(present, t, s["look_t"])
            with np.errstate(invalid="ignore"):
                reached = present & (look >= sig)
                # found past sigma_max, having been short of it at the sample before
                crossed = reached & (t0 == s["prev_t"]) & (look0 < sig)
            end = lost | reached
            if end.any():
                self._advance(end, t, yaw, inview, places, b_all, events,
                              (crossed, t0, look0, alpha0, look))
        # a beacon acquired at this sample: its look angle (SequentialPN.step, after events)
        acq = (s["segment"] != seg0) & (s["phase"] == TRACKING)
        if acq.any():
            rows = np.arange(self.n)
            k_act = np.clip(s["index"] - s["cur_anchor"], 0, self.w - 1)
            theta = _wrap(side * (s["az"] - yaw - b_all[k_act, rows]))
            s["look"] = np.where(acq, s["alpha"] - theta, s["look"])
            s["look_t"] = np.where(acq, t, s["look_t"])

    def _places_at(self):
        """With slot = place: the flat indices (as for _at) of each flight's active beacon,
        the next and the one after, and which flights have them; kept until an index
        changes (only on the full path, and when the arrays are compacted)."""
        if self.places_at is None:
            index, n, last = self.s["index"], self.n, self.n_b - 1
            rows = np.arange(n)
            out_win = (index < 0) | (index >= self.w)
            self.places_at = {
                "act": np.clip(index, 0, self.w - 1) * n + rows,
                "out_win": out_win if out_win.any() else None,
                "nxt": np.minimum(index + 1, last) * n + rows,
                "has_nxt": index + 1 <= last,
                "nxt2": np.minimum(index + 2, last) * n + rows,
                "has_nxt2": index + 2 <= last}
        return self.places_at

    def _pick(self, g):
        """np.where(g, new, old), or just new when g holds every live flight (what happens
        to the rows of ended flights does not matter: they are only waiting to be dropped)."""
        if (g | self.ended).all():
            return lambda new, old: np.broadcast_to(new, old.shape).copy() if np.ndim(
                new) == 0 else new
        return lambda new, old: np.where(g, new, old)

    def _track(self, g, t, course, pn, pe):
        """TrackHold.step for the flights in g (the position is the tick's own): the
        cosine and sine of the corrected course. A step with no time gone by (dt 0) and a
        position of this very tick (always newer than the last one used) make TrackHold's
        own tests true for every flight of g."""
        s, m = self.s, self.m
        pick = self._pick(g)
        first = g & np.isnan(s["ref_t"])
        if first.any():
            s["ref_t"] = np.where(first, t, s["ref_t"])
        dt = t - s["ref_t"]
        s["ref_n"] = pick(s["ref_n"] + s["tvn"] * dt, s["ref_n"])
        s["ref_e"] = pick(s["ref_e"] + s["tve"] * dt, s["ref_e"])
        s["ref_t"] = pick(t, s["ref_t"])
        c, sn = _turned(course, s["cc"], s["sc"], course - s["c_prev"])    # cos, sin
        s["cc"], s["sc"], s["c_prev"] = c, sn, course
        ref_n = s["ref_n"] + s["tvn"] * (t - s["ref_t"])
        ref_e = s["ref_e"] + s["tve"] * (t - s["ref_t"])
        dn, de = pn - ref_n, pe - ref_e
        along = dn * c + de * sn
        s["ref_n"] = pick(s["ref_n"] + along * c, s["ref_n"])
        s["ref_e"] = pick(s["ref_e"] + along * sn, s["ref_e"])
        s["terr"] = pick(-dn * sn + de * c, s["terr"])
        step_s = np.minimum(t - s["tpos_t"], 0.1)
        s["tint"] = pick(np.clip(s["tint"] + m.track_ki_1_s2 * s["terr"] * step_s,
                                 -MAX_INTEGRAL_M_S, MAX_INTEGRAL_M_S), s["tint"])
        s["tpos_t"] = pick(t, s["tpos_t"])
        s["tvn"] = pick(m.speed_m_s * c, s["tvn"])
        s["tve"] = pick(m.speed_m_s * sn, s["tve"])
        if not (m.track_gain_1_s > 0.0 or m.track_ki_1_s2 > 0.0) or m.speed_m_s <= 0.0:
            return c, sn
        # the course corrected by delta = -atan2(push, speed), at most the largest correction
        # either way, as its cosine and sine: those of the course turned by delta (no arctan2,
        # no second cosine and sine; equal to ~1e-16)
        push = m.track_gain_1_s * s["terr"] + s["tint"]
        v = m.speed_m_s
        hyp = np.sqrt(push * push + v * v)
        cos_d, sin_d = v / hyp, -push / hyp
        wide = np.abs(push) > v * self.tan_track_max
        if wide.any():
            cos_d[wide] = math.cos(MAX_TRACK_CORRECTION_RAD)
            sin_d[wide] = -np.copysign(math.sin(MAX_TRACK_CORRECTION_RAD), push[wide])
        return c * cos_d - sn * sin_d, sn * cos_d + c * sin_d

    # --- the loop -----------------------------------------------------------------------
    def _end(self, mask, name_or_codes, t, clearance, heading) -> None:
        if not mask.any():
            return
        s, out = self.s, self.out
        ids = s["id"][mask]
        codes = name_or_codes if isinstance(name_or_codes, np.ndarray) else np.full(
            self.n, OUTCOME[name_or_codes])
        out["outcome"][ids] = codes[mask]
        out["end_t_s"][ids] = t
        out["final_clearance_m"][ids] = clearance[mask]
        gn, ge, az_near = (x[mask] for x in heading)
        course = np.where(np.hypot(gn, ge) > 1e-6, np.arctan2(ge, gn), s["yaw"][mask])
        out["final_heading_rad"][ids] = _wrap(self.m.side * (az_near - course))
        out["min_clearance_m"][ids] = s["min_cl"][mask]
        out["segments"][ids] = s["segment"][mask]
        self.ended |= mask

    def run(self) -> BatchResult:
        m = self.m
        k = 0
        while self.n:
            s = self.s
            t = k * m.tick_s
            self._deliver(t)
            gn, ge = (s["vn"] + s["wn"], s["ve"] + s["we"]) if self.windy else (s["vn"], s["ve"])
            self._vb_feed(t, s["pn"], s["pe"], gn, ge)
            clearance, az_near = self.line.nearest(s["pn"], s["pe"])
            heading = (gn, ge, az_near)         # the heading, worked out for flights ending
            s["min_cl"] = np.minimum(s["min_cl"], clearance)
            if self.keep:
                live_kept = s["id"] < self.keep
                for r in np.nonzero(live_kept)[0]:
                    self.tracks[s["id"][r]].append((t, s["pn"][r], s["pe"][r], gn[r], ge[r],
                                                    s["index"][r]))
            fresh = s["has_cur"] & (t - s["cur_t"] <= m.sensor_timeout_s)
            hold = s["stage"] == HOLD
            if hold.any():
                self._end(hold & ~fresh & ~self.ended & (t - s["since"] > m.hold_max_s),
                          "sensor_lost", t, clearance, heading)
                np.copyto(s["stage"], GUIDE, where=hold & fresh)     # (rare: in place)
            guide = (s["stage"] == GUIDE) & ~self.ended
            close = guide & (clearance < m.min_clearance_m)
            self._end(close, "too_close", t, clearance, heading)
            guide &= ~close
            stale = guide & ~fresh
            if stale.any():
                np.copyto(s["stage"], HOLD, where=stale)
                np.copyto(s["since"], t, where=stale)
                np.copyto(s["hold_n"], s["pn"], where=stale)
                np.copyto(s["hold_e"], s["pe"], where=stale)
            g = guide & fresh
            if g.any():
                course_meas = None
                if m.course_ki_1_s:               # only the course loop reads it
                    speed = np.hypot(gn, ge)
                    course_meas = np.where(speed >= COURSE_MIN_SPEED_FRACTION * m.speed_m_s,
                                           np.arctan2(ge, gn), np.nan)
                yaw_now = _wrap(s["yaw"] + s["rate"] * 0.0)
                flown, yaw_rate, events = self._core(g, t, yaw_now, course_meas)
                if self.record:
                    self._record(events, t)
                ph = s["phase"]
                done = g & (ph == COMPLETE)
                self._end(done, np.where(s["skipped_seen"], OUTCOME["beacon_skipped"],
                                         OUTCOME["completed"]), t, clearance, heading)
                halted = g & (ph == HALTED)
                self._end(halted, "corner_too_sharp", t, clearance, heading)
                fly = g & ~done & ~halted
                if self.stepped_late:      # a switch found late with a step: made up
                    held = held_course_rad(flown, s["rate_ff"], m.tick_s, s["step_course"],
                                           s["step_late"])
                    s["step_course"], s["step_late"] = np.zeros(self.n), np.zeros(self.n)
                    self.stepped_late = False
                else:
                    held = held_course_rad(flown, s["rate_ff"], m.tick_s)
                c, sn = self._track(fly, t, held, s["pn"], s["pe"])
                lead = m.lead_tau_s * s["rate_ff"]
                vn = m.speed_m_s * (c - lead * sn)
                ve = m.speed_m_s * (sn + lead * c)
                if self.ff:
                    b_n, b_e = self._vb_estimate()
                    vn, ve = vn + b_n, ve + b_e
                pick = self._pick(fly)
                s["sp_n"] = pick(vn, s["sp_n"])
                s["sp_e"] = pick(ve, s["sp_e"])
                s["yaw_cmd"] = pick(yaw_rate, s["yaw_cmd"])
            self._end(~self.ended & (t >= m.max_time_s), "timeout", t, clearance, heading)
            if self.ended.all():
                break
            if self.ended.sum() > COMPACT_SHARE * self.n:
                self._compact()
            self._physics(k)
            k += 1
        return BatchResult(self.out["outcome"], self.out["end_t_s"],
                           self.out["final_clearance_m"], self.out["final_heading_rad"],
                           self.out["min_clearance_m"], self.out["segments"], self.switches,
                           [np.array(tr) for tr in self.tracks] if self.keep else None)

    def _record(self, events, t) -> None:
        s = self.s
        for kind, mask, prev in events:
            for r in np.nonzero(mask)[0]:
                to = None if kind == "complete" else int(s["index"][r])
                was = int(prev[r]) if prev[r] >= 0 else None    # the first, after a search
                self.switches[s["id"][r]].append((t, was, to, s["pn"][r], s["pe"][r],
                                                  s["alpha"][r]))

    def _physics(self, k: int) -> None:
        """The vehicle from tick k to k + 1, and the camera's sample at k + 1 if due."""
        m, s = self.m, self.s
        hold = s["stage"] == HOLD
        if hold.any():
            rows = np.nonzero(hold)[0]
            h = self.h
            for _ in range(m.substeps):
                cn = (s["hold_n"][rows] - s["pn"][rows]) * HOLD_GAIN_1_S
                ce = (s["hold_e"][rows] - s["pe"][rows]) * HOLD_GAIN_1_S
                self._move(rows, cn, ce, np.zeros(len(rows)), h, "h")
            fly = np.nonzero(~hold)[0]
            self._move(fly, s["sp_n"][fly], s["sp_e"][fly], s["yaw_cmd"][fly], m.tick_s, "")
        else:
            self._move(None, s["sp_n"], s["sp_e"], s["yaw_cmd"], m.tick_s, "")
        if (k + 1) % m.sensor_ticks == 0:
            self.j += 1
            self._measure(self.j, (k + 1) * m.tick_s)

    def _move(self, rows, cn, ce, r_cmd, dt, which) -> None:
        """The vehicle over dt with a constant command (reference.fly_reference's move), for
        the flights ``rows`` (None: all)."""
        s, m = self.s, self.m

        def get(key):
            return s[key] if rows is None else s[key][rows]

        fast = cn * cn + ce * ce > 143.0           # a cheap test first: rarely any
        if fast.any():
            sp = np.hypot(cn, ce)
            fast = sp > MAX_XY_SPEED_M_S
            cn = np.where(fast, cn * MAX_XY_SPEED_M_S / sp, cn)
            ce = np.where(fast, ce * MAX_XY_SPEED_M_S / sp, ce)
        gain = get("gain_v")
        cn, ce = cn * gain, ce * gain
        e_v, q_v, e_y, q_y = (get(x + which) for x in ("e_v", "q_v", "e_y", "q_y"))
        vn, ve = get("vn"), get("ve")
        pn = get("pn") + (cn * dt + (vn - cn) * q_v + get("wn") * dt)
        pe = get("pe") + (ce * dt + (ve - ce) * q_v + get("we") * dt)
        vn, ve = cn + (vn - cn) * e_v, ce + (ve - ce) * e_v
        r_c = np.clip(r_cmd, -m.max_yaw_rate_rad_s, m.max_yaw_rate_rad_s)
        rate = get("rate")
        turn = r_c * dt + (rate - r_c) * q_y
        yaw = _wrap(get("yaw") + turn)
        cy, sy = _turned(yaw, get("cy"), get("sy"), turn)
        rate = r_c + (rate - r_c) * e_y
        if rows is None:
            s["pn"], s["pe"], s["vn"], s["ve"], s["yaw"], s["rate"] = pn, pe, vn, ve, yaw, rate
            s["cy"], s["sy"] = cy, sy
        else:
            for key, v in (("pn", pn), ("pe", pe), ("vn", vn), ("ve", ve), ("yaw", yaw),
                           ("cy", cy), ("sy", sy),
                           ("rate", rate)):
                s[key][rows] = v
