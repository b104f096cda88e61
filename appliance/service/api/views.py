"""Virtual cameras: a normal-looking view of any direction or of one person, as a JPEG or an MJPEG stream.

Views are rendered from the latest published panorama on the render pool
(``service.renders``: a few threads below the loop's priority, a bounded queue,
503 with Retry-After past it, one rendering per picture and frame), never on the
processing loop. A stream sends the newest frame each time it is ready for one,
so a slow client gets fewer frames and the pipeline none the slower. Streams are
bounded (``views.max_streams``; more get 503).
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable, Iterator

import cv2
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import Response, StreamingResponse
from starlette.background import BackgroundTask

from ...perspective import MAX_FOV_DEG, MIN_FOV_DEG, FollowView, View, ViewRenderer, check_view_parameters, fit_view_to_box
from ..loop import Published, Service
from .deps import annotated_jpeg, encode_jpeg, get_service, latest, picture, picture_key, pictures, render_pool

router = APIRouter(tags=["views"])

BOUNDARY = "frame"


class StreamSlots:
    """Counts open streams against the limit (a lock: handlers run on worker threads)."""

    def __init__(self, limit: int):
        self.limit, self.open, self._lock = limit, 0, threading.Lock()

    def take(self) -> bool:
        with self._lock:
            if self.open >= self.limit:
                return False
            self.open += 1
            return True

    def give_back(self) -> None:
        with self._lock:
            self.open = max(0, self.open - 1)


def _slots(request: Request) -> StreamSlots:
    return request.app.state.stream_slots


def _renderer(request: Request) -> ViewRenderer:
    return request.app.state.view_renderer


def _size(service: Service, w: int, h: int) -> tuple[int, int]:
    v = service.cfg.views
    if w > v.max_width or h > v.max_height:
        raise HTTPException(422, f"view size {w}x{h} is above the limit {v.max_width}x{v.max_height} (views.max_width/max_height)")
    return w, h


def _track_box(pub: Published, track_id: int) -> tuple[float, float, float, float] | None:
    for t in pub.result.tracks:
        if t.id == track_id:
            x, y, w, h = t.box
            return x, y, w, h
    return None


def _latest_with_track(service: Service, track_id: int) -> tuple[Published, tuple[float, float, float, float]]:
    """The latest frame and that track's box in it, or 404."""
    pub = latest(service)
    box = _track_box(pub, track_id)
    if box is None:
        raise HTTPException(404, f"no track {track_id} in frame {pub.result.index}")
    return pub, box


@router.get("/view.jpg", summary="A perspective view in any direction of the latest panorama", response_class=Response)
async def get_view(
    request: Request,
    yaw: float = Query(0.0, ge=-360.0, le=360.0, description="degrees, 0 = the panorama's centre, positive to the right"),
    pitch: float = Query(0.0, ge=-90.0, le=90.0, description="degrees, positive up"),
    fov: float = Query(90.0, gt=MIN_FOV_DEG, lt=MAX_FOV_DEG, description="horizontal field of view, degrees"),
    w: int = Query(640, ge=16, le=4096),
    h: int = Query(480, ge=16, le=4096),
    service: Service = Depends(get_service),
) -> Response:
    width, height = _size(service, w, h)
    try:
        check_view_parameters(yaw, pitch, 0.0, fov, width, height)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    pub = latest(service)
    view = View(yaw, pitch, 0.0, fov, width, height)
    return await picture(request, picture_key(pub, "view", yaw, pitch, fov, width, height), _making(request, service, pub, view))


@router.get("/tracks/{track_id}/view.jpg", summary="One person, centred, upright, the view fitted to their box", response_class=Response)
async def get_track_view(
    request: Request,
    track_id: int,
    w: int = Query(320, ge=16, le=4096),
    h: int = Query(240, ge=16, le=4096),
    service: Service = Depends(get_service),
) -> Response:
    width, height = _size(service, w, h)
    pub, box = _latest_with_track(service, track_id)
    W, H = pub.result.size
    fitted = fit_view_to_box(box, W, H, aspect=width / height, view_width=width)
    view = View(fitted.yaw_deg, fitted.pitch_deg, 0.0, fitted.hfov_deg, width, height)
    return await picture(request, picture_key(pub, "track", track_id, width, height), _making(request, service, pub, view))


def _making(request: Request, service: Service, pub: Published, view: View) -> Callable[[], bytes]:
    renderer, pics, quality = _renderer(request), pictures(request), service.cfg.views.jpeg_quality
    return lambda: encode_jpeg(renderer.render(pics.panorama(pub), view), quality)


def _part(jpeg: bytes, extra: str = "") -> bytes:
    head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n{extra}\r\n"
    return head.encode() + jpeg + b"\r\n"


def _made(request: Request, key: tuple, make: Callable[[], bytes], keep: bool = True) -> bytes | None:
    """A stream's frame made on the render pool (a stream's thread waits for it); None: the pool is full, skip this frame."""
    future = render_pool(request).submit(key, make, keep)
    return None if future is None else future.result()


def _frames(service: Service, fps: float) -> Iterator[Published]:
    """The newest published frame, at most ``fps`` a second, each once; ends when the service stops."""
    last, period = -1, 1.0 / fps
    while service.running:
        pub = service.published
        if pub is not None and pub.seq != last:
            last = pub.seq
            yield pub
        time.sleep(period)


def _stream(request: Request, service: Service, parts: Iterator[bytes]) -> StreamingResponse:
    slots = _slots(request)
    if not slots.take():
        raise HTTPException(503, f"{slots.limit} streams are open already (views.max_streams)")
    released = threading.Event()

    def release() -> None:  # once, whichever way the stream ends
        if not released.is_set():
            released.set()
            slots.give_back()

    def guarded() -> Iterator[bytes]:
        # an error in the stream skips the response's background task: the slot is given back here as well
        try:
            yield from parts
        finally:
            release()

    return StreamingResponse(
        guarded(),
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        background=BackgroundTask(release),
        headers={"Cache-Control": "no-store"},
    )


@router.get("/stream.mjpeg", summary="The annotated panorama as an MJPEG stream", response_class=StreamingResponse)
def get_stream(request: Request, service: Service = Depends(get_service)) -> StreamingResponse:
    quality, fps, pics = service.cfg.views.jpeg_quality, service.cfg.views.stream_fps, pictures(request)

    def parts() -> Iterator[bytes]:
        for pub in _frames(service, fps):
            jpeg = _made(
                request, picture_key(pub, "stream"), functools.partial(annotated_jpeg, pics, pub, quality)
            )  # shared by every client
            if jpeg is not None:
                yield _part(jpeg)

    return _stream(request, service, parts())


@router.get("/tracks/{track_id}/stream.mjpeg", summary="A follow view of one person as an MJPEG stream", response_class=StreamingResponse)
def get_track_stream(
    request: Request,
    track_id: int,
    w: int = Query(640, ge=16, le=4096),
    h: int = Query(480, ge=16, le=4096),
    service: Service = Depends(get_service),
) -> StreamingResponse:
    width, height = _size(service, w, h)
    pub, _ = _latest_with_track(service, track_id)
    W, H = pub.result.size
    views = service.cfg.views
    follow = FollowView(W, H, view_width=width, view_height=height, hold_s=views.hold_s)
    renderer, pics = ViewRenderer(cache_size=2), pictures(request)

    def followed(frame: Published, view: View, state: str) -> bytes:
        img = renderer.render(pics.panorama(frame), view)
        if state != "following":
            cv2.putText(img, f"#{track_id} {state}", (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 255), 2, cv2.LINE_AA)
        return encode_jpeg(img, views.jpeg_quality)

    def parts() -> Iterator[bytes]:
        stream = object()  # this stream's own pictures: a key no other request shares
        for frame in _frames(service, views.stream_fps):
            box = _track_box(frame, track_id)
            view, state = follow.update(box, time.monotonic())
            jpeg = _made(request, picture_key(frame, "follow", id(stream)), functools.partial(followed, frame, view, state), keep=False)
            if jpeg is not None:
                yield _part(jpeg, f"X-Follow-State: {state}\r\n")
            if state == "lost":
                return

    return _stream(request, service, parts())
