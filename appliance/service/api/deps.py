"""What handlers share: the service behind the app, and the latest published frame."""

from __future__ import annotations

from fastapi import HTTPException, Request

from ..loop import Published, Service


def get_service(request: Request) -> Service:
    return request.app.state.service


def latest(service: Service) -> Published:
    """The last published frame, or 503 before the first one."""
    pub = service.published
    if pub is None:
        raise HTTPException(503, "no frame processed yet")
    return pub
