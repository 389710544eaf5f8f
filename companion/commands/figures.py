# Charter: `figures`: the paper's Figs. 5-10 redrawn from the closed form and the batch
# simulator, with the numbers they are drawn from written beside them (numbers.json), so a
# test can check the numbers and a reader can compare them with the paper's. Needs `plot`.
"""The paper's figures (Suresh & Ratnoo 2020, Figs. 5-10) from this code."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from companion.commands.plot import pyplot
from companion.config import flight_model, load_scenario
from companion.core.analysis import Layout, chain, clearance_after_n_min
from companion.core.batch import fly_batch
from companion.core.flight_model import SampleDraws, draw_flights
from companion.core.geometry import wrap_pi
from companion.core.plan import closed_form_path, plan_scenario

CONFIG = Path(__file__).resolve().parent.parent.parent / "config"
CASES = {
    "case1": ["paper_case1"],
    "case2": ["paper_case2_d4", "paper_case2_d5", "paper_case2_d7"],
    "case3": ["paper_case3"],
    "case4": ["paper_case4_fov50", "paper_case4_fov60", "paper_case4_fov70",
              "paper_case4_fov80"],
}


def fig5_layout(n: int = 40, sigma_max_rad: float = math.radians(70.0)) -> Layout:
    """Fig. 5: the vehicle at (0, 1) m, beacon k at 5 + 5 (k - 1) m."""
    return Layout(tuple(range(1, n + 1)), tuple(5.0 + 5.0 * k for k in range(n)), 0.0, 1.0,
                  sigma_max_rad)


def _flown(name: str) -> dict:
    """One flight of a paper case through the batch simulator (nothing dispersed), its
    history in the wall frame and its closed-form plan."""
    sc = load_scenario(CONFIG / f"{name}.yaml")
    model = flight_model(sc)
    rng = np.random.default_rng(0)
    params = draw_flights(model, sc.dispersion, rng, 1)
    res = fly_batch(model, sc.dispersion, params, SampleDraws([rng], [1], model.window, False,
                                                              False), record=True, keep_tracks=1)
    frame = sc.frame
    tr = res.tracks[0]
    t, n, e, gn, ge, place = tr.T
    xy = np.array([frame.ned2wall(a, b) for a, b in zip(n, e, strict=True)])
    course = np.arctan2(ge, gn)
    alpha = np.array([wrap_pi(frame.side * (frame.azimuth_rad - c)) for c in course])
    bx = np.array([frame.ned2wall(b.north_m, b.east_m)[0] for b in sc.beacons])
    active = np.clip(place.astype(int), 0, len(bx) - 1)
    theta = np.arctan2(-xy[:, 1], bx[active] - xy[:, 0])
    moving = np.hypot(gn, ge) > 1e-6
    failed = sc.stub_failed_beacons
    plan = plan_scenario(sc, failed)
    return {"scenario": sc, "t": t, "x": xy[:, 0], "y": xy[:, 1],
            "alpha": np.where(moving, alpha, np.nan), "look": np.where(
                moving & (place >= 0), alpha - theta, np.nan),
            "bx": bx, "failed": failed, "plan": plan, "switches": res.switches[0],
            "final": float(res.final_clearance_m[0]), "end_t": float(res.end_t_s[0]),
            "segments": int(res.segments[0])}


def _closed_form_path(f: dict):
    sc = f["scenario"]
    xs, ys, al, ts = closed_form_path(f["plan"], dict(zip((b.id for b in sc.beacons), f["bx"],
                                                          strict=True)),
                                      sc.vehicle.speed_m_s)
    return np.array(xs), np.array(ys), np.array(al), np.array(ts)


def _case_figure(plt, names: list[str], title: str, path: Path) -> dict:
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    numbers = {}
    for k, name in enumerate(names):
        f = _flown(name)
        sc = f["scenario"]
        g = sc.guidance
        label = name.replace("paper_", "")
        colour = f"C{k}"
        cx, cy, ca, ct = _closed_form_path(f)
        ax[0][0].plot(f["x"], f["y"], color=colour, label=f"{label}: simulated")
        ax[0][0].plot(cx, cy, color=colour, ls="--", lw=1, label=f"{label}: closed form")
        ax[0][1].plot(f["t"], np.degrees(f["alpha"]), color=colour)
        ax[0][1].plot(ct, ca, color=colour, ls="--", lw=1)
        ax[1][0].plot(f["t"], np.degrees(f["look"]), color=colour, lw=1)
        ax[1][0].axhline(math.degrees(g.fov_rad), color=colour, ls=":", lw=0.8)
        ax[1][1].plot(f["t"], f["y"], color=colour)
        ax[1][1].plot(ct, cy, color=colour, ls="--", lw=1)
        ids = [b.id for b in sc.beacons]
        numbers[label] = {
            "alpha1_deg": math.degrees(g.initial_heading_rad),
            "fov_deg": math.degrees(g.fov_rad),
            "plan_final_clearance_m": f["plan"].final_clearance_m,
            "n_min": f["plan"].n_min,
            "simulated_final_clearance_m": f["final"],
            "simulated_time_s": f["end_t"],
            "segments": f["segments"],
            "switch_t_s": [s[0] for s in f["switches"]],
            "switch_from": [ids[s[1]] for s in f["switches"]],
        }
    f0 = _flown(names[0])
    keep = [x for x, b in zip(f0["bx"], f0["scenario"].beacons, strict=True)
            if b.id not in f0["failed"]]
    gone = [x for x, b in zip(f0["bx"], f0["scenario"].beacons, strict=True)
            if b.id in f0["failed"]]
    ax[0][0].plot(keep, [0.0] * len(keep), "k^", label="beacons")
    if gone:
        ax[0][0].plot(gone, [0.0] * len(gone), "rx", ms=9, label="failed beacon")
    ax[0][0].set(xlabel="X, m", ylabel="Y, m", title=f"{title}: trajectories")
    ax[0][0].legend(fontsize=7, loc="upper left")
    ax[0][1].set(xlabel="t, s", ylabel="heading alpha, deg (dashed: closed form)")
    ax[1][0].set(xlabel="t, s", ylabel="look angle sigma, deg (dotted: sigma_max)")
    ax[1][1].set(xlabel="t, s", ylabel="cross-track clearance d, m")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return numbers


def draw_figures(out_dir) -> dict:
    """Write the figures and numbers.json into ``out_dir``; return the numbers."""
    plt = pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    numbers: dict = {}
    # Fig. 5: the clearance after n_min segments against alpha_1i
    lay = fig5_layout()
    alphas = np.linspace(0.0, lay.alpha1_max_rad, 2001)
    d, n_used = clearance_after_n_min(lay, alphas, extrapolate=True)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(np.degrees(alphas), d, "k-")
    ax.plot([0.0], [d[0]], "bo")
    ax.plot([np.degrees(alphas[-1])], [d[-1]], "ro")
    ax.annotate(f"d_min = {d[0]:.2f} m", (0.0, d[0]), textcoords="offset points",
                xytext=(8, 8))
    ax.annotate(f"d_max = {d[-1]:.2f} m", (np.degrees(alphas[-1]), d[-1]),
                textcoords="offset points", xytext=(-90, -4))
    ax.set(xlabel="alpha_1i, deg", ylabel="d_nmin, m",
           title="Fig. 5: clearance after n_min segments (beacons every 5 m from 5 m)")
    fig.tight_layout()
    fig.savefig(out / "fig5.png", dpi=90)
    plt.close(fig)
    numbers["fig5"] = {"theta1_deg": math.degrees(lay.theta1_rad),
                       "alpha1_max_deg": math.degrees(lay.alpha1_max_rad),
                       "d_min_m": float(d[0]), "d_max_m": float(d[-1]),
                       "n_min_at_alpha1_max": int(n_used[-1]),
                       "alpha1_20deg_d_m": float(clearance_after_n_min(
                           lay, math.radians(20.0), extrapolate=True)[0])}
    titles = {"case1": "Case 1 (Figs. 6-7)", "case2": "Case 2, desired clearance (Fig. 8)",
              "case3": "Case 3, beacon 3 failed (Fig. 9)",
              "case4": "Case 4, field of view (Fig. 10a-c)"}
    for key, names in CASES.items():
        numbers[key] = _case_figure(plt, names, titles[key], out / f"{key}.png")
    # Fig. 10d: the greatest clearance against sigma_max (Case 4's layout and alpha_1i)
    sc = load_scenario(CONFIG / "paper_case4_fov70.yaml")
    sig = np.radians(np.arange(30.0, 89.0, 0.5))
    c = chain(sc.layout, sc.guidance.initial_heading_rad, sig)
    final = c.clearance_m[-1]
    feasible = np.isfinite(final)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(np.degrees(sig[feasible]), final[feasible], "k-", label="closed form")
    sims = numbers["case4"]
    ax.plot([v["fov_deg"] for v in sims.values()],
            [v["simulated_final_clearance_m"] for v in sims.values()], "ro", label="simulated")
    ax.set(xlabel="sigma_max, deg", ylabel="maximum cross-track clearance, m",
           title="Fig. 10d: clearance against the field of view (alpha_1i = 20 deg)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig10d.png", dpi=90)
    plt.close(fig)
    numbers["fig10d"] = {"sigma_max_deg": [float(x) for x in np.degrees(sig[feasible])],
                         "clearance_m": [float(x) for x in final[feasible]]}
    (out / "numbers.json").write_text(json.dumps(numbers, indent=1) + "\n")
    return numbers
