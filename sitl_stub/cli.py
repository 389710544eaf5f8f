# Charter: the `sitl-stub` command line: parse arguments, load the scenario, run the loop,
# stop cleanly on SIGINT/SIGTERM, print the summary; bad input is one line and exit 2.
"""``sitl-stub CONFIG``: a PX4-like SITL autopilot and beacon sensor over MAVLink."""

from __future__ import annotations

import argparse
import signal
import sys

from sitl_stub.errors import StubConfigError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        raise StubConfigError("command line", message)


#: pymavlink URL schemes with a HOST:PORT (a port the socket layer would refuse with an
#: OverflowError at the first send is caught on the command line)
_NETWORK_SCHEMES = ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin")


def _url_problem(url: str) -> str | None:
    """What is wrong with a network URL's port, or None (serial devices are not looked at)."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme.lower() not in _NETWORK_SCHEMES:
        return None
    _host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or int(port) > 65535:
        return f"must be {scheme}:HOST:PORT with a port in 0-65535"
    return None


def main(argv: list[str] | None = None) -> int:
    p = _Parser(prog="sitl-stub", description=__doc__)
    p.add_argument("config")
    p.add_argument("--connect", default="udpout:127.0.0.1:14540",
                   help="pymavlink URL (default udpout:127.0.0.1:14540, PX4's offboard port)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance time only when the companion answered the latest tick")
    p.add_argument("--lockstep-grace-s", type=float, default=0.05)
    p.add_argument("--lockstep-spin-s", type=float, default=0.002,
                   help="busy-wait this long for the answer before blocking (lockstep)")
    p.add_argument("--speed", type=float, default=1.0, help="real-time factor without lockstep")
    p.add_argument("--gcs", metavar="URL",
                   help="second link for a ground station, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--truth", metavar="FILE", help="write ground truth CSV")
    p.add_argument("--duration-s", type=float, help="stop after this much simulated time")
    try:
        args = p.parse_args(argv)
        if args.speed <= 0:
            raise StubConfigError("--speed", "must be > 0", args.speed, True)
        for key, url in (("--connect", args.connect), ("--gcs", args.gcs)):
            if url is not None and (problem := _url_problem(url)) is not None:
                raise StubConfigError(key, problem, url, True)
        from sitl_stub import files
        from sitl_stub.config import load
        from sitl_stub.server import Stub

        scenario = load(args.config)
        if args.truth:            # before any socket: a FIFO would block the open for ever
            files.check_writable(args.truth, "--truth")
        try:
            stub = Stub(scenario, args.connect, args.lockstep, args.speed, args.lockstep_grace_s,
                        args.truth, args.duration_s, args.lockstep_spin_s, args.gcs)
        except OSError as exc:
            raise StubConfigError("--connect/--gcs", f"cannot open: {exc}",
                                  args.gcs or args.connect, True) from None
    except StubConfigError as exc:
        print(f"sitl-stub: error: {exc}", file=sys.stderr)
        return exc.exit_code

    def stop(signum, frame):
        stub.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        stub.run()
    finally:
        print(stub.close(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
