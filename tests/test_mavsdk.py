"""MAVSDK (the ``mavsdk`` package, version 4, its native binding) as the stub's peer, both
personalities, real UDP on loopback: the offboard recipe MAVSDK documents (one setpoint,
then ``start()``), started 20 times in a row; action (arm, takeoff, land); telemetry
(position, attitude, flight mode, home); param (get and set, and the set changes what the
stub does); mission (an empty one downloaded)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
import yaml

from tests.helpers import REALTIME, ROOT, free_udp_port

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

#: the stub's home per personality (sitl_stub/config.py HOMES)
HOME = {"px4": (47.397742, 8.545594, 489.4), "ardupilot": (-35.363261, 149.165230, 584.0)}


class Vehicle:
    """A stub (subprocess) and a MAVSDK ground station on its link."""

    def __init__(self, tmp_path, personality: str, **sim):
        doc = yaml.safe_load((ROOT / "config" / "px4_sih.yaml").read_text())
        doc["sim"] = {"autopilot": personality, **sim}
        path = tmp_path / f"{personality}.yaml"
        path.write_text(yaml.safe_dump(doc))
        port = free_udp_port()
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl_stub", str(path), "--connect",
                                      f"udpout:127.0.0.1:{port}"], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION))
        self.sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        self.system = self.sdk.first_autopilot(15.0)
        assert self.system is not None, "MAVSDK found no autopilot"
        self.action = Action(self.system)
        self.telemetry = Telemetry(self.system)
        self.param = Param(self.system)
        self.offboard = Offboard(self.system)
        self.mission = MissionRaw(self.system)

    def close(self) -> str:
        self.sdk.destroy()
        self.proc.terminate()
        out, _err = self.proc.communicate(timeout=10)
        return out

    def wait(self, cond, timeout_s: float = 10.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.05)
        return False


@pytest.fixture
def vehicle(tmp_path):
    made = []

    def make(personality: str, **sim) -> Vehicle:
        v = Vehicle(tmp_path, personality, **sim)
        made.append(v)
        return v

    yield make
    for v in made:
        v.close()


@REALTIME
def test_the_offboard_recipe_enters_offboard_20_times_in_20(vehicle):
    """MAVSDK's recipe: a velocity setpoint, then start(). It takes the first COMMAND_ACK
    (PX4's MAVLink layer ACCEPTS at once), so if the commander refused after, the vehicle
    would stay in Hold with start() having succeeded: the flight mode is what counts."""
    v = vehicle("px4")          # hovering, armed, in Hold
    entered = 0
    for _ in range(20):
        v.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        v.offboard.start()
        if v.wait(lambda: v.telemetry.flight_mode() == FlightMode.OFFBOARD, 2.0):
            entered += 1
        v.offboard.stop()
        assert v.wait(lambda: v.telemetry.flight_mode() == FlightMode.HOLD, 3.0)
    assert entered == 20


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_arm_takeoff_and_land(vehicle, personality):
    v = vehicle(personality, start_airborne=False)
    v.telemetry.set_rate_position(10.0)        # ArduPilot streams nothing unasked
    assert v.wait(lambda: v.telemetry.position().relative_altitude_m == pytest.approx(0, abs=0.05))
    v.action.arm()
    assert v.wait(v.telemetry.armed, 3.0)
    v.action.takeoff()               # PX4: AUTO.TAKEOFF to MIS_TAKEOFF_ALT; ArduCopter: GUIDED
    assert v.wait(lambda: v.telemetry.position().relative_altitude_m > 1.8, 15.0)
    assert v.telemetry.in_air()
    v.action.land()
    assert v.wait(lambda: not v.telemetry.armed(), 30.0)    # landed, then disarmed
    assert v.telemetry.position().relative_altitude_m < 0.1


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_telemetry_position_attitude_mode_and_home(vehicle, personality):
    v = vehicle(personality, start_airborne=False)
    v.telemetry.set_rate_position(10.0)
    v.telemetry.set_rate_attitude_euler(10.0)
    lat, lon, alt = HOME[personality]
    assert v.wait(lambda: v.telemetry.home().latitude_deg == pytest.approx(lat, abs=1e-6))
    home = v.telemetry.home()
    assert home.longitude_deg == pytest.approx(lon, abs=1e-6)
    assert home.absolute_altitude_m == pytest.approx(alt, abs=0.01)
    assert v.wait(lambda: v.telemetry.position().latitude_deg == pytest.approx(lat, abs=1e-6))
    # the shipped scenario starts 20 deg left of the beacon line, which runs north
    assert v.wait(lambda: v.telemetry.attitude_euler().yaw_deg == pytest.approx(-20.0, abs=0.1))
    assert v.telemetry.flight_mode() == (FlightMode.HOLD if personality == "px4"
                                         else FlightMode.STABILIZED)


def _disarms_after_s(v: Vehicle) -> float:
    """Arm on the ground, do nothing: seconds until the autopilot disarms by itself."""
    v.action.arm()
    armed_at = time.monotonic()
    assert v.wait(v.telemetry.armed, 3.0)
    assert v.wait(lambda: not v.telemetry.armed(), 20.0)
    return time.monotonic() - armed_at


def test_px4_parameters_read_set_and_change_what_it_does(vehicle):
    """COM_DISARM_PRFLT 2 s: armed on the ground, PX4 disarms after COM_SPOOLUP_TIME (1 s)
    plus that, not the default 11 s. MAVSDK sees it in the next HEARTBEAT, which PX4 sends
    at a fixed 1 Hz: up to a second later."""
    v = vehicle("px4", start_airborne=False)
    assert v.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
    assert v.param.get_param_int("COM_OBL_RC_ACT") == 0           # PX4's default
    assert v.param.get_param_float("COM_DISARM_PRFLT") == pytest.approx(10.0)
    v.param.set_param_float("COM_OF_LOSS_T", 3.0)
    assert v.param.get_param_float("COM_OF_LOSS_T") == pytest.approx(3.0)
    v.param.set_param_int("COM_OBL_RC_ACT", 5)
    assert v.param.get_param_int("COM_OBL_RC_ACT") == 5
    v.param.set_param_float("COM_DISARM_PRFLT", 2.0)
    assert 2.4 < _disarms_after_s(v) < 3.0 + 1.0 + 0.3


def test_ardupilot_parameters_read_set_and_change_what_it_does(vehicle):
    v = vehicle("ardupilot", start_airborne=False)
    assert v.param.get_param_float("GUID_TIMEOUT") == pytest.approx(3.0)
    assert v.param.get_param_int("DISARM_DELAY") == 10
    v.param.set_param_float("GUID_TIMEOUT", 1.5)
    assert v.param.get_param_float("GUID_TIMEOUT") == pytest.approx(1.5)
    v.param.set_param_int("DISARM_DELAY", 3)
    assert v.param.get_param_int("DISARM_DELAY") == 3
    assert _disarms_after_s(v) == pytest.approx(3.0, abs=0.6)


@pytest.mark.parametrize("personality", ["px4", "ardupilot"])
def test_an_empty_mission_downloads(vehicle, personality):
    v = vehicle(personality)
    assert v.mission.download_mission() == []
