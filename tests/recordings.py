# Recorded flights of real autopilots (PX4 SIH, ArduCopter SITL) read into FlightTraces, and the metrics
# the stub's vehicle presets are calibrated against; the metrics take any FlightTrace, the stub's included.
# Pure: numpy and the standard library only; nothing here imports the project or flies anything.
"""Recorded SITL flights as :class:`FlightTrace` and the metrics that compare them.

The recordings are those of ``/work/shared/sitl/flights`` (see its README): per PX4 folder
``truth.csv.gz`` (LOCAL_POSITION_NED, ATTITUDE, POSITION_TARGET_LOCAL_NED from a GCS link) and
``sih_truth.csv.gz`` (SIH's HIL_STATE_QUATERNION); per ArduPilot folder ``truth.csv.gz``
(LOCAL_POSITION_NED) and ``simstate.csv.gz`` (SITL's SIMSTATE). Every trace is put on the time base of
the autopilot's LOCAL_POSITION_NED samples, in autopilot seconds (``time_boot_ms / 1000``), the clock of
the companion's ``[t= ...]`` log lines.

Run ``python -m tests.recordings [FLIGHTS_DIR]`` from the project root for a table over all folders.
"""

from __future__ import annotations

import csv
import gzip
import math
import os
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FLIGHTS_DIR = Path(os.environ.get("SITL_FLIGHTS_DIR",
                                  Path(__file__).resolve().parents[2] / "shared" / "sitl" / "flights"))
"""Default root of the recordings (``px4_sih/*`` and ``ardupilot/*``); ``SITL_FLIGHTS_DIR`` overrides."""

EARTH_RADIUS_M = 6371000.0
"""Sphere radius for the flat-earth conversion of SIH's lat/lon (the PX4 analysis script's choice)."""


@dataclass(frozen=True)
class FlightTrace:
    """One flight on a common time base, horizontal quantities in the autopilot's local NED frame.

    Attributes
    ----------
    name : str
        Label for tables (e.g. ``"px4_sih/base3"``).
    t_s : ndarray, shape (N,)
        Sample times, autopilot seconds (PX4 / ArduPilot ``time_boot_ms / 1000``), increasing.
    pos_est_ne_m : ndarray, shape (N, 2)
        The autopilot's estimated position north, east (m).
    vel_est_ne_m_s : ndarray, shape (N, 2)
        The autopilot's estimated velocity north, east (m/s).
    sp_vel_ne_m_s : ndarray, shape (N, 2)
        Horizontal velocity setpoint in use (m/s); NaN where there is none or the horizontal setpoint is
        not a pure velocity setpoint; entirely NaN when not recorded.
    pos_true_ne_m, vel_true_ne_m_s : ndarray, shape (N, 2), or None
        The simulator's true position (m, about the pre-takeoff point) and velocity (m/s); None without
        truth; NaN outside the truth record.
    guide_t_s : tuple of float
        Start and end of the guided phase (autopilot s); every metric uses only this window.
    yaw_est_rad, yaw_true_rad : ndarray, shape (N,), or None
        The autopilot's yaw estimate and the simulator's true yaw (rad, NED, from north), where recorded.
    """

    name: str
    t_s: np.ndarray
    pos_est_ne_m: np.ndarray
    vel_est_ne_m_s: np.ndarray
    sp_vel_ne_m_s: np.ndarray
    pos_true_ne_m: np.ndarray | None
    vel_true_ne_m_s: np.ndarray | None
    guide_t_s: tuple[float, float]
    yaw_est_rad: np.ndarray | None = None
    yaw_true_rad: np.ndarray | None = None


# ---------------------------------------------------------------------------------------------------------
# reading


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a (gzipped) CSV file; rows may be longer than the header (PX4 ``PT`` rows)."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        return header, [r for r in reader if r]


def _num(s: str) -> float:
    """A CSV field as float; empty, ``None`` and ``nan`` give NaN."""
    try:
        return float(s)
    except ValueError:
        return math.nan


def guide_window_from_log(text: str) -> tuple[float, float]:
    """Start and end of the guided phase from a companion log (autopilot s).

    Start: the first ``guide:`` line. End: the first ``complete:``, ``end:`` or ``stopped:`` line after
    it; without one (the companion died), the last line with a time.

    Parameters
    ----------
    text : str
        The companion's log (``companion.log``).

    Returns
    -------
    tuple of float
        ``(start_s, end_s)``, the ``t=`` values, i.e. the autopilot's ATTITUDE ``time_boot_ms / 1000``.
    """
    start = end = last = None
    for m in re.finditer(r"^\[t=\s*([\d.]+) s\] (\w+):", text, flags=re.M):
        t, stage = float(m.group(1)), m.group(2)
        if start is None:
            if stage == "guide":
                start = t
            continue
        last = t
        if stage in ("complete", "end", "stopped"):
            end = t
            break
    if start is None:
        raise ValueError("no guide: line in the companion log")
    return start, end if end is not None else (last if last is not None else start)


def wall_to_boot(wall_s: np.ndarray, boot_s: np.ndarray, bin_s: float = 1.0) -> Callable:
    """Map from the recorder's wall clock to the autopilot's boot clock.

    The least-delayed samples define it: the lower envelope of ``wall - boot`` per ``bin_s`` of boot
    time (transport delay only adds), interpolated over boot time; this follows a simulator that runs
    slower than wall time (PX4 SIH: 1.6-2.5 %).

    Parameters
    ----------
    wall_s, boot_s : ndarray, shape (M,)
        Arrival wall time (s) and ``time_boot_ms / 1000`` (s) of the same messages.
    bin_s : float
        Envelope bin (s of boot time).

    Returns
    -------
    callable
        ``f(wall_s) -> boot_s`` (arrays), extrapolated at slope 1 beyond the ends.
    """
    off = wall_s - boot_s
    k = np.floor(boot_s / bin_s).astype(int)
    keys = np.unique(k)
    b = np.array([boot_s[k == j][np.argmin(off[k == j])] for j in keys])
    o = np.array([off[k == j].min() for j in keys])
    w = b + o

    def f(wall: np.ndarray) -> np.ndarray:
        wall = np.asarray(wall, dtype=float)
        out = np.interp(wall, w, b)
        out = np.where(wall < w[0], b[0] + wall - w[0], out)
        return np.where(wall > w[-1], b[-1] + wall - w[-1], out)

    return f


def _interp(t_src: np.ndarray, y_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of the columns of ``y_src`` (M, k) at ``t``; NaN outside ``t_src``."""
    y_src = y_src.reshape(len(t_src), -1)
    out = np.column_stack([np.interp(t, t_src, y_src[:, j]) for j in range(y_src.shape[1])])
    out[(t < t_src[0]) | (t > t_src[-1])] = np.nan
    return out


def _hold(t_src: np.ndarray, y_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The latest sample of ``y_src`` (M, k) at or before each ``t`` (zero-order hold); NaN before it."""
    i = np.searchsorted(t_src, t, side="right") - 1
    out = y_src[np.clip(i, 0, None)].astype(float)
    out[i < 0] = np.nan
    return out


def _interp_angle(t_src: np.ndarray, a_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Interpolated angle (rad), wrapped to [-pi, pi)."""
    a = _interp(t_src, np.unwrap(a_src), t)[:, 0]
    return wrap_rad(a)


def _unique_sorted(t: np.ndarray, *cols: np.ndarray) -> tuple[np.ndarray, ...]:
    """Sort by ``t`` and drop repeated times (the first of each is kept)."""
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    return (t[keep], *(c[order][keep] for c in cols))


def load_px4_flight(folder: str | Path) -> FlightTrace:
    """A PX4 SIH flight folder as a FlightTrace.

    Estimate: ``LPN`` rows of ``truth.csv.gz`` (the time base). Setpoint: ``PT`` rows
    (POSITION_TARGET_LOCAL_NED, held to the LPN times), used where its horizontal velocity is given and
    its horizontal position is not. Yaw estimate: ``ATT`` rows. Truth: ``sih_truth.csv.gz`` where present
    (lat/lon to metres about its first row, flat earth; cm/s to m/s; the quaternion's yaw), its wall
    time mapped to boot time with :func:`wall_to_boot` over the LPN rows.

    Parameters
    ----------
    folder : str or Path
        The flight folder (``companion.log``, ``truth.csv.gz``, optional ``sih_truth.csv.gz``).

    Returns
    -------
    FlightTrace
    """
    folder = Path(folder)
    header, rows = _read_rows(folder / "truth.csv.gz")
    col = {name: j for j, name in enumerate(header)}
    lpn = [r for r in rows if r[col["kind"]] == "LPN"]
    pt = [r for r in rows if r[col["kind"]] == "PT"]
    att = [r for r in rows if r[col["kind"]] == "ATT"]

    def arr(rs: list[list[str]], names: Sequence[str]) -> np.ndarray:
        return np.array([[_num(r[col[n]]) for n in names] for r in rs], dtype=float).reshape(len(rs), -1)

    lp = arr(lpn, ("wall_s", "time_boot_ms", "x", "y", "vx", "vy"))
    lp[:, 1] /= 1e3
    t, lp = _unique_sorted(lp[:, 1], lp)
    wall_lpn = lp[:, 0]

    # PT rows: the 12 header columns, then type_mask, frame, yaw, yaw_rate
    p = np.array([[_num(r[col["time_boot_ms"]]) / 1e3, _num(r[col["x"]]), _num(r[col["y"]]),
                   _num(r[col["vx"]]), _num(r[col["vy"]])] for r in pt], dtype=float).reshape(-1, 5)
    sp = np.full((len(t), 2), np.nan)
    if len(p):
        tp, p = _unique_sorted(p[:, 0], p)
        vel_only = np.isfinite(p[:, 3]) & np.isfinite(p[:, 4]) & np.isnan(p[:, 1]) & np.isnan(p[:, 2])
        sp = _hold(tp, np.where(vel_only[:, None], p[:, 3:5], np.nan), t)

    yaw_est = None
    if att:
        a = arr(att, ("time_boot_ms", "z"))
        ta, a = _unique_sorted(a[:, 0] / 1e3, a)
        yaw_est = _interp_angle(ta, a[:, 1], t)

    pos_true = vel_true = yaw_true = None
    sih_path = folder / "sih_truth.csv.gz"
    if sih_path.exists():
        sh, srows = _read_rows(sih_path)
        if srows:
            sc = {name: j for j, name in enumerate(sh)}
            s = np.array([[_num(r[sc[n]]) for n in ("wall_s", "lat_e7", "lon_e7", "vx_cms", "vy_cms",
                                                     "q0", "q1", "q2", "q3")] for r in srows])
            ts = wall_to_boot(wall_lpn, t)(s[:, 0])
            ts, s = _unique_sorted(ts, s)
            lat0, lon0 = np.radians(s[0, 1] * 1e-7), np.radians(s[0, 2] * 1e-7)
            north = (np.radians(s[:, 1] * 1e-7) - lat0) * EARTH_RADIUS_M
            east = (np.radians(s[:, 2] * 1e-7) - lon0) * EARTH_RADIUS_M * math.cos(lat0)
            pos_true = _interp(ts, np.column_stack([north, east]), t)
            vel_true = _interp(ts, s[:, 3:5] / 100.0, t)
            q0, q1, q2, q3 = s[:, 5], s[:, 6], s[:, 7], s[:, 8]
            yaw = np.arctan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
            yaw_true = _interp_angle(ts, yaw, t)

    guide = guide_window_from_log((folder / "companion.log").read_text(errors="replace"))
    return FlightTrace(name=f"{folder.parent.name}/{folder.name}", t_s=t, pos_est_ne_m=lp[:, 2:4],
                       vel_est_ne_m_s=lp[:, 4:6], sp_vel_ne_m_s=sp, pos_true_ne_m=pos_true,
                       vel_true_ne_m_s=vel_true, guide_t_s=guide, yaw_est_rad=yaw_est,
                       yaw_true_rad=yaw_true)


def slope_velocity(t_s: np.ndarray, pos_m: np.ndarray, window_s: float = 1.0) -> np.ndarray:
    """Velocity as the least-squares slope of position over a centred window.

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Sample times (s).
    pos_m : ndarray, shape (N, k)
        Positions (m); NaN rows are ignored.
    window_s : float
        Full width of the window (s); the slope of a line fitted to the samples within
        ``+-window_s / 2`` (quantised truth positions need about 1 s).

    Returns
    -------
    ndarray, shape (N, k)
        Velocity (m/s); NaN where the window holds fewer than 3 samples.
    """
    pos_m = pos_m.reshape(len(t_s), -1)
    ok = np.all(np.isfinite(pos_m), axis=1)
    tt, pp = t_s[ok], pos_m[ok]
    out = np.full(pos_m.shape, np.nan)
    lo = np.searchsorted(tt, t_s - window_s / 2, side="left")
    hi = np.searchsorted(tt, t_s + window_s / 2, side="right")
    for i in range(len(t_s)):
        if hi[i] - lo[i] < 3:
            continue
        x = tt[lo[i]:hi[i]] - tt[lo[i]:hi[i]].mean()
        y = pp[lo[i]:hi[i]]
        out[i] = x @ (y - y.mean(axis=0)) / (x @ x)
    return out


def load_ardupilot_flight(folder: str | Path, truth_vel_window_s: float = 1.0) -> FlightTrace:
    """An ArduCopter SITL flight folder as a FlightTrace.

    Estimate: ``truth.csv.gz`` (LOCAL_POSITION_NED, the time base) and its ``yaw_deg`` (the latest
    ATTITUDE). Truth: ``simstate.csv.gz`` (SIMSTATE ``north_m, east_m`` about the start, ``yaw_deg``). Its
    ``last_boot_ms`` is the stamp of the previous message that had one, up to one stream period stale, so
    its arrival wall time is mapped to boot time with :func:`wall_to_boot` over the LOCAL_POSITION_NED
    rows instead. True velocity: :func:`slope_velocity` of the true position (SIMSTATE's lat/lon are
    quantised to about 1 cm at 10 Hz). No setpoint is recorded: ``sp_vel_ne_m_s`` is all NaN.

    Parameters
    ----------
    folder : str or Path
        The flight folder (``companion.log``, ``truth.csv.gz``, ``simstate.csv.gz``).
    truth_vel_window_s : float
        Window of the true velocity's slope fit (s).

    Returns
    -------
    FlightTrace
    """
    folder = Path(folder)
    header, rows = _read_rows(folder / "truth.csv.gz")
    col = {name: j for j, name in enumerate(header)}
    a = np.array([[_num(r[col[n]]) for n in ("wall_s", "time_boot_ms", "x", "y", "vx", "vy", "yaw_deg")]
                  for r in rows])
    t, a = _unique_sorted(a[:, 1] / 1e3, a)

    pos_true = vel_true = yaw_true = None
    sim_path = folder / "simstate.csv.gz"
    if sim_path.exists():
        sh, srows = _read_rows(sim_path)
        sc = {name: j for j, name in enumerate(sh)}
        s = np.array([[_num(r[sc[n]]) for n in ("wall_s", "north_m", "east_m", "yaw_deg")] for r in srows])
        if len(s):
            ts, s = _unique_sorted(wall_to_boot(a[:, 0], t)(s[:, 0]), s)
            pos_true = _interp(ts, s[:, 1:3], t)
            vel_true = _interp(ts, slope_velocity(ts, s[:, 1:3], truth_vel_window_s), t)
            yaw_true = _interp_angle(ts, np.radians(s[:, 3]), t)

    guide = guide_window_from_log((folder / "companion.log").read_text(errors="replace"))
    return FlightTrace(name=f"{folder.parent.name}/{folder.name}", t_s=t, pos_est_ne_m=a[:, 2:4],
                       vel_est_ne_m_s=a[:, 4:6], sp_vel_ne_m_s=np.full((len(t), 2), np.nan),
                       pos_true_ne_m=pos_true, vel_true_ne_m_s=vel_true, guide_t_s=guide,
                       yaw_est_rad=np.radians(a[:, 6]), yaw_true_rad=yaw_true)


def load_flight(folder: str | Path) -> FlightTrace:
    """A flight folder of either autopilot (ArduPilot ones hold ``simstate.csv.gz``)."""
    folder = Path(folder)
    if (folder / "simstate.csv.gz").exists():
        return load_ardupilot_flight(folder)
    return load_px4_flight(folder)


# ---------------------------------------------------------------------------------------------------------
# metrics (guided window only)


def wrap_rad(a: np.ndarray) -> np.ndarray:
    """Angle wrapped to [-pi, pi) (rad)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def guided(tr: FlightTrace) -> np.ndarray:
    """Boolean mask, shape (N,), of the samples within ``tr.guide_t_s``."""
    return (tr.t_s >= tr.guide_t_s[0]) & (tr.t_s <= tr.guide_t_s[1])


def _rows_ok(*arrays: np.ndarray) -> np.ndarray:
    """Rows finite in every array."""
    return np.logical_and.reduce([np.all(np.isfinite(x.reshape(len(x), -1)), axis=1) for x in arrays])


def course_tracking_rms_deg(tr: FlightTrace) -> float:
    """RMS of course over ground (estimated velocity) minus setpoint course, deg.

    Over guided samples where both the estimated speed and the setpoint speed exceed half the median
    guided setpoint speed (the acceleration at the start and any hold are left out).

    Returns
    -------
    float
        RMS of the wrapped course difference (deg); NaN without a setpoint.
    """
    m = guided(tr) & _rows_ok(tr.sp_vel_ne_m_s, tr.vel_est_ne_m_s)
    if not m.any():
        return math.nan
    v, s = tr.vel_est_ne_m_s[m], tr.sp_vel_ne_m_s[m]
    vs, ss = np.hypot(v[:, 0], v[:, 1]), np.hypot(s[:, 0], s[:, 1])
    th = 0.5 * np.median(ss)
    k = (vs > th) & (ss > th)
    if not k.any():
        return math.nan
    d = wrap_rad(np.arctan2(v[k, 1], v[k, 0]) - np.arctan2(s[k, 1], s[k, 0]))
    return float(np.degrees(np.sqrt(np.mean(d**2))))


def _error(tr: FlightTrace, est: np.ndarray, true: np.ndarray | None) -> np.ndarray | None:
    """Guided, finite rows of ``est - true`` (M, 2), or None without truth."""
    if true is None:
        return None
    m = guided(tr) & _rows_ok(est, true)
    return (est - true)[m] if m.any() else None


def velocity_error_rms_m_s(tr: FlightTrace) -> float:
    """RMS horizontal magnitude of estimated minus true velocity (m/s); NaN without truth."""
    e = _error(tr, tr.vel_est_ne_m_s, tr.vel_true_ne_m_s)
    return math.nan if e is None else float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def velocity_error_mean_ne_m_s(tr: FlightTrace) -> np.ndarray:
    """Mean estimated minus true velocity north, east (m/s), shape (2,); NaN without truth."""
    e = _error(tr, tr.vel_est_ne_m_s, tr.vel_true_ne_m_s)
    return np.full(2, np.nan) if e is None else e.mean(axis=0)


def position_error_rms_m(tr: FlightTrace) -> float:
    """RMS horizontal magnitude of estimated minus true position (m); NaN without truth."""
    e = _error(tr, tr.pos_est_ne_m, tr.pos_true_ne_m)
    return math.nan if e is None else float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def position_error_mean_ne_m(tr: FlightTrace) -> np.ndarray:
    """Mean estimated minus true position north, east (m), shape (2,); NaN without truth."""
    e = _error(tr, tr.pos_est_ne_m, tr.pos_true_ne_m)
    return np.full(2, np.nan) if e is None else e.mean(axis=0)


def _track_minus_velocity(tr: FlightTrace, window_s: float) -> np.ndarray:
    """Guided rows of (window mean of estimated velocity) - (estimated position difference / window)."""
    t, p, v = tr.t_s, tr.pos_est_ne_m, tr.vel_est_ne_m_s
    ok = _rows_ok(p, v)
    t, p, v = t[ok], p[ok], v[ok]
    # integral of the estimated velocity (trapezoid), so that both sides average over the same window
    iv = np.vstack([np.zeros(2), np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None], axis=0)])
    g0, g1 = tr.guide_t_s
    tc = t[(t >= g0 + window_s / 2) & (t <= g1 - window_s / 2)]
    if len(tc) == 0:
        return np.empty((0, 2))
    lo, hi = tc - window_s / 2, tc + window_s / 2
    dp = _interp(t, p, hi) - _interp(t, p, lo)
    div = _interp(t, iv, hi) - _interp(t, iv, lo)
    return (div - dp) / window_s


def velocity_vs_track_bias_m_s(tr: FlightTrace, window_s: float = 1.0) -> tuple[np.ndarray, float]:
    """The estimated velocity against the estimated position's own track, mean over the guided phase.

    Per centred window of ``window_s``: the mean estimated velocity minus the estimated position's change
    divided by ``window_s``; a non-zero mean is the velocity estimate drifting from the position the same
    estimator reports (GPS pulling the position after the truth).

    Parameters
    ----------
    tr : FlightTrace
    window_s : float
        Differencing window (s).

    Returns
    -------
    mean_ne : ndarray, shape (2,)
        Mean difference north, east (m/s).
    magnitude : float
        ``|mean_ne|`` (m/s).
    """
    d = _track_minus_velocity(tr, window_s)
    if len(d) == 0:
        return np.full(2, np.nan), math.nan
    mean = d.mean(axis=0)
    return mean, float(np.hypot(*mean))


def velocity_vs_track_rms_m_s(tr: FlightTrace, window_s: float = 1.0) -> float:
    """RMS magnitude of the difference of :func:`velocity_vs_track_bias_m_s` (m/s)."""
    d = _track_minus_velocity(tr, window_s)
    return math.nan if len(d) == 0 else float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def _uniform(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` (M, k) resampled at the median sample interval of ``t``."""
    dt = float(np.median(np.diff(t)))
    tu = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    return _interp(t, x, tu)


def efold_time_s(t_s: np.ndarray, x: np.ndarray) -> float:
    """E-folding time of the autocorrelation of a demeaned series, averaged over its columns.

    Parameters
    ----------
    t_s : ndarray, shape (M,)
        Sample times (s), resampled to their median interval.
    x : ndarray, shape (M, k)
        The series.

    Returns
    -------
    float
        Mean over columns of the first lag (s, interpolated) where the autocorrelation falls below 1/e;
        NaN if none does within the record. A record of length T biases it low once it nears T/5.
    """
    if len(t_s) < 4:
        return math.nan
    dt = float(np.median(np.diff(t_s)))
    xu = _uniform(t_s, x)
    taus = []
    for j in range(xu.shape[1]):
        y = xu[:, j] - xu[:, j].mean()
        n = len(y)
        r = np.correlate(y, y, mode="full")[n - 1:] / np.arange(n, 0, -1)   # unbiased per lag
        r = r[: max(2, n // 2)] / r[0]
        below = np.nonzero(r < 1.0 / math.e)[0]
        if len(below) == 0:
            taus.append(math.nan)
            continue
        k = below[0]
        f = (r[k - 1] - 1.0 / math.e) / (r[k - 1] - r[k])
        taus.append((k - 1 + f) * dt)
    return float(np.mean(taus))


def error_correlation_time_s(tr: FlightTrace, quantity: str = "velocity") -> float:
    """E-folding time of the autocorrelation of the estimate's error, per axis averaged (s).

    Parameters
    ----------
    tr : FlightTrace
    quantity : {"velocity", "position"}
        Which error: ``vel_est - vel_true`` or ``pos_est - pos_true``; each axis demeaned first.

    Returns
    -------
    float
        See :func:`efold_time_s`; NaN without truth.
    """
    est, true = ((tr.vel_est_ne_m_s, tr.vel_true_ne_m_s) if quantity == "velocity"
                 else (tr.pos_est_ne_m, tr.pos_true_ne_m))
    if true is None:
        return math.nan
    m = guided(tr) & _rows_ok(est, true)
    return efold_time_s(tr.t_s[m], (est - true)[m]) if m.sum() > 3 else math.nan


def error_sigma(tr: FlightTrace, quantity: str = "velocity") -> float:
    """Per-axis standard deviation of the demeaned estimate error, RMS over the two axes (m/s or m)."""
    est, true = ((tr.vel_est_ne_m_s, tr.vel_true_ne_m_s) if quantity == "velocity"
                 else (tr.pos_est_ne_m, tr.pos_true_ne_m))
    e = _error(tr, est, true)
    return math.nan if e is None else float(np.sqrt(np.mean(np.var(e, axis=0))))


def first_order_response(t_s: np.ndarray, u: np.ndarray, y0: np.ndarray, tau_s: float,
                         max_accel_m_s2: float = math.inf) -> np.ndarray:
    """Response of ``dy/dt = (u - y) / tau``, its rate's norm limited, to a held input, exact per step.

    Parameters
    ----------
    t_s : ndarray, shape (M,)
        Sample times (s).
    u : ndarray, shape (M, k)
        Input, held from each sample to the next.
    y0 : ndarray, shape (k,)
        Initial output.
    tau_s : float
        Time constant (s).
    max_accel_m_s2 : float
        Limit on the norm (over the k columns) of the output's mean rate per step (m/s^2 for velocities).

    Returns
    -------
    ndarray, shape (M, k)
    """
    return _responses(t_s, u, y0, np.array([tau_s]), max_accel_m_s2)[:, 0, :]


def _responses(t_s: np.ndarray, u: np.ndarray, y0: np.ndarray, taus_s: np.ndarray,
               max_accel_m_s2: float) -> np.ndarray:
    """:func:`first_order_response` for many taus at once: shape (M, len(taus_s), k)."""
    u = np.asarray(u, dtype=float).reshape(len(t_s), -1)
    dt = np.diff(t_s)
    alpha = 1.0 - np.exp(-dt[:, None] / np.asarray(taus_s, dtype=float)[None, :])     # (M-1, T)
    y = np.empty((len(t_s), len(taus_s), u.shape[1]))
    y[0] = np.ravel(y0)[None, :]
    for i in range(1, len(t_s)):
        step = (u[i - 1][None, :] - y[i - 1]) * alpha[i - 1][:, None]
        if math.isfinite(max_accel_m_s2):
            n = np.linalg.norm(step, axis=1, keepdims=True)
            lim = max_accel_m_s2 * dt[i - 1]
            step = np.where(n > lim, step * (lim / np.maximum(n, 1e-300)), step)
        y[i] = y[i - 1] + step
    return y


def velocity_response_tau_s(tr: FlightTrace, taus_s: np.ndarray | None = None,
                            max_accel_m_s2: float = math.inf, delay_s: float = 0.0) -> float:
    """First-order time constant that best maps the velocity setpoint to the estimated velocity (s).

    Least squares over the guided samples with a setpoint: ``vel_est`` against
    :func:`first_order_response` of ``sp_vel`` (delayed by ``delay_s``) started from ``vel_est`` at the
    first such sample, for each candidate tau.

    Parameters
    ----------
    tr : FlightTrace
    taus_s : ndarray, optional
        Candidates (s); default 0.05-3 s by 0.01 s.
    max_accel_m_s2 : float
        Acceleration limit of the model (m/s^2); none by default.
    delay_s : float
        Transport delay of the setpoint (s).

    Returns
    -------
    float
        The best tau (s); NaN without a setpoint.
    """
    taus_s = np.arange(0.05, 3.0 + 1e-9, 0.01) if taus_s is None else np.asarray(taus_s)
    return float(_fit_response(tr, taus_s, np.array([max_accel_m_s2]), delay_s)[0])


def _fit_response(tr: FlightTrace, taus_s: np.ndarray, accels: np.ndarray,
                  delay_s: float = 0.0) -> tuple[float, float, float]:
    """Grid least squares of :func:`first_order_response`: (tau, accel, RMS residual m/s)."""
    m = guided(tr) & _rows_ok(tr.vel_est_ne_m_s)
    sp = _hold(tr.t_s, tr.sp_vel_ne_m_s, tr.t_s - delay_s)
    m &= _rows_ok(sp)
    if m.sum() < 10:
        return math.nan, math.nan, math.nan
    t, u, v = tr.t_s[m], sp[m], tr.vel_est_ne_m_s[m]
    best = (math.inf, math.nan, math.nan)
    for a in accels:
        r = np.mean(np.sum((_responses(t, u, v[0], taus_s, a) - v[:, None, :]) ** 2, axis=2), axis=0)
        j = int(np.argmin(r))
        if r[j] < best[0]:
            best = (float(r[j]), float(taus_s[j]), float(a))
    return best[1], best[2], math.sqrt(best[0])


def velocity_response_fit(tr: FlightTrace, taus_s: np.ndarray | None = None,
                          accels_m_s2: np.ndarray | None = None,
                          delay_s: float = 0.0) -> tuple[float, float, float]:
    """Joint least-squares fit of time constant and acceleration limit (setpoint to estimated velocity).

    Returns
    -------
    tau_s : float
    max_accel_m_s2 : float
        ``inf`` when no limit fits better than the largest finite candidate.
    rms_m_s : float
        RMS residual (m/s).
    """
    taus_s = np.arange(0.05, 1.5 + 1e-9, 0.025) if taus_s is None else np.asarray(taus_s)
    accels_m_s2 = (np.array([0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 7.0, math.inf])
                   if accels_m_s2 is None else np.asarray(accels_m_s2))
    return _fit_response(tr, taus_s, accels_m_s2, delay_s)


def peak_accel_m_s2(tr: FlightTrace, truth: bool = True, window_s: float = 0.2,
                    percentile: float = 99.0) -> float:
    """High percentile of horizontal acceleration over the guided phase (m/s^2).

    The acceleration is the slope fit (:func:`slope_velocity`) of the true velocity (``truth=True``, if
    present) or the estimated one over ``window_s``.
    """
    v = tr.vel_true_ne_m_s if truth and tr.vel_true_ne_m_s is not None else tr.vel_est_ne_m_s
    m = guided(tr) & _rows_ok(v)
    if m.sum() < 5:
        return math.nan
    acc = slope_velocity(tr.t_s[m], v[m], window_s)
    n = np.hypot(acc[:, 0], acc[:, 1])
    n = n[np.isfinite(n)]
    return float(np.percentile(n, percentile)) if len(n) else math.nan


def yaw_error_mean_deg(tr: FlightTrace) -> float:
    """Mean of the wrapped estimated minus true yaw over the guided phase (deg); NaN without both."""
    if tr.yaw_est_rad is None or tr.yaw_true_rad is None:
        return math.nan
    m = guided(tr) & np.isfinite(tr.yaw_est_rad) & np.isfinite(tr.yaw_true_rad)
    if not m.any():
        return math.nan
    d = wrap_rad(tr.yaw_est_rad[m] - tr.yaw_true_rad[m])
    return float(np.degrees(np.arctan2(np.mean(np.sin(d)), np.mean(np.cos(d)))))


# ---------------------------------------------------------------------------------------------------------
# table


def flight_folders(root: str | Path = FLIGHTS_DIR) -> list[Path]:
    """All flight folders under ``root`` (those with a ``truth.csv.gz``), PX4 first, sorted."""
    root = Path(root)
    return sorted((p.parent for p in root.glob("*/*/truth.csv.gz")),
                  key=lambda p: (p.parent.name != "px4_sih", p.parent.name, p.name))


def metrics_row(tr: FlightTrace) -> dict[str, float]:
    """The table's metrics of one trace (units in the keys)."""
    bias, bias_mag = velocity_vs_track_bias_m_s(tr)
    vmean = velocity_error_mean_ne_m_s(tr)
    return {
        "guide_s": tr.guide_t_s[1] - tr.guide_t_s[0],
        "course_rms_deg": course_tracking_rms_deg(tr),
        "vel_err_rms_m_s": velocity_error_rms_m_s(tr),
        "vel_err_mean_n": vmean[0],
        "vel_err_mean_e": vmean[1],
        "vel_err_sigma_m_s": error_sigma(tr, "velocity"),
        "vel_err_tau_s": error_correlation_time_s(tr, "velocity"),
        "vel_trk_bias_m_s": bias_mag,
        "vel_trk_rms_m_s": velocity_vs_track_rms_m_s(tr),
        "pos_err_rms_m": position_error_rms_m(tr),
        "pos_err_sigma_m": error_sigma(tr, "position"),
        "pos_err_tau_s": error_correlation_time_s(tr, "position"),
        "vel_tau_s": velocity_response_tau_s(tr),
        "acc_p99_m_s2": peak_accel_m_s2(tr),
        "yaw_err_deg": yaw_error_mean_deg(tr),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Print the metrics of every recorded flight as a markdown table."""
    argv = sys.argv[1:] if argv is None else list(argv)
    root = Path(argv[0]) if argv else FLIGHTS_DIR
    rows = [(tr.name, metrics_row(tr)) for tr in (load_flight(f) for f in flight_folders(root))]
    if not rows:
        print(f"no flights under {root}")
        return 1
    keys = list(rows[0][1])
    print("| flight | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    for name, r in rows:
        print(f"| {name} | " + " | ".join(f"{r[k]:.3f}" for k in keys) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
