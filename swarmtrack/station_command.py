"""``swarmtrack gcs``: run the ground station against whatever vehicles answer, with or
without its REST API.

``swarmtrack gcs SCENARIO [--controller cilqg] [--duration S] [--signing-key FILE]
[--mission-dir DIR] [--base-port P] [--json] [--api-port P [--api-host H] [--wait-start]
[--keep-serving] [--progress]]`` — vehicle ``k`` on ``udpin://127.0.0.1:P+k``, the simulator
channel (truth, for the metrics only) on ``P−20``. At the end it prints the same metrics as
``swarmtrack simulate`` (truth from the simulator channel when present), plus the station's
counters; ``--json`` prints them as one JSON line.

With ``--api-port`` the station runs as mission 1 of the API (:func:`api.serve.serve_api`),
started at once unless ``--wait-start``. Token: ``SWARMTRACK_API_TOKEN``, else
``<mission dir>/api_token`` (generated at first start and printed once on stderr).
``--progress`` prints JSON lines on stdout: ``{"event": "api", "url"}`` once listening,
``{"event": "progress", "mission_time_s", "duration_s", "state"}`` each wall second; ``--json``
then the summary as the last line.
"""

from __future__ import annotations

import argparse
import asyncio
import os
from pathlib import Path
from typing import Any

from gcs.outcome import exit_code_of
from gcs.signals import on_stop_signals
from gcs.station import DEFAULT_BASE_PORT, GroundStation, StationConfig
from planner.config import Scenario
from swarmtrack import output
from swarmtrack.arguments import add_set_arg, scenario_from, signing_key_from


def add_gcs_args(parser: argparse.ArgumentParser) -> None:
    """The ``swarmtrack gcs`` arguments."""
    parser.add_argument("scenario", help="scenario file or shipped scenario name (e.g. paper)")
    add_set_arg(parser)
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
    parser.add_argument("--api-port", type=int, default=None, metavar="P",
                        help="serve the REST API and dashboard on this port (0: any free one)")
    parser.add_argument("--api-host", default=None, metavar="H",
                        help="API address (default SWARMTRACK_API_HOST or 127.0.0.1)")
    parser.add_argument("--wait-start", action="store_true",
                        help="mission 1 waits in 'created' until started through the API")
    parser.add_argument("--keep-serving", action="store_true",
                        help="keep the API up after mission 1 (until Ctrl-C)")
    parser.add_argument("--progress", action="store_true",
                        help="print JSON progress lines on stdout")


def gcs(args: argparse.Namespace) -> int:
    """Run ``swarmtrack gcs``; returns the exit status (2: bad arguments, 1: the mission failed
    or the links could not be opened)."""
    loaded = scenario_from("gcs", args.scenario, args.set)
    if loaded is None:
        return 2
    path, scenario = loaded
    if args.duration is not None and not args.duration >= scenario.control.dt_s:
        output.error("gcs", f"--duration must be at least one control step "
                     f"({scenario.control.dt_s} s)")
        return 2
    ok, key = signing_key_from("gcs", args.signing_key)
    if not ok:
        return 2
    if args.api_port is not None and not _api_settings_valid():
        return 2
    config = StationConfig.local(
        len(scenario.uavs), args.base_port, args.host, sim_channel=not args.no_sim_channel,
        duration_s=args.duration, mission_dir=args.mission_dir, signing_key=key,
        controller=args.controller, discover_timeout_s=args.discover_timeout)
    summary = (_station_only(args, scenario, path, config) if args.api_port is None
               else _with_api(args, scenario, path, config))
    if summary is None:
        return 1
    if args.json and args.api_port is not None:
        from api.live import json_safe  # the API's summary as the API serves it: NaN as null

        output.json_line(json_safe(summary))
    elif args.json:
        output.json_line(summary)
    else:
        output.table(summary)
    return exit_code_of(summary, scenario)


def _api_settings_valid() -> bool:
    from pydantic import ValidationError

    from api.settings import Settings

    try:
        Settings()
    except ValidationError as err:
        for e in err.errors():
            name = "SWARMTRACK_API_" + "_".join(str(x) for x in e["loc"]).upper()
            output.error("gcs", f"{name}: {e['msg']}")
        return False
    return True


def _station_only(args: argparse.Namespace, scenario: Scenario, path: Path,
                  config: StationConfig) -> dict[str, Any] | None:
    try:
        station = GroundStation(scenario, config)
    except ValueError as err:
        output.error("gcs", str(err))
        return None
    try:
        summary = asyncio.run(_run(station))
    except OSError as err:
        output.error("gcs", f"cannot open the links: {err}")
        return None
    if args.mission_dir is not None and station.recorder is not None \
            and station.recorder.steps["t_s"]:
        from gcs.records.mission_dir import MissionError, write_mission_dir

        try:  # timeseries, metrics and scenario beside the store: `swarmtrack report` reads them
            write_mission_dir(args.mission_dir, path, summary, station.arrays(), args.set)
        except MissionError as err:
            output.error("gcs", f"cannot write the mission directory: {err}")
    return summary


async def _run(station: GroundStation) -> dict[str, Any]:
    with on_stop_signals(station.stop):
        return await station.run()


def _with_api(args: argparse.Namespace, scenario: Scenario, path: Path,
              config: StationConfig) -> dict[str, Any] | None:
    from api.live import json_safe
    from api.serve import serve_api
    from api.service import MissionService
    from api.settings import Settings, resolve_token
    from api.station_process import StationLauncher
    from swarmtrack.priority import lower_priority

    settings = Settings()
    if args.api_host is not None:
        settings = settings.model_copy(update={"host": args.api_host})
    token, generated = resolve_token(settings, args.mission_dir)
    if generated:
        where = "" if args.mission_dir is None else f" (saved in {args.mission_dir}/api_token)"
        output.note("gcs", f"API token{where}: {token}")
    # the C the missions load is built now, at this process's normal priority: built by the
    # first mission's child it would take the CPUs for ~20 s from an API about to run idle
    from gcs.pipeline import TrackingPipeline

    TrackingPipeline(scenario, config.controller).prepare(len(config.urls))
    service = MissionService(StationLauncher(config, settings.station_cpu_set),
                             settings.max_missions)
    # after the launcher started its fork server: the missions keep the normal priority
    lower_priority(settings.priority)
    if settings.station_cpu_set:  # the missions pin themselves; the API leaves them theirs
        os.sched_setaffinity(0, os.sched_getaffinity(0) - settings.station_cpu_set)
    # changed by --set: the mission directory keeps the scenario flown, written out in full
    mission = service.add(scenario, f"file:{path}", None if args.set else path,
                          duration_s=args.duration)

    def on_event(record: dict[str, Any]) -> None:
        if record.get("event") == "api":
            url = record["url"]
            output.note("gcs", f"dashboard {url} (API {url}api/v1, docs {url}docs)")
        if args.progress:
            output.json_line(json_safe(record))

    try:
        summary = asyncio.run(serve_api(service, mission, token, settings, args.api_port,
                                        wait_start=args.wait_start,
                                        keep_serving=args.keep_serving, on_event=on_event))
    except OSError as err:
        output.error("gcs", str(err))
        return None
    return summary
