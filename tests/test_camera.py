"""beacon-camera (issue 12, parts 4-5): ArUco markers rendered at known bearings, with and
without lens distortion, noise and blur, come out as bearings within 0.1 deg at 640x480;
markers out of view, cut off, too small or blurred away give nothing."""

from __future__ import annotations

import json
import math
import socket

import pytest

cv2 = pytest.importorskip("cv2")

from companion.adapters.camera import Intrinsics, MarkerCamera  # noqa: E402
from tests.helpers import case1, run_cli, write_yaml  # noqa: E402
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


def test_the_command_sends_landing_targets_the_companion_reads(tmp_path):
    from companion.adapters.link import MavLink

    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "000.png"), render(PINHOLE, FIELD))
    path = _scenario(tmp_path, PINHOLE)
    rx = MavLink("udpin:127.0.0.1:0", lock_first_sender=True)
    try:
        r = run_cli(str(path), "--source", str(frames), "--send",
                    f"udpout:127.0.0.1:{rx.local_port}", module=CAMERA)
        assert r.returncode == 0, r.stderr
        got = {}
        for _ in range(20):
            got.update({b.beacon_id: b for b in rx.read(0.2) if hasattr(b, "beacon_id")})
            if len(got) == len(FIELD):
                break
    finally:
        rx.close()
    assert set(got) == {m.beacon_id for m in FIELD}
    for m in FIELD:
        assert abs(math.degrees(got[m.beacon_id].bearing_rad) - m.bearing_deg) < 0.1


def test_bad_camera_input_is_one_line(tmp_path):
    path = _scenario(tmp_path, PINHOLE)
    r = run_cli(str(path), "--source", str(tmp_path / "nothing_here"), module=CAMERA)
    assert r.returncode == 2 and "--source" in r.stderr and "Traceback" not in r.stderr
    doc = case1(camera={"intrinsics": {"fx": 500, "fy": 500, "cx": 320, "cy": 240},
                        "dictionary": "DICT_4X4_50"})
    doc["beacons"][4]["id"] = 60
    r = run_cli("plan", str(write_yaml(tmp_path, doc, "ids.yaml")))
    assert r.returncode == 2 and "beacons[4].id" in r.stderr and "has 50 markers" in r.stderr
