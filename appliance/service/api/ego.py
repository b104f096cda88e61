"""POST /ego: a robot pushes its own heading (odometry, IMU); it replaces the image estimate while fresh."""

from __future__ import annotations

import time

from fastapi import APIRouter, Depends, HTTPException

from ..heading import HeadingJump
from ..loop import Service
from .deps import get_service
from .schemas import EgoIn, EgoOut

router = APIRouter(tags=["camera motion"])

#: a timestamp further ahead than this is a wrong clock, not a fresh heading
MAX_FUTURE_S = 5.0


@router.post(
    "/ego",
    summary="Push the camera's heading (yaw/pitch/roll in degrees, a timestamp)",
    description=(
        "A heading that turns away from the latest accepted one faster than ego.max_rate_deg_s (the rotation angle "
        "between the two over their timestamps' difference, at least 10 ms) is refused with 409 and counted in /stats "
        "(external_heading_jumps_refused); the heading held stays. Once the latest accepted is more than "
        "ego.external_max_age_s older than the pushed one, the pushed one is taken whatever the turn: a new start (a robot "
        "re-localised after a gap). A value out of range or not finite, or a timestamp more than 5 s ahead, is a 422; "
        "neither changes anything."
    ),
    response_model=EgoOut,
    responses={409: {"description": "Refused: the turn from the latest accepted heading is faster than ego.max_rate_deg_s"}},
)
async def post_ego(body: EgoIn, service: Service = Depends(get_service)) -> EgoOut:
    now = time.time()
    stamp = now if body.timestamp is None else body.timestamp
    if stamp > now + MAX_FUTURE_S:
        raise HTTPException(422, f"timestamp {stamp:.3f} is {stamp - now:.1f} s in the future (the clocks disagree)")
    position = None if body.x_m is None or body.y_m is None else (body.x_m, body.y_m)
    try:
        service.heading.push(body.yaw, body.pitch, body.roll, stamp, now, position)
    except HeadingJump as exc:
        raise HTTPException(409, str(exc)) from None
    except ValueError as exc:  # EgoIn already refuses what is not finite; this keeps any other refusal a client error
        raise HTTPException(422, str(exc)) from None
    age = now - stamp
    return EgoOut(accepted=True, fresh=age <= service.heading.max_age_s, age_s=age, max_age_s=service.heading.max_age_s)
