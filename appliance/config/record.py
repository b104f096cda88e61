"""``[record]``: the daemon's MCAP recording."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Table


class RecordConfig(Table):
    """The daemon's MCAP recording: the same channels as [foxglove], written to a file (`appliance record` does it
    offline); `--source run.mcap` replays one through the pipeline."""

    path: str = Field("", description='The MCAP file to write; "" = no recording. An existing file is kept as NAME.1.mcap (record.keep).')
    image_hz: float = Field(5.0, ge=0.0, le=120.0, description="Panoramas recorded per second of frame time (0: every frame).")
    image_format: Literal["jpeg", "png"] = Field(
        "jpeg",
        description=(
            'How the panoramas are compressed: "jpeg" (small; its pixels differ a little, so where a replay detects '
            "again (--redetect, or without record.detections) a box near detector.score_threshold may come and go) or "
            '"png" (lossless: a replay that detects again gives the same tracks; larger files: docs/benchmarks.md).'
        ),
    )
    jpeg_quality: int = Field(90, ge=1, le=100, description="JPEG quality of the panoramas recorded.")
    detections: bool = Field(
        True,
        description=(
            "Record, for every processed frame, what the tracker was given (the detections, their re-id embeddings, "
            "the camera's rotation) on /appliance/detections, so that `appliance track --source run.mcap` replays the "
            "live run's tracks exactly, whatever image_format and image_hz (--redetect: detect on the pictures instead). "
            "`appliance record` and the daemon's [record] write it; what it adds to the file: docs/benchmarks.md."
        ),
    )
    max_mb: float = Field(
        1024.0,
        ge=1.0,
        le=1_000_000.0,
        description=(
            "A file is closed, complete, when it reaches this many megabytes: the next one starts (record.keep > 0) or "
            "the recording stops (record.keep = 0)."
        ),
    )
    keep: int = Field(
        4,
        ge=0,
        le=1000,
        description=(
            "Earlier recordings kept beside path: at start-up and when the file reaches max_mb it is moved to NAME.1.mcap "
            "(NAME.1 to NAME.2, and so on; the one beyond keep is deleted), so a restart never overwrites a recording and "
            "the disk holds at most (keep + 1) x max_mb. 0: an existing file is replaced and the recording stops at max_mb."
        ),
    )
