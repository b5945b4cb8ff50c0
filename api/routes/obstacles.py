"""``/api/v1/obstacles``: list, add, remove; applied live to the optimiser and the controller."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Response

from api.deps import ServiceDep
from api.schemas import ErrorPublic, ObstacleCreate, ObstacleList, ObstaclePublic
from api.service import ApiError
from planner.config import ObstacleConfig

router = APIRouter(prefix="/obstacles", tags=["obstacles"])


@router.get("", response_model=ObstacleList)
async def list_obstacles(service: ServiceDep) -> ObstacleList:
    flight = service.flight
    return ObstacleList(items=[] if flight is None else flight.obstacles())


@router.post("", response_model=ObstaclePublic, status_code=201,
             responses={409: {"model": ErrorPublic}})
async def add_obstacle(service: ServiceDep, body: ObstacleCreate) -> ObstaclePublic:
    flight = service.require_flight()
    return flight.add_obstacle(ObstacleConfig(**body.model_dump()))


@router.delete("/{obstacle_id}", status_code=204,
               responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
async def remove_obstacle(service: ServiceDep,
                          obstacle_id: Annotated[int, Path(ge=1, le=2**31 - 1)]) -> Response:
    flight = service.require_flight()
    if not flight.remove_obstacle(obstacle_id):
        raise ApiError(404, f"no obstacle {obstacle_id}")
    return Response(status_code=204)
