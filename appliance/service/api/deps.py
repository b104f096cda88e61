"""What handlers share: the service behind the app, and the latest published frame."""

from __future__ import annotations

import cv2
import numpy as np
from fastapi import HTTPException, Request

from ..loop import Published, Service


def get_service(request: Request) -> Service:
    return request.app.state.service


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise HTTPException(500, "JPEG encoding failed")
    return buf.tobytes()


def latest(service: Service) -> Published:
    """The last published frame, or 503 before the first one."""
    pub = service.published
    if pub is None:
        raise HTTPException(503, "no frame processed yet")
    return pub
