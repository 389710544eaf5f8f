"""beacon-camera (issue 12, parts 4-5): ArUco markers rendered at known bearings, with and
without lens distortion, noise and blur, come out as bearings within 0.1 deg at 640x480;
markers out of view, cut off, too small or blurred away give nothing."""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys

import pytest

cv2 = pytest.importorskip("cv2")

from companion.adapters.camera import Intrinsics, MarkerCamera  # noqa: E402
from tests.helpers import REALTIME, ROOT, case1, free_udp_port, run_cli, write_yaml  # noqa: E402
from tests.render import Marker, apparent_side_px, render  # noqa: E402

CAMERA = "companion.commands.camera_cli"
PINHOLE = Intrinsics(500.0, 500.0, 319.5, 239.5)
LENS = Intrinsics(500.0, 500.0, 319.5, 239.5, (-0.28, 0.09, 0.0008, -0.0006, -0.012))
FIELD = [Marker(3, -24.0, 4.0, turn_deg=35.0), Marker(7, -8.0, 6.0, turn_deg=-20.0),
         Marker(11, 6.0, 3.5, turn_deg=50.0, height_m=0.3), Marker(19, 22.0, 5.0)]


def _check(detections, markers, tol_deg=0.1):
    got = {d.beacon_id: d for d in detections}
    assert set(got) == {m.beacon_id for m in markers}, sorted(got)
    for m in markers:
        err = math.degrees(got[m.beacon_id].bearing_rad) - m.bearing_deg
        assert abs(err) < tol_deg, (m, err)


@pytest.mark.parametrize("intr", [PINHOLE, LENS], ids=["pinhole", "distorted"])
def test_bearings_within_a_tenth_of_a_degree(intr):
    assert all(apparent_side_px(intr, m) > 30 for m in FIELD)
    cam = MarkerCamera(intr)
    _check(cam.detect(render(intr, FIELD)), FIELD)
    # with the camera mounted 15 deg to the right of the nose, every bearing moves by it
    turned = MarkerCamera(intr, mount_yaw_rad=math.radians(15.0))
    for d in turned.detect(render(intr, FIELD)):
        m = next(m for m in FIELD if m.beacon_id == d.beacon_id)
        assert abs(math.degrees(d.bearing_rad) - (m.bearing_deg + 15.0)) < 0.1


FISHEYE = Intrinsics(220.0, 220.0, 319.5, 239.5, (0.02, -0.01, 0.003, -0.001), "fisheye")
WIDE_FIELD = [Marker(3, 0.0, 3.0, side_m=0.5), Marker(7, 28.0, 4.0, side_m=0.6, turn_deg=-20.0),
              Marker(11, 50.0, 3.0, side_m=0.6, turn_deg=-20.0),
              Marker(19, 70.0, 2.5, side_m=0.6), Marker(23, -60.0, 3.0, side_m=0.6,
                                                       turn_deg=20.0)]


def test_a_fisheye_on_the_nose_sees_the_look_angles_the_law_needs():
    """Case 1's law switches when a beacon is 70 deg off the nose and picks up the next near
    28 deg. A 640x480 fisheye (cv2.fisheye's model, 220 px focal length) on the nose sees
    0 to 70 deg and -60 deg, each marker within 0.1 deg (found in virtual pinhole views of
    the frame); a pinhole of the same focal length on the nose sees neither 70 nor -60."""
    _check(MarkerCamera(FISHEYE).detect(render(FISHEYE, WIDE_FIELD, noise=2.0)), WIDE_FIELD)
    pinhole = Intrinsics(220.0, 220.0, 319.5, 239.5)
    seen = {d.beacon_id for d in MarkerCamera(pinhole).detect(render(pinhole, WIDE_FIELD))}
    assert not seen & {19, 23}, seen


def test_the_lens_model_is_configured_and_checked(tmp_path):
    from companion.adapters.camera import camera_intrinsics
    from companion.config import load_scenario
    from companion.errors import ConfigError

    intr = {"fx": 220, "fy": 220, "cx": 319.5, "cy": 239.5, "distortion": [0.02, -0.01, 0, 0]}
    sc = load_scenario(write_yaml(tmp_path, case1(camera={"intrinsics": intr,
                                                          "lens": "fisheye"})))
    assert camera_intrinsics(sc.camera).lens == "fisheye"
    assert camera_intrinsics(sc.camera).distortion == (0.02, -0.01, 0.0, 0.0)
    for camera, key in (({"intrinsics": dict(intr, distortion=[0.0] * 5), "lens": "fisheye"},
                         "camera.intrinsics.distortion"),
                        ({"intrinsics": intr, "lens": "spherical"}, "camera.lens")):
        with pytest.raises(ConfigError) as err:
            load_scenario(write_yaml(tmp_path, case1(camera=camera)))
        assert err.value.one_line().startswith(key) or key in err.value.one_line()
    # a cv2.fisheye.calibrate file: K and D (4 x 1)
    fs = cv2.FileStorage(str(tmp_path / "fish.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("K", FISHEYE.matrix)
    fs.write("D", FISHEYE.coefficients.reshape(4, 1))
    fs.release()
    sc = load_scenario(write_yaml(tmp_path, case1(camera={"intrinsics_file": "fish.yaml",
                                                          "lens": "fisheye"})))
    assert camera_intrinsics(sc.camera) == FISHEYE


def test_noise_and_a_little_blur_change_nothing_much():
    cam = MarkerCamera(LENS)
    for seed in range(3):
        _check(cam.detect(render(LENS, FIELD, blur_px=0.8, noise=4.0, seed=seed)), FIELD)


def test_what_cannot_be_seen_well_is_dropped_not_guessed():
    cam = MarkerCamera(PINHOLE)
    outside = [Marker(5, 40.0, 4.0)]                            # past the 32.6 deg half-view
    assert cam.detect(render(PINHOLE, outside)) == []
    cut = [Marker(5, 31.0, 4.0, side_m=0.6)]                    # across the image's edge
    assert cam.detect(render(PINHOLE, cut)) == []
    small = Marker(5, 0.0, 9.0, side_m=0.4)                     # 22 px
    assert apparent_side_px(PINHOLE, small) < 30
    assert cam.detect(render(PINHOLE, [small])) == []
    assert len(MarkerCamera(PINHOLE, min_marker_px=15).detect(render(PINHOLE, [small]))) == 1
    for seed in range(3):                                        # blurred away: nothing wrong
        for d in cam.detect(render(PINHOLE, FIELD, blur_px=7.0, noise=3.0, seed=seed)):
            m = next((m for m in FIELD if m.beacon_id == d.beacon_id), None)
            assert m is not None and abs(math.degrees(d.bearing_rad) - m.bearing_deg) < 0.5


def _scenario(tmp_path, intr: Intrinsics):
    doc = case1()
    doc["beacons"] = [{"id": m.beacon_id, "north_m": 7.0 + 5.0 * k, "east_m": 0.0}
                      for k, m in enumerate(FIELD)]
    doc["camera"] = {"intrinsics": {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx,
                                    "cy": intr.cy, "distortion": list(intr.distortion)}}
    return write_yaml(tmp_path, doc)


def test_the_command_reads_a_folder_prints_sends_and_annotates(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(3):
        cv2.imwrite(str(frames / f"{k:03d}.png"), render(LENS, FIELD, noise=2.0, seed=k))
    path = _scenario(tmp_path, LENS)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(5.0)
        port = sock.getsockname()[1]
        r = run_cli(str(path), "--source", str(frames), "--json-lines", "--fps", "10",
                    "--send", f"udp:127.0.0.1:{port}", "--format", "json", "--debug-dir",
                    str(tmp_path / "debug"), module=CAMERA)
        assert r.returncode == 0, r.stderr
        datagram = json.loads(sock.recv(65536))
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["t_s"] for x in lines] == [0.0, 0.1, 0.2]
    for x in lines + [datagram]:
        assert set(x["bearings_deg"]) == {str(m.beacon_id) for m in FIELD}
        for m in FIELD:
            assert abs(x["bearings_deg"][str(m.beacon_id)] - m.bearing_deg) < 0.1
    assert len(list((tmp_path / "debug").glob("*.png"))) == 3


def _pgm(image) -> bytes:
    return b"P5\n# a comment\n%d %d\n255\n" % (image.shape[1], image.shape[0]) + image.tobytes()


def test_the_command_reads_frames_on_stdin_and_sends_a_datagram_a_frame(tmp_path):
    """``--source -``: binary PGM (and PPM) frames piped in; each frame's markers go out as
    LANDING_TARGETs in one datagram (a receiver acting on a frame at once sees all of it),
    of type VISION_FIDUCIAL, which the companion reads beside LIGHT_BEACON."""
    from pymavlink.dialects.v20 import common as mavlink

    from companion.adapters.tlog import decode, frames_of

    grey = render(PINHOLE, FIELD)
    colour = cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)
    stream = _pgm(grey) + b"P6\n%d %d\n255\n" % (640, 480) + colour.tobytes()
    path = _scenario(tmp_path, PINHOLE)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(5.0)
        r = run_cli(str(path), "--source", "-", "--send",
                    f"udpout:127.0.0.1:{sock.getsockname()[1]}", module=CAMERA, text=False,
                    input=stream)
        assert r.returncode == 0, r.stderr
        datagrams = [sock.recv(65536), sock.recv(65536)]
    for data in datagrams:
        msgs = [decode(f) for f in frames_of(data)]
        assert [m.get_type() for m in msgs] == ["LANDING_TARGET"] * len(FIELD)
        assert len({m.get_header().seq for m in msgs}) == len(FIELD)
        got = {m.target_num: m for m in msgs}
        assert set(got) == {m.beacon_id for m in FIELD}
        for m in FIELD:
            t = got[m.beacon_id]
            assert t.type == mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL
            assert abs(math.degrees(t.angle_x) - m.bearing_deg) < 0.1


def test_a_broken_frame_stream_is_one_line(tmp_path):
    path = _scenario(tmp_path, PINHOLE)
    for stream, what in ((b"P2\n2 2\n255\n0 0 0 0\n", "8-bit binary"),
                         (b"P5\n640 480\n255\n" + bytes(1000), "inside a frame"),
                         (b"P5\n640", "inside a header")):
        r = run_cli(str(path), "--source", "-", module=CAMERA, text=False, input=stream)
        err = r.stderr.decode()
        assert r.returncode == 2 and what in err and "Traceback" not in err, err


def test_bad_camera_input_is_one_line(tmp_path):
    path = _scenario(tmp_path, PINHOLE)
    r = run_cli(str(path), "--source", str(tmp_path / "nothing_here"), module=CAMERA)
    assert r.returncode == 2 and "--source" in r.stderr and "Traceback" not in r.stderr
    doc = case1(camera={"intrinsics": {"fx": 500, "fy": 500, "cx": 320, "cy": 240},
                        "dictionary": "DICT_4X4_50"})
    doc["beacons"][4]["id"] = 60
    r = run_cli("plan", str(write_yaml(tmp_path, doc, "ids.yaml")))
    assert r.returncode == 2 and "beacons[4].id" in r.stderr and "has 50 markers" in r.stderr


def test_a_rendered_flight_switches_as_the_stubs_own_sensor(tmp_path):
    """Case 1 flown on the stub, its first 6.5 s of guidance rendered as a video from the
    truth (a camera mounted 45 deg right of the nose, a mildly distorting lens, 1 m markers
    at the beacons turned 45 deg from the wall toward the approach: flat on the wall, a
    beacon ahead is seen edge-on), run through beacon-camera: the guidance core fed those
    bearings along the same trajectory switches where it switches on the stub's own sensor
    (exact bearings from the truth), within a tick."""
    import csv

    from companion.config import load_scenario
    from companion.core.guidance import BearingSample, EventKind, SequentialPN
    from tests.render import render_quads, wall_marker_quad

    lens = Intrinsics(400.0, 400.0, 319.5, 239.5, (-0.12, 0.03, 0.0, 0.0, 0.0))
    mount = math.radians(45.0)
    doc = case1()
    doc["camera"] = {"intrinsics": {"fx": lens.fx, "fy": lens.fy, "cx": lens.cx, "cy": lens.cy,
                                    "distortion": list(lens.distortion)},
                     "mount_yaw_deg": 45.0}
    path = write_yaml(tmp_path, doc)
    truth = tmp_path / "truth.csv"
    r = run_cli("simulate", str(path), "--truth", str(truth), "--json")
    assert r.returncode == 0, r.stderr
    with truth.open() as f:
        rows = [row for row in csv.DictReader(f) if row["mode"] == "OFFBOARD"
                and row["sp_vx_m_s"] and float(row["sp_vx_m_s"]) != 0.0]
    rows = rows[:int(6.5 * 50)]
    sc = load_scenario(path)
    beacons = [(b.id, b.north_m, b.east_m, -2.0) for b in sc.beacons]
    video = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 50.0, (640, 480),
                             False)
    poses = []
    for row in rows:
        cam = (float(row["north_m"]), float(row["east_m"]), float(row["down_m"]))
        yaw = math.radians(float(row["yaw_deg"]))
        poses.append((cam, yaw))
        quads = sorted(((bid, wall_marker_quad((bn, be, bd), 1.0, cam, yaw + mount, 225.0))
                        for bid, bn, be, bd in beacons), key=lambda q: -q[1][:, 2].mean())
        writer.write(render_quads(lens, quads, noise=2.0, seed=len(poses)))
    writer.release()
    r = run_cli(str(path), "--source", str(video), "--fps", "50", "--json-lines",
                module=CAMERA)
    assert r.returncode == 0, r.stderr
    seen = [json.loads(x)["bearings_deg"] for x in r.stdout.splitlines()]
    assert len(seen) == len(rows)

    def switches(bearings_of):
        g = sc.guidance
        core = SequentialPN(sc.frame, range(len(beacons)), g.fov_rad,
                            yaw_gain_1_s=g.yaw_gain_1_s, beacon_timeout_s=g.beacon_timeout_s,
                            initial_alpha_rad=g.initial_heading_rad)
        out = []
        for k, (_cam, yaw) in enumerate(poses):
            cmd = core.step(BearingSample(k * 0.02, yaw, bearings_of(k)))
            out += [(k, ev.from_beacon) for ev in cmd.events
                    if ev.kind is EventKind.SEGMENT_SWITCH]
        return out

    place = {bid: i for i, (bid, *_r) in enumerate(beacons)}

    def camera(k):
        return {place[int(i)]: math.radians(b) for i, b in seen[k].items()}

    def stub(k):
        (n, e, _d), yaw = poses[k]
        out = {}
        for i, (_bid, bn, be, _bd) in enumerate(beacons):
            b = (math.atan2(be - e, bn - n) - yaw + math.pi) % (2 * math.pi) - math.pi
            if abs(b) < sc.guidance.fov_rad + math.radians(10.0):
                out[i] = b
        return out

    ours, theirs = switches(camera), switches(stub)
    assert len(theirs) >= 2
    assert [s[1] for s in ours] == [s[1] for s in theirs]
    assert all(abs(a[0] - b[0]) <= 1 for a, b in zip(ours, theirs, strict=True)), (ours, theirs)
    # the camera's bearings against the truth: a tenth of a degree as a rule; the worst are
    # the far beacons, small and seen at a slant
    errs = sorted(abs(math.degrees(camera(k)[p] - stub(k)[p])) for k in range(len(poses))
                  for p in camera(k) if p in stub(k))
    print("bearing error deg: median", errs[len(errs) // 2], "p95", errs[int(0.95 * len(errs))],
          "max", errs[-1], "of", len(errs))
    assert errs[len(errs) // 2] < 0.05 and errs[int(0.95 * len(errs))] < 0.2 and errs[-1] < 1.0


_SWITCH = re.compile(r"\[t=\s*([0-9.]+) s\] (segment_start|segment_switch|complete)\w*: beacon "
                     r"(\S+) -> ([^\s,]+)")


def _switches(stderr: str):
    """(seconds after guidance began, from, to) of every switch in a companion's log."""
    events = [(float(m[1]), m[3], m[4]) for m in _SWITCH.finditer(stderr)]
    assert events and events[0][1] == "None", stderr
    t0 = events[0][0]
    return [(t - t0, a, b) for t, a, b in events[1:]]


@REALTIME
def test_the_companion_flies_case1_on_beacon_camera_in_closed_loop(tmp_path):
    """Case 1 flown in real time with no bearings but beacon-camera's: the stub's pose on
    its GCS link is rendered live (tests/live_camera.py: a camera 45 deg right of the nose,
    a mildly distorting lens, 1 m markers at the beacons turned toward the approach) and
    piped as PGM frames into ``beacon-camera --source -``, which sends LANDING_TARGETs to the
    companion's camera socket; the stub's own camera goes on the autopilot link, which the
    companion then ignores. Every process is real, every byte on loopback UDP. The flight
    completes with the switches of the same flight on the stub's own sensor (lockstep), each
    within a tick and the camera's latency (three runs on an idle machine: four switches
    within 2 ms, the fourth 22 ms late)."""
    camera = {"intrinsics": {"fx": 400.0, "fy": 400.0, "cx": 319.5, "cy": 239.5,
                             "distortion": [-0.12, 0.03, 0.0, 0.0, 0.0]},
              "mount_yaw_deg": 45.0}
    doc = case1(camera=camera, log={"dir": str(tmp_path / "logs")})
    r = run_cli("simulate", str(write_yaml(tmp_path, doc, "reference.yaml")))
    assert r.returncode == 0, r.stderr
    theirs = _switches(r.stderr)
    cam_port, gcs_port, ap_port = free_udp_port(), free_udp_port(), free_udp_port()
    while len({cam_port, gcs_port, ap_port}) < 3:
        gcs_port, ap_port = free_udp_port(), free_udp_port()
    stub_path = write_yaml(tmp_path, doc, "stub.yaml")
    cam_path = write_yaml(tmp_path, case1(camera=camera, log=doc["log"], sensor={
        "source": "mavlink", "url": f"udpin:127.0.0.1:{cam_port}"}), "camera.yaml")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    py = sys.executable
    procs = []

    def start(*args, **kw):
        p = subprocess.Popen([py, "-m", *args], cwd=ROOT, env=env, **kw)
        procs.append(p)
        return p

    try:
        render = start("tests.live_camera", str(cam_path), str(gcs_port),
                       stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        start(CAMERA, str(cam_path), "--source", "-", "--send",
              f"udpout:127.0.0.1:{cam_port}", stdin=render.stdout,
              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        render.stdout.close()                 # the camera's now: it ends when we stop it
        comp = start("companion", "run", str(cam_path), "--connect",
                     f"udpin:127.0.0.1:{ap_port}", stdout=subprocess.PIPE,
                     stderr=subprocess.PIPE, text=True)
        start("sitl_stub", str(stub_path), "--connect", f"udpout:127.0.0.1:{ap_port}",
              "--gcs", f"udpout:127.0.0.1:{gcs_port}", stdout=subprocess.DEVNULL,
              stderr=subprocess.DEVNULL)
        out, err = comp.communicate(timeout=120)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
    assert comp.returncode == 0, err
    assert "outcome completed" in out, out
    ours = _switches(err)
    print("camera", ours, "\nstub's sensor", theirs)
    assert [s[1:] for s in ours] == [s[1:] for s in theirs]
    # a switch comes one tick late where the camera's bearing (0.03 deg off the truth, as
    # a rule) is just short of sigma_max at the tick the exact one reaches it, and every
    # camera sample is stamped on arrival: its latency (render, pipe, detect) adds to the
    # switch time: 1-2 ms on an idle machine, 25-45 ms beside two busy processes (then
    # every switch was 26-58 ms late). Allowed: three ticks.
    tick_s = 1.0 / doc.get("mavlink", {}).get("setpoint_rate_hz", 50.0)
    assert all(abs(a[0] - b[0]) <= 3 * tick_s for a, b in zip(ours, theirs, strict=True))
