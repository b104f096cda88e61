"""Places: GET /zones, who is in each zone now and for how long."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from ..loop import Service
from .deps import get_service
from .schemas import ZonesOut

router = APIRouter(tags=["places"])


@router.get("/zones", summary="Each zone's occupancy: how many people, who, since when", response_model=ZonesOut)
async def get_zones(service: Service = Depends(get_service)) -> dict:
    messages = service.messages  # the loop replaces its occupancy list per frame: this reads one whole list
    return {"frame": messages.occupancy_frame, "zones": messages.occupancy, "tripwires": messages.wires}
