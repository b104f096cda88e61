"""GET /health: whether the service tracks people from a real camera as configured, and what it runs with.

``ok`` needs frames coming, a loaded detector, a source other than the embedded
scene, the processing loop running, the seams in agreement (where measured) and a
fresh MAVLink stream (where configured); anything less is ``degraded``, and the
other keys say which.
"""

from __future__ import annotations

from typing import Protocol

from ..config import ApplianceConfig
from ..pipeline import Pipeline
from .capture import CaptureThread
from .seams import SeamKeeper


class Watched(Protocol):
    """What /health reads: loop.Service is one (a protocol, so that loop, which calls this, stays above)."""

    cfg: ApplianceConfig
    capture: CaptureThread
    pipeline: Pipeline
    seams: SeamKeeper
    source_name: str
    synthetic: bool
    ready: bool

    @property
    def running(self) -> bool: ...

    def attitude_state(self, wall: float | None = None) -> str: ...


def health_report(service: Watched, now: float) -> dict:
    """/health's body at monotonic ``now``."""
    capture = service.capture
    age = None if capture.last_frame_at is None else now - capture.last_frame_at
    stalled = age is None or age > service.cfg.pipeline.stall_s
    det = service.pipeline.detector
    seams = service.seams.health_note()
    attitude = service.attitude_state()
    degraded = (
        not capture.connected
        or stalled
        or det.is_fallback
        or service.synthetic
        or not service.running
        or seams not in (None, "ok")
        or attitude == "stale"
    )
    embedder = service.pipeline.embedder
    return {
        "status": "degraded" if degraded else "ok",
        "serving": True,
        "processing": service.running,
        "ready": service.ready,
        "camera_connected": capture.connected and not stalled,
        "source": service.source_name,
        "embedded_default_source": service.synthetic,
        "last_frame_age_s": age,
        "source_error": capture.last_error or None,
        "detector": det.description,
        "detector_loaded": not det.is_fallback,
        "reid_loaded": embedder is not None,
        "reid_provider": None if embedder is None else embedder.provider,
        "seams": seams,
        "attitude": attitude,
    }
