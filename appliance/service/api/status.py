"""The service's state: GET /health, /stats, /config."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST

from ..loop import Service
from .deps import get_service
from .schemas import HealthOut

router = APIRouter(tags=["status"])


@router.get("/health", summary="Serving state, camera and detector", response_model=HealthOut)
async def get_health(service: Service = Depends(get_service)) -> dict:
    return service.health()


@router.get("/stats", summary="Rates, skipped frames, stage times, budget, latency")
async def get_stats(request: Request, service: Service = Depends(get_service)) -> dict:
    state = request.app.state
    return {**service.stats().as_dict(), "ws_dropped": state.ws_dropped, "ws_refused": state.ws_refused, **state.renders.stats()}


@router.get("/metrics", summary="Prometheus metrics (text exposition format)", response_class=Response)
async def get_metrics(service: Service = Depends(get_service)) -> Response:
    return Response(service.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)


@router.get("/config", summary="The effective configuration (the token and the MQTT password masked)")
async def get_config(service: Service = Depends(get_service)) -> dict:
    data = service.cfg.model_dump()
    for section, key in (("server", "token"), ("mqtt", "password")):
        if data[section][key]:
            data[section][key] = "***"
    return data
