"""One frame in, tracks out: the camera's own motion, detection, re-id where needed, DeepSORT on the cylinder.

The stage between the parts (camera frames, vision, tracking) and their users
(the real-time service, the command line, the benchmarks): ``core`` wires a
detector, an embedder and a tracker from the config and says what clients see
of each track; ``ego`` decides the camera's rotation per frame.
"""

from .core import DetectionJob, DetectionResult, FrameTimes, Pipeline, TrackedFrame, TrackReport, build_tracker, config_for_mode
from .ego import CameraMotion, EgoMotion

__all__ = [
    "CameraMotion",
    "DetectionJob",
    "DetectionResult",
    "EgoMotion",
    "FrameTimes",
    "Pipeline",
    "TrackReport",
    "TrackedFrame",
    "build_tracker",
    "config_for_mode",
]
