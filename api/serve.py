"""The ground station with its REST API in one process, on one event loop.

``python -m api.serve SCENARIO [swarmtrack gcs arguments] --api-port P [--api-host H]
[--wait-start] [--keep-serving] [--progress]`` — what ``swarmtrack gcs ... --api-port P``
runs (``swarmtrack gcs`` without ``--api-port`` is the plain station of :mod:`gcs.cli`).
uvicorn's :class:`~uvicorn.Server` runs as an asyncio task beside the flight's
``GroundStation.run()`` task; the command line's scenario is mission 1, started at once unless
``--wait-start`` (then ``POST /api/v1/missions/1/start``). The process ends a few seconds
after mission 1 ends (``--keep-serving``: on Ctrl-C, so that further missions can be created
and flown).
Ctrl-C / SIGTERM abort the flying mission (vehicles to hold) and shut down cleanly.

Token: ``SWARMTRACK_API_TOKEN``, else ``<mission dir>/api_token`` (generated at first start and
printed once on stderr). ``--progress`` prints JSON lines on stdout: ``{"event": "api", "url"}``
once listening, ``{"event": "progress", "mission_time_s", "duration_s", "state"}`` each wall
second; ``--json`` then the summary as the last line.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sys
from collections.abc import Iterator
from typing import Any

import uvicorn

from api.app import create_app
from api.live import StationLauncher, json_safe
from api.service import ACTIVE, Mission, MissionService
from api.settings import Settings, resolve_token
from gcs.cli import SigningKeyError, add_gcs_args, gcs, load_signing_key
from gcs.signals import on_stop_signals
from gcs.station import StationConfig
from planner.config import ScenarioError, load_scenario, resolve_scenario_path

log = logging.getLogger(__name__)
# seconds the API keeps serving a finished mission (two of the dashboard's polls)
FINAL_STATE_S = 2.5


class _Server(uvicorn.Server):
    """uvicorn without its own signal handling (the process's handlers abort the mission)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


def add_serve_args(parser: argparse.ArgumentParser) -> None:
    """``swarmtrack gcs`` arguments plus the API's."""
    add_gcs_args(parser)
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


def serve(args: argparse.Namespace) -> int:
    """``swarmtrack gcs`` with ``--api-port``: the station and the API; else plain ``gcs``."""
    if args.api_port is None:
        return gcs(args)
    try:
        path = resolve_scenario_path(args.scenario)
        scenario = load_scenario(path)
    except ScenarioError as err:
        print(f"swarmtrack gcs: {err}", file=sys.stderr)  # noqa: T201
        return 2
    key = None
    if args.signing_key is not None:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as err:
            print(f"swarmtrack gcs: {err}", file=sys.stderr)  # noqa: T201
            return 2
    config = StationConfig.local(
        len(scenario.uavs), args.base_port, args.host, sim_channel=not args.no_sim_channel,
        duration_s=args.duration, mission_dir=args.mission_dir, signing_key=key,
        controller=args.controller, discover_timeout_s=args.discover_timeout)
    settings = Settings()
    if args.api_host is not None:
        settings = settings.model_copy(update={"host": args.api_host})
    token, generated = resolve_token(settings, args.mission_dir)
    if generated:
        where = "" if args.mission_dir is None else f" (saved in {args.mission_dir}/api_token)"
        print(f"swarmtrack gcs: API token{where}: {token}", file=sys.stderr, flush=True)  # noqa: T201
    launcher = StationLauncher(config)
    service = MissionService(launcher, settings.max_missions)
    mission = service.add(scenario, f"file:{path}", path, duration_s=args.duration)
    try:
        summary = asyncio.run(_serve(args, service, mission, token, settings))
    except OSError as err:
        print(f"swarmtrack gcs: {err}", file=sys.stderr)  # noqa: T201
        return 1
    if summary is None:
        return 1
    if args.json:
        print(json.dumps(json_safe(summary)), flush=True)  # noqa: T201
    else:
        for k, value in summary.items():
            print(f"{k:>28}: {value}")  # noqa: T201
    return 0 if summary.get("control_steps", 0) > 0 else 1


def _emit(args: argparse.Namespace, record: dict[str, Any]) -> None:
    if args.progress:
        print(json.dumps(json_safe(record)), flush=True)  # noqa: T201


async def _serve(args: argparse.Namespace, service: MissionService, mission: Mission,
                 token: str, settings: Settings) -> dict[str, Any] | None:
    app = create_app(service, token, settings)
    server = _Server(uvicorn.Config(app, host=settings.host, port=args.api_port,
                                    log_level="warning", access_log=False, lifespan="off",
                                    timeout_graceful_shutdown=2))
    server_task = asyncio.create_task(server.serve(), name="api")
    while not server.started:
        if server_task.done():
            with contextlib.suppress(SystemExit, Exception):
                server_task.result()
            raise OSError(f"cannot serve the API on {settings.host}:{args.api_port}")
        await asyncio.sleep(0.02)
    port = server.servers[0].sockets[0].getsockname()[1]
    url = f"http://{settings.host}:{port}/"
    print(f"swarmtrack gcs: dashboard {url} (API {url}api/v1, docs {url}docs)",  # noqa: T201
          file=sys.stderr, flush=True)
    _emit(args, {"event": "api", "url": url, "port": port})
    shutdown = asyncio.Event()

    def on_signal() -> None:
        active = service.active
        if active is not None:
            service.act(active.id, "abort")
        elif mission.state.value == "created":
            service.act(mission.id, "abort")
        shutdown.set()


    async def progress() -> None:
        while True:
            flight = mission.flight
            _emit(args, {"event": "progress", "state": mission.state.value,
                         "mission_time_s": None if flight is None else flight.mission_time_s(),
                         "duration_s": mission.duration_s})
            await asyncio.sleep(1.0)

    progress_task = asyncio.create_task(progress(), name="progress")
    try:
        with on_stop_signals(on_signal):
            if not args.wait_start:
                service.act(mission.id, "start")
            await mission.finished.wait()
            if args.keep_serving:
                await shutdown.wait()
                for m in service.missions.values():
                    if m.state in ACTIVE:
                        await m.finished.wait()
            else:
                # the dashboard polls once a second: serve the final state for a few more
                # polls before the server goes (Ctrl-C cuts this short)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(shutdown.wait(), FINAL_STATE_S)
            while service.launcher is not None and service.launcher.busy():
                await asyncio.sleep(0.05)
    finally:
        progress_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await progress_task
        server.should_exit = True
        with contextlib.suppress(SystemExit, Exception):
            await asyncio.wait_for(server_task, 10.0)
    _emit(args, {"event": "progress", "state": mission.state.value,
                 "mission_time_s": mission.metrics.get("mission_time_s"),
                 "duration_s": mission.duration_s})
    return {**mission.metrics, "mission_state": mission.state.value}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="swarmtrack gcs", description=__doc__.splitlines()[0])
    add_serve_args(parser)
    return serve(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
