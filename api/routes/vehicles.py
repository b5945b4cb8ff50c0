"""``/api/v1/vehicles``: link figures, mode, arming, belief and formation membership."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from api.deps import ServiceDep
from api.schemas import (
    ErrorPublic,
    VehicleCommand,
    VehicleCommandAccepted,
    VehicleList,
    VehiclePublic,
)
from api.service import ApiError

router = APIRouter(prefix="/vehicles", tags=["vehicles"])


@router.get("", response_model=VehicleList)
async def list_vehicles(service: ServiceDep) -> VehicleList:
    flight = service.flight
    return VehicleList(items=[] if flight is None else flight.vehicles())


@router.get("/{system_id}", response_model=VehiclePublic,
            responses={404: {"model": ErrorPublic}})
async def get_vehicle(service: ServiceDep,
                      system_id: Annotated[int, Path(ge=1, le=255)]) -> VehiclePublic:
    flight = service.flight
    for v in [] if flight is None else flight.vehicles():
        if v.system_id == system_id:
            return v
    raise ApiError(404, f"no vehicle with system id {system_id}")


@router.post("/{system_id}/{action}", response_model=VehicleCommandAccepted, status_code=202,
             responses={404: {"model": ErrorPublic}, 409: {"model": ErrorPublic}})
async def command_vehicle(service: ServiceDep, system_id: Annotated[int, Path(ge=1, le=255)],
                          action: VehicleCommand) -> VehicleCommandAccepted:
    """``hold`` or ``leave``: out of the formation, loitering; ``rtl``: out, returning to
    launch; ``rejoin``: back into the formation. Applied by the station between two steps
    (202); the vehicle's ``operator_goal`` and the events show it."""
    flight = service.require_flight()
    if system_id not in {v.system_id for v in flight.vehicles()}:
        raise ApiError(404, f"no vehicle with system id {system_id}")
    flight.command_vehicle(system_id, action.value)
    return VehicleCommandAccepted(system_id=system_id, action=action,
                                  detail="queued for the station's next step")

