"""``[views]``: the perspective pictures and streams served on request."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class ViewsConfig(Table):
    """Virtual cameras: perspective views of the sphere, GET /view.jpg?yaw=&pitch=&fov=&w=&h= and /tracks/{id}/view.jpg,
    and the MJPEG streams /stream.mjpeg (the annotated panorama) and /tracks/{id}/stream.mjpeg (a follow view)."""

    max_streams: int = Field(
        4, ge=0, le=64, description="Streams open at once (more get 503): each costs a render and a JPEG per frame it sends."
    )
    stream_fps: float = Field(10.0, gt=0.0, le=60.0, description="The frames per second each stream is sent.")
    max_width: int = Field(1920, ge=16, le=4096, description="The widest view asked for, pixels (a wider one is a 422).")
    max_height: int = Field(1080, ge=16, le=4096, description="The tallest view asked for, pixels (a taller one is a 422).")
    jpeg_quality: int = Field(80, ge=10, le=100, description="JPEG quality of the views and the streams.")
    hold_s: float = Field(
        2.0,
        ge=0.0,
        le=60.0,
        description="A follow view holds the last bearing this many seconds after its person is lost, and says so.",
    )
    render_workers: int = Field(
        2,
        ge=1,
        le=16,
        description=(
            "Every picture (views, thumbnails, /snapshot.jpg, stream frames) is made on this many threads; the same "
            "picture of the same frame is made once, however many ask for it."
        ),
    )
    render_queue: int = Field(
        8,
        ge=0,
        le=256,
        description="At most this many more pictures wait for a thread; the rest are answered 503 with Retry-After.",
    )
    render_nice: int = Field(
        10,
        ge=0,
        le=19,
        description="The niceness of the picture threads: below the processing loop's pipeline.nice, so that views never starve it.",
    )
