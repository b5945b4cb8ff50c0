"""``/api/v1/target``: the current estimate with covariance, and its track history."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from api.deps import ServiceDep
from api.schemas import TargetPublic, TrackPage

router = APIRouter(prefix="/target", tags=["target"])


@router.get("", response_model=TargetPublic)
async def get_target(service: ServiceDep) -> TargetPublic:
    flight = service.flight
    if flight is None:
        return TargetPublic(tracking=False, lost=True, t_s=None, state=None, covariance=None,
                            position=None, ellipse95=None, truth=None)
    return flight.target()


@router.get("/track", response_model=TrackPage)
async def get_track(service: ServiceDep,
                    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
                    limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> TrackPage:
    """Estimates of the current (or last) mission, oldest first, one per control step."""
    flight = service.flight
    if flight is None:
        return TrackPage(total=0, offset=offset, limit=limit, items=[])
    return flight.track(offset, limit)
