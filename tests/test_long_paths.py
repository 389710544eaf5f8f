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
from tests.helpers import ROOT, long_case, run_cli, simulate, winding_case, write_yaml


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


def _fly_long(tmp_path, doc) -> tuple[dict, int, int]:
    """`simulate --json` of a long layout, checked: every switch in order, nothing
    dropped, the clearance the closed form predicts. Returns the report and the largest
    resident memory of the companion's process and of the stub's, kB."""
    tmp_path.mkdir(exist_ok=True)
    path = write_yaml(tmp_path, doc)
    probe = ("import resource, runpy, sys; sys.argv = ['companion', 'simulate', sys.argv[1], "
             "'--json']\ntry:\n    runpy.run_module('companion', run_name='__main__')\n"
             "finally:\n    print('maxrss', *(resource.getrusage(w).ru_maxrss for w in "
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
    companion_kb, stub_kb = (int(x) for x in r.stderr.rsplit("maxrss ", 1)[1].split()[:2])
    return d, companion_kb, stub_kb


@pytest.mark.parametrize(("n", "cycle"), [(1000, 200), (600, 50)])
def test_a_long_layout_flies_to_completion_every_beacon_in_sequence(tmp_path, n, cycle):
    """Case 1's geometry extended to ``n`` beacons 5 m apart at 5 m/s, against the stub in
    lockstep, bearings from its camera as LANDING_TARGETs (it sees 30 m, the 16 nearest).
    The ids repeat (0..199 every kilometre: 1,000 beacons do not fit LANDING_TARGET's one
    byte; 0..49 every 250 m): each reported id is still taken for the right beacon."""
    _fly_long(tmp_path, long_case(n, id_cycle=cycle))


def test_memory_does_not_grow_with_the_layout(tmp_path):
    """100 and 500 beacons (ids 0..99 again every 500 m): both fly to completion, and
    neither the companion nor the stub is bigger for five times the flight (no per-tick
    list grows; the stub's truth file is read back in one pass). A list of every setpoint
    (five floats a tick) would grow the companion by about 5 MB here."""
    _, comp_short, stub_short = _fly_long(tmp_path / "100", long_case(100))
    _, comp_long, stub_long = _fly_long(tmp_path / "500", long_case(500, id_cycle=100))
    print(f"\nresident memory, 100 and 500 beacons: companion {comp_short / 1024:.1f} and "
          f"{comp_long / 1024:.1f} MB, stub {stub_short / 1024:.1f} and {stub_long / 1024:.1f} MB")
    assert comp_long - comp_short < 2 * 1024, (comp_short, comp_long)
    assert stub_long - stub_short < 2 * 1024, (stub_short, stub_long)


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


def test_a_kilometre_flight_completes_in_order_and_plots(tmp_path):
    """`simulate --plot` of 200 beacons (1 km): every switch in order, and the figure drawn
    against the distance along the wall from at most PLOT_ROWS truth rows."""
    png = tmp_path / "long.png"
    doc = long_case(200)
    r, d = simulate(write_yaml(tmp_path, doc), "--plot", str(png))
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    ids = [b["id"] for b in doc["beacons"]]
    assert [s["from_beacon"] for s in d["switches"]] == ids
    assert [s["to_beacon"] for s in d["switches"]] == ids[1:] + [None]
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_beacon_beyond_the_sensors_range_stops_the_plan_and_explains_the_flight(tmp_path):
    """Case 1 with a 40 m gap after beacon 3: at the switch onto beacon 4 it is farther than
    `sensor.range_m` (30 m), so the closed form stops there (rows 1-3, the reason named,
    on stderr beside `plan --json`); a wider range chains all five. The flight says so before
    it flies and, ending where the plan stops, adds the plan's reason to its own."""
    doc = long_case(5, speed_m_s=2.0)
    for b in doc["beacons"][3:]:
        b["north_m"] += 35.0
    sc = parse_scenario(doc)
    plan = plan_scenario(sc)
    assert [s.beacon_id for s in plan.segments] == [1, 2, 3] and plan.out_of_reach
    far = plan_scenario(parse_scenario(dict(doc, sensor={"range_m": 60.0})))
    assert len(far.segments) == 5 and not far.open_reason
    assert plan.open_reason.startswith("beacon 4 is ") and "beyond sensor.range_m = 30 m" in (
        plan.open_reason)
    path = write_yaml(tmp_path, doc)
    p = run_cli("plan", str(path), "--json")
    assert p.returncode == 0 and len(json.loads(p.stdout)["segments"]) == 3
    assert "segments 4-5 (from beacon 4): not in closed form: beacon 4 is" in p.stderr
    r, d = simulate(path)
    assert d["outcome"] == "sensor_lost" and r.returncode == 5
    assert "warning: plan: segments 4-5" in r.stderr
    assert "; the plan: beacon 4 is " in r.stderr and "Traceback" not in r.stderr


def test_a_first_beacon_beyond_the_sensors_range_leaves_no_row(tmp_path):
    """The first beacon 40 m from the start: no segment is in closed form and `plan` says
    why, with exit 0, and no table or final clearance."""
    doc = long_case(3, speed_m_s=2.0)
    for b in doc["beacons"]:
        b["north_m"] += 40.0
    plan = plan_scenario(parse_scenario(doc))
    assert plan.segments == () and math.isnan(plan.final_clearance_m) and plan.out_of_reach
    path = write_yaml(tmp_path, doc)
    assert json.loads(run_cli("plan", str(path), "--json").stdout)["final_clearance_m"] is None
    p = run_cli("plan", str(path))
    assert p.returncode == 0, p.stderr
    assert "segments 1-3 (from beacon 1): not in closed form: beacon 1 is " in p.stdout
    assert "final clearance" not in p.stdout


def test_a_winding_path_holds_the_closed_form_corner_after_corner(tmp_path):
    """200 beacons whose wall bends 15 deg away and back, toward and back, every 5 (39
    corners, each turning its own share): every switch of the stub's flight within 3 cm of
    the closed form's. A switch found a tick late starts its segment where the look angle
    crossed, across a corner too, and the next setpoint makes up the part of the tick flown
    on the old course where the law's had stepped (without both, the error grew by about
    5 mm a corner: -0.22 m at the end)."""
    path = write_yaml(tmp_path, winding_case(200, 15.0))
    plan = plan_scenario(load_scenario(path))
    assert len(plan.segments) == 200 and not plan.open_reason
    r, d = simulate(path)
    assert d["outcome"] == "completed", r.stderr
    got = [s["clearance_m"] for s in d["switches"]]
    assert got == pytest.approx([s.clearance_m for s in plan.segments], abs=0.03)
