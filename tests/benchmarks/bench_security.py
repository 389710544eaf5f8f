"""What trusting no one costs per tick (issue: peer lock, value checks and the gate under 2 us
a tick on the core path; signing's cost per setpoint measured).

A case-1 tick as the stub sends it: one datagram with five LANDING_TARGETs, a
LOCAL_POSITION_NED and an ATTITUDE. Timed: decoding it the way ``MavLink.read`` does, with the
checks (peer lock on ids, value and clock checks) and with the decoders alone; the bearing
gate on its five bearings; a setpoint packed unsigned and signed; a signed datagram checked;
a stranger's 64 KB datagram of start bytes split.

Run: ``.venv/bin/python -m tests.benchmarks.bench_security``
"""

from __future__ import annotations

import math
import statistics
import time

from pymavlink.dialects.v20 import common as M

from companion.adapters import link as L
from companion.adapters import signing, wire
from companion.core.gate import BearingGate

BEACONS = {i + 1: (7.0 + 5.0 * i, 0.0) for i in range(5)}


def _tick_datagram(t_ms: int, mav=None) -> bytes:
    mav = mav or M.MAVLink(None, srcSystem=1, srcComponent=1)
    out = b""
    for bid, (n, e) in BEACONS.items():
        b = math.atan2(e + 1.0, n)
        mav.srcComponent = M.MAV_COMP_ID_CAMERA
        out += bytes(M.MAVLink_landing_target_message(
            t_ms * 1000, bid, M.MAV_FRAME_BODY_FRD, b, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], M.LANDING_TARGET_TYPE_LIGHT_BEACON, 0).pack(mav))
    mav.srcComponent = 1
    out += bytes(M.MAVLink_local_position_ned_message(t_ms, 0.0, -1.0, -2.0, 2.0, 0.0, 0.0
                                                      ).pack(mav))
    out += bytes(M.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.35, 0.0, 0.0, 0.0).pack(mav))
    return out


def _link(signed: bool = False):
    key = signing.SigningKey("/nonexistent", 0, bytes(32)) if signed else None
    lk = L.MavLink("udpin:127.0.0.1:0", 1, 191)
    if key is not None:        # signing state without touching a key file
        lk.conn.setup_signing(key.secret, sign_outgoing=True, link_id=0,
                              allow_unsigned_callback=signing.allow_unsigned)
        mav = lk.conn.mav
        lk.signing = key
        lk._check_sig = lambda f, s, c: mav.check_signature(bytearray(f), s, c)
    lk.peer_ids = (1, 1)
    return lk


def _median_us(fn, n: int) -> float:
    perf = time.perf_counter_ns
    times = []
    for i in range(n):
        t0 = perf()
        fn(i)
        times.append(perf() - t0)
    return statistics.median(times) / 1e3


def bench_checks(n: int = 20_000) -> dict:
    """Per tick: the decode path with and without the checks, and the gate."""
    lk = _link()
    grams = [_tick_datagram(20 * k) for k in range(n)]

    out: list = []

    def checked(i):         # what MavLink.read does with a datagram's hot frames
        frames, _rest, _bad = wire.split(grams[i], L._FAST)
        lk._take(frames, out)
        out.clear()

    def bare(i):            # the same decoding with no lock, no clock, no value bounds
        frames, _rest, _bad = wire.split(grams[i], L._FAST)
        for f in frames:
            out.append(f)
            v = f.values
            if f.msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
                L.Attitude(v[0] / 1e3, v[3], v[6])
            elif f.msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                L.Position(v[0] / 1e3, v[1:4], v[4:7])
            else:
                L.Bearing(v[0] / 1e6, v[7], v[1])
        out.clear()

    gate = BearingGate(BEACONS, math.radians(25.0), 2.0, 0.5)
    samples = [{bid: math.atan2(e + 1.0, n - 0.04 * k) - 0.35 for bid, (n, e) in
                BEACONS.items()} for k in range(n)]

    def gated(i):           # as guidance reads it: the active beacon's bearing
        gate.check(0.02 * i, samples[i], 0.35, 0.0, (0.02 * i, (0.04 * i, -1.0), (2.0, 0.0))
                   ).get(1)

    def gated_all(i):       # every bearing read (at a switch, or a check of them all)
        view = gate_all.check(0.02 * i, samples[i], 0.35, 0.0,
                              (0.02 * i, (0.04 * i, -1.0), (2.0, 0.0)))
        for bid in BEACONS:
            view.get(bid)

    gate_all = BearingGate(BEACONS, math.radians(25.0), 2.0, 0.5)

    return {"checked_us": _median_us(checked, n), "bare_us": _median_us(bare, n),
            "gate_us": _median_us(gated, n), "gate_all_us": _median_us(gated_all, n), "n": n}


def bench_signing(n: int = 20_000) -> dict:
    """Per setpoint: packing it unsigned and signed; per tick: checking a signed datagram."""
    plain, signed = _link(), _link(signed=True)
    plain.peer_addr = signed.peer_addr = ("127.0.0.1", 9)       # the discard port

    def pack(lk):
        return lambda i: lk.setpoint(i, M.MAV_FRAME_LOCAL_NED, L.MASK_VEL_YAWRATE,
                                     (0.0, 0.0, -2.0), (2.0, 0.1, 0.0), 0.01)

    for lk in (plain, signed):
        if lk.conn.udp_server:
            lk.conn.clients = {("127.0.0.1", 9)}
            lk.conn.clients_last_alive = {("127.0.0.1", 9): math.inf}
    out = {"unsigned_setpoint_us": _median_us(pack(plain), n),
           "signed_setpoint_us": _median_us(pack(signed), n)}
    sender = M.MAVLink(None, srcSystem=1, srcComponent=1)
    sender.signing.secret_key = bytes(32)
    sender.signing.sign_outgoing = True
    sender.signing.timestamp = signing.wall_timestamp(time.time())
    grams = [_tick_datagram(20 * k, sender) for k in range(n)]
    rx = signed
    dropped = rx.dropped

    def check(i):
        wire.split(grams[i], L._FAST, rx._check_sig, dropped, lambda chunk: None)

    def unsigned(i):
        wire.split(_plain_grams[i], L._FAST)

    _plain_grams = [_tick_datagram(20 * k) for k in range(n)]
    out["signed_tick_split_us"] = _median_us(check, n)
    out["unsigned_tick_split_us"] = _median_us(unsigned, n)
    out["bad_signature"] = dropped["bad_signature"]
    for lk in (plain, signed):
        lk.conn.close()
    return out


def bench_garbage(repeats: int = 20) -> dict:
    """A stranger's largest datagram, 64 KB of start bytes (0xFE: each reads as the start of a
    MAVLink 1 frame; 0xFD: of a MAVLink 2 one): what splitting it costs, best of
    ``repeats``, ms."""
    out = {}
    for name, data in (("0xFE", b"\xfe" * 65507), ("0xFD", b"\xfd" * 65507)):
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            wire.split(data, L._FAST)
            best = min(best, time.perf_counter() - t0)
        out[name] = best * 1e3
    return out


def main() -> None:
    c = bench_checks()
    extra = c["checked_us"] - c["bare_us"]
    print(f"tick decode (5 bearings, position, attitude): {c['checked_us']:.2f} us with the "
          f"peer lock, value and clock checks, {c['bare_us']:.2f} us without: "
          f"{extra:.2f} us of checks")
    print(f"bearing gate: {c['gate_us']:.2f} us a tick (the active beacon's bearing read), "
          f"{c['gate_all_us']:.2f} us with all 5 read; checks + gate "
          f"{extra + c['gate_us']:.2f} us a tick (target: under 2 us)")
    s = bench_signing()
    print(f"setpoint packed and sent: {s['unsigned_setpoint_us']:.2f} us unsigned, "
          f"{s['signed_setpoint_us']:.2f} us signed")
    print(f"tick datagram split: {s['unsigned_tick_split_us']:.2f} us unsigned, "
          f"{s['signed_tick_split_us']:.2f} us signed and checked "
          f"({s['bad_signature']} rejected)")
    g = bench_garbage()
    print(f"a 64 KB datagram of start bytes, split: {g['0xFE']:.2f} ms (0xFE), "
          f"{g['0xFD']:.2f} ms (0xFD)")


if __name__ == "__main__":
    main()
