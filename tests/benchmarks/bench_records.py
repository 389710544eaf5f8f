# Charter: issue 12's speed targets, measured: what the telemetry log costs a tick, and the
# marker camera's frames a second at 640x480 on one core. Prints; asserts nothing.
"""Flight-record and camera benchmarks.

    python -m tests.benchmarks.bench_records tlog [TICKS]
    python -m tests.benchmarks.bench_records camera [FRAMES]

``tlog``: a Case 1 tick as the stub sends it (five LANDING_TARGETs, LOCAL_POSITION_NED,
ATTITUDE, GLOBAL_POSITION_INT) written the way the link writes it, and the setpoint that
answers it, per tick, to a file on this disk (flushed every second). ``camera``: a 640x480
frame with four markers through a distorting lens, detected and turned into bearings by
``MarkerCamera`` with OpenCV held to one thread.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as M

from companion.adapters.tlog import TlogWriter


def _tick_datagram() -> tuple[bytes, bytes]:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    cam = M.MAVLink(None, srcSystem=1, srcComponent=100)
    parts = [bytes(M.MAVLink_landing_target_message(20000, k, M.MAV_FRAME_BODY_FRD, 0.1 * k,
                                                    0.0, 5.0, 0, 0).pack(cam))
             for k in range(1, 6)]
    parts.append(bytes(M.MAVLink_local_position_ned_message(20, 1, 2, -2, 1, 0.5, 0).pack(mav)))
    parts.append(bytes(M.MAVLink_attitude_message(20, 0, 0, 0.3, 0, 0, 0.1).pack(mav)))
    parts.append(bytes(M.MAVLink_global_position_int_message(20, 1, 2, 3, 4, 5, 6, 7, 8)
                       .pack(mav)))
    me = M.MAVLink(None, srcSystem=1, srcComponent=191)
    sp = bytes(M.MAVLink_set_position_target_local_ned_message(
        20, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DE7, 0, 0, -2, 1.9, 0.6, 0, 0, 0, 0, 0, 0.1).pack(me))
    return b"".join(parts), sp


def bench_tlog(ticks: int = 20_000, repeats: int = 5) -> dict:
    datagram, setpoint = _tick_datagram()
    per_tick = []
    with tempfile.TemporaryDirectory() as d:
        for r in range(repeats):
            w = TlogWriter(Path(d) / f"b{r}.tlog", print)
            t0 = time.perf_counter()
            for _ in range(ticks):
                w.write_data(datagram, 1.7e9)
                w.write_frames((setpoint,))
            per_tick.append((time.perf_counter() - t0) / ticks * 1e6)
            w.close()
    return {"ticks": ticks, "median_us": statistics.median(per_tick), "best_us": min(per_tick),
            "frames_a_tick": 9}


def bench_camera(frames: int = 300) -> dict:
    """Frames a second on one thread: a pinhole frame with five markers, and a fisheye
    frame (three virtual views) with the five of the fisheye test."""
    import cv2

    from companion.adapters.camera import MarkerCamera
    from tests.render import Marker, render
    from tests.test_camera import FIELD, FISHEYE, LENS, WIDE_FIELD

    cv2.setNumThreads(1)
    out = {"frames": frames}
    for name, lens, field in (("pinhole", LENS, FIELD + [Marker(23, -15.0, 3.0)]),
                              ("fisheye", FISHEYE, WIDE_FIELD)):
        image = render(lens, field, noise=3.0)
        cam = MarkerCamera(lens)
        out[f"{name}_markers"] = len(cam.detect(image))
        t0 = time.perf_counter()
        for _ in range(frames):
            cam.detect(image)
        out[f"{name}_fps"] = frames / (time.perf_counter() - t0)
    return out


def main(argv: list[str]) -> None:
    what = argv[0] if argv else "tlog"
    if what == "tlog":
        r = bench_tlog(*(int(a) for a in argv[1:2]))
        print(f"tlog: {r['frames_a_tick']} frames a tick logged in {r['median_us']:.2f} us "
              f"(median of 5 x {r['ticks']} ticks; best {r['best_us']:.2f} us)")
    elif what == "camera":
        r = bench_camera(*(int(a) for a in argv[1:2]))
        for name in ("pinhole", "fisheye"):
            print(f"camera, {name}: {r[name + '_fps']:.0f} frames/s at 640x480 on one "
                  f"thread, {r[name + '_markers']} markers a frame")
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
