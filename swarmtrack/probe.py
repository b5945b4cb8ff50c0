"""``swarmtrack probe HOST:PORT…``: are these vehicles streaming? (a healthcheck that means it).

Sends one MAVLink 2 HEARTBEAT, as a ground station (system 255, component 190, unsigned:
the emulators, like PX4, accept heartbeats unsigned on a signed link), to a vehicle link's
listen port, and waits up to ``--timeout`` seconds for a valid MAVLink frame from system
``--system`` (any, if 0) in reply. The emulators answer the last address that sent a valid
message, so a streaming vehicle answers within its fastest stream's period; a vehicle whose
process lives but whose loop is stuck, or whose port is closed, does not. Exit 0: streaming;
1: nothing came; 2: bad arguments. Several addresses are probed in turn, each with its
``--system`` (given once for all, or once per address); exit 0 only if every one answers.

It is the compose file's simulator healthcheck, pointed at the vehicles' GCS links (the
station's API link is left alone). The vehicle then also streams to the probe's address
until another client speaks; a GCS like QGroundControl, which sends a heartbeat each second,
takes the link back within that second.
"""

from __future__ import annotations

import argparse
import socket
import time

from swarmlink import swarmtrack as mavlink
from swarmtrack import output

GCS_SYSTEM_ID, GCS_COMPONENT_ID = 255, 190


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from err
    if not host or not 0 < number < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, number


def add_probe_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("addresses", type=_address, nargs="+", metavar="HOST:PORT",
                        help="vehicle links' listen addresses (e.g. 127.0.0.1:18570)")
    parser.add_argument("--system", type=int, action="append", default=None, metavar="N",
                        help="the MAVLink system id to hear from (default: any); once for "
                             "every address, or once per address in order")
    parser.add_argument("--timeout", type=float, default=3.0, metavar="S",
                        help="seconds to wait for a frame (default 3)")


def streaming(address: tuple[str, int], system_id: int = 0, timeout_s: float = 3.0) -> bool:
    """Whether a valid MAVLink frame from ``system_id`` (0: any) answers within ``timeout_s``."""
    mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)
    mav.robust_parsing = True
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(mav)
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(heartbeat, address)
        while (left := deadline - time.monotonic()) > 0:
            sock.settimeout(left)
            try:
                data, _ = sock.recvfrom(65535)
            except (TimeoutError, ConnectionRefusedError, OSError):
                return False
            for msg in mav.parse_buffer(data) or []:
                if isinstance(msg, mavlink.MAVLink_bad_data):
                    continue
                if system_id in (0, msg.get_srcSystem()):
                    return True
    return False


def probe(args: argparse.Namespace) -> int:
    systems = args.system or [0]
    if len(systems) == 1:
        systems = systems * len(args.addresses)
    if len(systems) != len(args.addresses):
        output.error("probe", f"{len(args.system)} --system for {len(args.addresses)} "
                     "addresses: give one, or one per address")
        return 2
    if args.timeout <= 0 or not all(0 <= s <= 255 for s in systems):
        output.error("probe", "--timeout must be > 0 and --system 0-255")
        return 2
    ok = all(streaming(a, s, args.timeout) for a, s in zip(args.addresses, systems, strict=True))
    return 0 if ok else 1
