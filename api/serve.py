"""The REST API's process: uvicorn, and the missions it flies in child processes.

:func:`serve_api` is what ``swarmtrack gcs ... --api-port P`` runs
(:mod:`swarmtrack.station_command` parses the arguments and prints). uvicorn's
:class:`~uvicorn.Server` runs as an asyncio task; each started mission's station flies in a
process of its own (:mod:`api.station_process`); the command line's scenario is mission 1,
started at once unless ``wait_start`` (then ``POST /api/v1/missions/1/start``). It returns a
few seconds after mission 1 ends (``keep_serving``: on Ctrl-C, so that further missions can
be created and flown).
Ctrl-C / SIGTERM abort the flying mission (vehicles to hold) and shut down cleanly.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Iterator
from typing import Any

import uvicorn

from api.app import create_app
from api.service import ACTIVE, Mission, MissionService
from api.settings import Settings
from gcs.signals import on_stop_signals

log = logging.getLogger(__name__)
# seconds the API keeps serving a finished mission (two of the dashboard's polls)
FINAL_STATE_S = 2.5


class _Server(uvicorn.Server):
    """uvicorn without its own signal handling (the process's handlers abort the mission)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def serve_api(service: MissionService, mission: Mission, token: str, settings: Settings,
                    port: int, *, wait_start: bool = False, keep_serving: bool = False,
                    on_event: Callable[[dict[str, Any]], None] = lambda _record: None,
                    ) -> dict[str, Any]:
    """Serve the API on ``settings.host:port`` (0: any free port) while ``mission`` flies;
    returns its metrics with ``mission_state``. ``on_event`` gets ``{"event": "api", "url",
    "port"}`` once listening and a ``progress`` record each wall second and at the end.
    Raises :class:`OSError` if the port cannot be served."""
    app = create_app(service, token, settings)
    server = _Server(uvicorn.Config(app, host=settings.host, port=port,
                                    log_level="warning", access_log=False, lifespan="off",
                                    timeout_graceful_shutdown=2))
    server_task = asyncio.create_task(server.serve(), name="api")
    while not server.started:
        if server_task.done():
            with contextlib.suppress(SystemExit, Exception):
                server_task.result()
            raise OSError(f"cannot serve the API on {settings.host}:{port}")
        await asyncio.sleep(0.02)
    bound = server.servers[0].sockets[0].getsockname()[1]
    on_event({"event": "api", "url": f"http://{settings.host}:{bound}/", "port": bound})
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
            on_event({"event": "progress", "state": mission.state.value,
                         "mission_time_s": None if flight is None else flight.mission_time_s(),
                         "duration_s": mission.duration_s})
            await asyncio.sleep(1.0)

    progress_task = asyncio.create_task(progress(), name="progress")
    try:
        with on_stop_signals(on_signal):
            if not wait_start:
                service.act(mission.id, "start")
            await mission.finished.wait()
            if keep_serving:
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
    on_event({"event": "progress", "state": mission.state.value,
                 "mission_time_s": mission.metrics.get("mission_time_s"),
                 "duration_s": mission.duration_s})
    return {**mission.metrics, "mission_state": mission.state.value}
