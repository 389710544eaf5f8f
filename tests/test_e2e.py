"""End to end: the companion against the stub as a subprocess, over real UDP on loopback."""

import csv
import re
import select
import signal
import statistics
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as M

from companion.adapters.link import CURRENT_MODE_ID, MASK_POS_YAWRATE
from companion.config import load_scenario
from companion.core.plan import plan_scenario
from tests.helpers import (
    ROOT,
    case1,
    companion_and_stub,
    free_udp_port,
    run_cli,
    simulate,
    stop,
    wait_for_line,
    write_yaml,
)

#: the companion stamps a setpoint after its sendto returns; the relay's kernel stamp of it
#: comes inside that call, so the companion's figure may exceed the relay's by the return.
#: On a loaded 2-core machine the relay, woken by the setpoint, often runs before that
#: return (0.2 ms failed 3 runs in 7 under -n 2 in session 5, with the machine 3-10 x slower
#: than before). Still far below what the figures tell apart: a figure counted from the
#: ATTITUDE instead of the camera's datagram would be 15 ms more.
SENDTO_ALLOWANCE_MS = 0.5
PAPER_CASES = sorted(p.name for p in (ROOT / "config").glob("paper_case*.yaml"))


@pytest.mark.parametrize("name", PAPER_CASES)
def test_every_shipped_case_completes_and_matches_closed_form(name):
    path = ROOT / "config" / name
    sc = load_scenario(path)
    plan = plan_scenario(sc, frozenset(sc.sim.get("failed_beacons", [])))
    r, d = simulate(path)
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    assert set(d) == {"outcome", "switches", "final_clearance_m", "final_heading_deg",
                      "sim_time_s", "wall_time_s", "setpoints_sent", "dropped"}
    assert d["dropped"] == {}            # nobody else on the link, nothing broken
    assert len(d["switches"]) == len(plan.segments)
    for sw, seg in zip(d["switches"], plan.segments, strict=True):
        assert sw["from_beacon"] == seg.beacon_id
        assert sw["clearance_m"] == pytest.approx(seg.clearance_m, rel=0.02)
        assert sw["heading_deg"] == pytest.approx(seg.alpha_f_deg, abs=0.5)
    assert d["switches"][-1]["to_beacon"] is None
    if name == "paper_case3.yaml":
        assert [(s["from_beacon"], s["to_beacon"]) for s in d["switches"]][1] == (2, 4)
        assert "end: completed (skipped beacon 3, never seen)" in r.stderr


def test_a_beacon_seen_then_skipped_is_not_a_completed_flight(tmp_path):
    """Beacon 3 fails at 4 s, after it was in view and before its segment: the law goes from
    2 to 4 as in Case 3, but the flight is not the one the layout promised (exit 5)."""
    path = write_yaml(tmp_path, case1(sim={"beacon_failures": [{"id": 3, "t_s": 4.0}]}))
    r, d = simulate(path)
    assert r.returncode == 5 and d["outcome"] == "beacon_skipped", r.stderr
    assert [(s["from_beacon"], s["to_beacon"]) for s in d["switches"]][1] == (2, 4)
    assert "beacon 3 passed over at a switch after being in view" in r.stderr


@pytest.mark.parametrize(("name", "mode"), [("px4_sih.yaml", "OFFBOARD"),
                                            ("ardupilot_sitl.yaml", "GUIDED")])
def test_shipped_sitl_scenarios_fly_against_the_stub(name, mode):
    """The scenarios for a real PX4 SIH and ArduPilot SITL also fly against the stub: from
    the ground (climb), with virtual bearings, to the closed-form final clearance."""
    path = ROOT / "config" / name
    r, d = simulate(path)
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    assert f"{mode} confirmed by HEARTBEAT; arming" in r.stderr and "climb:" in r.stderr
    ideal = plan_scenario(load_scenario(path)).final_clearance_m
    assert d["final_clearance_m"] == pytest.approx(ideal, rel=0.02)


def test_virtual_source_flies_case1(tmp_path):
    path = write_yaml(tmp_path, case1(sensor={"source": "virtual"}))
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    ref = plan_scenario(load_scenario(path))
    assert d["final_clearance_m"] == pytest.approx(ref.final_clearance_m, rel=0.02)


@pytest.mark.parametrize(("source", "url"), [("udp_json", "udp:127.0.0.1:{port}"),
                                             ("mavlink", "udpin:0.0.0.0:{port}")])
def test_simulate_feeds_a_separate_sensor_url(tmp_path, source, url):
    """With sensor.url set, the stub's camera sends to it (JSON or LANDING_TARGET), not on
    the autopilot link, so `simulate` flies any scenario a user writes for a real flight."""
    path = write_yaml(tmp_path, case1(sensor={"source": source,
                                              "url": url.format(port=free_udp_port())}))
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    plan = plan_scenario(load_scenario(path))
    for sw, seg in zip(d["switches"], plan.segments, strict=True):
        assert sw["clearance_m"] == pytest.approx(seg.clearance_m, rel=0.02)


def test_ground_start_arms_climbs_and_completes(tmp_path):
    path = write_yaml(tmp_path, case1(sim={"start_airborne": False}, mavlink={"arm": True}))
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    for stage in ("request_control", "arming", "climb", "align", "guide", "done"):
        assert stage in r.stderr
    assert r.stderr.index("arming") < r.stderr.index("climb") < r.stderr.index("guide")


def test_a_refused_arming_says_what_the_autopilot_said(tmp_path):
    """A pre-arm check fails (sim.refuse_arming): exit 4 with the MAV_RESULT and the
    autopilot's STATUSTEXT, which comes after the COMMAND_ACK, as on the real ones. PX4
    sends STATUSTEXT to GCS peers only, so a companion hears the result alone."""
    why = "PreArm: Need Position Estimate"
    for autopilot, result, said in (
            ("ardupilot", "MAV_RESULT_FAILED", f' (it said: "{why}")'),
            ("px4", "MAV_RESULT_TEMPORARILY_REJECTED", "")):
        path = write_yaml(tmp_path, case1(sim={"autopilot": autopilot, "start_airborne": False,
                                               "refuse_arming": why}, mavlink={"arm": True}))
        r = run_cli("simulate", str(path))
        assert r.returncode == 4, r.stderr
        assert f"autopilot rejected arming: {result}{said}); final" in r.stdout
        assert (f"autopilot says: {why}" in r.stderr) == bool(said)
        assert "Traceback" not in r.stderr


@pytest.mark.parametrize("companion_side", [
    {},                                                   # default: the course loop
    {"vehicle": {"velocity_tau_s": 0.5}, "guidance": {"course_ki_1_s": 0.0}},   # lead only
])
def test_lagging_vehicle_still_completes_within_10_percent(tmp_path, companion_side):
    """sim.velocity_tau_s 0.5: uncompensated, the final clearance was +10.0 % (3.48 m)."""
    ideal = plan_scenario(load_scenario(ROOT / "config" / "paper_case1.yaml")).final_clearance_m
    doc = case1(sim={"velocity_tau_s": 0.5})
    for section, keys in companion_side.items():
        doc[section] = {**doc[section], **keys}
    r, d = simulate(write_yaml(tmp_path, doc))
    assert d["outcome"] == "completed", r.stderr
    assert d["final_clearance_m"] == pytest.approx(ideal, rel=0.02)    # issue: 10 %


@pytest.mark.parametrize("source", ["mavlink", "virtual"])
def test_px4_like_telemetry_rates_with_lag(tmp_path, source):
    """ATTITUDE 100 Hz, LOCAL_POSITION_NED 30 Hz (PX4's onboard link), 50 Hz setpoints and
    a 0.5 s velocity lag: each course measurement is used once, and the flight still
    matches the closed form."""
    path = write_yaml(tmp_path, case1(sim={"telemetry_rate_hz": 100, "position_rate_hz": 30,
                                           "velocity_tau_s": 0.5}, sensor={"source": source}))
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    ideal = plan_scenario(load_scenario(path)).final_clearance_m
    assert d["final_clearance_m"] == pytest.approx(ideal, rel=0.02)


def test_pilot_takeover_stops_and_exits_4(tmp_path):
    takeover_s, tick_s = 6.0, 0.02     # sim.pilot_takeover_s; 50 Hz ticks and setpoints
    path = write_yaml(tmp_path, case1(sim={"pilot_takeover_s": takeover_s}))
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert r.returncode == 4, r.stderr
    assert d["outcome"] == "offboard_lost"
    assert "stopped: autopilot switched to POSCTL" in r.stderr
    rows = truth.read_text().splitlines()
    assert any(",POSCTL," in row for row in rows)
    # One setpoint per tick from the first tick (t = 0.02 s, or 0.04 s when the companion
    # starts a little late) up to the last tick that still showed OFFBOARD (t = takeover_s);
    # the CURRENT_MODE announcing POSCTL comes with the next tick (the companion asks for it
    # at the setpoint rate; PX4's HEARTBEAT is 1 Hz), which is not answered: the companion
    # stopped within one period.
    assert d["setpoints_sent"] in (round(takeover_s / tick_s) - 1, round(takeover_s / tick_s))
    stop_t = float(r.stderr.split("stopped: autopilot")[0].rsplit("[t=", 1)[1].split(" s]")[0])
    assert takeover_s < stop_t <= takeover_s + tick_s + 1e-9


@pytest.mark.parametrize(("telemetry_hz", "setpoint_hz"), [(100, 50), (50, 25)])
def test_setpoint_rate_below_the_attitude_rate(tmp_path, telemetry_hz, setpoint_hz):
    """PX4 streams ATTITUDE at 100 Hz on its onboard link: the companion answers at
    mavlink.setpoint_rate_hz, and the flight still matches the closed form."""
    path = write_yaml(tmp_path, case1(sim={"telemetry_rate_hz": telemetry_hz},
                                      mavlink={"setpoint_rate_hz": setpoint_hz}))
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    assert d["setpoints_sent"] / d["sim_time_s"] == pytest.approx(setpoint_hz, rel=0.02)
    ideal = plan_scenario(load_scenario(path)).final_clearance_m
    assert d["final_clearance_m"] == pytest.approx(ideal, rel=0.02)


def test_body_ned_frame_flies_case1(tmp_path):
    path = write_yaml(tmp_path, case1(mavlink={"frame": "body_ned"}))
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert d["outcome"] == "completed", r.stderr
    plan = plan_scenario(load_scenario(path))
    for sw, seg in zip(d["switches"], plan.segments, strict=True):
        assert sw["clearance_m"] == pytest.approx(seg.clearance_m, rel=0.02)
        assert sw["heading_deg"] == pytest.approx(seg.alpha_f_deg, abs=0.5)
    import csv

    with truth.open() as f:
        frames = {row["sp_frame"] for row in csv.DictReader(f) if row["mode"] == "OFFBOARD"}
    assert str(M.MAV_FRAME_BODY_NED) in frames     # the guide phase streamed BODY_NED


def test_stale_sensor_holds_then_resumes(tmp_path):
    path = write_yaml(tmp_path, case1(sim={"sensor_blackout": [{"start_s": 5.0, "end_s": 6.0}]},
                                      sensor={"timeout_s": 0.5, "hold_max_s": 3.0}))
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert d["outcome"] == "completed", r.stderr
    assert "hold: bearings older than 0.5 s" in r.stderr and "resuming guidance" in r.stderr
    hold_line = next(ln for ln in r.stderr.splitlines() if "hold: bearings" in ln)
    t_hold = float(hold_line.split("t=")[1].split("s]")[0])
    assert 5.0 < t_hold <= 5.0 + 0.5 + 0.05


def test_stale_sensor_ends_after_hold_max(tmp_path):
    path = write_yaml(tmp_path, case1(sim={"sensor_blackout": [{"start_s": 5.0, "end_s": 60.0}]},
                                      sensor={"timeout_s": 0.5, "hold_max_s": 1.0}))
    r, d = simulate(path)
    assert d["outcome"] == "sensor_lost" and r.returncode == 5, r.stderr


def test_simulate_plots_the_flight_and_prints_a_summary(tmp_path):
    import matplotlib.image

    png = tmp_path / "flight.png"
    r = run_cli("simulate", str(ROOT / "config" / "paper_case1.yaml"), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["t", "s", "from", "to", "clearance", "m", "heading", "deg"]
    assert lines[-3].startswith("outcome completed; final clearance")
    assert lines[-2].startswith("lockstep answer latency median")
    assert lines[-1].startswith("telemetry log: logs/") and lines[-1].endswith(".tlog")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert matplotlib.image.imread(png).shape[:2] == (700, 1100)     # 11 x 7 in at 100 dpi


def test_plot_without_matplotlib_is_one_clear_line(tmp_path):
    """Without the ``plot`` extra: exit 2 naming the fix, no traceback, before flying
    (matplotlib hidden by a package of that name that fails to import)."""
    fake = tmp_path / "hide" / "matplotlib"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('hidden by the test')\n")
    r = run_cli("simulate", str(ROOT / "config" / "paper_case1.yaml"), "--plot",
                str(tmp_path / "x.png"), path_first=tmp_path / "hide")
    assert r.returncode == 2, r.stderr
    assert "needs matplotlib: pip install -e '.[plot]'" in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == "" and "guide:" not in r.stderr          # before the flight


def test_no_autopilot_exits_3_with_clear_message(tmp_path):
    path = write_yaml(tmp_path, case1(mavlink={"connect_timeout_s": 0.5}))
    r = run_cli("run", str(path), "--connect", "udpin:127.0.0.1:0")
    assert r.returncode == 3
    assert "no heartbeat from the autopilot" in r.stderr and "Traceback" not in r.stderr


def test_telemetry_missing_on_the_link_is_requested_and_the_flight_completes(tmp_path):
    """A link configured without ATTITUDE and LOCAL_POSITION_NED (``sim.streams_off``): the
    companion asks for both with MAV_CMD_SET_MESSAGE_INTERVAL and flies case 1."""
    path = write_yaml(tmp_path, case1(sim={"streams_off": ["ATTITUDE", "LOCAL_POSITION_NED"]}))
    r, d = simulate(path)
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    for name in ("ATTITUDE", "LOCAL_POSITION_NED"):
        assert f"no {name} on this link after 1 s; asked for it" in r.stderr


def _scripted_autopilot(tmp_path, doc, autopilot: int, custom_mode: int,
                        timeout_s: float = 15.0, mav_type: int = M.MAV_TYPE_QUADROTOR,
                        base_mode: int = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        position_ned_m=None):
    """``run`` against a scripted autopilot that sends only HEARTBEAT and ATTITUDE (and
    LOCAL_POSITION_NED at a fixed ``position_ned_m``, if given); returns the finished
    companion process, its stderr, and every message it sent."""
    import os

    from pymavlink import mavutil

    port = free_udp_port()
    path = write_yaml(tmp_path, doc)
    comp = subprocess.Popen([sys.executable, "-m", "companion", "run", str(path), "--connect",
                             f"udpin:127.0.0.1:{port}"], cwd=ROOT, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                    source_component=1, dialect="common")
    sent = []
    try:
        end = time.monotonic() + timeout_s
        while comp.poll() is None and time.monotonic() < end:
            ap.mav.heartbeat_send(mav_type, autopilot, base_mode, custom_mode,
                                  M.MAV_STATE_STANDBY)
            ms = int(time.monotonic() * 1000) % 2**32
            if position_ned_m is not None:
                ap.mav.local_position_ned_send(ms, *position_ned_m, 0.0, 0.0, 0.0)
            ap.mav.attitude_send(ms, 0, 0, 0, 0, 0, 0)
            while (msg := ap.recv_match(blocking=True, timeout=0.02)) is not None:
                sent.append(msg)
        _, err = comp.communicate(timeout=10)
    finally:
        stop(comp)
        ap.close()
    return comp, err, sent


def test_no_local_position_exits_3_with_a_hint(tmp_path):
    """A PX4 (scripted) that sends HEARTBEAT and ATTITUDE but never LOCAL_POSITION_NED, as
    one without a position estimate: the companion asks for it, says once what it waits
    for, then a progress line every 5 s, and exits 3 after ``mavlink.position_timeout_s``
    (not the shorter connect timeout) saying what to check, instead of waiting forever."""
    comp, err, sent = _scripted_autopilot(
        tmp_path, case1(mavlink={"connect_timeout_s": 0.5, "position_timeout_s": 11.0}),
        M.MAV_AUTOPILOT_PX4, 0, timeout_s=16.0)
    assert comp.returncode == 3, err
    assert [(m.command, int(m.param1)) for m in sent if m.get_type() == "COMMAND_LONG"] == [
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, CURRENT_MODE_ID),     # PX4: asked for at once
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]
    assert err.count("waiting for a position estimate (PX4 sends it once it has a local") == 1
    assert err.count("still no position estimate after") == 2      # at 5 and 10 s
    assert "no LOCAL_POSITION_NED from the autopilot on" in err and "within 11 s" in err
    assert "local position estimate" in err and "Traceback" not in err


def test_heartbeat_loss_stops_and_exits_3(tmp_path):
    comp, stub = companion_and_stub(tmp_path, case1())
    try:
        wait_for_line(comp, "guide:")
        stub.kill()
        stub.wait(timeout=5)
        out, err = comp.communicate(timeout=15)
        assert comp.returncode == 3 and "no heartbeat" in err and "Traceback" not in err
        # the flight's summary is not lost with it
        assert out.startswith("outcome error: ") and "answer latency median" in out
    finally:
        stop(comp, stub)


@pytest.mark.parametrize(("autopilot", "hold"), [("px4", "LOITER"), ("ardupilot", "BRAKE")])
def test_sigint_holds_then_exits_cleanly(tmp_path, autopilot, hold):
    comp, stub = companion_and_stub(tmp_path, case1(sim={"autopilot": autopilot}))
    try:
        wait_for_line(comp, "guide:")
        time.sleep(0.5)
        comp.send_signal(signal.SIGINT)
        out, err = comp.communicate(timeout=15)
        assert comp.returncode == 128 + signal.SIGINT, err
        assert "interrupted" in err and f"handing over to {hold}" in err
        assert f"done: autopilot in {hold}" in err and "Traceback" not in err
    finally:
        stop(comp, stub)


@pytest.mark.parametrize(("source", "url"), [("udp_json", "udp:127.0.0.1:{port}"),
                                             ("mavlink", "udpin:127.0.0.1:{port}")])
def test_bearings_from_a_separate_vision_process_fly_case1(tmp_path, source, url):
    """A relay moves the stub's LANDING_TARGETs off the autopilot link and sends them to
    ``sensor.url`` as a vision process beside the companion would: as JSON datagrams
    (``udp_json``), or as LANDING_TARGETs on the camera's own clock (``mavlink``)."""
    from tests.relay import Relay, fly_through

    port = free_udp_port()
    # a blackout checks the time base: samples must age in autopilot time (the camera
    # clock is 1234.5 s ahead, which would make them look fresh forever)
    sim = {"sensor_blackout": [{"start_s": 5.0, "end_s": 6.0}]}
    path = write_yaml(tmp_path, case1(sensor={"source": source, "url": url.format(port=port)},
                                      sim=sim))
    stub_path = write_yaml(tmp_path, case1(sim=sim), "stub.yaml")   # camera on the link
    truth = tmp_path / "truth.csv"
    with Relay(bearings_to=port, bearings_as="json" if source == "udp_json" else "mavlink") as relay:
        flown = fly_through(relay, path, stub_path, "--lockstep", "--truth", str(truth))
    err = flown.stderr
    assert flown.returncode == 0, err
    switches = [ln.split("beacon ")[1].split(",")[0] for ln in err.splitlines()
                if "segment_switch" in ln or "complete:" in ln]
    assert switches == ["1 -> 2", "2 -> 3", "3 -> 4", "4 -> 5", "5 -> None"]
    assert "hold: bearings older than 0.5 s" in err and "resuming guidance" in err
    assert relay.rec.side_sent > 100 and relay.rec.stripped == relay.rec.side_sent
    with open(truth, newline="") as f:
        last = list(csv.DictReader(f))[-1]
    ideal = plan_scenario(load_scenario(path)).final_clearance_m
    assert float(last["clearance_m"]) == pytest.approx(ideal, rel=0.02)


def test_the_companion_reports_its_own_answer_latency(tmp_path):
    """The run summary's latency (kernel arrival stamp of the tick -> setpoint sent) agrees
    with the relay's outside bound: one figure per answered tick, and a median within the
    relay's but for the return from the companion's own sendto."""
    from tests.relay import Relay, answer_latency, fly_through, setpoints_sent

    path = write_yaml(tmp_path, case1())
    with Relay() as relay:
        flown = fly_through(relay, path, path, "--lockstep")
    assert flown.returncode == 0, flown.stderr
    outside = relay.rec.latencies_s()            # ticks that carried bearings
    own = answer_latency(flown.stdout)
    assert own is not None, flown.stdout
    setpoints = setpoints_sent(flown.stdout)
    assert own["n"] == setpoints                 # every setpoint answered a stamped tick
    assert own["n"] == len(relay.rec.setpoints)  # ... and each one crossed the relay
    assert own["n"] >= len(outside)              # at least one per tick with bearings
    assert 0.0 < own["median_ms"] <= statistics.median(outside) * 1e3 + SENDTO_ALLOWANCE_MS
    assert own["median_ms"] <= own["p99_ms"] <= own["max_ms"]


def test_attitude_lost_with_the_camera_still_seeing_lets_px4_fail_safe(tmp_path):
    """From t = 3 s the relay drops every ATTITUDE while the camera on its own socket goes
    on: the companion stops answering (no yaw to steer by), so the stub's offboard-loss
    failsafe fires and the companion exits 4 instead of flying on."""
    from tests.relay import Relay, fly_through

    port = free_udp_port()
    doc = case1(sensor={"source": "mavlink", "url": f"udpin:127.0.0.1:{port}"})
    path = write_yaml(tmp_path, doc)
    stub_path = write_yaml(tmp_path, case1(), "stub.yaml")      # camera on the link
    with Relay(bearings_to=port, bearings_as="mavlink", drop_attitude_from_s=3.0) as relay:
        flown = fly_through(relay, path, stub_path, timeout_s=30.0)
    assert flown.returncode == 4, flown.stderr
    assert "stopped: autopilot switched to" in flown.stderr
    assert relay.dropped_attitudes > 10 and relay.rec.side_sent > 150
    # the last setpoints come within MAX_EXTRAPOLATION_S (0.1 s) of the last ATTITUDE
    late = [a for a, _ms in relay.rec.setpoints if a > relay.first_drop_ns + 200_000_000]
    assert late == []


def test_a_climb_that_never_comes_ends_the_flight(tmp_path):
    """A PX4 (scripted) armed in OFFBOARD that stays on the ground whatever it is sent: the
    companion climbs to 0.5 m for 5 s + 4 s/m of autopilot time, then exits 5 instead of
    streaming climb setpoints forever."""
    doc = case1()
    doc["vehicle"]["start"]["altitude_m"] = 0.5
    armed_offboard = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
    comp, err, sent = _scripted_autopilot(tmp_path, doc, M.MAV_AUTOPILOT_PX4, 6 << 16,
                                          timeout_s=20.0, base_mode=armed_offboard,
                                          position_ned_m=(0.0, -1.0, 0.0))
    assert comp.returncode == 5, err
    m = re.search(r"climb to 0.5 m not done after ([\d.]+) s \(at 0.00 m\)", err)
    assert m is not None, err
    assert 7.0 <= float(m[1]) < 7.5       # the first scripted tick past 5 s + 4 s/m * 0.5 m
    climb = [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert climb and climb[-1].z == pytest.approx(-0.5)


def test_an_arduplane_is_refused_with_a_clear_message(tmp_path):
    """A scripted ArduPilot heartbeat from a fixed-wing (ArduPlane, in its GUIDED): exit 4 at
    once, one line, no stream. Only ArduPilot's multicopters are flown."""
    comp, err, sent = _scripted_autopilot(tmp_path, case1(), M.MAV_AUTOPILOT_ARDUPILOTMEGA, 15,
                                          timeout_s=10.0, mav_type=M.MAV_TYPE_FIXED_WING)
    assert comp.returncode == 4, err
    assert "ARDUPILOTMEGA on a MAV_TYPE_FIXED_WING" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]


def test_bearings_on_their_own_socket_are_answered_before_the_next_attitude(tmp_path):
    """Real time, a camera ahead of the autopilot: the relay sends each tick's bearings as
    LANDING_TARGETs to sensor.url and holds the tick itself back 5 ms. The companion answers
    a new sample at once (with the extrapolated autopilot time) instead of waiting for the
    next ATTITUDE: most samples get their setpoint before their tick is even forwarded."""
    from tests.relay import Relay, answer_latency, fly_through, setpoints_sent

    port = free_udp_port()
    doc = case1(sensor={"source": "mavlink", "url": f"udpin:127.0.0.1:{port}"})
    doc["beacons"] = doc["beacons"][:3]                 # a shorter flight: it is real time
    path = write_yaml(tmp_path, doc)
    stub_doc = {k: v for k, v in doc.items() if k != "sensor"}
    stub_path = write_yaml(tmp_path, stub_doc, "stub.yaml")     # camera on the link
    with Relay(bearings_to=port, bearings_as="mavlink", hold_tick_s=0.005) as relay:
        flown = fly_through(relay, path, stub_path)
    assert flown.returncode == 0, flown.stderr
    latencies, late = relay.rec.bearing_answers_s()
    assert len(latencies) > 300
    assert late < 0.5 * len(latencies)      # without the feature nearly all are late
    # the companion's own figure starts at the camera datagram (not at the last ATTITUDE,
    # 15 ms earlier): inside the relay's bound but for the return from its own sendto
    own = answer_latency(flown.stdout)
    assert own is not None, flown.stdout
    setpoints = setpoints_sent(flown.stdout)
    assert own["n"] == setpoints                 # every setpoint answered a stamped datagram
    assert 0.0 < own["median_ms"] <= statistics.median(latencies) * 1e3 + SENDTO_ALLOWANCE_MS


def _stream_autopilot(fd: int, comp, setpoints_wanted: int = 60, timeout_s: float = 10.0):
    """A PX4 scripted on a byte stream (a pty master or a TCP socket): HEARTBEAT at 1 Hz,
    LOCAL_POSITION_NED and ATTITUDE at 50 Hz; returns the companion's setpoints and the
    ATTITUDE times sent, once it has answered ``setpoints_wanted`` or it exited."""
    import os

    from tests.helpers import ByteSink

    ap = M.MAVLink(ByteSink(), 1, 1)
    parser = M.MAVLink(ByteSink(), 255, 0)
    parser.robust_parsing = True
    setpoints, sent_ms = [], set()
    end = time.monotonic() + timeout_s
    k = 0
    while time.monotonic() < end and len(setpoints) < setpoints_wanted and comp.poll() is None:
        ms = 1000 + 20 * k
        frames = []
        if k % 50 == 0:
            ap.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                              M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                              0x03040000, M.MAV_STATE_ACTIVE)          # AUTO.LOITER, armed
            frames.append(ap.file.data)
        ap.local_position_ned_send(ms, 0.0, -1.0, -2.0, 0.0, 0.0, 0.0)
        frames.append(ap.file.data)
        ap.attitude_send(ms, 0.0, 0.0, 0.35, 0.0, 0.0, 0.0)
        frames.append(ap.file.data)
        os.write(fd, b"".join(frames))
        sent_ms.add(ms)
        k += 1
        stop = time.monotonic() + 0.02
        while time.monotonic() < stop:
            if select.select([fd], [], [], max(0.0, stop - time.monotonic()))[0]:
                for msg in parser.parse_buffer(os.read(fd, 4096)) or ():
                    if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                        setpoints.append(msg)
    return setpoints, sent_ms


def _check_hold_stream(setpoints, sent_ms, err):
    assert len(setpoints) >= 60, err
    assert "prestream: autopilot found (LOITER, armed)" in err and "Traceback" not in err
    assert all(sp.time_boot_ms in sent_ms and sp.target_system == 1 for sp in setpoints)
    # a hold is a position target (1528), not a zero velocity: that lets a real vehicle drift
    assert {sp.type_mask for sp in setpoints} == {MASK_POS_YAWRATE}
    assert len({(sp.x, sp.y, sp.z) for sp in setpoints}) == 1


def _run_on(path, url: str):
    import os

    return subprocess.Popen([sys.executable, "-m", "companion", "run", str(path), "--connect",
                             url], cwd=ROOT, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_a_serial_link_streams_setpoints(tmp_path):
    """``--connect DEVICE,BAUD`` (a Pixhawk's TELEM2 UART), here a pseudo-terminal: the
    companion finds the scripted autopilot and streams hold setpoints that echo the ATTITUDE
    time over the serial bytes; the other end closing is one line, exit 3; a bad device is
    one line, exit 2."""
    import os
    import pty
    import tty

    master, slave = pty.openpty()
    tty.setraw(master)
    path = write_yaml(tmp_path, case1())
    comp = _run_on(path, f"{os.ttyname(slave)},921600")
    try:
        setpoints, sent_ms = _stream_autopilot(master, comp)
        os.close(master)              # the companion's reads now fail (EIO)
        master = None
        out, err = comp.communicate(timeout=10)
    finally:
        stop(comp)
        if master is not None:
            os.close(master)
        os.close(slave)
    _check_hold_stream(setpoints, sent_ms, err)
    assert comp.returncode == 3, err
    assert err.strip().splitlines()[-1].startswith(
        "beacon-companion: error: the link to the autopilot"), err
    assert "was closed" in err and "Traceback" not in err
    assert out.startswith("outcome error: ")
    bad = run_cli("run", str(path), "--connect", str(tmp_path / "no-such-tty") + ",921600")
    assert bad.returncode == 2 and "cannot open" in bad.stderr and "Traceback" not in bad.stderr


def test_a_tcp_link_streams_setpoints_and_a_closed_link_is_one_line(tmp_path):
    """``--connect tcp:HOST:PORT`` (mavlink-router's TCP server, say): the same hold stream;
    when the server closes the connection the companion exits 3 at once, in one line, and
    does not print pymavlink's "EOF on TCP socket" over and over."""
    import socket

    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    path = write_yaml(tmp_path, case1())
    comp = _run_on(path, f"tcp:127.0.0.1:{srv.getsockname()[1]}")
    conn = None
    try:
        srv.settimeout(10.0)
        conn, _ = srv.accept()
        setpoints, sent_ms = _stream_autopilot(conn.fileno(), comp)
        conn.close()
        conn = None
        t0 = time.monotonic()
        out, err = comp.communicate(timeout=10)
        closed_after_s = time.monotonic() - t0
    finally:
        stop(comp)
        if conn is not None:
            conn.close()
        srv.close()
    _check_hold_stream(setpoints, sent_ms, err)
    assert comp.returncode == 3 and "was closed: end of stream" in err, err
    assert closed_after_s < 2.0                       # not the 3 s heartbeat timeout
    assert "EOF" not in out and out.startswith("outcome error: ")
