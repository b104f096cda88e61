"""Fast services for the daemon and API tests: the synthetic scene, the motion detector, no re-id."""

from __future__ import annotations

from appliance.camera.synthetic import SyntheticSource
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit import wait_until
from appliance.pipeline import Pipeline, TrackReport
from appliance.service.loop import Service
from appliance.vision.motion import MotionDetector


class IterSource:
    """Any iterable of frames as a FrameSource (what the capture thread needs: fps, skipped, path, close)."""

    def __init__(self, frames, fps=60.0, path="fake"):
        self._frames, self.fps, self.path, self.skipped = frames, fps, path, 0

    def __iter__(self):
        return iter(self._frames)

    def close(self):
        pass


def fast_config(**sections) -> ApplianceConfig:
    base = {
        "source": {"uri": "synthetic", "paced": False},
        "reid": {"enabled": False},
        "detector": {"backend": "motion"},
        "server": {"allowed_hosts": ["testserver"]},  # the host name of FastAPI's TestClient
    }
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return with_overrides(ApplianceConfig(), **base)


def synthetic_factory(fps=60.0, paced=True, width=640, height=320):
    def factory():
        return SyntheticSource(width=width, height=height, fps=fps, paced=paced)

    factory.uri = "synthetic"
    return factory


def fast_service(cfg=None, detector=None, factory=None, notifier=None) -> Service:
    cfg = cfg or fast_config()
    det = detector or MotionDetector(cfg.detection)
    return Service(cfg, factory or synthetic_factory(), Pipeline(cfg, detector=det, embedder=None), notifier=notifier)


def wait_for(predicate, timeout=10.0, step=0.02) -> bool:
    """appliance.devkit's wait_until, polling faster (in-process services answer at once)."""
    return wait_until(predicate, timeout, step)


def track_view(tid: int, **fields) -> TrackReport:
    """A TrackReport of track ``tid`` with plain values, ``fields`` overriding them."""
    base = dict(
        box=[1.0, 2.0, 3.0, 4.0],
        yaw=0.0,
        pitch=0.0,
        world_yaw=0.0,
        world_pitch=0.0,
        width_deg=1.0,
        height_deg=1.0,
        yaw_rate=0.0,
        pitch_rate=0.0,
        age=1,
        last_seen=0,
        confidence=0.9,
        seam_crossings=0,
    )
    return TrackReport(id=tid, **{**base, **fields})
