"""Every configuration error through the CLI: exit code 2, the key path, no traceback."""

import json
import re

import pytest

from tests.helpers import case1, run_cli, write_yaml


def _bad(doc_changes):
    doc = case1()
    for path, value in doc_changes:
        node = doc
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        last = keys[-1]
        if value is DELETE:
            del node[last]
        elif last.isdigit():
            node[int(last)] = value
        else:
            node[last] = value
    return doc


DELETE = object()

CASES = [
    ("unknown top-level key", _bad([("extra", 1)]), "extra: unknown key"),
    ("unknown nested key", _bad([("guidance.fov", 70)]), "guidance.fov: unknown key"),
    ("wrong type", _bad([("vehicle.speed_m_s", "fast")]), "vehicle.speed_m_s: must be a number"),
    ("fov out of range", _bad([("guidance.fov_deg", 95)]),
     "guidance.fov_deg: must be in (0, 90), got 95"),
    ("negative speed", _bad([("vehicle.speed_m_s", -1)]), "vehicle.speed_m_s: must be in"),
    ("one beacon", _bad([("beacons", [{"id": 1, "north_m": 7.0, "east_m": 0.0}])]),
     "beacons: needs at least 2 beacons, got 1"),
    ("repeated id too close", _bad([("beacons.2.id", 1)]),
     "beacons[2].id: repeats the id of beacons[0] only 10.00 m from it; beacons sharing an id "
     "must be at least 2 * sensor.range_m = 60 m apart, got 1"),
    ("repeated id on the next beacon", _bad([("beacons.1.id", 1)]),
     "beacons[1].id: repeats the id of beacons[0], the beacon before it"),
    ("id over a byte on LANDING_TARGET", _bad([("beacons.1.id", 256)]),
     "beacons[1].id: must be in [0, 255] with sensor.source mavlink (LANDING_TARGET"),
    ("start on the line", _bad([("vehicle.start.east_m", 0.0)]),
     "vehicle.start: vehicle is on the beacon line"),
    ("look angle outside fov", _bad([("guidance.initial_heading_deg", 65)]),
     "guidance.initial_heading_deg: initial look angle"),
    ("both heading and clearance", _bad([("guidance.desired_clearance_m", 5.0)]),
     "guidance.initial_heading_deg: give exactly one"),
    ("neither heading nor clearance", _bad([("guidance.initial_heading_deg", DELETE)]),
     "guidance.initial_heading_deg: give exactly one"),
    ("clearance out of range", _bad([("guidance.initial_heading_deg", DELETE),
                                     ("guidance.desired_clearance_m", 50.0)]),
     "guidance.desired_clearance_m: must be in (1, "),
    ("missing section", _bad([("vehicle", DELETE)]), "vehicle: section is required"),
    ("beacon id not an integer", _bad([("beacons.0.id", 1.5)]), "beacons[0].id: must be an integer"),
    ("non-collinear", _bad([("beacons.2.east_m", 2.0)]), "beacons[2]: beacons must lie on one"),
    ("boolean as number", _bad([("guidance.fov_deg", True)]), "guidance.fov_deg: must be a number"),
    ("negative velocity lag", _bad([("vehicle.velocity_tau_s", -0.1)]),
     "vehicle.velocity_tau_s: must be in [0, 5)"),
    ("course loop gain out of range", _bad([("guidance.course_ki_1_s", 50)]),
     "guidance.course_ki_1_s: must be in [0, 20)"),
    ("bad mavlink frame", _bad([("mavlink", {"frame": "global"})]),
     "mavlink.frame: must be one of local_ned, body_ned, got 'global'"),
    ("virtual failed beacon not a beacon", _bad([("sensor", {"source": "virtual",
                                                             "virtual_failed_beacons": [9]})]),
     "sensor.virtual_failed_beacons[0]: is not a beacon id, got 9"),
    ("virtual failed beacons on a real sensor", _bad([("sensor", {
        "virtual_failed_beacons": [2]})]),
     "sensor.virtual_failed_beacons: is only for sensor.source virtual"),
]


@pytest.mark.parametrize(("name", "doc", "expected"), CASES, ids=[c[0] for c in CASES])
def test_config_error_is_one_line_exit_2(tmp_path, name, doc, expected):
    path = write_yaml(tmp_path, doc)
    r = run_cli("plan", str(path))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert expected in lines[0]
    assert r.stdout == ""


@pytest.mark.parametrize("text", ["beacons: [\n  - {id: 1", "just a string", ""])
def test_malformed_yaml_exit_2(tmp_path, text):
    r = run_cli("plan", str(write_yaml(tmp_path, text)))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_missing_file_and_bad_arguments_exit_2(tmp_path):
    r = run_cli("plan", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2 and "nope.yaml: no such file" in r.stderr
    r = run_cli("design", "config/paper_case1.yaml", "--clearance", "abc")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_plan_json_contract():
    r = run_cli("plan", "config/paper_case1.yaml", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(d) == {"alpha1_deg", "n_min", "final_clearance_m", "segments"}
    assert d["alpha1_deg"] == pytest.approx(20.0)
    assert d["n_min"] == 5
    assert [s["beacon_id"] for s in d["segments"]] == [1, 2, 3, 4, 5]
    assert set(d["segments"][0]) == {"k", "beacon_id", "gain", "alpha_i_deg", "theta_i_deg",
                                     "range_i_m", "alpha_f_deg", "theta_f_deg", "range_f_m",
                                     "beta", "clearance_m"}
    assert d["segments"][0]["theta_i_deg"] == pytest.approx(-8.13, abs=0.005)
    assert d["final_clearance_m"] == d["segments"][-1]["clearance_m"]


def test_plan_says_when_the_layout_is_too_short_to_converge():
    """Field of view 50 deg: five beacons leave the heading well above 1 % of alpha_1i; the
    table says how much is left (as in the JSON's last row) and how many segments the chain
    would need."""
    cfg = "config/paper_case4_fov50.yaml"
    doc = json.loads(run_cli("plan", cfg, "--json").stdout)
    left_pct = doc["segments"][-1]["alpha_f_deg"] / doc["alpha1_deg"] * 100
    assert left_pct > 1.0
    r = run_cli("plan", cfg)
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    m = re.search(r"after segment (\d+) of the chain, with beacons continued at the last "
                  r"spacing; after the last beacon it is still ([\d.]+) % of alpha_1i", last)
    assert m is not None, last
    assert int(m[1]) > len(doc["segments"])
    assert m[2] == f"{left_pct:.3g}"


def test_design_json_contract_and_plan_agree():
    r = run_cli("design", "config/paper_case1.yaml", "--clearance", "3.0", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(d) == {"clearance_m", "alpha1_deg", "n_min", "achieved_clearance_m"}
    assert d["achieved_clearance_m"] == pytest.approx(3.0, abs=1e-6)
    assert 0 < d["alpha1_deg"] < 70 - 8.13


def test_human_table_output():
    r = run_cli("plan", "config/paper_case2_d5.yaml")
    assert r.returncode == 0, r.stderr
    assert "Algorithm 1 for 5 m" in r.stdout and "n_min (eq. 42): 6" in r.stdout
    # the chain needs one segment fewer than eq. 42 says here
    assert "after segment 5 of the chain (eq. 42's n_min: 6)" in r.stdout
    r = run_cli("design", "config/paper_case1.yaml", "--clearance", "30")
    assert r.returncode == 2 and "--clearance: must be in (1, " in r.stderr


@pytest.mark.parametrize("where, args, doc", [
    ("--connect", ["--connect", "udpin:127.0.0.1:99999"], case1()),
    ("mavlink.url", [], case1(mavlink={"url": "udpin:127.0.0.1:99999"})),
    ("sensor.url", [], case1(sensor={"source": "udp_json", "url": "udp:127.0.0.1:99999"})),
    ("sensor.url", [], case1(sensor={"url": "udpin:127.0.0.1:70000"})),
])
def test_a_port_out_of_range_is_one_line_exit_2(tmp_path, where, args, doc):
    """A port past 65535 in --connect, mavlink.url or sensor.url: one line naming it, exit
    2, before anything is opened (it was OverflowError from bind(), exit 1)."""
    r = run_cli("run", str(write_yaml(tmp_path, doc)), *args, timeout=30)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{where}: port must be 0-65535" in lines[0], lines[0]


@pytest.mark.parametrize(("module", "args", "where"), [
    ("companion", ("simulate", "--gcs", "udpout:127.0.0.1:99999"), "--gcs"),
    ("sitl_stub", ("--connect", "udpout:127.0.0.1:99999"), "--connect"),
    ("sitl_stub", ("--gcs", "udpout:127.0.0.1:70000"), "--gcs")])
def test_the_stubs_links_and_simulates_gcs_check_their_ports(tmp_path, module, args, where):
    """A port past 65535 for the stub's links (`sitl-stub --connect/--gcs`, `simulate
    --gcs`): one line naming the option, exit 2, nothing flown (it was an OverflowError at
    the stub's first send)."""
    path = str(write_yaml(tmp_path, case1()))
    argv = (args[0], path, *args[1:]) if module == "companion" else (path, *args)
    r = run_cli(*argv, module=module, timeout=30)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{where}: " in lines[0] and "65535" in lines[0], lines[0]
