"""The stub's pure parts: vehicle kinematics, sensor model, autopilot table and setpoints."""

import math
import statistics

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitl_stub.autopilot import TRANSITIONS, Autopilot, Ev, IllegalModeTransition, Mode
from sitl_stub.config import SimConfig, StubScenario, _piece_blocks, _pieces
from sitl_stub.sensor import CELLS_PER_RANGE, BeaconSensor
from sitl_stub.vehicle import PointMass, VelocityCommand


def test_constant_speed_and_yaw_rate_trace_a_circle():
    v, w, dt = 2.0, 0.4, 1.0 / 200
    pm = PointMass((0.0, 0.0, -2.0), 0.3)
    r = v / w
    # centre: to the right of the nose for a clockwise (positive) yaw rate
    cn, ce = 0.0 + r * math.cos(0.3 + math.pi / 2), 0.0 + r * math.sin(0.3 + math.pi / 2)
    worst = 0.0
    for _ in range(4000):   # 20 s, more than one lap
        pm.step(VelocityCommand((v, 0.0, 0.0), w, body=True), dt)
        worst = max(worst, abs(math.hypot(pm.pos[0] - cn, pm.pos[1] - ce) - r))
    assert worst < 1e-6


def test_first_order_lag_reaches_63_percent_at_tau():
    tau, dt = 0.5, 1.0 / 200
    pm = PointMass((0.0, 0.0, -2.0), 0.0, tau_s=tau)
    for _ in range(round(tau / dt)):
        pm.step(VelocityCommand((1.0, 0.0, 0.0), 0.0), dt)
    assert pm.vel[0] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-9)


def test_yaw_rate_limited():
    pm = PointMass((0, 0, -1), 0.0, max_yaw_rate_rad_s=0.5)
    pm.step(VelocityCommand((0, 0, 0), 3.0), 0.1)
    assert pm.yaw == pytest.approx(0.05)


def test_ground_stops_descent():
    pm = PointMass((0, 0, -0.1), 0.0)
    pm.step(VelocityCommand((0, 0, 1.0), 0.0), 1.0)
    assert pm.pos[2] == 0.0 and pm.vel[2] == 0.0


BEACONS = ((1, 10.0, 0.0), (2, 10.0, 10.0), (3, -10.0, 0.0))


def test_sensor_fov_cutoff_and_failed_beacons():
    s = BeaconSensor(BEACONS, math.radians(60), failed=[2])
    s.measure(0.0, (0.0, 0.0, -2.0), 0.0)
    got = {r.beacon_id: r for r in s.due(0.0)}
    assert set(got) == {1}                      # 2 failed (at 45 deg), 3 behind
    assert got[1].bearing_rad == pytest.approx(0.0)
    assert got[1].elevation_rad == pytest.approx(math.atan2(2.0, 10.0))
    s2 = BeaconSensor(BEACONS, math.radians(44))
    s2.measure(0.0, (0.0, 0.0, -2.0), 0.0)
    assert {r.beacon_id for r in s2.due(0.0)} == {1}  # 2 at 45 deg is outside 44
    s3 = BeaconSensor(BEACONS, math.radians(46))
    s3.measure(0.0, (0.0, 0.0, -2.0), 0.0)
    assert {r.beacon_id for r in s3.due(0.0)} == {1, 2}


def test_sensor_failure_time_latency_and_blackout():
    s = BeaconSensor(BEACONS, math.radians(60), failures=[(1, 1.0)], latency_s=0.1,
                     blackout=[(2.0, 3.0)])
    s.measure(0.5, (0.0, 0.0, -2.0), 0.0)
    assert s.due(0.55) == []
    assert [r.beacon_id for r in s.due(0.6)] == [1, 2]
    s.measure(1.0, (0.0, 0.0, -2.0), 0.0)
    assert [r.beacon_id for r in s.due(1.2)] == [2]
    s2 = BeaconSensor(BEACONS, math.radians(60), blackout=[(2.0, 3.0)])
    s2.measure(2.5, (0.0, 0.0, -2.0), 0.0)
    assert s2.due(2.5) == []


def test_sensor_noise_and_dropout_statistics():
    s = BeaconSensor(BEACONS[:1], math.radians(60), noise_rad=math.radians(1.0), dropout=0.2,
                     seed=7)
    vals = []
    for k in range(20000):
        s.measure(k * 0.02, (0.0, 0.0, -2.0), 0.0)
        vals += [r.bearing_rad for r in s.due(k * 0.02)]
    assert len(vals) / 20000 == pytest.approx(0.8, abs=0.015)
    assert statistics.fmean(vals) == pytest.approx(0.0, abs=math.radians(0.05))
    assert statistics.pstdev(vals) == pytest.approx(math.radians(1.0), rel=0.03)


def test_px4_custom_mode_encoding():
    assert Mode.OFFBOARD.custom_mode == 0x00060000
    assert Mode.LOITER.custom_mode == 0x03040000
    assert Mode.from_px4(4, 3) is Mode.LOITER and Mode.from_px4(6, 0) is Mode.OFFBOARD
    assert Mode.from_px4(9, 0) is None


def test_mode_table_rejects_what_it_does_not_list():
    ap = Autopilot((0, 0, -2), airborne=True)
    assert (Mode.LOITER, Ev.OFFBOARD_LOSS) not in TRANSITIONS
    with pytest.raises(IllegalModeTransition):
        ap._transition(Ev.OFFBOARD_LOSS, Mode.LOITER, 0.0, "test")


@given(st.lists(st.tuples(st.booleans(), st.binary(max_size=30)), min_size=1, max_size=12),
       st.lists(st.integers(1, 90), min_size=1, max_size=20))
def test_the_stubs_stream_parser_loses_only_bad_frames(items, cuts):
    """The stub on a TCP or serial link: a frame with a bit flipped anywhere (its length byte
    too) costs that frame only, whatever the chunks the stream arrives in."""
    from pymavlink.dialects.v20 import common as M

    from sitl_stub.server import parse_stream

    enc = M.MAVLink(None, srcSystem=42, srcComponent=191)
    stream, want = b"", []
    for k, (bad, junk) in enumerate(items):
        frame = bytearray(M.MAVLink_command_long_message(1, 1, 512, 0, k, 0, 0, 0, 0, 0, 0
                                                         ).pack(enc))
        if bad:
            bit = (11 * k + len(junk)) % (8 * (len(frame) - 1)) + 8
            frame[bit // 8] ^= 1 << (bit % 8)
        else:
            want.append(k)
        stream += bytes(frame) + junk.replace(b"\xfd", b"\0").replace(b"\xfe", b"\0")
    stream += bytes(300)
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    got, i = [], 0
    for n in cuts * (len(stream) // sum(cuts) + 1):
        got += parse_stream(rx, stream[i:i + n])
        i += n
        if i >= len(stream):
            break
    assert [int(m.param1) for m in got if m.get_type() == "COMMAND_LONG"] == want


# --- the stub's truth on a broken line: its grid finds what the whole scan finds ----------
@given(st.lists(st.sampled_from([-20.0, -3.0, -0.5, 0.0, 1.0, 10.0, 45.0, 165.0, -170.0]),
                min_size=1, max_size=40),
       st.floats(2.0, 200.0), st.sampled_from([1, -1]),
       st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)), min_size=1,
                max_size=6))
def test_the_truths_nearest_piece_is_the_whole_scans(turns, piece_m, side, points):
    beacons, walls, n, e, az = [], [], 0.0, 0.0, 0.0
    for turn in (0.0, *turns):
        az += math.radians(turn)
        for j in range(2):                       # two beacons a piece
            beacons.append((len(beacons) + 1, n + j * 0.5 * piece_m * math.cos(az),
                            e + j * 0.5 * piece_m * math.sin(az)))
            walls.append(az)
        n, e = n + piece_m * math.cos(az), e + piece_m * math.sin(az)
    pieces = _pieces(beacons, walls)
    sc = StubScenario(tuple(beacons), (0.0, -1.0, -2.0), 0.0, 2.0, 1.2, SimConfig(), 0.0, side,
                      ("link", None), pieces, _piece_blocks(pieces))
    extent = piece_m * (len(turns) + 1)
    probes = [(u * extent * s, v * extent * s) for u, v in points for s in (0.2, 1.0, 3.0)]
    probes += [(pn + dn, pe + de) for pn, pe, *_ in pieces for dn in (-4.0, 0.3, 7.0)
               for de in (-6.0, 2.0)]
    for pn, pe, a, lo, hi in pieces:   # along each piece, beside it (a hairpin's other run)
        for x in (lo, 0.5 * (lo + hi), hi) if math.isfinite(lo + hi) else (0.0, 0.5 * piece_m):
            for y in (-9.0, -2.0, 1.0, 6.0):
                probes.append((pn + x * math.cos(a) - y * math.sin(a),
                               pe + x * math.sin(a) + y * math.cos(a)))
    for pn, pe in probes:
        best, a_best = sc._nearest(pieces, range(len(pieces)), pn, pe)
        heading = (side * (a_best - 0.3) + math.pi) % (2 * math.pi) - math.pi
        assert sc.wall(pn, pe, 0.3) == (best, heading)


_frac = st.floats(-2.0, 2.0, allow_nan=False)


@given(beacons=st.lists(st.tuples(_frac, _frac), max_size=40),
       corner=st.tuples(st.integers(-50, 50), st.integers(-50, 50)),
       edge=st.floats(0.8, 0.9999), side=st.floats(0.0, math.pi / 2),
       turn=st.floats(-1.0, 1.0), range_m=st.floats(0.5, 120.0))
def test_the_camera_sees_what_a_search_of_every_beacon_sees(beacons, corner, edge, side, turn,
                                                            range_m):
    """The grid that keeps a sample's cost flat (a beacon listed in every cell it can be seen
    from) reports the same beacons, in the same order, as a search of the whole layout. The
    hardest place for it: the vehicle on a corner of its cell, looking out of it at a beacon
    (``edge`` of the range away, ``side`` south-west of it), with others around."""
    fov = math.radians(60.0)
    cell = range_m / CELLS_PER_RANGE
    vn, ve = corner[0] * cell, corner[1] * cell
    first = (0, vn - edge * range_m * math.cos(side), ve - edge * range_m * math.sin(side))
    layout = [first] + [(i + 1, vn + n * range_m, ve + e * range_m)
                        for i, (n, e) in enumerate(beacons)]
    yaw = side + math.pi + turn * 0.9 * fov
    cam = BeaconSensor(layout, fov, range_m=range_m, max_targets=1000)
    cam.measure(1.0, (vn, ve, -2.0), yaw)
    got = [(r.beacon_id, r.bearing_rad) for r in cam.due(1.0)]
    want = []
    for bid, n, e in layout:
        r2 = (n - vn) ** 2 + (e - ve) ** 2
        b = (math.atan2(e - ve, n - vn) - yaw + math.pi) % (2 * math.pi) - math.pi
        if r2 <= range_m ** 2 and abs(b) < fov:
            want.append((r2, bid, b))
    assert 0 in [bid for _r2, bid, _b in want]
    assert got == [(bid, b) for _r2, bid, b in sorted(want)]


def test_an_offboard_command_follows_its_setpoint_and_only_a_fixed_one_is_kept():
    """The command a setpoint asks for is built once when it depends on the setpoint alone
    (a velocity and a yaw rate): it must still change with the next setpoint, and one that
    reads the position (an altitude held by position) or the yaw must be built anew at
    every step."""
    from sitl_stub.commander import Setpoint
    ap = Autopilot((0.0, 0.0, -2.0), airborne=True)
    ap.mode = Mode.OFFBOARD
    lned = 1     # MAV_FRAME_LOCAL_NED

    def sp(t, pos, vel, yaw=None, rate=None):
        return Setpoint(t, int(t * 1e3), lned, 0, pos, vel, yaw, rate)

    ap.setpoint = sp(1.0, (None, None, None), (2.0, 0.5, 0.0), rate=0.1)
    a = ap.command((0.0, 0.0, -2.0), 0.0)
    assert ap.command((5.0, 1.0, -3.0), 1.0) == a == VelocityCommand((2.0, 0.5, 0.0), 0.1)
    ap.setpoint = sp(1.02, (None, None, None), (1.0, -0.5, 0.0), rate=-0.2)
    assert ap.command((5.0, 1.0, -3.0), 1.0) == VelocityCommand((1.0, -0.5, 0.0), -0.2)
    ap.setpoint = sp(1.04, (None, None, -2.0), (1.0, 0.0, None), rate=0.0)   # z by position
    assert ap.command((0.0, 0.0, -2.0), 0.0).vel_m_s == (1.0, 0.0, 0.0)
    assert ap.command((0.0, 0.0, -1.5), 0.0).vel_m_s[2] == pytest.approx(-0.5)
    ap.setpoint = sp(1.06, (None, None, None), (1.0, 0.0, 0.0), yaw=0.5)    # yaw by a P loop
    r0 = ap.command((0.0, 0.0, -2.0), 0.0).yaw_rate_rad_s
    assert r0 > 0.0 and ap.command((0.0, 0.0, -2.0), 0.5).yaw_rate_rad_s == 0.0
