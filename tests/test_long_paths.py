"""Long paths (issue 14): hundreds of beacons, ids that repeat along the path, a sensor with
a range, and costs that do not grow with the layout."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import load_scenario, parse_scenario
from companion.core.beacon_index import BeaconIndex
from companion.core.plan import plan_scenario
from companion.errors import ConfigError
from sitl_stub.sensor import BeaconSensor
from tests.helpers import ROOT, long_case, run_cli, simulate, write_yaml


def _line(n: int, spacing_m: float, cycle: int) -> BeaconIndex:
    return BeaconIndex([i % cycle for i in range(n)],
                       [(spacing_m * i, 0.0) for i in range(n)], range_m=30.0)


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 400), st.floats(0.5, 40.0), st.data())
def test_a_reported_id_is_the_nearest_beacon_ahead_with_it(n, spacing_m, data):
    """On a straight line with ids cycling just far enough apart (2 * range_m), every
    beacon within the reach of the active one is found from its id, and nothing else."""
    cycle = max(2, math.ceil(60.0 / spacing_m))      # the config's rule, at its limit
    index = _line(n, spacing_m, cycle)
    anchor = data.draw(st.integers(0, n - 1))
    j = data.draw(st.integers(anchor, index.reach(anchor)))
    assert index.places({index.ids[j]: 0.1}, anchor) == {j: 0.1}
    assert (j - anchor) * spacing_m < 60.0 or j == anchor + 1
    assert not index.dropped


def test_a_far_beacons_id_and_an_unknown_id_are_dropped_and_counted():
    """600 beacons 5 m apart, ids 0..49 (each id every 250 m): flying on beacon 100 (id
    0), id 30 is beacon 130, 150 m on, out of reach (under 60 m): a misread or a spoof."""
    index = _line(600, 5.0, 50)
    assert index.reach(100) == 111
    # 49: beacon 99, just passed (a wide camera still sees it): left out, not counted
    assert index.places({5: 0.2, 30: 0.1, 77: 0.3, 49: -1.0}, 100) == {105: 0.2}
    assert index.dropped == {"far_beacon": 1, "unknown_beacon": 1}
    assert index.places({40: 0.1}, 100) == {}     # beacon 90, 50 m behind: may be in view
    assert index.dropped["far_beacon"] == 1
    assert index.places({20: 0.1}, 100) == {}     # 120 is 100 m ahead, 70 150 m behind
    assert index.dropped["far_beacon"] == 2


def test_repeated_ids_far_enough_apart_load_and_too_close_name_both():
    ok = parse_scenario(long_case(600, id_cycle=50))
    assert len(ok.beacons) == 600 and {b.id for b in ok.beacons} == set(range(50))
    with pytest.raises(ConfigError) as err:
        parse_scenario(long_case(600, id_cycle=10))          # every 50 m, range 30 m
    assert str(err.value).startswith("beacons[10].id: repeats the id of beacons[0] only 50.00 m")
    # a shorter range lets them repeat sooner
    assert parse_scenario(long_case(600, id_cycle=10, sensor={"range_m": 25.0}))
    # never on the next beacon, however far: at the switch the id could be either
    doc = long_case(3)
    doc["beacons"][2].update(id=doc["beacons"][1]["id"], north_m=200.0)
    with pytest.raises(ConfigError, match=r"beacons\[2\]\.id: repeats the id of beacons\[1\], "
                                          "the beacon before it"):
        parse_scenario(doc)


def test_the_id_range_follows_the_source(tmp_path):
    doc = long_case(300)                                     # ids 1..300
    r = run_cli("plan", str(write_yaml(tmp_path, doc)))
    assert r.returncode == 2 and "beacons[255].id: must be in [0, 255] with sensor.source " \
        "mavlink" in r.stderr and "Traceback" not in r.stderr
    doc["sensor"] = {"source": "udp_json", "url": "udp:127.0.0.1:14600"}
    assert parse_scenario(doc).beacons[-1].id == 300


def test_the_stub_camera_sees_within_its_range_and_reports_the_nearest():
    beacons = [(i, 5.0 * i, 0.0) for i in range(1000)]
    sensor = BeaconSensor(beacons, math.radians(80.0), range_m=30.0, max_targets=4)
    sensor.measure(1.0, (100.0, -1.0, -2.0), 0.0)              # at beacon 20, facing north
    got = [r.beacon_id for r in sensor.due(1.0)]
    assert got == [21, 22, 23, 24]                              # 20 is abeam (90 deg)
    wide = BeaconSensor(beacons, math.radians(80.0), range_m=30.0, max_targets=100)
    wide.measure(1.0, (100.0, -1.0, -2.0), 0.0)
    assert [r.beacon_id for r in wide.due(1.0)] == list(range(21, 26))   # 26: 30.02 m


def _fly_long(tmp_path, doc) -> tuple[dict, int]:
    """`simulate --json` of a long layout, checked: every switch in order, nothing
    dropped, the clearance the closed form predicts. Returns the report and the largest
    resident memory of the companion's process or the stub's, kB."""
    tmp_path.mkdir(exist_ok=True)
    path = write_yaml(tmp_path, doc)
    probe = ("import resource, runpy, sys; sys.argv = ['companion', 'simulate', sys.argv[1], "
             "'--json']\ntry:\n    runpy.run_module('companion', run_name='__main__')\n"
             "finally:\n    print('maxrss', max(resource.getrusage(w).ru_maxrss for w in "
             "(resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)), file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", probe, str(path)], capture_output=True,
                       text=True, timeout=300.0, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    d = json.loads(r.stdout)
    assert d["outcome"] == "completed", r.stderr
    ids = [b["id"] for b in doc["beacons"]]
    assert [s["from_beacon"] for s in d["switches"]] == ids
    assert [s["to_beacon"] for s in d["switches"]] == ids[1:] + [None]
    assert d["dropped"] == {}
    plan = plan_scenario(load_scenario(path))
    assert d["final_clearance_m"] == pytest.approx(plan.final_clearance_m, rel=0.02)
    return d, int(r.stderr.rsplit("maxrss ", 1)[1].split()[0])


@pytest.mark.parametrize(("n", "cycle"), [(1000, None), (600, 50)])
def test_a_long_layout_flies_to_completion_every_beacon_in_sequence(tmp_path, n, cycle):
    """Case 1's geometry extended to ``n`` beacons 5 m apart at 5 m/s, against the stub in
    lockstep (its camera sees 30 m, the 16 nearest). With ``cycle`` the ids repeat (0..49
    every 250 m): each reported id is still taken for the right beacon. Without, ids 0..999
    do not fit LANDING_TARGET: bearings computed from the position (``virtual``)."""
    doc = long_case(n, id_cycle=cycle)
    if cycle is None:
        doc["beacons"] = [dict(b, id=i) for i, b in enumerate(doc["beacons"])]
        doc["sensor"] = {"source": "virtual"}
    _fly_long(tmp_path, doc)


def test_memory_does_not_grow_with_the_layout(tmp_path):
    """100 and 500 beacons (ids 0..99 again every 500 m): both fly to completion, and the
    larger process (companion or stub) is no bigger for five times the flight (no per-tick
    list grows; the stub's truth file is read back in one pass). The 1,000-beacon flight
    is its own test."""
    _, short_kb = _fly_long(tmp_path / "100", long_case(100))
    _, long_kb = _fly_long(tmp_path / "500", long_case(500, id_cycle=100))
    print(f"\nresident memory, the larger process: {short_kb / 1024:.1f} MB for 100 beacons,"
          f" {long_kb / 1024:.1f} MB for 500")
    assert long_kb - short_kb < 8 * 1024, (short_kb, long_kb)


def test_misread_ids_of_far_beacons_are_ignored(tmp_path):
    """A camera that misreads 5 % of its markers as another id of the layout (300 beacons,
    ids 0..49): most misreads name a beacon out of reach and are dropped as far_beacon; one
    that names a beacon within reach is caught by the gate (its bearing is not where the map
    puts that beacon). Every beacon is still flown, in sequence."""
    doc = long_case(300, id_cycle=50, sim={"misread_probability": 0.05, "seed": 3})
    r, d = simulate(write_yaml(tmp_path, doc))
    assert d["outcome"] == "completed", r.stderr
    ids = [b["id"] for b in doc["beacons"]]
    assert [s["from_beacon"] for s in d["switches"]] == ids
    assert d["dropped"]["far_beacon"] > 500


def test_a_kilometre_flight_plots(tmp_path):
    """`simulate --plot` of 200 beacons (1 km): drawn against the distance along the wall
    from at most PLOT_ROWS truth rows (the figure itself is in the README)."""
    png = tmp_path / "long.png"
    r = run_cli("simulate", str(write_yaml(tmp_path, long_case(200))), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
