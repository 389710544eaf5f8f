"""Links that trust no one (issue: peer lock, a datagram is a unit, values checked at the
edge). End to end over real UDP on loopback: the companion flies case 1 against the stub in
real time while a third process writes to the companion's port; the flight must complete
as the unattacked one does, and the drops be counted under the right reason."""

from __future__ import annotations

import contextlib
import csv
import math
import random
import re
import socket
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from companion.config import load_scenario
from companion.core.plan import plan_scenario
from tests.helpers import REALTIME, case1, companion_and_stub, stop, wait_for_line, write_yaml

PX4_LOITER = 0x03040000          # custom_mode main 4 (AUTO) sub 3 (LOITER)
PX4_POSCTL = 0x00030000


def _frames(sys_id: int, comp_id: int, make) -> bytes:
    enc = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
    return bytes(make().pack(enc))


def _heartbeat(custom_mode: int):
    return lambda: M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | M.MAV_MODE_FLAG_SAFETY_ARMED, custom_mode, M.MAV_STATE_ACTIVE, 3)


def _spoofed_bearings():
    """LANDING_TARGETs under the stub camera's ids, beacon 5 at the edge of the view."""
    return b"".join(_frames(1, M.MAV_COMP_ID_CAMERA, lambda n=n, a=a: M.MAVLink_landing_target_message(
        int(time.time() * 1e6) % 2**40, n, M.MAV_FRAME_BODY_FRD, a, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, [1.0, 0.0, 0.0, 0.0], M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0))
        for n, a in ((1, 1.5), (5, -0.2)))


def _garbage():
    """A real frame with bits flipped, then random bytes: the datagram that once left the
    parser eating the autopilot's next HEARTBEATs."""
    rng = random.Random()
    frame = bytearray(_frames(1, 1, _heartbeat(PX4_LOITER)))
    frame[rng.randrange(1, len(frame))] ^= 1 << rng.randrange(8)
    return bytes(frame) + bytes([M.PROTOCOL_MARKER_V2]) + rng.randbytes(rng.randrange(0, 40))


ATTACKS = {
    # a pilot's mode change, forged under the autopilot's ids from another address
    "forged_posctl": lambda: _frames(1, 1, _heartbeat(PX4_POSCTL)),
    # a second autopilot
    "second_autopilot": lambda: _frames(7, 1, _heartbeat(PX4_LOITER)),
    # NaN telemetry under the autopilot's ids
    "nan_telemetry": lambda: _frames(1, 1, lambda: M.MAVLink_local_position_ned_message(
        0, math.nan, math.inf, 0.0, math.nan, 0.0, 0.0))
    + _frames(1, 1, lambda: M.MAVLink_attitude_message(0, 0.0, 0.0, math.nan, 0.0, 0.0, math.inf)),
    # a camera's bearings with the wrong angles
    "spoofed_bearings": _spoofed_bearings,
    # bit-flipped frames followed by random bytes
    "garbage": _garbage,
}


def _flood(port: int, make, stop_evt: threading.Event, period_s: float = 0.02) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(1)
    try:
        while not stop_evt.is_set():
            data = make()
            if rng.random() < 0.3:              # and some broken ones
                data = data[: rng.randrange(1, len(data))]
            sock.sendto(data, ("127.0.0.1", port))
            time.sleep(period_s)
    finally:
        sock.close()


def _port_of(comp) -> int:
    return int(comp.args[comp.args.index("--connect") + 1].rsplit(":", 1)[1])


def _fly(tmp_path, doc, name: str, during=None):
    """Case 1 in real time (`run` and the stub); ``during(port)`` runs once the companion
    has adopted the autopilot. Returns (returncode, stdout, stderr, final clearance m)."""
    sub = tmp_path / name
    sub.mkdir()
    truth = sub / "truth.csv"
    comp, stub = companion_and_stub(sub, doc, "--truth", str(truth))
    try:
        wait_for_line(comp, "autopilot: PX4", 30.0)
        stop_during = during(_port_of(comp)) if during else None
        out, err = comp.communicate(timeout=180)
        if stop_during:
            stop_during()
    finally:
        stop(comp, stub)
    with open(truth, newline="") as f:
        last = list(csv.DictReader(f))[-1]
    return comp.returncode, out, err, float(last["clearance_m"])


@pytest.fixture(scope="module")
def unattacked(tmp_path_factory):
    """The same flight with nobody else on the port: the reference."""
    code, out, err, clearance = _fly(tmp_path_factory.mktemp("clean"), case1(), "clean")
    assert code == 0, err
    return clearance


@REALTIME
@pytest.mark.parametrize("attack", list(ATTACKS))
def test_a_stranger_on_the_companions_port_changes_nothing(tmp_path, attack, unattacked):
    """Each attack of the issue's table from a third process on the same host: the flight
    completes with every beacon flown, its final clearance within 2 % of the unattacked
    flight's, and the drops counted as foreign_address (it all came from another port)."""
    def during(port):
        halt = threading.Event()
        thread = threading.Thread(target=_flood, args=(port, ATTACKS[attack], halt),
                                  daemon=True)
        thread.start()

        def end():
            halt.set()
            thread.join(timeout=5)
        return end

    doc = case1()
    code, out, err, clearance = _fly(tmp_path, doc, attack, during)
    assert code == 0, err
    assert "outcome completed" in out, out
    plan = plan_scenario(load_scenario(write_yaml(tmp_path, doc, "plan.yaml")))
    n_switch = int(out.split(": ", 1)[1].split(" segment ends")[0])
    assert n_switch == len(plan.segments)            # every beacon flown
    assert re.search(r"[1-9]\d* foreign_address", out), out
    assert clearance == pytest.approx(unattacked, rel=0.02)
    assert "Traceback" not in err


@REALTIME
def test_three_thousand_senders_do_not_slow_the_answer(tmp_path, unattacked):
    """A small datagram from a new source port every 2.5 ms, from guidance on to the end of
    the flight (over 3,000 senders): nothing is sent to them, and the answer latency
    median over the flight stays under 1 ms."""
    def during(port):
        halt = threading.Event()
        sent = [0]

        def flood():
            time.sleep(1.0)
            while not halt.is_set():
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.sendto(b"\xfd\x09hello", ("127.0.0.1", port))
                if sent[0] % 30 == 0:
                    listening.append(s)         # one in 30 stays open to see what comes
                else:
                    s.close()
                sent[0] += 1
                time.sleep(0.0025)

        thread = threading.Thread(target=flood, daemon=True)
        thread.start()

        def end():
            halt.set()
            thread.join(timeout=5)
            senders.append(sent[0])
            for s in listening:
                s.setblocking(False)
                with contextlib.suppress(BlockingIOError):
                    leaked.append(s.recv(65535))
                s.close()
        return end

    senders: list[int] = []
    listening: list[socket.socket] = []
    leaked: list[bytes] = []
    code, out, err, clearance = _fly(tmp_path, case1(), "flood", during)
    assert code == 0, err
    assert senders[0] >= 3000, senders
    assert len(listening) >= 100 and not leaked, (len(listening), leaked[:1])
    # each sender's one datagram was read and dropped; the kernel drops some itself when the
    # socket's receive buffer is full (a few hundred such datagrams: a loaded machine's
    # pause fills it), 2.8 % of them once in a fresh-clone CI run with the other test
    # worker beside it (4,754 counted of 4,892 sent)
    dropped = int(re.search(r"(\d+) foreign_address", out).group(1))
    assert dropped >= 0.95 * senders[0], (dropped, senders)
    median_ms = float(re.search(r"answer latency median ([\d.]+) ms", out).group(1))
    print(f"FLOOD {senders[0]} senders, {dropped} dropped as foreign_address; "
          + out.splitlines()[-1])
    assert median_ms < 1.0, out
    assert clearance == pytest.approx(unattacked, rel=0.02)


def test_a_second_autopilot_is_never_adopted_and_the_named_one_is(tmp_path):
    """``mavlink.autopilot_system_id``: the companion waits for that one; a HEARTBEAT of
    another autopilot (sys 7, first) is dropped as foreign_ids."""
    from companion.adapters.link import MavLink

    link = MavLink("udpin:127.0.0.1:0", 1, 191, autopilot_system_id=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.sendto(_frames(7, 1, _heartbeat(PX4_LOITER)), ("127.0.0.1", link.local_port))
        sock.sendto(_frames(1, 1, _heartbeat(PX4_LOITER)), ("127.0.0.1", link.local_port))
        recs = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end and link.peer_ids is None:
            recs += link.read(0.05)
        assert link.peer_ids == (1, 1) and link.dropped["foreign_ids"] == 1
        assert link.peer_addr[1] == sock.getsockname()[1]
        # from now on the same heartbeat from another port is a stranger's
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.sendto(_frames(1, 1, _heartbeat(PX4_POSCTL)), ("127.0.0.1", link.local_port))
        time.sleep(0.1)
        assert not [r for r in link.read(0.1) if getattr(r, "mode", None) == "POSCTL"]
        assert link.dropped["foreign_address"] == 1
        other.close()
    finally:
        sock.close()
        link.close()


def test_setpoints_go_to_the_adopted_autopilot_only():
    """pymavlink's udpin sends to every address it ever heard; the companion only to the
    autopilot it adopted."""
    from companion.adapters.link import MavLink

    link = MavLink("udpin:127.0.0.1:0", 1, 191)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    strangers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(20)]
    try:
        for s in strangers:                          # heard before the autopilot
            s.sendto(b"\xfd\x00hello", ("127.0.0.1", link.local_port))
        ap.sendto(_frames(1, 1, _heartbeat(PX4_LOITER)), ("127.0.0.1", link.local_port))
        end = time.monotonic() + 2.0
        while time.monotonic() < end and link.peer_ids is None:
            link.read(0.05)
        for s in strangers:                          # and after
            s.sendto(b"\xfd\x00again", ("127.0.0.1", link.local_port))
        link.read(0.1)
        link.setpoint(1000, M.MAV_FRAME_LOCAL_NED, 1479, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0)
        ap.settimeout(1.0)
        assert ap.recv(1000)[0] == M.PROTOCOL_MARKER_V2
        for s in strangers:
            s.setblocking(False)
            with pytest.raises(BlockingIOError):
                s.recv(1000)
        assert link.dropped["foreign_address"] == 20
    finally:
        for s in (ap, *strangers):
            s.close()
        link.close()


def test_non_finite_telemetry_is_dropped_and_counted():
    from companion.adapters.link import Attitude, MavLink, Position

    link = MavLink("udpin:127.0.0.1:0", 1, 191)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ap.sendto(_frames(1, 1, _heartbeat(PX4_LOITER)), ("127.0.0.1", link.local_port))
        ap.sendto(ATTACKS["nan_telemetry"](), ("127.0.0.1", link.local_port))
        ap.sendto(_frames(1, 1, lambda: M.MAVLink_attitude_message(5, 0, 0, 0.5, 0, 0, 0.1)),
                  ("127.0.0.1", link.local_port))
        recs = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end and not any(isinstance(r, Attitude) for r in recs):
            recs += link.read(0.05)
        assert [r.yaw_rad for r in recs if isinstance(r, Attitude)] == [0.5]
        assert not [r for r in recs if isinstance(r, Position)]
        assert link.dropped["bad_value"] == 2
    finally:
        ap.close()
        link.close()


@given(st.integers(0, 2**32 - 1), st.floats(), st.floats())
def test_the_attitude_decoder_never_passes_a_non_finite_value(t_ms, yaw, rate):
    from companion.adapters.link import _FAST, _fast_attitude

    msg = M.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, rate)
    rec = _fast_attitude(_FAST[msg.id].values_of(msg))
    assert rec is None or (math.isfinite(rec.yaw_rad) and math.isfinite(rec.yaw_rate_rad_s))


@given(st.integers(0, 2**32 - 1), st.tuples(st.floats(), st.floats(), st.floats()),
       st.tuples(st.floats(), st.floats(), st.floats()))
def test_the_position_decoder_never_passes_a_non_finite_value(t_ms, pos, vel):
    from companion.adapters.link import _FAST, _fast_position

    msg = M.MAVLink_local_position_ned_message(t_ms, *pos, *vel)
    rec = _fast_position(_FAST[msg.id].values_of(msg))
    assert rec is None or all(math.isfinite(v) for v in (*rec.pos_ned_m, *rec.vel_ned_m_s))
