# Charter: the `--plot` adapter: draw a simulated flight (trajectory with beacons, segments
# coloured; heading, clearance and look angle against time, or against distance for a long
# flight) to a PNG. Needs the `plot` extra.
"""Plot a simulated flight with matplotlib (``pip install -e '.[plot]'``)."""

from __future__ import annotations

import bisect
import math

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


def plot_flight(scenario, report, path: str, plan=None) -> None:
    """Write a 2x2 figure of the flight in ``report`` (truth rows from the stub, thinned) to
    ``path``: the trajectory with the beacons, heading and clearance, and the look angle to
    the active beacon. A flight over ``LONG_FLIGHT_M`` along the wall (a tunnel, a bridge)
    is drawn against the distance along it, its trajectory's clearance axis stretched."""
    plt = pyplot()
    frame = scenario.frame
    rows = [r for r in report.truth if r["mode"] == "OFFBOARD"]
    t0 = float(rows[0]["t_s"]) if rows else 0.0
    sw_t = [report.guide_start_t_s + s["t_s"] for s in report.switches]
    ts, xs, ys, head, seg = [], [], [], [], []
    for r in rows:
        t = float(r["t_s"])
        x, y = frame.ned2wall(float(r["north_m"]), float(r["east_m"]))
        ts.append(t - t0)
        xs.append(x)
        ys.append(y)
        head.append(float(r["heading_deg"]))
        seg.append(bisect.bisect_right(sw_t, t))
    bx = [frame.ned2wall(b.north_m, b.east_m)[0] for b in scenario.beacons]
    active = _places(scenario, report.switches)
    long = bool(xs) and max(xs) - min(xs) > LONG_FLIGHT_M
    along, along_label = (xs, "x along wall, m") if long else (ts, "t, s")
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
    if plan is not None and plan.segments and not long:     # the closed form, dashed
        from companion.core.plan import closed_form_path

        px, py, pa, pt = closed_form_path(plan, {b.id: x for b, x in zip(
            scenario.beacons, bx, strict=True)}, scenario.vehicle.speed_m_s)
        ax[0][0].plot(px, py, "k--", lw=1, label="closed form")
        ax[0][1].plot(pt, pa, "k--", lw=1)
        ax[1][0].plot(pt, py, "k--", lw=1)
    ax[0][0].plot(bx, [0.0] * len(bx), "k^", ms=3 if long else 6, label="beacons")
    ax[0][0].set(xlabel="x along wall, m", ylabel="y clearance, m",
                 title="trajectory" + (" (clearance axis stretched)" if long else ""))
    if legend:
        ax[0][0].legend(fontsize=7)
    ax[0][1].set(xlabel=along_label, ylabel="heading alpha, deg")
    ax[1][0].set(xlabel=along_label, ylabel="clearance d, m")
    # look angle to the active beacon of each segment, from the truth
    lt, look = [], []
    for u, x, y, h, k in zip(along, xs, ys, head, seg, strict=True):
        if k < len(active):
            lt.append(u)
            look.append(h - math.degrees(math.atan2(-y, bx[active[k]] - x)))
    ax[1][1].plot(lt, look, lw=0.8 if long else 1.5)
    ax[1][1].axhline(math.degrees(scenario.guidance.fov_rad), color="r", ls="--")
    ax[1][1].set(xlabel=along_label, ylabel="look angle to active beacon, deg")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_montecarlo(scenario, summary, tracks, plan, path: str) -> None:
    """Histograms of the completed flights' final clearance and heading, and a fan of the
    first flights' trajectories with the beacons and the closed form's switch points."""
    plt = pyplot()
    frame = scenario.frame
    fig = plt.figure(figsize=(12, 7))
    fan = fig.add_subplot(2, 1, 1)
    for tr in tracks:
        if len(tr):
            xy = [frame.ned2wall(n, e) for n, e in tr[:, 1:3]]
            fan.plot([p[0] for p in xy], [p[1] for p in xy], lw=0.6, alpha=0.5, color="C0")
    bx = [frame.ned2wall(b.north_m, b.east_m)[0] for b in scenario.beacons]
    fan.plot(bx, [0.0] * len(bx), "k^", label="beacons")
    px, py = [scenario.layout.start_x_m], [scenario.layout.start_y_m]
    for s in plan.segments:                   # where each segment ends, in closed form
        th = math.radians(s.theta_f_deg)
        x_b = bx[[b.id for b in scenario.beacons].index(s.beacon_id)]
        px.append(x_b - s.range_f_m * math.cos(th))
        py.append(-s.range_f_m * math.sin(th))
    fan.plot(px, py, "r.--", lw=1.2, label="closed form (switch points)")
    fan.set(xlabel="x along wall, m", ylabel="y clearance, m",
            title=f"{len(tracks)} of {summary.runs} flights")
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
