"""The companion's MAVLink adapter over a real loopback socket."""

import os
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.link import Ack, MavLink  # noqa: E402


def test_acks_addressed_to_someone_else_are_not_ours():
    """With a GCS on the same autopilot, its COMMAND_ACKs may reach us: only those for our
    system/component (or unaddressed ones) count."""
    link = MavLink("udpin:127.0.0.1:0", 1, M.MAV_COMP_ID_ONBOARD_COMPUTER)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_port}", source_system=1,
                                    source_component=1, dialect="common")
    try:
        for target in ((255, 190), (1, 191), (0, 0), (1, 0), (2, 191)):
            ap.mav.command_ack_send(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED, 0, 0, *target)
        acks = []
        end = time.monotonic() + 2.0
        while len(acks) < 3 and time.monotonic() < end:
            acks += [r for r in link.read(0.1) if isinstance(r, Ack)]
        time.sleep(0.05)
        acks += [r for r in link.read(0.0) if isinstance(r, Ack)]
        assert len(acks) == 3         # (1, 191), (0, 0), (1, 0)
    finally:
        ap.close()
        link.close()
