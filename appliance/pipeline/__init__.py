"""One frame in, tracks out: the camera's own motion, detection, re-id where needed, DeepSORT on the cylinder.

The stage between the parts (camera frames, vision, tracking) and their users
(the real-time service, the command line, the benchmarks). ``core``'s ``Pipeline``
takes each frame through the camera's rotation (``ego``, ``camera_follow``), the
tiles to detect (``tile_plan``), the detection and the tracker's update
(``detection_stage``, less what ``detection_filter`` drops), the late detection
job (``in_flight``) and the runs of continuous input (``continuity``); each
track's report (``reports``) says where the person stands (``floor_positions``).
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
