"""Mirror and rotation symmetry: same layout, wall on the other side or any azimuth."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import parse_scenario
from companion.core.guidance import EventKind, SequentialPN
from companion.core.plan import plan_scenario
from tests.helpers import case1
from tests.kinematics import fly


def _transformed(azimuth_rad: float, mirror: bool) -> dict:
    """Case 1 rotated by azimuth about an arbitrary point, optionally mirrored."""
    doc = case1()
    c, s = math.cos(azimuth_rad), math.sin(azimuth_rad)
    m = -1.0 if mirror else 1.0

    def tr(n, e):
        e = m * e
        return 10.0 + c * n - s * e, -4.0 + s * n + c * e

    for b in doc["beacons"]:
        b["north_m"], b["east_m"] = tr(b["north_m"], b["east_m"])
    st_ = doc["vehicle"]["start"]
    st_["north_m"], st_["east_m"] = tr(st_["north_m"], st_["east_m"])
    return doc


@given(st.floats(-math.pi, math.pi), st.booleans())
def test_closed_form_plan_is_invariant(az, mirror):
    ref = plan_scenario(parse_scenario(case1())).to_json()
    got = plan_scenario(parse_scenario(_transformed(az, mirror))).to_json()
    assert got["n_min"] == ref["n_min"]
    for a, b in zip(got["segments"], ref["segments"], strict=True):
        for k in a:
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9)


@given(st.floats(-math.pi, math.pi), st.booleans())
def test_guided_flight_is_invariant(az, mirror):
    def run(doc):
        sc = parse_scenario(doc)
        f = sc.frame
        core = SequentialPN(f, [b.id for b in sc.beacons], sc.guidance.fov_rad)
        beacons = {b.id: (b.north_m, b.east_m) for b in sc.beacons}
        start = (sc.vehicle.start_north_m, sc.vehicle.start_east_m)
        flight = fly(core, beacons, start, f.wall2ned_angle(sc.guidance.initial_heading_rad),
                     2.0, dt_s=1e-2)
        return [(s.kind, s.to_beacon, *f.ned2wall(*s.pos_ned_m), s.alpha_rad)
                for s in flight.switches]

    ref = run(case1())
    got = run(_transformed(az, mirror))
    assert [g[:2] for g in got] == [r[:2] for r in ref]
    assert got[-1][0] is EventKind.COMPLETE
    for g, r in zip(got, ref, strict=True):
        assert g[2:] == pytest.approx(r[2:], abs=1e-6)
