"""``/api/v1/target``: the current estimate with covariance, and its track history."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from api.deps import ServiceDep
from api.schemas import CuePublic, CueUpdate, ErrorPublic, TargetPublic, TrackPage

router = APIRouter(prefix="/target", tags=["target"])


@router.get("", response_model=TargetPublic)
async def get_target(service: ServiceDep) -> TargetPublic:
    flight = service.flight
    if flight is None:
        return TargetPublic(tracking=False, lost=True, t_s=None, state=None, covariance=None,
                            position=None, ellipse95=None, truth=None)
    return flight.target()


@router.get("/cue", response_model=CuePublic, responses={409: {"model": ErrorPublic}})
async def get_cue(service: ServiceDep) -> CuePublic:
    """Where the swarm looks for the target until it has a track."""
    return service.require_flight().cue()


@router.put("/cue", response_model=CuePublic, responses={409: {"model": ErrorPublic}})
async def put_cue(service: ServiceDep, body: CueUpdate) -> CuePublic:
    """A new cue, from the next control step: a disc of 3 ``sigma_m`` about ``xy_m``. Before
    a track (phase ``acquire``) the sweep starts again about it; a track already held is
    not changed (the cue serves the next acquisition)."""
    return service.require_flight().set_cue(body.xy_m, body.sigma_m)


@router.get("/track", response_model=TrackPage)
async def get_track(service: ServiceDep,
                    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
                    limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> TrackPage:
    """Estimates of the current (or last) mission, oldest first, one per control step."""
    flight = service.flight
    if flight is None:
        return TrackPage(total=0, offset=offset, limit=limit, items=[])
    return flight.track(offset, limit)
