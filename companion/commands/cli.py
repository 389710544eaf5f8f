# Charter: the command line. Parses arguments, calls the pure core or an adapter, prints a
# table or JSON, and turns every CompanionError into one line on stderr and its exit code.
"""``beacon-companion``: plan, design, run, simulate and disperse wall-following beacon flights.

Exit codes are those of :mod:`companion.errors` (0 ok, 2 bad input, 3 no autopilot,
4 autopilot refused or took over, 5 flight not completed).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from companion.adapters import files
from companion.config import load_scenario, pieces, url_problem
from companion.core.analysis import MAX_CHAIN_SEGMENTS, ClearanceOutOfRange, design_initial_heading
from companion.errors import CompanionError, ConfigError

#: `plan` prints every segment up to this many, then a summary (--all: every one)
PLAN_FULL_TABLE = 20
#: more corners than this are summarised in one line
PLAN_FULL_CORNERS = 10
#: truth rows kept for `simulate --plot` (evenly thinned: a 1 km flight has 10,000)
PLOT_ROWS = 20_000


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line and exit 2, like every other bad input
        self.print_usage(sys.stderr)
        raise ConfigError("command line", message)


def _table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


def cmd_plan(args) -> int:
    from companion.core.plan import plan_scenario

    scenario = load_scenario(args.config)
    plan = plan_scenario(scenario)
    if args.json:
        print(json.dumps(plan.to_json(), indent=2))
        if plan.open_reason:              # the JSON keys are fixed: why it stops, on stderr
            print(f"beacon-companion: plan: {_open_line(scenario, plan)}", file=sys.stderr)
        return 0
    g = scenario.guidance
    src = (f"Algorithm 1 for {g.desired_clearance_m:g} m" if g.desired_clearance_m is not None
           else "configured")
    print(f"scenario {args.config}: {len(scenario.beacons)} beacons, fov "
          f"{math.degrees(g.fov_rad):g} deg, alpha_1i {plan.alpha1_deg:.3f} deg ({src})")
    n = len(plan.segments)
    shown = [s for s in plan.segments
             if args.all or n <= PLAN_FULL_TABLE or s.k in (1, n) or s.k % 10 == 0]
    rows = [[str(s.k), str(s.beacon_id), f"{s.gain:.4f}", f"{s.alpha_i_deg:.3f}",
             f"{s.theta_i_deg:.3f}", f"{s.range_i_m:.3f}", f"{s.alpha_f_deg:.3f}",
             f"{s.theta_f_deg:.3f}", f"{s.range_f_m:.3f}", f"{s.beta:.4f}",
             f"{s.clearance_m:.4f}"] for s in shown]
    if rows:
        print(_table(["k", "beacon", "N_k", "alpha_i deg", "theta_i deg", "R_i m",
                      "alpha_f deg", "theta_f deg", "R_f m", "beta", "clearance m"], rows))
    if len(shown) < n:
        print(f"({len(shown)} of {n} segments: the first, the last and every tenth; --all "
              "for all)")
    _print_corners(scenario, plan.corners)
    if plan.open_reason:                 # past a corner, or a beacon out of the sensor's reach
        print(_open_line(scenario, plan))
    if not plan.segments:
        return 0
    print(f"n_min (eq. 42): {plan.n_min}   final clearance: {plan.final_clearance_m:.4f} m")
    print(_convergence_line(plan, len(plan.segments), g.final_heading_fraction))
    return 0


def _open_line(scenario, plan) -> str:
    """Where the closed form stops and why (the segments from the first not in it)."""
    cut = len(plan.segments)
    where = ("" if plan.out_of_reach else
             ", across the corner" if cut in {a for a, _ in pieces(scenario.beacons)}
             else ", after the corner")
    return (f"segments {cut + 1}-{len(scenario.beacons)} (from beacon "
            f"{scenario.beacons[cut].id}{where}): not in closed form: {plan.open_reason}")


def _print_corners(scenario, corners) -> None:
    """A broken line's corners: the wall's turn, the share of it the course takes and at
    which switch (the plan's ``corners``: each one, or a summary when there are many)."""
    if not corners:
        return
    how = ("auto: each corner's own, to keep the first piece's clearance"
           if scenario.guidance.corner_turn_fraction is None else "guidance.corner_turn_fraction")
    ids = [b.id for b in scenario.beacons]
    if len(corners) > PLAN_FULL_CORNERS:
        shares = [c.share + c.early_share for c in corners]
        later = sum(c.deferred for c in corners)
        split = sum(c.deferred and c.early_share != 0.0 for c in corners)
        fell = sum(c.fallback for c in corners)
        print(f"{len(corners)} corners: the course takes {min(shares):.3f}-{max(shares):.3f} "
              f"of each turn, {len(corners) - later} at the corner's switch, {later} at the "
              f"next ({split} of them split with the corner's switch) ({how}"
              + (f"; {fell} take the fallback share, with no closed-form choice" if fell
                 else "") + ")")
        return
    for c in corners:
        if c.deferred and c.early_share:
            when = (f"takes {c.early_share:+.3f} of it at the switch and {c.share:.3f} at the "
                    f"next (onto beacon {ids[c.at_place]})")
        elif c.deferred:
            when = (f"carried across the switch, then takes {c.share:.3f} of it at the next "
                    f"(onto beacon {ids[c.at_place]})")
        else:
            when = f"takes {c.share:.3f} of it at the switch"
        why = ("auto found no closed-form choice at this corner or one before it: the "
               "fallback share" if c.fallback else how)
        print(f"corner onto beacon {ids[c.place]}: the wall turns {math.degrees(c.turn_rad):+.1f}"
              f" deg (+: away from the vehicle); the course {when} ({why})")


def _convergence_line(plan, n_beacons: int, fraction: float) -> str:
    """Where the chain itself brings the heading under the fraction of eq. 41, beside eq. 42
    (which assumes beta_2 for every later segment and can be off either way)."""
    needed, goal = plan.segments_needed, f"|alpha| < {fraction * 100:g} % of alpha_1i"
    if needed is None:
        line = (f"{goal}: not reached along the chain with beacons continued at the last "
                f"spacing (a beacon out of view at a segment's start ends it first, or it "
                f"takes over {MAX_CHAIN_SEGMENTS} segments)")
    else:
        line = f"{goal} after segment {needed} of the chain"
        if needed > n_beacons:
            line += ", with beacons continued at the last spacing"
        if needed != plan.n_min:
            line += f" (eq. 42's n_min: {plan.n_min})"
    if needed is None or needed > n_beacons:
        left = abs(plan.segments[-1].alpha_f_deg / plan.alpha1_deg) * 100
        line += f"; after the last beacon it is still {left:.3g} % of alpha_1i"
    return line


def cmd_design(args) -> int:
    scenario = load_scenario(args.config)
    layout = scenario.layout
    fraction = scenario.guidance.final_heading_fraction
    try:
        d = design_initial_heading(layout, args.clearance, fraction)
    except ClearanceOutOfRange as exc:
        raise ConfigError("--clearance", str(exc), args.clearance) from None
    if args.json:
        print(json.dumps({"clearance_m": args.clearance, "alpha1_deg": math.degrees(d.alpha1_rad),
                          "n_min": d.n_min, "achieved_clearance_m": d.achieved_clearance_m}))
        return 0
    print(f"desired clearance {args.clearance:g} m -> alpha_1i = "
          f"{math.degrees(d.alpha1_rad):.4f} deg, clearance {d.achieved_clearance_m:.6f} m "
          f"after {d.n_min} segments (Algorithm 1)")
    return 0


def _make_source(scenario):
    from companion.adapters.bearings import MavlinkBearings, UdpJsonBearings, VirtualBearings

    src = scenario.sensor.source
    if src == "udp_json":
        try:
            return UdpJsonBearings(scenario.sensor.url, scenario.sensor.allow_from)
        except (OSError, OverflowError, ValueError) as exc:
            raise ConfigError("sensor.url", f"cannot open: {exc}", scenario.sensor.url) from None
    if src == "virtual":
        return VirtualBearings(scenario.beacon_index(),
                               scenario.guidance.fov_rad + math.radians(10.0),
                               scenario.virtual_failed_places())
    if scenario.sensor.url:
        from companion.adapters.link import MavLink

        try:
            return MavlinkBearings(MavLink(scenario.sensor.url, scenario.mavlink.system_id,
                                           scenario.mavlink.component_id,
                                           lock_first_sender=True,
                                           allow_from=scenario.sensor.allow_from))
        except (OSError, OverflowError, ValueError, ImportError) as exc:
            raise ConfigError("sensor.url", f"cannot open: {exc}", scenario.sensor.url) from None
    return MavlinkBearings()


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _companion_factory(scenario, log):
    from companion.adapters.link import MavLink
    from companion.flight.runner import Companion

    key = None
    if scenario.mavlink.signing_key_file is not None:
        from companion.adapters.signing import load_key

        key = load_key(scenario.signing_key_path, link_id=scenario.mavlink.signing_link_id)

    def make(url, spin_ahead_s: float | None = None, lockstep: bool = False):
        try:
            ml = scenario.mavlink
            link = MavLink(url, ml.system_id, ml.component_id, ml.autopilot_system_id,
                           ml.autopilot_component_id, signing=key)
        except (OSError, OverflowError, ValueError, ImportError) as exc:    # serial errors are OSErrors
            raise ConfigError("--connect", f"cannot open: {exc}", url) from None
        source = _make_source(scenario)
        _open_log(scenario, link, source, log)
        companion = Companion(scenario, link, source, log, spin_ahead_s=spin_ahead_s,
                              max_tick_age_s=math.inf if lockstep else None)
        _install_signals(companion)
        return companion, link

    return make


def _open_log(scenario, link, source, log) -> None:
    """The flight's .tlog (``log:``), the scenario's text first; closed with the link. A
    directory that cannot be written is one warning line and no log."""
    if not scenario.log.enabled:
        return
    from companion.adapters.tlog import TlogWriter, log_path

    path = log_path(scenario.log.dir, scenario.source_path)
    tlog = TlogWriter(path, lambda line: log(f"beacon-companion: warning: {line}"),
                      scenario.mavlink.system_id, scenario.mavlink.component_id)
    if not tlog.active:
        return
    if scenario.source_path:
        import contextlib

        with contextlib.suppress(ConfigError):      # it was read a moment ago
            tlog.scenario(files.read_text(scenario.source_path, "log",
                                          files.MAX_SCENARIO_BYTES))
    link.attach_log(tlog, owns=True)
    source.attach_log(tlog)


def _install_signals(companion) -> None:
    import signal

    def handler(signum, frame):
        companion.stop_signal = signum

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _plan_ahead(scenario, failed=frozenset()):
    """The closed-form plan of a flight about to be flown (``failed``: the beacon ids the
    stub fails); says on stderr, before it flies, when the plan finds a beacon beyond the
    sensor's range (the flight would end there)."""
    from companion.core.plan import plan_scenario

    scenario.corner_schedule()    # the flight's, with its contingencies: the plan's served
    plan = plan_scenario(scenario, failed)
    if plan.out_of_reach:
        print(f"beacon-companion: warning: plan: {_open_line(scenario, plan)}",
              file=sys.stderr, flush=True)
    return plan


def _why(plan, outcome: str, reason: str, reached: list) -> str:
    """A failed flight's reason, with the plan's when the flight ended where the closed form
    stops (``reached``: the beacon ids switched onto, in order): a beacon out of view at a
    corner, or beyond the sensor's range."""
    if outcome == "completed" or not plan.open_reason:
        return reason
    m = len(plan.segments)           # the first beacon is acquired, not switched onto
    there = (not reached if m <= 1 else
             len(reached) == m - 1 and reached[-1] == plan.segments[-1].beacon_id)
    return f"{reason}; the plan: {plan.open_reason}" if there else reason


def cmd_run(args) -> int:
    if args.connect is not None and (problem := url_problem(args.connect)) is not None:
        raise ConfigError("--connect", problem, args.connect)
    scenario = load_scenario(args.config)
    plan = _plan_ahead(scenario)
    url = args.connect or scenario.mavlink.url
    companion, link = _companion_factory(scenario, _log)(url)
    try:
        return companion.run().exit_code
    finally:       # also when the flight ended in an error (its one line follows on stderr)
        link.close()
        companion.source.close()
        result = companion.result
        if result.first_heartbeat_wall_s is not None:
            outcome = "error" if result.outcome == "running" else result.outcome
            why = _why(plan, outcome, result.reason, [s.to_beacon for s in result.switches])
            print(f"outcome {outcome}{' (' + why + ')' if why else ''}: "
                  f"{len(result.switches)} segment ends, {result.setpoints_sent} setpoints, "
                  f"{link.bad_crc} corrupt frames dropped"
                  + "".join(f", {n} {why}" for why, n in
                            companion.dropped().items()))
            latency = result.answer_latency.summary()
            if latency is not None:
                print(latency.describe())
            if link.tlog is not None:
                print(f"telemetry log: {link.tlog.path}")


def cmd_simulate(args) -> int:
    from companion.flight.simulate import simulate

    if args.gcs is not None and (problem := url_problem(args.gcs)) is not None:
        raise ConfigError("--gcs", problem, args.gcs)
    scenario = load_scenario(args.config)
    if args.plot:
        from companion.commands.plot import check_output

        check_output(args.plot)      # fail before the flight, not after it
    if args.truth:
        files.check_writable(args.truth, "--truth")
    log = _log
    plan = _plan_ahead(scenario, scenario.stub_failed_beacons)
    report = simulate(scenario, _companion_factory(scenario, log), args.realtime, args.truth,
                      log, args.gcs, keep_rows=PLOT_ROWS if args.plot else 0)
    why = _why(plan, report.outcome, report.reason,
               [s["to_beacon"] for s in report.switches if s["to_beacon"] is not None])
    if args.json:
        print(json.dumps(report.to_json()))
        if report.exit_code and why:                # why, on stderr (the JSON keys are fixed)
            print(f"beacon-companion: {report.outcome}: {why}", file=sys.stderr)
    else:
        rows = [[f"{s['t_s']:.3f}", str(s["from_beacon"]), str(s["to_beacon"]),
                 f"{s['clearance_m']:.4f}", f"{s['heading_deg']:.3f}"] for s in report.switches]
        print(_table(["t s", "from", "to", "clearance m", "heading deg"], rows or [[""] * 5]))
        speed = report.sim_time_s / report.wall_time_s if report.wall_time_s > 0 else math.inf
        print(f"outcome {report.outcome}{' (' + why + ')' if why else ''}; "
              f"final clearance {report.final_clearance_m:.4f} m, heading "
              f"{report.final_heading_deg:.3f} deg; sim {report.sim_time_s:.2f} s in "
              f"{report.wall_time_s:.2f} s wall ({speed:.0f}x); {report.setpoints_sent} setpoints")
        if report.answer_latency is not None:
            print(("" if args.realtime else "lockstep ") + report.answer_latency.describe())
        if report.log_path:
            print(f"telemetry log: {report.log_path}")
    if args.plot:
        from companion.commands.plot import plot_flight

        plot_flight(scenario, report, args.plot)
    if report.outcome != "completed" and report.exit_code == 0:
        return 5
    return report.exit_code


def _whole(text: str, key: str, lo: int, hi: int = 10**9) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(key, f"must be a whole number in [{lo}, {hi}]", text) from None
    if not lo <= value <= hi:
        raise ConfigError(key, f"must be a whole number in [{lo}, {hi}]", value)
    return value


class _Progress:
    """A tqdm bar of flights on stderr, silent when stderr is not a terminal."""

    def __init__(self, total: int):
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="flight", unit_scale=True, file=sys.stderr,
                        disable=not sys.stderr.isatty(), leave=False)

    def __call__(self, n: int) -> None:
        self.bar.update(n)

    def close(self) -> None:
        self.bar.close()


def _warn_unmodelled(scenario) -> None:
    """One warning line naming the ``sim`` keys the Monte Carlo flights do not model."""
    from companion.config import unmodelled_sim_keys

    keys = unmodelled_sim_keys(scenario)
    if keys:
        _log(f"beacon-companion: warning: sim keys not modelled by the Monte Carlo flights "
             f"(flown as if absent; docs/montecarlo.md): {', '.join(keys)}")


def cmd_montecarlo(args) -> int:
    from companion.config import flight_model
    from companion.flight.montecarlo import BLOCK, CHUNK_BLOCKS, Study, run_study

    runs = _whole(args.runs, "--runs", 1)
    seed = _whole(args.seed, "--seed", 0, 2**63 - 1)
    workers = None if args.workers is None else _whole(args.workers, "--workers", 1, 1024)
    chunk = (CHUNK_BLOCKS if args.chunk_size is None else
             -(-_whole(args.chunk_size, "--chunk-size", 1) // BLOCK))
    scenario = load_scenario(args.config)
    if args.plot:
        from companion.commands.plot import check_output

        check_output(args.plot)
    study = Study(flight_model(scenario), scenario.dispersion, runs, seed)
    _warn_unmodelled(scenario)
    bar = _Progress(runs)
    try:
        summary, tracks = run_study(study, workers, args.scheduler, chunk,
                                    keep_tracks=FAN_TRACKS if args.plot else 0, progress=bar)
    finally:
        bar.close()
    out = summary.to_json(seed)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"scenario {args.config}: {runs} flights, seed {seed}; completed "
              f"{out['completed_fraction'] * 100:.2f} %")
        rows = []
        for key, label in (("final_clearance_m", "final clearance m"),
                           ("final_heading_deg", "final heading deg"),
                           ("min_clearance_m", "least clearance m"), ("time_s", "flight time s"),
                           ("segments", "segments")):
            st = out[key]
            rows.append([label] + (["-"] * 5 if st["mean"] is None else
                                   [f"{st[k]:.4f}" for k in ("mean", "std", "p01", "p50",
                                                              "p99")]))
        print(_table(["of the completed", "mean", "std", "p01", "p50", "p99"], rows))
        if out["failures"]:
            print("failed: " + ", ".join(f"{k} {v}" for k, v in out["failures"].items()))
    if args.plot:
        from companion.commands.plot import plot_montecarlo
        from companion.core.plan import plan_scenario

        failed = scenario.stub_failed_beacons
        plot_montecarlo(scenario, summary, tracks or [], plan_scenario(scenario, failed),
                        args.plot, failed)
    return 0


#: trajectories drawn in the montecarlo plot's fan
FAN_TRACKS = 60


def _with_value(doc: dict, key: str, value: float, scenario) -> dict:
    """A copy of the scenario document with ``key`` set to ``value``."""
    import copy

    doc = copy.deepcopy(doc)
    section, name = key.split(".", 1)
    if key == "beacons.spacing_m":
        first, last = scenario.beacons[0], scenario.beacons[-1]
        length = math.hypot(last.north_m - first.north_m, last.east_m - first.east_m)
        un, ue = (last.north_m - first.north_m) / length, (last.east_m - first.east_m) / length
        for k, b in enumerate(doc["beacons"]):
            b["north_m"] = first.north_m + k * value * un
            b["east_m"] = first.east_m + k * value * ue
        return doc
    node = doc.setdefault(section, {}) or {}
    doc[section] = node
    if key == "guidance.initial_heading_deg":
        node.pop("desired_clearance_m", None)
    node[name] = value
    return doc


def _check_value(doc: dict, key: str, value: float, scenario, source: str) -> None:
    """A swept value the YAML refuses is bad input (a ConfigError naming the key and the
    value); one the YAML takes but the geometry cannot fly (eq. 1, a clearance out of
    Algorithm 1's reach) is a point the grid marks infeasible."""
    from companion.config import parse_scenario
    from companion.errors import InfeasibleGeometry

    try:
        parse_scenario(_with_value(doc, key, value, scenario), source)
    except InfeasibleGeometry:
        pass
    except ConfigError as exc:
        raise ConfigError("--param", f"{key}={value:g}: {exc.one_line()}") from None


def _regular_spacing(scenario) -> float:
    """The spacing of a straight, evenly spaced layout; a ConfigError otherwise."""
    frame = scenario.frame
    xs = [frame.ned2wall(b.north_m, b.east_m)[0] for b in scenario.beacons]
    gaps = [b - a for a, b in zip(xs, xs[1:], strict=False)]
    if len(scenario.frames) > 1 or max(gaps) - min(gaps) > 1e-6 * max(gaps):
        raise ConfigError("--param", "beacons.spacing_m needs a straight layout with its "
                          "beacons evenly spaced")
    return sum(gaps) / len(gaps)


def cmd_sweep(args) -> int:
    from companion.config import DISPERSION_KEYS, flight_model, load_document, parse_scenario
    from companion.core.sweep import closed_form_grid, parse_axis
    from companion.errors import InfeasibleGeometry
    from companion.flight.montecarlo import Study, run_study

    extra = tuple(f"dispersion.{k}" for k, *_ in DISPERSION_KEYS)
    axes = []
    for text in args.param:
        try:
            axes.append(parse_axis(text, extra))
        except ValueError as exc:
            raise ConfigError("--param", str(exc)) from None
    if not 1 <= len(axes) <= 2 or len({a.key for a in axes}) != len(axes):
        raise ConfigError("--param", "give one or two different keys")
    runs = None if args.runs is None else _whole(args.runs, "--runs", 1)
    seed = _whole(args.seed, "--seed", 0, 2**63 - 1)
    workers = None if args.workers is None else _whole(args.workers, "--workers", 1, 1024)
    doc = load_document(args.config)
    scenario = parse_scenario(doc, args.config)
    if args.plot:
        from companion.commands.plot import check_output

        check_output(args.plot)
    spacing = (_regular_spacing(scenario) if any(a.key == "beacons.spacing_m" for a in axes)
               else None)
    for a in axes:                                   # every value, before any work
        for v in a.values:
            _check_value(doc, a.key, v, scenario, args.config)
    failed = scenario.stub_failed_beacons
    if runs is not None:
        flight_model(scenario)                       # the sim keys, before any flight
        _warn_unmodelled(scenario)
    g = scenario.guidance
    grid = closed_form_grid(scenario.layout, g.initial_heading_rad, axes,
                            g.final_heading_fraction, spacing, failed, g.desired_clearance_m)
    points = []
    import itertools

    import numpy as np

    for idx in itertools.product(*(range(len(a.values)) for a in axes)):
        values = {a.key: a.values[i] for a, i in zip(axes, idx, strict=True)}
        point = {"values": values, "feasible": bool(grid.feasible[idx]),
                 "reason": grid.reason[idx], "n_min": int(grid.n_min[idx]),
                 "n_min_jump": bool(grid.n_min_jump[idx]),
                 "final_clearance_m": (float(grid.final_clearance_m[idx])
                                       if grid.feasible[idx] else None)}
        if runs is not None:
            point["montecarlo"] = None
            if grid.feasible[idx]:
                d = doc
                for k, v in values.items():
                    d = _with_value(d, k, v, scenario)
                try:
                    sc = parse_scenario(d, args.config)
                except InfeasibleGeometry as exc:    # the grid says so first; in case
                    point["feasible"], point["final_clearance_m"] = False, None
                    point["reason"] = exc.one_line()
                else:
                    summary, _ = run_study(Study(flight_model(sc), sc.dispersion, runs, seed),
                                           workers)
                    point["montecarlo"] = summary.to_json(seed)
        points.append(point)
    out = {"params": [{"key": a.key, "values": list(a.values)} for a in axes], "points": points}
    if args.json:
        print(json.dumps(out))
    else:
        keys = [a.key for a in axes]
        header = keys + ["final clearance m", "n_min", "mark"]
        if runs is not None:
            header += ["completed %", "mean m", "std m", "p01 m", "least p01 m"]
        rows = []
        for p in points:
            mark = ("infeasible" if not p["feasible"] else
                    "n_min jump" if p["n_min_jump"] else "")
            row = [f"{p['values'][k]:g}" for k in keys] + [
                "-" if p["final_clearance_m"] is None else f"{p['final_clearance_m']:.4f}",
                str(p["n_min"]), mark]
            if runs is not None:
                mc = p["montecarlo"]
                row += (["-"] * 5 if mc is None else [
                    f"{100 * mc['completed_fraction']:.1f}",
                    *("-" if mc["final_clearance_m"][k] is None else
                      f"{mc['final_clearance_m'][k]:.4f}" for k in ("mean", "std", "p01")),
                    "-" if mc["min_clearance_m"]["p01"] is None else
                    f"{mc['min_clearance_m']['p01']:.4f}"])
            rows.append(row)
        print(_table(header, rows))
        reasons = sorted({p["reason"] for p in points if p["reason"]})
        for r in reasons:
            print(f"infeasible: {r}")
    if args.plot:
        from companion.commands.plot import plot_sweep

        plot_sweep(out, grid, np, args.plot)
    return 0


def cmd_figures(args) -> int:
    from companion.commands.figures import CONFIG, draw_figures

    if not (CONFIG / "paper_case1.yaml").exists():
        raise ConfigError("figures", f"needs the paper's scenarios in {CONFIG} (a source "
                          "checkout of the project)")
    from companion.commands.plot import pyplot

    pyplot()                          # before any work: the extra, then the folder
    files.check_directory(args.out, "--out")
    numbers = draw_figures(args.out)
    f5 = numbers["fig5"]
    print(f"Fig. 5: theta_1i {f5['theta1_deg']:.2f} deg, alpha_1i up to "
          f"{f5['alpha1_max_deg']:.2f} deg, d_min {f5['d_min_m']:.3f} m, d_max "
          f"{f5['d_max_m']:.3f} m")
    rows = [[name, f"{v['alpha1_deg']:.3f}", f"{v['fov_deg']:g}",
             f"{v['plan_final_clearance_m']:.4f}", f"{v['simulated_final_clearance_m']:.4f}",
             str(v["segments"]), f"{v['simulated_time_s']:.2f}"]
            for key in ("case1", "case2", "case3", "case4") for name, v in numbers[key].items()]
    print(_table(["case", "alpha_1i deg", "fov deg", "closed form m", "simulated m",
                  "segments", "time s"], rows))
    print(f"figures and numbers.json in {args.out}")
    return 0


def cmd_replay(args) -> int:
    from companion.flight.replay import replay

    if args.plot:
        from companion.commands.plot import check_output

        check_output(args.plot)
    rep = replay(args.log)
    if args.json:
        print(json.dumps(rep.to_json()))
    else:
        print(f"{args.log}: {rep.recorded} setpoints recorded, {rep.replayed} replayed, "
              f"{rep.identical} identical to the last bit; replayed flight: {rep.outcome}")
        d = rep.first_divergence
        if d is not None:
            print(f"first divergence: setpoint {d.index + 1} (t = {d.t_s:.3f} s)")
            for key in d.recorded or d.replayed:
                a = d.recorded.get(key) if d.recorded else None
                b = d.replayed.get(key) if d.replayed else None
                print(f"  {key:>16}: recorded {a!r:>24}  replayed {b!r:>24}"
                      + ("" if a == b else "  <-"))
    if args.plot:
        from companion.commands.plot import plot_replay

        plot_replay(rep, args.plot)
    return 0 if rep.same else 1


def cmd_report(args) -> int:
    from companion.commands.plot import check_output
    from companion.core.plan import plan_scenario
    from companion.flight.replay import flown_report, replay

    check_output(args.plot)
    rep = replay(args.log)
    sc = rep.scenario
    failed = sc.stub_failed_beacons
    plan = plan_scenario(sc, failed)
    flown = flown_report(rep)
    if flown.guide_start_t_s is None:
        raise ConfigError(args.log, "guidance never began in this flight: nothing to report")
    rows = []
    for k, s in enumerate(flown.switches):
        planned = plan.segments[k].clearance_m if k < len(plan.segments) else math.nan
        rows.append([str(k + 1), str(s["from_beacon"]), f"{s['t_s']:.3f}",
                     f"{planned:.4f}", f"{s['clearance_m']:.4f}",
                     f"{s['clearance_m'] - planned:+.4f}"])
    print(f"{args.log}: {len(sc.beacons)} beacons, alpha_1i "
          f"{math.degrees(sc.guidance.initial_heading_rad):.3f} deg, outcome {rep.outcome}")
    print(_table(["segment", "beacon", "ends at t s", "planned clearance m",
                  "flown clearance m", "flown - planned m"], rows or [[""] * 6]))
    from companion.commands.plot import plot_flight

    plot_flight(sc, flown, args.plot, plan=plan)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="beacon-companion", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sp = sub.add_parser("plan", help="closed-form prediction of every segment")
    sp.add_argument("config")
    sp.add_argument("--json", action="store_true")
    sp.add_argument("--all", action="store_true",
                    help=f"every segment in the table (over {PLAN_FULL_TABLE} segments it shows "
                         "the first, the last and every tenth)")
    sp.set_defaults(func=cmd_plan)
    sd = sub.add_parser("design", help="Algorithm 1: initial heading for a clearance")
    sd.add_argument("config")
    sd.add_argument("--clearance", type=float, required=True, metavar="METRES")
    sd.add_argument("--json", action="store_true")
    sd.set_defaults(func=cmd_design)
    sr = sub.add_parser("run", help="fly a real autopilot over MAVLink")
    sr.add_argument("config")
    sr.add_argument("--connect", metavar="URL", help="pymavlink URL (default mavlink.url)")
    sr.set_defaults(func=cmd_run)
    ss = sub.add_parser("simulate", help="fly against the bundled SITL stub")
    ss.add_argument("config")
    ss.add_argument("--json", action="store_true")
    ss.add_argument("--truth", metavar="FILE")
    ss.add_argument("--plot", metavar="FILE.png")
    ss.add_argument("--realtime", action="store_true")
    ss.add_argument("--gcs", metavar="URL",
                    help="the stub's ground-station link, e.g. udpout:127.0.0.1:14550 for QGC")
    ss.set_defaults(func=cmd_simulate)
    sm = sub.add_parser("montecarlo", help="many simulated flights with the dispersion: "
                        "how often it completes, how close it gets, where it ends")
    sm.add_argument("config")
    sm.add_argument("--runs", default="1000", metavar="N")
    sm.add_argument("--seed", default="0", metavar="S")
    sm.add_argument("--workers", metavar="K", help="processes (default: the CPU count)")
    sm.add_argument("--scheduler", metavar="ADDRESS",
                    help="a Dask scheduler, tcp://HOST:8786 (the cluster extra)")
    sm.add_argument("--chunk-size", metavar="N", help="flights per batch (whole blocks of "
                    "256; the results do not depend on it)")
    sm.add_argument("--json", action="store_true")
    sm.add_argument("--plot", metavar="FILE.png")
    sm.set_defaults(func=cmd_montecarlo)
    sw = sub.add_parser("sweep", help="the closed form (and Monte Carlo) over a grid of one "
                        "or two keys")
    sw.add_argument("config")
    sw.add_argument("--param", action="append", required=True, metavar="KEY=START:STOP:STEP",
                    help="guidance.fov_deg, guidance.initial_heading_deg, vehicle.speed_m_s, "
                         "beacons.spacing_m or dispersion.<key>; once or twice")
    sw.add_argument("--runs", metavar="N", help="Monte Carlo flights at every point")
    sw.add_argument("--seed", default="0", metavar="S")
    sw.add_argument("--workers", metavar="K")
    sw.add_argument("--json", action="store_true")
    sw.add_argument("--plot", metavar="FILE.png")
    sw.set_defaults(func=cmd_sweep)
    sf = sub.add_parser("figures", help="the paper's Figs. 5-10 from the closed form and the "
                        "batch simulator, with the numbers they are drawn from")
    sf.add_argument("--out", default="figures", metavar="DIR")
    sf.set_defaults(func=cmd_figures)
    sy = sub.add_parser("replay", help="feed a flight's .tlog through the flight loop and "
                        "compare every setpoint with the recorded one")
    sy.add_argument("log", metavar="LOG.tlog")
    sy.add_argument("--json", action="store_true")
    sy.add_argument("--plot", metavar="FILE.png")
    sy.set_defaults(func=cmd_replay)
    sq = sub.add_parser("report", help="a flight's .tlog as simulate --plot draws it, with "
                        "the closed form, and the planned against the flown clearance")
    sq.add_argument("log", metavar="LOG.tlog")
    sq.add_argument("--plot", metavar="FILE.png", required=True)
    sq.set_defaults(func=cmd_report)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except CompanionError as exc:
        print(f"beacon-companion: error: {exc.one_line()}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:          # `... --json | head`: the reader left; no traceback
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
