"""The tracks carried through the camera's rotation since the previous frame, before their prediction: the
rotation estimated from the image (the people masked out), pushed from outside, or kept by a recording."""

from __future__ import annotations

import numpy as np

from ..tracking import Tracker
from .ego import CameraMotion, EgoMotion


def follow_camera(
    motion: CameraMotion,
    tracker: Tracker,
    image: np.ndarray,
    frame_interval: float,
    external: np.ndarray | None,
    given: EgoMotion | None = None,
) -> EgoMotion:
    """Estimate the camera's rotation since the last frame and carry every track through it (before predict);
    ``external``: the camera's orientation from a pushed heading; ``given``: the motion a recording kept for this
    frame, used instead of estimating (with ego on only)."""
    h, w = image.shape[:2]
    if not motion.cfg.enabled:
        return motion.update(image, frame_interval)
    if given is not None:
        m = motion  # the state the estimate would have left, which the reports and jobs read
        m.orientation, m.uncertainty_deg, m.last = np.array(given.orientation, dtype=np.float64), given.uncertainty_deg, given
        if tracker.tracks and turned(given):
            tracker.rotate(given.rotation)
        return given
    people = None
    if tracker.tracks:  # where the people were: points on them move on their own; a margin for their motion
        people = tracker.panorama_boxes()
        people[:, 0] -= 0.1 * people[:, 2]
        people[:, 1] -= 0.1 * people[:, 3]
        people[:, 2:] *= 1.2
        people[:, 0] = np.mod(people[:, 0], w)
    ego = motion.update(image, frame_interval, people, external)
    if tracker.tracks and turned(ego):
        tracker.rotate(ego.rotation)
    return ego


def turned(ego: EgoMotion) -> bool:
    """Whether the tracks are carried through this frame's camera rotation."""
    return ego.source != "off" and not np.allclose(ego.rotation, np.eye(3))
