"""``[pipeline]``: how the capture and detection loop is paced."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Table


class PipelineConfig(Table):
    """The real-time loop."""

    detection: Literal["async", "inline"] = Field(
        "async",
        description=(
            '"async" (default): every camera frame is tracked - the camera\'s rotation, the Kalman prediction, publication '
            "- and detection with re-id runs on a worker of its own on the newest frame it can take. Its result, for a "
            "frame some frames back, is applied to the tracks as they were at that frame and carried forward to the "
            'present (a delayed measurement). "inline": the loop detects itself, within a frame-time budget of 1000 / fps '
            "ms: when detection does not fit, every k-th frame (k up to max_detect_interval), carrying the tracks on the "
            "prediction in between."
        ),
    )
    target_fps: float = Field(
        0.0,
        ge=0.0,
        le=240.0,
        description=(
            "At most this many frames per second (a faster camera's extra frames are skipped and counted); 0 = every frame "
            "the camera gives."
        ),
    )
    max_detect_interval: int = Field(
        6, ge=1, le=120, description="inline: the largest k, detecting every k-th frame when detection does not fit the budget."
    )
    max_detection_lag: int = Field(
        90, ge=1, le=10000, description="async: a result more than this many frames late is dropped (and counted), not replayed."
    )
    stall_s: float = Field(2.0, gt=0.0, le=600.0, description="No new frame for this many seconds: /health reports the camera as stalled.")
    nice: int = Field(
        5,
        ge=0,
        le=19,
        description="Niceness of the processing loop (0-19): API requests are answered first, the loop takes the rest of the CPU.",
    )
    detection_nice: int = Field(
        10,
        ge=0,
        le=19,
        description=(
            "async: the niceness of the detection threads (0-19). Above pipeline.nice, the loop gets a core first when a "
            'frame comes and detection takes what is left; docs/benchmarks.md, "CPU per frame with every outlet on".'
        ),
    )
