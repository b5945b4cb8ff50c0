"""``/api/v1/missions``: create, list, detail, actions (state machine of :mod:`api.service`)
and metrics."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from api.deps import ServiceDep
from api.schemas import (
    ErrorPublic,
    MissionCreate,
    MissionList,
    MissionMetrics,
    MissionPublic,
)

router = APIRouter(prefix="/missions", tags=["missions"])

MissionId = Annotated[int, Path(ge=1, le=2**31 - 1)]


@router.post("", response_model=MissionPublic, status_code=201,
             responses={409: {"model": ErrorPublic}})
async def create_mission(service: ServiceDep, body: MissionCreate) -> MissionPublic:
    """From a shipped scenario (``scenario_name``) or an inline scenario (``scenario``, the
    schema of the scenario files); the mission waits in ``created`` until ``start``."""
    return service.create(body).public()


@router.get("", response_model=MissionList)
async def list_missions(service: ServiceDep) -> MissionList:
    return MissionList(items=[m.public() for m in service.missions.values()])


@router.get("/{mission_id}", response_model=MissionPublic,
            responses={404: {"model": ErrorPublic}})
async def get_mission(service: ServiceDep, mission_id: MissionId) -> MissionPublic:
    return service.get(mission_id).public()


def _action_route(action: str, doc: str) -> None:
    async def endpoint(service: ServiceDep, mission_id: MissionId) -> MissionPublic:
        return service.act(mission_id, action).public()

    endpoint.__name__ = f"{action}_mission"
    endpoint.__doc__ = doc + " Any other transition is 409 and changes nothing."
    router.add_api_route(f"/{{mission_id}}/{action}", endpoint, methods=["POST"],
                         response_model=MissionPublic, name=f"{action}_mission",
                         responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})


for _action, _doc in (("start", "created → running (one mission flies at a time)."),
                      ("pause", "running → paused: the vehicles hold (AUTO.LOITER)."),
                      ("resume", "paused → running: the vehicles track again."),
                      ("abort", "created/running/paused → aborted: the vehicles hold.")):
    _action_route(_action, _doc)


@router.get("/{mission_id}/metrics", response_model=MissionMetrics,
            responses={404: {"model": ErrorPublic}})
async def mission_metrics(service: ServiceDep, mission_id: MissionId) -> MissionMetrics:
    """Live while the mission flies, final once it ended (NaN figures as null)."""
    m = service.get(mission_id)
    return MissionMetrics(mission_id=m.id, state=m.state, metrics=service.metrics(mission_id))
