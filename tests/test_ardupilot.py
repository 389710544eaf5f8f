"""ArduPilot Copter in GUIDED: the companion's dialect, the stub's ArduCopter personality
(GCS_Mavlink.cpp's reading of SET_POSITION_TARGET_LOCAL_NED, takeoff, the velocity
timeout), and flights end to end over UDP against the stub (``sim.autopilot: ardupilot``).
"""

import csv

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as M

from companion.adapters.link import MASK_POS_YAWRATE, MASK_VEL_XY_Z_YAWRATE, MASK_VEL_YAWRATE
from companion.config import load_scenario
from companion.core.autopilot import ARDUCOPTER, PX4, dialect_for
from companion.core.plan import plan_scenario
from companion.errors import UnsupportedAutopilot
from sitl_stub.ardupilot import GUIDED_TIMEOUT_S, ArduCopter, CopterMode
from tests.helpers import case1, run_cli, simulate, write_yaml

AP = {"autopilot": "ardupilot"}


# --- the companion's dialect ------------------------------------------------------------
def test_dialects_by_heartbeat():
    assert dialect_for(M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR) is PX4
    for frame in (M.MAV_TYPE_QUADROTOR, M.MAV_TYPE_HEXAROTOR, M.MAV_TYPE_OCTOROTOR,
                  M.MAV_TYPE_HELICOPTER):
        assert dialect_for(M.MAV_AUTOPILOT_ARDUPILOTMEGA, frame) is ARDUCOPTER
    for autopilot, frame in ((M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_FIXED_WING),
                             (M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_GROUND_ROVER),
                             (M.MAV_AUTOPILOT_GENERIC, M.MAV_TYPE_QUADROTOR)):
        with pytest.raises(UnsupportedAutopilot):
            dialect_for(autopilot, frame)


def test_set_mode_params_are_each_autopilots_own():
    base = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert ARDUCOPTER.set_mode_params("GUIDED") == (base, apm.COPTER_MODE_GUIDED, 0.0)
    assert ARDUCOPTER.set_mode_params("BRAKE") == (base, apm.COPTER_MODE_BRAKE, 0.0)
    p1, main, sub = PX4.set_mode_params("OFFBOARD")
    assert int(p1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and (main, sub) == (6.0, 0.0)


# --- the stub's ArduCopter ------------------------------------------------------------------
class _Sp:
    """A SET_POSITION_TARGET_LOCAL_NED's fields."""

    def __init__(self, type_mask, frame=M.MAV_FRAME_LOCAL_NED, vel=(1.0, 0.5, 0.0), z=-2.0):
        self.coordinate_frame, self.type_mask, self.time_boot_ms = frame, type_mask, 0
        self.x, self.y, self.z = 0.0, 0.0, z
        self.vx, self.vy, self.vz = vel
        self.afx = self.afy = self.afz = 0.0
        self.yaw, self.yaw_rate = 0.0, 0.1


def _guided(airborne=True):
    ap = ArduCopter((0.0, 0.0, -2.0 if airborne else 0.0), airborne)
    assert ap.request_mode(CopterMode.GUIDED, 0.0, (0.0, 0.0, -2.0)) == M.MAV_RESULT_ACCEPTED
    return ap


def test_stub_ignores_setpoints_outside_guided_without_a_word():
    ap = ArduCopter((0.0, 0.0, -2.0), True)
    assert ap.parse_setpoint(_Sp(MASK_VEL_YAWRATE), 1.0) == (None, None)


def test_stub_reads_the_type_mask_by_whole_groups_as_ardupilot_does():
    """A field group counts only when none of its axes is ignored. PX4's type_mask 1507 (z
    position, xy velocity, vz ignored) is then neither position nor velocity: ArduCopter
    stops. A z beside a full velocity is ignored, and vz is flown."""
    ap = _guided()
    sp, why = ap.parse_setpoint(_Sp(MASK_VEL_XY_Z_YAWRATE, vel=(1.0, 0.5, 0.0), z=-5.0), 1.0)
    assert sp is None and "stop" in why
    z_and_velocity = MASK_VEL_YAWRATE & ~M.POSITION_TARGET_TYPEMASK_Z_IGNORE
    sp, why = ap.parse_setpoint(_Sp(z_and_velocity, vel=(1.0, 0.5, 0.3), z=-5.0), 1.0)
    assert why is None and sp.pos == (None, None, None)
    ap.on_setpoint(sp, (0.0, 0.0, -2.0))
    assert ap.command((0.0, 0.0, -2.0), 0.0).vel_m_s == (1.0, 0.5, 0.3)   # not toward z=-5


def test_stub_stops_on_a_target_it_cannot_use():
    ap = _guided()
    ap.on_setpoint(ap.parse_setpoint(_Sp(MASK_VEL_YAWRATE), 1.0)[0], (0.0, 0.0, -2.0))
    everything_ignored = MASK_VEL_YAWRATE | M.POSITION_TARGET_TYPEMASK_VX_IGNORE
    sp, why = ap.parse_setpoint(_Sp(everything_ignored), 1.1)
    assert sp is None and "stop" in why
    ap.reject(why, (3.0, 1.0, -2.0))
    assert ap.setpoint is None
    assert ap.command((3.0, 1.0, -2.0), 0.0).vel_m_s == (0.0, 0.0, 0.0)   # holds there


def test_stub_velocity_target_times_out_after_3_s():
    ap = _guided()
    ap.on_setpoint(ap.parse_setpoint(_Sp(MASK_VEL_YAWRATE), 1.0)[0], (0.0, 0.0, -2.0))
    ap.supervise(1.0 + GUIDED_TIMEOUT_S - 0.01, (2.0, 1.0, -2.0), None)
    assert ap.setpoint is not None
    ap.supervise(1.0 + GUIDED_TIMEOUT_S + 0.01, (2.0, 1.0, -2.0), None)
    assert ap.setpoint is None and ap.mode is CopterMode.GUIDED
    assert ap.command((2.0, 1.0, -2.0), 0.0).vel_m_s == (0.0, 0.0, 0.0)


def test_stub_takeoff_needs_guided_armed_on_the_ground_and_a_target_ends_it():
    ap = ArduCopter((0.0, 0.0, 0.0), False)
    ground = (0.0, 0.0, 0.0)
    assert ap.takeoff(2.0, 0.0, ground) == M.MAV_RESULT_FAILED        # not in GUIDED
    ap.request_mode(CopterMode.GUIDED, 0.0, ground)
    assert ap.takeoff(2.0, 0.0, ground) == M.MAV_RESULT_FAILED        # not armed
    ap.arm(True, False, 0.1)
    sp = ap.parse_setpoint(_Sp(MASK_VEL_YAWRATE, vel=(0.0, 0.0, -1.0)), 0.1)[0]
    ap.on_setpoint(sp, ground)
    assert ap.command(ground, 0.0).vel_m_s == (0.0, 0.0, 0.0)         # targets do not lift
    assert ap.takeoff(2.0, 0.2, ground) == M.MAV_RESULT_ACCEPTED
    ap.supervise(0.2, ground, None)
    assert ap.command(ground, 0.0).vel_m_s == (0.0, 0.0, 0.0)         # spooling up
    ap.supervise(0.2 + ap.TAKEOFF_DELAY_S + 0.01, ground, None)
    assert ap.command(ground, 0.0).vel_m_s[2] < 0.0                   # climbing
    ap.supervise(2.5, (0.0, 0.0, -0.5), None)
    ap.on_setpoint(sp, (0.0, 0.0, -0.5))
    assert ap.takeoff_alt_m is None                                   # cut short


def test_stub_disarms_on_the_ground_without_a_takeoff():
    ap = _guided(airborne=False)
    ap.arm(True, False, 0.0)
    ap.supervise(5.0, (0.0, 0.0, 0.0), None)
    assert ap.armed
    ap.supervise(10.5, (0.0, 0.0, 0.0), None)
    assert not ap.armed


# --- end to end -----------------------------------------------------------------------------
def _truth(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_case1_in_guided_matches_the_closed_form_with_velocity_only_setpoints(tmp_path):
    """Airborne in LOITER: streams asked for at once, GUIDED confirmed by HEARTBEAT, every
    switch as the closed form says, BRAKE at the end; every setpoint GUIDED flew was
    velocity-only (1479) or a position target (1528, the holds before and after guidance),
    never a z position beside an xy velocity."""
    path = write_yaml(tmp_path, case1(sim=AP))
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    for line in ("autopilot: ArduPilot Copter (LOITER, armed)",
                 "ATTITUDE: ArduPilot streams", "LOCAL_POSITION_NED: ArduPilot streams",
                 "MAV_CMD_DO_SET_MODE GUIDED sent", "transit: in GUIDED, armed", "align: at the start",
                 "handing over to BRAKE", "done: autopilot in BRAKE"):
        assert line in r.stderr
    plan = plan_scenario(load_scenario(path))
    for sw, seg in zip(d["switches"], plan.segments, strict=True):
        assert sw["clearance_m"] == pytest.approx(seg.clearance_m, rel=0.02)
        assert sw["heading_deg"] == pytest.approx(seg.alpha_f_deg, abs=0.5)
    guided = [row for row in _truth(truth) if row["mode"] == "GUIDED" and row["sp_type_mask"]]
    assert len(guided) > 500
    assert {int(row["sp_type_mask"]) for row in guided} == {MASK_VEL_YAWRATE, MASK_POS_YAWRATE}
    assert sum(int(row["sp_type_mask"]) == MASK_VEL_YAWRATE for row in guided) > 500
    assert max(abs(float(row["down_m"]) + 2.0) for row in guided) < 0.05


def test_ground_start_takes_off_by_command_then_flies(tmp_path):
    """Landed and disarmed in STABILIZE: GUIDED, arm, MAV_CMD_NAV_TAKEOFF to the start
    altitude with no setpoint while it climbs (one would end ArduCopter's takeoff), then
    align, guide and complete."""
    path = write_yaml(tmp_path, case1(sim={**AP, "start_airborne": False},
                                      mavlink={"arm": True}))
    truth = tmp_path / "truth.csv"
    r, d = simulate(path, "--truth", str(truth))
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    assert "climbing to 2 m (MAV_CMD_NAV_TAKEOFF)" in r.stderr
    rows = _truth(truth)
    climbing = [row for row in rows if 0.1 < -float(row["down_m"]) < 1.8]
    assert climbing and all(row["mode"] == "GUIDED" and row["sp_type_mask"] == ""
                            for row in climbing)
    plan = plan_scenario(load_scenario(path))
    assert d["final_clearance_m"] == pytest.approx(plan.final_clearance_m, rel=0.02)


def test_pilot_takeover_from_guided_exits_4(tmp_path):
    path = write_yaml(tmp_path, case1(sim={**AP, "pilot_takeover_s": 4.0}))
    r, d = simulate(path)
    assert r.returncode == 4 and d["outcome"] == "offboard_lost", r.stderr
    assert "stopped: autopilot switched to LOITER" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("simulate", str(path))
    assert "outcome offboard_lost (autopilot left GUIDED (now LOITER) at t=4.0" in r.stdout


def test_end_action_land_hands_over_to_land(tmp_path):
    doc = case1(sim=AP, mavlink={"end_action": "land"})
    doc["beacons"] = doc["beacons"][:2]
    r, d = simulate(write_yaml(tmp_path, doc))
    assert r.returncode == 0 and d["outcome"] == "completed", r.stderr
    assert "handing over to LAND" in r.stderr and "done: autopilot in LAND" in r.stderr
