"""``swarmtrack sim``: run a scenario's swarm of emulated PX4 vehicles.

``swarmtrack sim SCENARIO [--lockstep | --speed X] [--seed N] [--duration S]
[--base-port B] [--host H] [--vehicle K] [--out DIR] [--json] ...`` — see ``--help``.
Prints one start line (the ports), or with ``--json`` JSON lines: ``start``, one per
STATUSTEXT event, ``end``.
"""

from __future__ import annotations

import argparse
import math
import signal
import socket
import time
from pathlib import Path
from typing import Any

from swarmtrack import output
from swarmtrack.arguments import add_set_arg, scenario_from, signing_key_from
from vehicle_sim.ports import DEFAULT_BASE_PORT, PortLayout
from vehicle_sim.server import SimOptions, SimServer
from vehicle_sim.signing import Signing


def add_sim_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack sim`` arguments."""
    parser.add_argument("scenario", help="scenario file or shipped scenario name (e.g. paper)")
    add_set_arg(parser)
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true",
                       help="advance one step only when the ground station acknowledges it")
    clock.add_argument("--speed", type=float, default=1.0,
                       help="real-time factor (default 1.0)")
    parser.add_argument("--lockstep-timeout", type=float, default=2.0, metavar="S",
                        help="wall seconds to wait for an acknowledgement (0: forever)")
    parser.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulated seconds (default: the scenario's; 0: forever)")
    parser.add_argument("--vehicle", type=int, default=None, metavar="K",
                        help="run only vehicle K (0-based; MAVLink system K+1)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="the station's address (or host name): where every link sends")
    parser.add_argument("--bind-host", default=None, metavar="H",
                        help="address the links listen on (default: --host; 0.0.0.0 in a "
                             "container network)")
    parser.add_argument("--resolve-timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for --host's name to resolve (a container "
                             "network's DNS may lag the station's start)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, metavar="B",
                        help="API port of vehicle 0; the layout shifts with it (default 14540)")
    for name, help_text in (
        ("api-port", "API send port of vehicle 0 (B)"),
        ("api-listen-port", "API listen port of vehicle 0 (B+40)"),
        ("gcs-port", "GCS send port (B+10)"),
        ("gcs-listen-port", "GCS listen port of vehicle 0 (B+4030)"),
        ("sim-port", "simulator channel send port (B-20)"),
        ("sim-listen-port", "simulator channel listen port (B-19)"),
    ):
        parser.add_argument(f"--{name}", type=int, default=None, help=help_text)
    parser.add_argument("--telemetry-hz", type=float, default=10.0,
                        help="rate of ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ODOMETRY")
    parser.add_argument("--physics-dt", type=float, default=0.02, metavar="S",
                        help="physics step (rounded so that it divides the scenario dt)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="write truth.jsonl, events.jsonl and summary.json here")
    parser.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                        help="MAVLink 2 signing key file (64 hex chars or a passphrase)")
    parser.add_argument("--json", action="store_true", help="print JSON lines")


def _resolve(host: str, timeout_s: float) -> str | None:
    """``host`` as an IPv4 address, once (sendto would look a name up per datagram)."""
    deadline = time.monotonic() + max(0.0, timeout_s)
    while True:
        try:
            return str(socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0])
        except socket.gaierror:
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.5)


def _ports(args: argparse.Namespace, host: str) -> PortLayout:
    base = PortLayout.from_base(args.base_port, host, args.bind_host)
    overrides = {
        f: getattr(args, f) for f in ("api_port", "api_listen_port", "gcs_port",
                                      "gcs_listen_port", "sim_port", "sim_listen_port")
        if getattr(args, f) is not None
    }
    return PortLayout(**{**base.__dict__, **overrides})


def _start_line(info: dict[str, Any]) -> str:
    p = info["ports"]
    api, api_l, gcs_l = p["api_ports"], p["api_listen_ports"], p["gcs_listen_ports"]
    clock = "lockstep" if info["mode"] == "lockstep" else f"realtime x{info['speed']:g}"
    return (f"swarmtrack sim: {info['scenario']}, {len(api)} vehicle(s) "
            f"sysid {info['vehicles'][0]}-{info['vehicles'][-1]}, {clock}, seed {info['seed']}; "
            f"api udp {p['host']}:{api[0]}-{api[-1]} (listen {api_l[0]}-{api_l[-1]}), "
            f"gcs udp {p['host']}:{p['gcs_port']} (listen {gcs_l[0]}-{gcs_l[-1]}), "
            f"sim udp {p['host']}:{p['sim_port']} (listen {p['sim_listen_port']})"
            + (f"; listening on {p['bind_host']}" if p["bind_host"] != p["host"] else ""))


def sim(args: argparse.Namespace) -> int:
    """Run ``swarmtrack sim``; returns the exit status."""
    loaded = scenario_from("sim", args.scenario, args.set)
    if loaded is None:
        return 2
    scenario = loaded[1]
    n = len(scenario.uavs)
    if args.vehicle is not None and not 0 <= args.vehicle < n:
        output.error("sim", f"--vehicle {args.vehicle}: the scenario has {n} UAVs (0..{n - 1})")
        return 2
    if not args.lockstep and not args.speed > 0:
        output.error("sim", "--speed must be positive")
        return 2
    ok, key = signing_key_from("sim", args.signing_key)
    if not ok:
        return 2
    signing = None
    if key is not None:
        stamps = None if args.signing_key is None else args.signing_key.with_name(
            args.signing_key.name + ".timestamp")  # from the environment: wall clock only
        signing = Signing(key, stamps)
    duration = scenario.scenario.duration_s if args.duration is None else args.duration
    if duration < 0 or not math.isfinite(duration):
        output.error("sim", "--duration must be 0 (forever) or positive")
        return 2
    host = _resolve(args.host, args.resolve_timeout)
    if host is None:
        output.error("sim", f"--host {args.host}: the name does not resolve (waited "
                     f"{args.resolve_timeout:g} s)")
        return 2
    options = SimOptions(
        seed=scenario.scenario.seed if args.seed is None else args.seed,
        duration_s=math.inf if duration <= 0 else duration,
        lockstep=args.lockstep, speed=args.speed, lockstep_timeout_s=args.lockstep_timeout,
        vehicles=None if args.vehicle is None else [args.vehicle], ports=_ports(args, host),
        telemetry_hz=args.telemetry_hz, physics_dt_s=args.physics_dt, out_dir=args.out,
        signing=signing,
    )

    def emit(record: dict[str, Any]) -> None:
        if args.json:
            output.json_line(record)

    try:
        server = SimServer(scenario, options, on_event=emit)
    except OSError as err:
        output.error("sim", f"cannot open the links: {err}")
        return 1
    info = server.start_info()
    if args.json:
        output.json_line(info)
    else:
        output.text(_start_line(info))

    def _on_signal(_signum: int, _frame: object) -> None:
        server.stop()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stats = server.run()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        server.close()
    if args.json:
        output.json_line({"event": "end", "steps": stats.steps, "wall_s": stats.wall_s,
                          "lockstep_timeouts": stats.lockstep_timeouts,
                          "radar_measurements": stats.radar_measurements})
    return 0

