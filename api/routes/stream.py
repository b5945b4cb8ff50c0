"""``/api/v1/stream``: server-sent events, one ``state`` event (vehicles, target, formation,
obstacles, mission) every ``1 / rate_hz`` seconds."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from starlette.types import Receive, Scope, Send

from api.deps import ServiceDep
from api.limits import StreamSlots
from api.live import LiveStation, json_safe
from api.service import ApiError, MissionService

router = APIRouter(prefix="/stream", tags=["stream"])
RETRY_AFTER_S = 5


def snapshot(service: MissionService) -> dict[str, Any]:
    """What the dashboard draws: the active (else last) mission and its flight's state."""
    missions = list(service.missions.values())
    mission = service.active or (missions[-1] if missions else None)
    flight = service.flight
    out: dict[str, Any] = {
        "mission": None if mission is None else mission.public().model_dump(mode="json"),
        "missions": [{"id": m.id, "state": m.state.value, "name": m.name} for m in missions],
        "vehicles": [], "target": None, "formation": None, "obstacles": [],
        "scenario": None,
    }
    if flight is not None:
        out["vehicles"] = [v.model_dump(mode="json") for v in flight.vehicles()]
        out["target"] = flight.target().model_dump(mode="json")
        out["formation"] = flight.formation().model_dump(mode="json")
        out["obstacles"] = [o.model_dump(mode="json") for o in flight.obstacles()]
        r = flight.scenario.radar
        out["scenario"] = {"name": flight.scenario.scenario.name, "hfov_rad": r.hfov_rad,
                           "mount_yaw_rad": r.mount_yaw_rad, "max_range_m": r.max_range_m}
    return out


_shared: dict[int, tuple[tuple[Any, ...], str]] = {}


def snapshot_json(service: MissionService) -> str:
    """:func:`snapshot` as JSON, built once per published station step and mission state for
    every stream client (a flight without published views, as in the tests, each time)."""
    flight = service.flight
    view = flight.view if isinstance(flight, LiveStation) else None
    key = (id(view), tuple((m.id, m.state) for m in service.missions.values()))
    hit = _shared.get(id(service))
    if view is not None and hit is not None and hit[0] == key:
        return hit[1]
    data = json.dumps(json_safe(snapshot(service)), allow_nan=False)
    if view is not None:
        if len(_shared) > 16:  # services of earlier processes' lives (tests): forget them
            _shared.clear()
        _shared[id(service)] = (key, data)
    return data


async def _events(request: Request, service: MissionService, period_s: float,
                  max_events: int | None) -> AsyncIterator[str]:
    sent = 0
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    while max_events is None or sent < max_events:
        if await request.is_disconnected():
            return
        data = snapshot_json(service)
        yield f"event: state\nid: {sent}\ndata: {data}\n\n"
        sent += 1
        next_t = max(next_t + period_s, loop.time() - period_s)
        await asyncio.sleep(max(0.0, next_t - loop.time()))


class _SlotStream(StreamingResponse):
    """A stream that gives its slot back however it ends (also if it never started)."""

    def __init__(self, content: AsyncIterator[str], slots: StreamSlots) -> None:
        super().__init__(content, media_type="text/event-stream",
                         headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
        self.slots = slots

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self.slots.release()


@router.get("", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "server-sent events named `state`"},
                       503: {"description": "too many live streams open (Retry-After)"}})
async def stream(request: Request, service: ServiceDep,
                 rate_hz: Annotated[float, Query(ge=0.1, le=50.0)] = 10.0,
                 max_events: Annotated[int | None, Query(ge=1, le=10**6)] = None,
                 ) -> StreamingResponse:
    """Send ``max_events`` events (default: until the client disconnects). 503 with
    ``Retry-After`` while ``max_streams`` streams are open."""
    slots: StreamSlots = request.app.state.streams
    if not slots.acquire():
        raise ApiError(503, f"{slots.capacity} live streams are open; retry later",
                       headers={"Retry-After": str(RETRY_AFTER_S)})
    return _SlotStream(_events(request, service, 1.0 / rate_hz, max_events), slots)
