"""A live camera for the closed-loop camera test: the stub's pose, as it sends it on its
GCS link (LOCAL_POSITION_NED and ATTITUDE of one tick, one datagram), rendered as the
scenario's camera would see the ArUco markers at the beacons, written to stdout as binary
PGM frames for ``beacon-camera --source -``. Every tick is a frame; only the newest is rendered when several
are waiting (a camera shows what is there now, it does not catch up).

    python -m tests.live_camera SCENARIO PORT [--facing DEG] [--side M] [--noise N]
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.adapters.camera import camera_intrinsics  # noqa: E402
from companion.config import load_scenario  # noqa: E402
from tests.render import render_quads, wall_marker_quad  # noqa: E402


def _newest_pose(sock, mav, pose):
    """Read every waiting datagram; the tick (its ATTITUDE's time_boot_ms) and pose (north,
    east, down, yaw) of the last whole tick (an ATTITUDE after a position), or the one given
    when none came."""
    while select.select([sock], [], [], 0.0)[0]:
        data = sock.recv(65535)
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:                      # a broken datagram: the next one will do
            continue
        pos = None
        for m in msgs:
            if m.get_type() == "LOCAL_POSITION_NED":
                pos = (m.x, m.y, m.z)
            elif m.get_type() == "ATTITUDE" and pos is not None:
                pose = (m.time_boot_ms, *pos, m.yaw)
    return pose


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="live_camera")
    p.add_argument("config")
    p.add_argument("port", type=int, help="the loopback UDP port the stub's --gcs sends to")
    p.add_argument("--facing", type=float, default=225.0,
                   help="the NED azimuth the markers face, deg")
    p.add_argument("--side", type=float, default=1.0, help="the markers' side, m")
    p.add_argument("--noise", type=float, default=2.0, help="image noise, grey levels")
    args = p.parse_args(argv)
    sc = load_scenario(args.config)
    cam = sc.camera
    lens = camera_intrinsics(cam)
    down_m = -sc.vehicle.start_altitude_m
    beacons = [(b.id, (b.north_m, b.east_m, down_m)) for b in sc.beacons]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", args.port))
    mav = M.MAVLink(None)
    mav.robust_parsing = True
    out = sys.stdout.buffer
    pose, k = None, 0
    try:
        while True:
            select.select([sock], [], [], 1.0)
            new = _newest_pose(sock, mav, pose)
            if new is None or new == pose:       # no new tick (a still vehicle: new ticks)
                continue
            pose = new
            eye, yaw = pose[1:4], pose[4] + cam.mount_yaw_rad
            quads = sorted(((bid, wall_marker_quad(c, args.side, eye, yaw, args.facing))
                            for bid, c in beacons), key=lambda q: -q[1][:, 2].mean())
            image = render_quads(lens, quads, noise=args.noise, seed=k)
            k += 1
            out.write(b"P5\n%d %d\n255\n" % (image.shape[1], image.shape[0]) + image.tobytes())
            out.flush()
    except (BrokenPipeError, KeyboardInterrupt):
        pass
    finally:
        sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
