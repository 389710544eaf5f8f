"""Fuzzing every port during a flight (issue: links that trust no one): over 100,000 broken
and hostile datagrams, made from the real traffic and sent from the very address each
receiver has locked on to, into the companion's autopilot port, its camera port and the
stub's port, while case 1 flies in lockstep. No crash, no traceback, every beacon flown.
And the decoders as pure functions under hypothesis."""

from __future__ import annotations

import csv
import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.adapters import link, wire
from companion.adapters.bearings import UdpJsonBearings
from companion.config import load_scenario
from companion.core.plan import plan_scenario
from tests.fuzz import Mutator
from tests.helpers import REALTIME, case1, free_udp_port, write_yaml

#: junk datagrams sent before each real one, per direction (over 100,000 in a flight of
#: case 1 at half its speed: 80 a tick, some 1,500 ticks; at full speed the relay's 150 a
#: tick took a third of a core, and beside the other xdist worker the machine fell behind)
PER_TICK = {"companion": 36, "stub": 22, "camera": 22}


class _Fuzz:
    def __init__(self, seed: int):
        self.to_ap = Mutator(seed)
        self.to_sp = Mutator(seed + 1, setpoints=True)
        self.to_cam = Mutator(seed + 2)
        self.sent = {k: 0 for k in PER_TICK}

    def _send(self, where, mutator, data):
        out = mutator.variants(data, PER_TICK[where])
        self.sent[where] += len(out)
        return out

    def to_companion(self, data):
        return self._send("companion", self.to_ap, data)

    def to_stub(self, data):
        return self._send("stub", self.to_sp, data)

    def to_camera(self, data):
        return self._send("camera", self.to_cam, data)


@REALTIME
def test_a_flight_through_a_hundred_thousand_bad_datagrams_completes(tmp_path):
    from tests.relay import Relay, fly_through

    port = free_udp_port()
    vehicle = dict(case1()["vehicle"], speed_m_s=1.0)
    doc = case1(sensor={"source": "mavlink", "url": f"udpin:127.0.0.1:{port}"},
                vehicle=vehicle)
    path = write_yaml(tmp_path, doc)
    stub_path = write_yaml(tmp_path, case1(vehicle=vehicle), "stub.yaml")  # camera on the link
    truth = tmp_path / "truth.csv"
    fuzz = _Fuzz(7)
    with Relay(bearings_to=port, bearings_as="mavlink", inject=fuzz) as relay:
        flown = fly_through(relay, path, stub_path, "--lockstep", "--truth", str(truth),
                            timeout_s=300.0)
    err = flown.stderr
    assert flown.returncode == 0, err[-3000:] + flown.stdout
    assert "Traceback" not in err and "outcome completed" in flown.stdout, flown.stdout
    switches = re.findall(r"(?:segment_switch|complete): beacon (\d+) -> (\w+)", err)
    assert [f"{a}->{b}" for a, b in switches] == ["1->2", "2->3", "3->4", "4->5", "5->None"], (
        "\n".join(ln for ln in err.splitlines() if "autopilot says" not in ln))
    assert sum(fuzz.sent.values()) >= 100_000, fuzz.sent
    # every kind of junk was made, and the companion counted what it dropped by reason
    for m in (fuzz.to_ap, fuzz.to_sp, fuzz.to_cam):
        assert set(m.made) >= {"poison", "cut", "flip", "duplicate", "random"}, m.made
    for reason in ("bad_crc", "bad_value", "bad_time"):
        assert re.search(rf"\d+ {reason}", flown.stdout), flown.stdout
    with open(truth, newline="") as f:
        last = list(csv.DictReader(f))[-1]
    ideal = plan_scenario(load_scenario(path)).final_clearance_m
    assert float(last["clearance_m"]) == pytest.approx(ideal, rel=0.02)


# --- the decoders as pure functions ---------------------------------------------------------
@settings(max_examples=300)
@given(st.binary(max_size=600))
def test_splitting_any_bytes_never_raises_and_decodes_only_finite_values(data):
    frames, rest, bad = wire.split(data, link._FAST)
    assert bad >= 0 and all(isinstance(r, bytes) for r in rest)
    for f in frames:
        rec = link._FAST_DECODE[f.msg_id](f.values)
        if rec:
            values = [getattr(rec, k) for k in rec.__slots__]
            flat = [x for v in values for x in (v if isinstance(v, tuple) else (v,))]
            assert all(math.isfinite(x) for x in flat)


@given(st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode),
                 st.recursive(st.none() | st.booleans() | st.floats() | st.text(max_size=5),
                              lambda c: st.lists(c, max_size=4)
                              | st.dictionaries(st.text(max_size=3), c, max_size=4),
                              max_leaves=20).map(lambda d: __import__("json").dumps(
                                  {"t_s": 1.0, "bearings_deg": d}).encode())))
def test_the_json_camera_takes_any_datagram_without_raising(data):
    import select
    import socket

    src = UdpJsonBearings(f"udp:127.0.0.1:{free_udp_port()}")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(data, src.sock.getsockname())
        select.select([src.sock], [], [], 1.0)
        src.poll(1.0)
        sample = src.sample(1.0, 1.0)
        if sample is not None:
            assert all(math.isfinite(b) for b in sample[1].values())
    finally:
        tx.close()
        src.close()
