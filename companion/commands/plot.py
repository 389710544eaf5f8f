# Charter: the `--plot` adapter: draw a simulated flight (trajectory with beacons, segments
# coloured; heading, clearance and look angle against time, or against distance for a long
# flight) to a PNG. Needs the `plot` extra.
"""Plot a simulated flight with matplotlib (``pip install -e '.[plot]'``)."""

from __future__ import annotations

import bisect
import math

from companion.config import pieces
from companion.core.geometry import BrokenLine, wrap_pi
from companion.errors import ConfigError


def pyplot():
    """matplotlib.pyplot on the Agg backend; a :class:`ConfigError` naming the fix without it
    (call it before the flight, so that a missing extra costs nothing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("--plot", "needs matplotlib: pip install -e '.[plot]'") from None
    return plt


def check_output(path: str, key: str = "--plot") -> None:
    """Before any work: matplotlib is there (:func:`pyplot`), ``path`` can be written and
    its extension names a format matplotlib writes here (.png, .pdf, .svg...; not .pgf,
    which needs LaTeX). A ConfigError (exit 2) otherwise."""
    import os

    from companion.adapters import files

    pyplot()
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    formats = sorted(set(FigureCanvasAgg.get_supported_filetypes()) - {"pgf"})
    ext = os.path.splitext(str(path))[1].lower().lstrip(".")
    if ext not in formats:
        raise ConfigError(f"{key} {str(path)!r}", "must end in a format matplotlib writes: "
                          + ", ".join("." + f for f in formats))
    files.check_writable(path, key)


#: a flight longer than this along the wall is drawn against distance, not time, m
LONG_FLIGHT_M = 100.0
#: at most this many segments get a legend entry
MAX_LEGEND = 12


def _places(scenario, switches) -> list[int]:
    """The place in the sequence of each segment's beacon (``from_beacon`` is the id the
    sensor reports, which may repeat): the nearest ahead with that id, as in flight."""
    ids = [b.id for b in scenario.beacons]
    out, at = [], 0
    for s in switches:
        bid = s["from_beacon"]
        while at < len(ids) and ids[at] != bid:
            at += 1
        out.append(min(at, len(ids) - 1))
    return out


class _Unrolled:
    """The beacon line unrolled: a point's distance along it (its nearest piece's along-track
    position, the pieces laid end to end from the first beacon) and its clearance (to that
    piece); on a straight line the wall frame's x and y."""

    def __init__(self, scenario):
        self.frames = scenario.frames
        self.line = BrokenLine.of(self.frames)
        self.offset = [0.0]
        for (_lo, hi), (lo_next, _hi) in zip(self.line.bounds, self.line.bounds[1:],
                                             strict=False):
            self.offset.append(self.offset[-1] + hi - lo_next)
        #: each place's piece
        self.piece = [k for k, (a, b) in enumerate(pieces(scenario.beacons)) for _ in range(a, b)]
        self.broken = len(self.frames) > 1

    def at(self, north_m: float, east_m: float) -> tuple[float, float, int]:
        """(distance along the line, clearance, nearest piece) of a point, m."""
        d, p = self.line.nearest(north_m, east_m)
        lo, hi = self.line.bounds[p]
        x = self.frames[p].ned2wall(north_m, east_m)[0]
        return self.offset[p] + min(max(x, lo), hi), d, p


def flight_series(scenario, report, plan=None) -> dict:
    """What :func:`plot_flight` draws, as lists: for every guided row ``t`` (s from the
    first), ``along`` (distance along the beacon line, m) and ``clearance`` (to its nearest
    piece, m), ``alpha`` (deg, in the wall frame of the active beacon's piece: the law's
    heading), ``segment``; ``look`` and ``look_along`` (the look angle to the active beacon,
    deg, where there is one); ``beacon_along``; and with a plan its closed form, each point
    of a segment mapped from that segment's piece: ``plan_along``, ``plan_clearance``,
    ``plan_alpha``, ``plan_t``."""
    path = _Unrolled(scenario)
    frames, side, speed = path.frames, scenario.frame.side, scenario.vehicle.speed_m_s
    rows = [r for r in report.truth if r["mode"] == "OFFBOARD"]
    t0 = float(rows[0]["t_s"]) if rows else 0.0
    sw_t = [report.guide_start_t_s + s["t_s"] for s in report.switches]
    active = _places(scenario, report.switches)
    bxy = [frames[path.piece[i]].ned2wall(b.north_m, b.east_m)
           for i, b in enumerate(scenario.beacons)]
    out = {k: [] for k in ("t", "along", "clearance", "alpha", "segment", "look", "look_along")}
    for r in rows:
        t, n, e = float(r["t_s"]), float(r["north_m"]), float(r["east_m"])
        s_m, d_m, near = path.at(n, e)
        k = bisect.bisect_right(sw_t, t)
        f = frames[path.piece[active[k]]] if k < len(active) else frames[near]
        vn, ve = float(r.get("vn_m_s", 0.0)), float(r.get("ve_m_s", 0.0))
        if math.hypot(vn, ve) >= 0.1 * speed:   # the stub's truth: the course over ground
            alpha = math.degrees(f.ned2wall_angle(math.atan2(ve, vn)))
        else:                       # a replayed log, or slow: the heading from its nearest piece
            alpha = math.degrees(wrap_pi(math.radians(float(r["heading_deg"]))
                                         + side * (f.azimuth_rad - frames[near].azimuth_rad)))
        for key, v in (("t", t - t0), ("along", s_m), ("clearance", d_m), ("alpha", alpha),
                       ("segment", k)):
            out[key].append(v)
        if k < len(active):
            x, y = f.ned2wall(n, e)
            out["look"].append(alpha - math.degrees(math.atan2(-y, bxy[active[k]][0] - x)))
            out["look_along"].append(s_m)
    out["beacon_along"] = [path.offset[path.piece[i]] + x for i, (x, _) in enumerate(bxy)]
    if plan is not None and plan.segments:        # the closed form, each segment in its piece
        from companion.core.plan import closed_form_path

        samples = 60
        xs, ys, al, ts = closed_form_path(plan, {b.id: x for b, (x, _) in zip(
            scenario.beacons, bxy, strict=True)}, scenario.vehicle.speed_m_s, samples)
        for key in ("plan_along", "plan_clearance", "plan_alpha", "plan_t"):
            out[key] = []
        for j, (x, y, a, t) in enumerate(zip(xs, ys, al, ts, strict=True)):
            f = frames[path.piece[min(j // samples, len(path.piece) - 1)]]
            s_m, d_m, _ = path.at(*f.wall2ned(x, y))
            out["plan_along"].append(s_m)
            out["plan_clearance"].append(d_m)
            out["plan_alpha"].append(a)
            out["plan_t"].append(t)
    return out


def plot_flight(scenario, report, path: str, plan=None) -> None:
    """Write a 2x2 figure of the flight in ``report`` (truth rows from the stub, thinned) to
    ``path``: the trajectory with the beacons, heading and clearance, and the look angle to
    the active beacon (:func:`flight_series`; a broken line unrolled, the heading in the
    active beacon's piece's frame). A flight over ``LONG_FLIGHT_M`` along the wall (a tunnel,
    a bridge) is drawn against the distance along it, its trajectory's clearance axis
    stretched."""
    plt = pyplot()
    series = flight_series(scenario, report, plan)
    xs, ys, ts, head, seg = (series[k] for k in ("along", "clearance", "t", "alpha", "segment"))
    active = _places(scenario, report.switches)
    long = bool(xs) and max(xs) - min(xs) > LONG_FLIGHT_M
    x_label = "distance along the beacon line, m" if len(scenario.frames) > 1 else (
        "x along wall, m")
    along, along_label = (xs, x_label) if long else (ts, "t, s")
    fig, ax = plt.subplots(2, 2, figsize=(14 if long else 11, 7))
    runs = []                                # (segment, first row, end row): contiguous
    for i, k in enumerate(seg):
        if runs and runs[-1][0] == k:
            runs[-1][2] = i + 1
        else:
            runs.append([k, i, i + 1])
    legend = len(runs) <= MAX_LEGEND
    for k, a, b in runs:
        label = None
        if legend:
            label = (f"segment {k + 1} (beacon {report.switches[k]['from_beacon']})"
                     if k < len(active) else "after the last switch")
        ax[0][0].plot(xs[a:b], ys[a:b], label=label)
        ax[0][1].plot(along[a:b], head[a:b])
        ax[1][0].plot(along[a:b], ys[a:b])
    if "plan_along" in series and not long:        # the closed form, dashed
        ax[0][0].plot(series["plan_along"], series["plan_clearance"], "k--", lw=1,
                      label="closed form")
        ax[0][1].plot(series["plan_t"], series["plan_alpha"], "k--", lw=1)
        ax[1][0].plot(series["plan_t"], series["plan_clearance"], "k--", lw=1)
    bx = series["beacon_along"]
    ax[0][0].plot(bx, [0.0] * len(bx), "k^", ms=3 if long else 6, label="beacons")
    ax[0][0].set(xlabel=x_label, ylabel="y clearance, m",
                 title="trajectory" + (" (clearance axis stretched)" if long else ""))
    if legend:
        ax[0][0].legend(fontsize=7)
    ax[0][1].set(xlabel=along_label, ylabel="heading alpha, deg")
    ax[1][0].set(xlabel=along_label, ylabel="clearance d, m")
    look_at = series["look_along"] if long else [
        t for t, k in zip(ts, seg, strict=True) if k < len(active)]
    ax[1][1].plot(look_at, series["look"], lw=0.8 if long else 1.5)
    ax[1][1].axhline(math.degrees(scenario.guidance.fov_rad), color="r", ls="--")
    ax[1][1].set(xlabel=along_label, ylabel="look angle to active beacon, deg")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_montecarlo(scenario, summary, tracks, plan, path: str,
                    failed: frozenset[int] = frozenset()) -> dict:
    """Histograms of the completed flights' final clearance and heading, and a fan of the
    first flights' trajectories with the beacons (``failed``: ids the flights never see,
    crossed) and the closed form's switch points (``plan``: the plan of the scenario the
    flights fly, failed beacons left out).

    Returns
    -------
    dict
        The numbers drawn: ``beacons`` and ``failed`` (x, y of each, along the line),
        ``closed_form`` (x, y of the start and of every segment's end) and
        ``closed_form_final_clearance_m``.
    """
    plt = pyplot()
    line = _Unrolled(scenario)
    fig = plt.figure(figsize=(12, 7))
    fan = fig.add_subplot(2, 1, 1)
    for tr in tracks:
        if len(tr):
            sd = [line.at(n, e) for n, e in tr[:, 1:3]]
            fan.plot([p[0] for p in sd], [p[1] for p in sd], lw=0.6, alpha=0.5, color="C0")
    bxy = [line.frames[line.piece[i]].ned2wall(b.north_m, b.east_m)
           for i, b in enumerate(scenario.beacons)]
    seen = [(line.offset[line.piece[i]] + x, 0.0) for i, (x, _) in enumerate(bxy)
            if scenario.beacons[i].id not in failed]
    gone = [(line.offset[line.piece[i]] + x, 0.0) for i, (x, _) in enumerate(bxy)
            if scenario.beacons[i].id in failed]
    fan.plot([x for x, _ in seen], [y for _, y in seen], "k^", label="beacons")
    if gone:
        fan.plot([x for x, _ in gone], [y for _, y in gone], "rx", ms=9, label="failed beacon")
    place = {b.id: i for i, b in enumerate(scenario.beacons)}
    start = line.at(scenario.vehicle.start_north_m, scenario.vehicle.start_east_m)
    px, py = [start[0]], [start[1]]
    for s in plan.segments:                   # where each segment ends, in closed form
        th = math.radians(s.theta_f_deg)
        i = place[s.beacon_id]
        f = line.frames[line.piece[i]]
        x_b = bxy[i][0]
        end = line.at(*f.wall2ned(x_b - s.range_f_m * math.cos(th), -s.range_f_m * math.sin(th)))
        px.append(end[0])
        py.append(end[1])
    fan.plot(px, py, "r.--", lw=1.2, label="closed form (switch points)")
    fan.set(xlabel="distance along the beacon line, m" if line.broken else "x along wall, m",
            ylabel="y clearance, m", title=f"{len(tracks)} of {summary.runs} flights")
    fan.legend(fontsize=8)
    for k, (key, label) in enumerate((("final_clearance_m", "final clearance, m"),
                                      ("final_heading_deg", "final heading, deg"))):
        ax = fig.add_subplot(2, 2, 3 + k)
        st = summary.stats[key]
        if st.n:
            counts, edges = st.histogram()
            ax.stairs(counts, edges, fill=True, alpha=0.6)
            ax.axvline(st.percentile(50.0), color="k", lw=1, label="median")
        if key == "final_clearance_m":
            ax.axvline(plan.final_clearance_m, color="r", ls="--", label="closed form")
        ax.set(xlabel=label, ylabel="flights")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return {"beacons": seen, "failed": gone, "closed_form": list(zip(px, py, strict=True)),
            "closed_form_final_clearance_m": plan.final_clearance_m}


def plot_sweep(out: dict, grid, np, path: str) -> None:
    """One key: clearance against it (closed form; Monte Carlo mean and 1st-99th
    percentiles with --runs), infeasible points as red crosses, n_min jumps as dotted lines.
    Two keys: a heat map of the closed form's clearance (and of the Monte Carlo completed
    share), infeasible points crossed."""
    plt = pyplot()
    axes = out["params"]
    points = out["points"]
    mc = "montecarlo" in points[0]
    if len(axes) == 1:
        key, xs = axes[0]["key"], axes[0]["values"]
        fig, ax = plt.subplots(figsize=(9, 5))
        cf = [np.nan if p["final_clearance_m"] is None else p["final_clearance_m"]
              for p in points]
        ax.plot(xs, cf, "k-", label="closed form (after the last beacon)")
        bad = [x for x, p in zip(xs, points, strict=True) if not p["feasible"]]
        ax.plot(bad, [0.0] * len(bad), "rx", label="infeasible")
        for x, p in zip(xs, points, strict=True):
            if p["n_min_jump"]:
                ax.axvline(x, color="grey", ls=":", lw=0.8)
        if mc:
            m = [p["montecarlo"] for p in points]
            def col(k, q):
                return [np.nan if v is None or v[k][q] is None else v[k][q] for v in m]
            ax.plot(xs, col("final_clearance_m", "mean"), "C0.-", label="Monte Carlo mean")
            ax.fill_between(xs, col("final_clearance_m", "p01"), col("final_clearance_m", "p99"),
                            color="C0", alpha=0.25, label="1st-99th percentile")
            ax.plot(xs, col("min_clearance_m", "p01"), "C3--", lw=1,
                    label="least clearance, 1st percentile")
        ax.set(xlabel=key, ylabel="final clearance, m")
        ax.legend(fontsize=8)
    else:
        (k1, v1), (k2, v2) = ((a["key"], np.asarray(a["values"])) for a in axes)
        panels = 2 if mc else 1
        fig, axs = plt.subplots(1, panels, figsize=(7 * panels, 5.5), squeeze=False)
        z = np.where(grid.feasible, grid.final_clearance_m, np.nan)
        im = axs[0][0].pcolormesh(v2, v1, z, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=axs[0][0], label="final clearance (closed form), m")
        bad = ~grid.feasible
        ii, jj = np.nonzero(bad)
        axs[0][0].plot(v2[jj], v1[ii], "rx", ms=3, label="infeasible")
        levels = np.unique(grid.n_min[grid.feasible])
        if len(levels) > 1:          # where n_min (eq. 42) changes: the clearance jumps
            cs = axs[0][0].contour(v2, v1, np.where(grid.feasible, grid.n_min, np.nan),
                                   levels=levels[:-1] + 0.5, colors="w", linewidths=0.6)
            axs[0][0].clabel(cs, fmt=lambda v: f"n_min {v + 0.5:.0f}|{v + 1.5:.0f}",
                             fontsize=6)
        axs[0][0].set(xlabel=k2, ylabel=k1)
        axs[0][0].legend(fontsize=7, loc="upper right")
        if mc:
            share = np.array([np.nan if p["montecarlo"] is None else
                              p["montecarlo"]["completed_fraction"] for p in points]
                             ).reshape(len(v1), len(v2))
            im2 = axs[0][1].pcolormesh(v2, v1, share, shading="nearest", cmap="RdYlGn",
                                       vmin=0.0, vmax=1.0)
            fig.colorbar(im2, ax=axs[0][1], label="completed share (Monte Carlo)")
            axs[0][1].set(xlabel=k2, ylabel=k1)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_replay(rep, path: str) -> None:
    """Recorded and replayed setpoints (velocity north, east and yaw rate) against their
    time, and the first divergence marked."""
    plt = pyplot()
    fig, axs = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    # the recorded setpoints are not kept in the report: only the first divergence is
    d = rep.first_divergence
    for ax, key, label in zip(axs, ("vx", "vy", "yaw_rate"),
                              ("v north, m/s", "v east, m/s", "yaw rate, rad/s"), strict=True):
        xs = [s["time_boot_ms"] / 1e3 for s in rep.replayed_setpoints]
        ax.plot(xs, [s[key] for s in rep.replayed_setpoints], lw=1, label="replayed")
        ax.set(ylabel=label)
        if d is not None:
            ax.axvline(d.t_s, color="r", ls="--", label="first divergence")
    axs[0].legend(fontsize=8)
    axs[-1].set(xlabel="autopilot time, s")
    axs[0].set(title=f"{rep.identical} of {rep.recorded} setpoints identical")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
