"""``/api/v1/formation``: the applied (α, R, δ) and its FIM; live changes of mode and bounds."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import ValidationError

from api.deps import ServiceDep
from api.schemas import ErrorPublic, FormationPublic, FormationUpdate
from api.service import ApiError
from planner.config import FormationConfig

router = APIRouter(prefix="/formation", tags=["formation"])


@router.get("", response_model=FormationPublic, responses={409: {"model": ErrorPublic}})
async def get_formation(service: ServiceDep) -> FormationPublic:
    flight = service.flight
    if flight is None:
        raise ApiError(409, "no mission has flown yet")
    return flight.formation()


@router.patch("", response_model=FormationPublic, responses={409: {"model": ErrorPublic}})
async def update_formation(service: ServiceDep, body: FormationUpdate) -> FormationPublic:
    """Applied from the next control step. ``{"case": 3}`` flies Table 2's Case 3 fixed;
    ``{"mode": "optimise", "range_max_m": 80}`` optimises again within new bounds. The whole
    resulting config is validated; a rejected change changes nothing."""
    flight = service.require_flight()
    current = flight.formation_config()
    merged = {**current.model_dump(), **body.changes()}
    try:
        cfg = FormationConfig.model_validate(merged)
    except ValidationError as err:
        raise ApiError(422, [{"loc": ["body", *e["loc"]], "msg": e["msg"], "type": e["type"]}
                             for e in err.errors()]) from err
    flight.set_formation_config(cfg)
    return flight.formation()
