"""The service's state: GET /health, /stats, /config."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST

from ...camera.uris import mask_credentials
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
    refused = {f"http_refused_{reason}": state.http_refused.get(reason, 0) for reason in ("host", "token", "origin")}
    return {
        **service.stats().as_dict(),
        "ws_dropped": state.ws_dropped,
        "ws_refused": state.ws_refused,
        **refused,
        **state.renders.stats(),
    }


@router.get("/metrics", summary="Prometheus metrics (text exposition format)", response_class=Response)
async def get_metrics(service: Service = Depends(get_service)) -> Response:
    return Response(service.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)


@router.get("/config", summary="The effective configuration (the token, the MQTT password and URIs' passwords masked)")
async def get_config(service: Service = Depends(get_service)) -> dict:
    data = _masked(service.cfg.model_dump())
    for section, key in (("server", "token"), ("mqtt", "password")):
        if data[section][key]:
            data[section][key] = "***"
    return data


def _masked(value: Any) -> Any:
    """Every string of the config with a URI's password masked (a camera's http://user:secret@host/...)."""
    if isinstance(value, str):
        return mask_credentials(value)
    if isinstance(value, dict):
        return {k: _masked(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_masked(v) for v in value]
    return value
