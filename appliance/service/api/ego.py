"""POST /ego: a robot pushes its own heading (odometry, IMU); it replaces the image estimate while fresh."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends, HTTPException

from ..loop import Service
from .deps import get_service
from .schemas import EgoIn, EgoOut

router = APIRouter(tags=["camera motion"])

#: a timestamp further ahead than this is a wrong clock, not a fresh heading
MAX_FUTURE_S = 5.0


@router.post("/ego", summary="Push the camera's heading (yaw/pitch/roll in degrees, a timestamp)", response_model=EgoOut)
async def post_ego(body: EgoIn, service: Service = Depends(get_service)) -> EgoOut:
    now = time.time()
    stamp = now if body.timestamp is None else body.timestamp
    if stamp > now + MAX_FUTURE_S:
        raise HTTPException(422, f"timestamp {stamp:.3f} is {stamp - now:.1f} s in the future (the clocks disagree)")
    position = None if body.x_m is None or body.y_m is None else (body.x_m, body.y_m)
    service.heading.push(body.yaw, body.pitch, body.roll, stamp, now, position)
    age = now - stamp
    return EgoOut(accepted=True, fresh=age <= service.heading.max_age_s, age_s=age, max_age_s=service.heading.max_age_s)
