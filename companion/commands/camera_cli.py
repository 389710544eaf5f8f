# Charter: `beacon-camera`, the second console script: frames in (a device, a video, a
# folder), ArUco marker bearings out, to the companion as LANDING_TARGET or as the
# udp_json datagram, and on stdout as JSON lines. Every bad input is one line and exit 2.
"""``beacon-camera``: a bearing sensor made of a camera and ArUco marker beacons.

Exit codes: 0 ok (the source ended), 2 bad input (``companion.errors``), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
from pathlib import Path

from companion.errors import CompanionError, ConfigError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.print_usage(sys.stderr)
        raise ConfigError("command line", message)


class _MavlinkSender:
    """LANDING_TARGET per marker (MAV_FRAME_BODY_FRD, angle_x the bearing, angle_y the
    elevation, type VISION_FIDUCIAL, time_usec the frame's capture), from the camera's
    component id."""

    def __init__(self, url: str, system_id: int):
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common as M

        self.M = M
        self.conn = mavutil.mavlink_connection(url, source_system=system_id,
                                               source_component=M.MAV_COMP_ID_CAMERA,
                                               dialect="common")

    def send(self, t_s: float, detections) -> None:
        """One datagram a frame, holding every marker's LANDING_TARGET (as PX4 batches its
        UDP output): a receiver that acts on a frame as soon as it arrives sees all of it,
        not the first marker alone."""
        M = self.M
        mav = self.conn.mav
        usec = max(0, round(t_s * 1e6))
        frames = []
        for d in detections:
            if 0 <= d.beacon_id <= 255:
                frames.append(mav.landing_target_encode(
                    usec, d.beacon_id, M.MAV_FRAME_BODY_FRD, d.bearing_rad, d.elevation_rad,
                    0.0, 0.0, 0.0, type=M.LANDING_TARGET_TYPE_VISION_FIDUCIAL).pack(mav))
                mav.seq = (mav.seq + 1) % 256          # as MAVLink.send() does
        if frames:
            self.conn.write(b"".join(frames))

    def close(self) -> None:
        self.conn.close()


class _JsonSender:
    """The udp_json datagram ``{"t_s", "bearings_deg": {"id": deg}}`` to HOST:PORT."""

    def __init__(self, url: str):
        _scheme, host, port = url.rsplit(":", 2) if url.count(":") >= 2 else ("", *url.split(":"))
        self.addr = (host or "127.0.0.1", int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, t_s: float, detections) -> None:
        if detections:
            self.sock.sendto(json.dumps(as_json(t_s, detections)).encode(), self.addr)

    def close(self) -> None:
        self.sock.close()


def as_json(t_s: float, detections) -> dict:
    return {"t_s": t_s, "bearings_deg": {str(d.beacon_id): math.degrees(d.bearing_rad)
                                         for d in detections}}


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="beacon-camera", description=__doc__.splitlines()[0])
    p.add_argument("config", help="the scenario YAML (its camera: section, its beacons)")
    p.add_argument("--source", required=True, metavar="DEVICE|VIDEO|DIR|-",
                   help="/dev/video0 (or 0), a video file, a folder of images, or - for "
                   "binary PGM/PPM frames on stdin (ffmpeg -f image2pipe -c:v pgm -)")
    p.add_argument("--send", metavar="URL", help="where the bearings go: a pymavlink URL "
                   "(udpout:127.0.0.1:14601) for mavlink, udp:HOST:PORT for json")
    p.add_argument("--format", choices=("mavlink", "json"), default="mavlink")
    p.add_argument("--json-lines", action="store_true",
                   help="each frame's bearings on stdout as the udp_json object")
    p.add_argument("--debug-dir", metavar="DIR", help="write each frame, annotated, here")
    p.add_argument("--fps", type=float, help="the frame rate of a folder of images (30)")
    return p


def run(args) -> int:
    from companion.adapters import camera as C
    from companion.config import load_scenario

    sc = load_scenario(args.config)
    cam = sc.camera
    if cam is None:
        raise ConfigError("camera", "the scenario has no camera: section (intrinsics, "
                          "mount_yaw_deg, dictionary, min_marker_px)")
    intr = C.camera_intrinsics(cam)
    detector = C.MarkerCamera(intr, cam.mount_yaw_rad, cam.dictionary, cam.min_marker_px)
    known = {b.id for b in sc.beacons}
    frames = C.FrameSource(args.source, args.fps)
    sender = None
    if args.send:
        try:
            sender = (_JsonSender(args.send) if args.format == "json"
                      else _MavlinkSender(args.send, sc.mavlink.system_id))
        except (OSError, ValueError) as exc:
            raise ConfigError("--send", f"cannot open: {exc}", args.send) from None
    debug = Path(args.debug_dir) if args.debug_dir else None
    if debug is not None:
        debug.mkdir(parents=True, exist_ok=True)
    try:
        for k, (t_s, image) in enumerate(frames):
            found = [d for d in detector.detect(image) if d.beacon_id in known]
            if sender is not None:
                sender.send(t_s, found)
            if args.json_lines:
                print(json.dumps(as_json(t_s, found)), flush=True)
            if debug is not None:
                detector.cv.imwrite(str(debug / f"frame_{k:06d}.png"),
                                    detector.annotate(image, found))
    finally:
        frames.close()
        if sender is not None:
            sender.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        return run(build_parser().parse_args(argv))
    except CompanionError as exc:
        print(f"beacon-camera: error: {exc.one_line()}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
