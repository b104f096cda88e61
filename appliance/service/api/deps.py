"""What handlers share: the service behind the app, and the latest published frame."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Hashable

import cv2
import numpy as np
from fastapi import HTTPException, Request
from fastapi.responses import Response

from ..loop import Published, Service
from ..pictures import Pictures
from ..renders import RenderPool


async def get_service(request: Request) -> Service:
    """Async, so that FastAPI calls it on the event loop: a sync dependency is a thread-pool hop on every request."""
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


_PICTURES_LOCK = threading.Lock()


def pictures(request: Request) -> Pictures:
    """Where every picture's panorama comes from: the frame's, with the privacy masks burnt in (pictures.py);
    one per app, made on first use from the service's ``[privacy]`` (cheap: the masks are made on the render pool)."""
    state = request.app.state
    found = getattr(state, "pictures", None)
    if found is None:
        with _PICTURES_LOCK:
            found = getattr(state, "pictures", None)
            if found is None:
                found = state.pictures = Pictures(state.service.cfg.privacy)
    return found


def annotated_jpeg(pics: Pictures, pub: Published, quality: int, raw: bool = False) -> bytes:
    """The frame's masked panorama as a JPEG, with its tracks drawn unless ``raw`` (/snapshot.jpg, /stream.mjpeg)."""
    return encode_jpeg(pics.panorama(pub) if raw else pics.annotated(pub), quality)


def render_pool(request: Request) -> RenderPool:
    return request.app.state.renders


def picture_key(pub: Published, *what: Hashable) -> tuple:
    """A picture's cache key: the frame it shows (its update number and capture time) and what of it."""
    return (pub.seq, pub.captured_at, *what)


async def picture(request: Request, key: Hashable, make: Callable[[], bytes], headers: dict[str, str] | None = None) -> Response:
    """The JPEG ``make`` returns, made on the render pool (once per key), or 503 with Retry-After when it is full."""
    future = render_pool(request).submit(key, make)
    if future is None:
        raise HTTPException(503, "too many pictures are being made: try again shortly", headers={"Retry-After": "1"})
    return Response(await asyncio.wrap_future(future), media_type="image/jpeg", headers=headers)
