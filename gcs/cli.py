"""``swarmtrack gcs``: run the ground station headless against whatever vehicles answer.

``swarmtrack gcs SCENARIO [--controller cilqg] [--duration S] [--signing-key FILE]
[--mission-dir DIR] [--base-port P] [--json]`` — vehicle ``k`` on ``udpin://127.0.0.1:P+k``,
the simulator channel (truth, for the metrics only) on ``P−20``. At the end it prints the
same metrics as ``swarmtrack simulate`` (truth from the simulator channel when present),
plus the station's counters; ``--json`` prints them as one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from gcs.signals import on_stop_signals
from gcs.station import DEFAULT_BASE_PORT, GroundStation, StationConfig
from planner.config import ScenarioError, load_scenario, resolve_scenario_path
from swarmlink.signing import SigningKeyError, load_key

load_signing_key = load_key
__all__ = ["SigningKeyError", "add_gcs_args", "gcs", "load_signing_key"]


def add_gcs_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack gcs`` arguments."""
    parser.add_argument("scenario", help="scenario file or shipped scenario name (e.g. paper)")
    parser.add_argument("--controller", choices=["cilqg", "ipopt"], default=None,
                        help="tracking controller (default: the scenario's)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="mission length in sim seconds (default: the scenario's)")
    parser.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                        help="MAVLink 2 signing key file (64 hex chars or a passphrase)")
    parser.add_argument("--mission-dir", type=Path, default=None, metavar="DIR",
                        help="write mission.sqlite and mission.tlog here (and resume from it)")
    parser.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, metavar="P",
                        help="vehicle k streams to P+k; simulator channel on P-20 (default 14540)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--no-sim-channel", action="store_true",
                        help="do not listen for the simulator's truth channel")
    parser.add_argument("--discover-timeout", type=float, default=10.0, metavar="S",
                        help="wall seconds to wait for the vehicles before starting")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON line")


def gcs(args: argparse.Namespace) -> int:
    """Run ``swarmtrack gcs``; returns the exit status."""
    try:
        scenario = load_scenario(resolve_scenario_path(args.scenario))
    except ScenarioError as err:
        print(f"swarmtrack gcs: {err}", file=sys.stderr)
        return 2
    key = None
    if args.signing_key is not None:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as err:
            print(f"swarmtrack gcs: {err}", file=sys.stderr)
            return 2
    config = StationConfig.local(
        len(scenario.uavs), args.base_port, args.host, sim_channel=not args.no_sim_channel,
        duration_s=args.duration, mission_dir=args.mission_dir, signing_key=key,
        controller=args.controller, discover_timeout_s=args.discover_timeout)
    try:
        station = GroundStation(scenario, config)
    except ValueError as err:
        print(f"swarmtrack gcs: {err}", file=sys.stderr)
        return 2
    try:
        summary = asyncio.run(_run(station))
    except OSError as err:
        print(f"swarmtrack gcs: cannot open the links: {err}", file=sys.stderr)
        return 1
    if args.mission_dir is not None and station.recorder is not None \
            and station.recorder.steps["t_s"]:
        from gcs.records.mission_dir import MissionError, write_mission_dir

        try:  # timeseries, metrics and scenario beside the store: `swarmtrack report` reads them
            write_mission_dir(args.mission_dir, resolve_scenario_path(args.scenario), summary,
                              station.arrays())
        except MissionError as err:
            print(f"swarmtrack gcs: cannot write the mission directory: {err}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        for k, value in summary.items():
            print(f"{k:>28}: {value}")
    return 0 if summary.get("control_steps", 0) > 0 else 1


async def _run(station: GroundStation) -> dict[str, Any]:
    with on_stop_signals(station.stop):
        return await station.run()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarmtrack gcs", description=__doc__.splitlines()[0])
    add_gcs_args(parser)
    return gcs(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
