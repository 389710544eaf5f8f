"""Flight records (issue 12, parts 1-3): the .tlog every flight writes opens in pymavlink's
mavlogdump, replays through the flight loop to the last bit, and reports."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from companion.adapters import tlog as T
from companion.flight.replay import replay
from tests.helpers import ROOT, case1, free_udp_port, run_cli, stop, write_yaml

MAVLOGDUMP = Path(sys.executable).parent / "mavlogdump.py"
DATA = ROOT / "tests" / "data"


def mavlogdump(path, *args) -> list[str]:
    r = subprocess.run([sys.executable, str(MAVLOGDUMP), *args, str(path)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()


def simulate_logged(tmp_path, doc, name="flight.yaml"):
    logs = tmp_path / "logs"
    doc = dict(doc, log={"dir": str(logs)})
    path = write_yaml(tmp_path, doc, name)
    r = run_cli("simulate", str(path), "--json")
    assert r.returncode == 0, r.stderr
    (log,) = logs.glob("*.tlog")
    return json.loads(r.stdout), log, path


@pytest.fixture(scope="module")
def case1_log(tmp_path_factory):
    return simulate_logged(tmp_path_factory.mktemp("case1"), case1())


def test_the_log_opens_in_mavlogdump_with_both_directions(case1_log):
    report, log, path = case1_log
    assert log.name.endswith("_flight.tlog") and log.name[:8].isdigit()
    lines = mavlogdump(log)
    types = {ln.split()[2] for ln in lines if len(ln.split()) > 2}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "LANDING_TARGET",
            "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_ACK", "TUNNEL"} <= types
    setpoints = mavlogdump(log, "--types", "SET_POSITION_TARGET_LOCAL_NED")
    assert len(setpoints) == report["setpoints_sent"]
    # the scenario it flew is at the head of the log
    assert T.scenario_text(T.read_tlog(log)) == path.read_text()


def test_a_log_replays_to_the_last_bit(case1_log):
    report, log, _path = case1_log
    rep = replay(log)
    assert rep.same and rep.identical == rep.recorded == report["setpoints_sent"]
    assert rep.outcome == "completed"
    r = run_cli("replay", str(log), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["same"] is True


def test_a_changed_flight_is_found_where_it_changes(case1_log, tmp_path):
    """The same log with another yaw gain in its scenario: replayed, it matches until
    guidance begins, and the first divergence is the first guidance setpoint."""
    _report, log, path = case1_log
    doc = yaml.safe_load(path.read_text())
    doc["guidance"]["yaw_gain_1_s"] = 3.0
    entries = [e for e in T.read_tlog(log) if T.decode(e[1]).get_type() != "TUNNEL"]
    out = tmp_path / "changed.tlog"
    w = T.TlogWriter(out, print)
    w.scenario(yaml.safe_dump(doc))
    for t_s, fr in entries:
        w.write_frames([fr], t_s)
    w.close()
    rep = replay(out)
    assert not rep.same
    d = rep.first_divergence
    assert d.index > 0 and d.recorded["type_mask"] == d.replayed["type_mask"]
    assert d.recorded["yaw_rate"] != d.replayed["yaw_rate"]
    r = run_cli("replay", str(out))
    assert r.returncode == 1 and "first divergence: setpoint" in r.stdout


def test_report_draws_the_flight_and_tables_the_segments(case1_log, tmp_path):
    _report, log, _path = case1_log
    png = tmp_path / "report.png"
    r = run_cli("report", str(log), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 20_000
    rows = [ln.split() for ln in r.stdout.splitlines() if ln.strip()[:1].isdigit()]
    assert [row[0] for row in rows] == ["1", "2", "3", "4", "5"]
    assert all(abs(float(row[5])) < 0.01 for row in rows)      # flown - planned, m


@pytest.mark.parametrize("name", ["case1_stub.tlog", "px4_sih.tlog", "ardupilot_sitl.tlog"])
def test_the_shipped_logs_replay_and_report(name, tmp_path):
    log = DATA / name
    if not log.exists():
        pytest.skip(f"{log} not shipped")
    rep = replay(log)
    assert rep.same, rep.to_json()
    r = run_cli("report", str(log), "--plot", str(tmp_path / "r.png"))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("name, guided", [("case1_stub.tlog", "OFFBOARD"),
                                          ("px4_sih.tlog", "OFFBOARD"),
                                          ("ardupilot_sitl.tlog", "GUIDED")])
def test_the_shipped_logs_open_as_mavexplorer_opens_them(name, guided):
    """MAVExplorer (MAVProxy's log browser) loads a log with ``mavutil.mavlink_connection(
    path, notimestamps=False, zero_time_base=False, progress_callback=...)``, a memory-mapped
    reader (``mavmmaplog``), then lists the flight modes from the autopilot's HEARTBEATs and
    reads messages by type. The same calls here, GUI aside: the companion's own HEARTBEATs
    must not hide the autopilot's modes, and every setpoint is found."""
    from pymavlink import mavutil

    log = DATA / name
    progress = []
    mlog = mavutil.mavlink_connection(str(log), notimestamps=False, zero_time_base=False,
                                      progress_callback=progress.append)
    try:
        assert type(mlog).__name__ == "mavmmaplog" and progress[-1] == 100
        modes = [m for m, _t0, _t1 in mlog.flightmode_list()]
        assert guided in modes and modes.index(guided) > 0, modes
        mlog.rewind()
        setpoints = 0
        while mlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED") is not None:
            setpoints += 1
        assert setpoints == replay(log).recorded
    finally:
        mlog.close()


def test_no_log_when_disabled_and_a_warning_when_it_cannot_be_written(tmp_path):
    doc = case1(log={"enabled": False})
    path = write_yaml(tmp_path, doc)
    r = run_cli("simulate", str(path), "--json")
    assert r.returncode == 0 and not list(tmp_path.rglob("*.tlog"))
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    path = write_yaml(tmp_path, case1(log={"dir": str(blocker / "logs")}), "b.yaml")
    r = run_cli("simulate", str(path), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["outcome"] == "completed"
    warn = [ln for ln in r.stderr.splitlines() if "telemetry log off" in ln]
    assert len(warn) == 1


def test_the_writer_flushes_every_second_and_survives_a_full_disk(tmp_path):
    now = [1000.0]
    warnings: list[str] = []
    w = T.TlogWriter(tmp_path / "a.tlog", warnings.append, wall=lambda: now[0])
    frame = bytes(T.M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(T.M.MAVLink(None)))
    w.write_frames([frame])
    assert (tmp_path / "a.tlog").stat().st_size == 0          # still buffered
    now[0] += 1.01
    w.write_frames([frame])
    assert (tmp_path / "a.tlog").stat().st_size == 2 * (8 + len(frame))
    with open("/dev/full", "wb", buffering=0) as full:       # ENOSPC on every write
        w._f = full
        w.write_frames([frame] * 10)
    assert not w.active and len(warnings) == 1 and "the flight goes on" in warnings[0]
    w.write_frames([frame])                                   # and nothing more happens
    w.close()


def _run_with_stub(tmp_path, doc):
    logs = tmp_path / "logs"
    port = free_udp_port()
    path = write_yaml(tmp_path, dict(doc, log={"dir": str(logs)}))
    comp = subprocess.Popen([sys.executable, "-m", "companion", "run", str(path), "--connect",
                             f"udpin:127.0.0.1:{port}"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stub = subprocess.Popen([sys.executable, "-m", "sitl_stub", str(path), "--connect",
                             f"udpout:127.0.0.1:{port}"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    return logs, comp, stub


def _wait_for_log(logs, size: int) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        found = list(logs.glob("*.tlog"))
        if found and found[0].stat().st_size > size:
            return
        time.sleep(0.1)
    raise AssertionError("the log did not grow")


@pytest.mark.parametrize(("pause_s", "note"), [(1.5, "loop stalled"),
                                              (0.3, "tick too old to answer")])
def test_a_paused_companion_replays_as_it_flew(tmp_path, pause_s, note):
    """SIGSTOP mid-flight. For 1.5 s (over the stall timeout) the live loop drops the
    backlog and stops the flight; for 0.3 s (over a tick) the backlog's ticks are too old
    to answer. Either way the log notes it, and the replay does the same there."""
    logs, comp, stub = _run_with_stub(tmp_path, case1())
    try:
        _wait_for_log(logs, 120_000)
        comp.send_signal(signal.SIGSTOP)
        time.sleep(pause_s)
        comp.send_signal(signal.SIGCONT)
        comp.wait(timeout=60)
    finally:
        stop(comp, stub)
    (log,) = logs.glob("*.tlog")
    notes = [T.decode(fr).text for _t, fr in T.read_tlog(log)
             if T.decode(fr).get_type() == "STATUSTEXT" and fr[6] == 191]
    assert any(n.startswith(note) for n in notes), notes
    rep = replay(log)
    assert rep.same, rep.to_json()


def test_a_run_stopped_by_sigterm_leaves_a_whole_log(tmp_path):
    logs, comp, stub = _run_with_stub(tmp_path, case1())
    try:
        _wait_for_log(logs, 60_000)                    # well into the flight
        comp.send_signal(signal.SIGTERM)
        comp.wait(timeout=20)
    finally:
        stop(comp, stub)
    (log,) = logs.glob("*.tlog")
    entries = T.read_tlog(log)
    assert sum(8 + len(fr) for _t, fr in entries) == log.stat().st_size   # no torn entry
    assert mavlogdump(log, "--types", "SET_POSITION_TARGET_LOCAL_NED")
    rep = replay(log)
    assert rep.recorded > 100 and rep.identical == rep.recorded, rep.to_json()
