"""The stub's ground-station services (sitl_stub/services.py), pure: parameter encoding as
each autopilot does it, PARAM_SET limits, the geodetic projection of the local frame, and
the sim.home key."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M

from sitl_stub.config import HOMES, load
from sitl_stub.errors import StubConfigError
from sitl_stub.services import ARDUPILOT_PARAMS, PX4_PARAMS, Home, Params
from tests.helpers import case1, write_yaml


def _params(table, bytewise):
    applied = {}
    return Params(table, bytewise, lambda name, value: applied.__setitem__(name, value)), applied


def _set(name: str, wire: float, ptype: int):
    return M.MAVLink_param_set_message(1, 1, name.encode(), wire, ptype)


def test_px4_sends_an_integer_bytewise_and_ardupilot_as_a_float():
    px4, _ = _params(PX4_PARAMS, True)
    ap, _ = _params(ARDUPILOT_PARAMS, False)
    rc_act = px4.value_msg(px4.by_name["COM_OBL_RC_ACT"])
    assert rc_act.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", rc_act.param_value))[0] == 0
    loss = px4.value_msg(px4.by_name["COM_OF_LOSS_T"])
    assert loss.param_type == M.MAV_PARAM_TYPE_REAL32 and loss.param_value == 1.0
    delay = ap.value_msg(ap.by_name["DISARM_DELAY"])
    assert delay.param_type == M.MAV_PARAM_TYPE_INT8 and delay.param_value == 10.0


def test_a_set_is_applied_and_echoed_and_a_bad_one_is_not():
    px4, applied = _params(PX4_PARAMS, True)
    five = struct.unpack("<f", struct.pack("<i", 5))[0]
    (echo,) = px4.handle(_set("COM_OBL_RC_ACT", five, M.MAV_PARAM_TYPE_INT32))
    assert applied["COM_OBL_RC_ACT"] == 5.0 and echo.param_value == five
    (echo,) = px4.handle(_set("COM_OF_LOSS_T", 99.0, M.MAV_PARAM_TYPE_REAL32))   # over 60 s
    assert applied["COM_OF_LOSS_T"] == 1.0 and echo.param_value == 1.0
    (echo,) = px4.handle(_set("COM_OF_LOSS_T", math.nan, M.MAV_PARAM_TYPE_REAL32))
    assert echo.param_value == 1.0
    assert px4.handle(_set("NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)) == []


def test_the_list_has_every_parameter_once_with_its_index():
    px4, _ = _params(PX4_PARAMS, True)
    msgs = px4.handle(M.MAVLink_param_request_list_message(1, 1))
    assert [m.param_index for m in msgs] == list(range(len(PX4_PARAMS)))
    assert {m.param_count for m in msgs} == {len(PX4_PARAMS)}


@given(st.floats(-5000, 5000), st.floats(-5000, 5000))
def test_the_projection_keeps_distances_near_home(north_m, east_m):
    """Azimuthal equidistant about home: the great-circle distance to a point is its local
    horizontal distance (to 1 mm within 7 km)."""
    home = Home(*HOMES["px4"])
    lat, lon, alt = home.geodetic(north_m, east_m, -3.0)
    p1, p2 = math.radians(home.lat_deg), math.radians(lat)
    dl = math.radians(lon - home.lon_deg)
    hav = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    central = 2 * math.asin(math.sqrt(hav))             # haversine: exact for small angles
    assert central * 6371000.0 == pytest.approx(math.hypot(north_m, east_m), abs=1e-3)
    assert alt == pytest.approx(home.alt_m + 3.0)


def test_north_is_north_and_east_is_east():
    home = Home(*HOMES["ardupilot"])
    lat, lon, _ = home.geodetic(100.0, 0.0, 0.0)
    assert lat - home.lat_deg == pytest.approx(math.degrees(100.0 / 6371000.0), rel=1e-9)
    assert lon == pytest.approx(home.lon_deg, abs=1e-12)
    lat, lon, _ = home.geodetic(0.0, 100.0, 0.0)
    assert lon - home.lon_deg == pytest.approx(
        math.degrees(100.0 / 6371000.0 / math.cos(math.radians(home.lat_deg))), rel=1e-6)


def test_sim_home_defaults_per_autopilot_and_is_checked(tmp_path):
    assert load(write_yaml(tmp_path, case1())).sim.home == HOMES["px4"]
    assert load(write_yaml(tmp_path, case1(sim={"autopilot": "ardupilot"}))).sim.home == \
        HOMES["ardupilot"]
    here = {"lat_deg": 52.0, "lon_deg": 4.4, "alt_m": 1.0}
    assert load(write_yaml(tmp_path, case1(sim={"home": here}))).sim.home == (52.0, 4.4, 1.0)
    with pytest.raises(StubConfigError, match="sim.home.lat_deg"):
        load(write_yaml(tmp_path, case1(sim={"home": {"lat_deg": 95.0, "lon_deg": 0.0}})))
    with pytest.raises(StubConfigError, match="sim.home"):
        load(write_yaml(tmp_path, case1(sim={"home": {"lat": 1}})))
