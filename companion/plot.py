# Charter: the `--plot` adapter: draw a simulated flight (trajectory with beacons, segments
# coloured; heading, clearance and look angle against time) to a PNG. Needs the `plot` extra.
"""Plot a simulated flight with matplotlib (``pip install -e '.[plot]'``)."""

from __future__ import annotations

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


def plot_flight(scenario, report, path: str) -> None:
    """Write a 2x2 figure of the flight in ``report`` (truth rows from the stub) to ``path``."""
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
        seg.append(sum(1 for s in sw_t if t >= s))
    active = [s["from_beacon"] for s in report.switches]
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for k in sorted(set(seg)):
        idx = [i for i, s in enumerate(seg) if s == k]
        label = (f"segment {k + 1} (beacon {active[k]})" if k < len(active)
                 else "after the last switch")
        ax[0][0].plot([xs[i] for i in idx], [ys[i] for i in idx], label=label)
        ax[0][1].plot([ts[i] for i in idx], [head[i] for i in idx])
        ax[1][0].plot([ts[i] for i in idx], [ys[i] for i in idx])
    bx = [frame.ned2wall(b.north_m, b.east_m)[0] for b in scenario.beacons]
    ax[0][0].plot(bx, [0.0] * len(bx), "k^", label="beacons")
    ax[0][0].set(xlabel="x along wall, m", ylabel="y clearance, m", title="trajectory")
    ax[0][0].legend(fontsize=7)
    ax[0][1].set(xlabel="t, s", ylabel="heading alpha, deg")
    ax[1][0].set(xlabel="t, s", ylabel="clearance d, m")
    # look angle to the active beacon of each segment, from the truth
    bx_by_id = {b.id: x for b, x in zip(scenario.beacons, bx, strict=True)}
    lt, look = [], []
    for t, x, y, h, k in zip(ts, xs, ys, head, seg, strict=True):
        if k < len(active):
            lt.append(t)
            look.append(h - math.degrees(math.atan2(-y, bx_by_id[active[k]] - x)))
    ax[1][1].plot(lt, look)
    ax[1][1].axhline(math.degrees(scenario.guidance.fov_rad), color="r", ls="--")
    ax[1][1].set(xlabel="t, s", ylabel="look angle to active beacon, deg")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
