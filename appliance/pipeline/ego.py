"""The camera's own motion, frame by frame: which rotation the tracks are carried through, and where "world" is.

Per frame the rotation comes from a heading a client pushed (fresh: the
service decides), else from the image estimate, else it is the identity (the
estimate said it is unsure, or estimation is off). The camera's orientation
``C`` (camera-to-world, relative to the heading at start, or to the pushed
heading) is kept, so that a track's bearing can be told in the world frame as
well as in the current frame.

Conventions are those of ``appliance.rotation``: ``v_cur = R @ v_prev`` for a
static direction, ``v = C.T @ w`` for a world direction ``w``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import EgoConfig
from ..rotation import matrix_to_ypr, rotation_angle_deg
from ..vision.egomotion import RotationEstimate, RotationEstimator

_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)


@dataclass(frozen=True)
class EgoMotion:
    """One frame's camera motion: ``rotation`` (3, 3) since the previous frame, ``orientation`` (3, 3) in the world."""

    rotation: np.ndarray = field(default_factory=lambda: _IDENTITY)
    orientation: np.ndarray = field(default_factory=lambda: _IDENTITY)
    #: "external" (a pushed heading), "image" (the estimate), "none" (unsure: no rotation), "off"
    source: str = "off"
    reliable: bool = False
    reason: str = ""
    rate_dps: float = 0.0  # the camera's rotation rate, degrees per second
    estimate_ms: float = 0.0

    def as_dict(self) -> dict:
        yaw, pitch, roll = matrix_to_ypr(self.orientation)
        return {
            "source": self.source,
            "reliable": self.reliable,
            "reason": self.reason or None,
            "rotation_rate_dps": self.rate_dps,
            "yaw": yaw,
            "pitch": pitch,
            "roll": roll,
            "estimate_ms": self.estimate_ms,
        }


class CameraMotion:
    """Turns image estimates and pushed headings into one rotation per frame and the camera's world orientation."""

    def __init__(self, cfg: EgoConfig, estimator: RotationEstimator | None = None):
        self.cfg = cfg
        self.estimator = (
            estimator
            if estimator is not None or not cfg.estimate
            else RotationEstimator(work_width=cfg.work_width, max_features=cfg.max_features, pole_limit_deg=cfg.pole_limit_deg)
        )
        self.orientation = np.eye(3)
        self._external_prev = False
        self.last = EgoMotion()

    def update(
        self, image: np.ndarray, dt: float, exclude_boxes: np.ndarray | None = None, external: np.ndarray | None = None
    ) -> EgoMotion:
        """The motion from the previous frame to ``image``; ``dt`` seconds apart; ``exclude_boxes`` (N, 4) people.

        ``external``: the camera's world orientation (3, 3) from a fresh pushed heading, or None.
        """
        if not self.cfg.enabled:
            self.last = EgoMotion()
            return self.last
        est: RotationEstimate | None = None
        if self.estimator is not None:
            # estimated on every frame, even when a heading is pushed: the estimator keeps its previous frame
            est = self.estimator.estimate(image, exclude_boxes)
        if external is not None:
            C = np.asarray(external, dtype=np.float64)
            if self._external_prev:
                R = C.T @ self.orientation  # v_cur = C_cur^T w = C_cur^T C_prev v_prev
            else:  # the first pushed heading: this frame's rotation from the image, the world frame becomes the pushed one
                R = est.matrix if est is not None and est.reliable else np.eye(3)
            self.orientation = C
            self._external_prev = True
            self.last = EgoMotion(R, C.copy(), "external", True, "", _rate(R, dt), est.ms if est else 0.0)
            return self.last
        self._external_prev = False
        if est is None:
            self.last = EgoMotion(_IDENTITY, self.orientation.copy(), "none", False, "estimation off and no heading pushed")
            return self.last
        R = est.matrix if est.reliable else np.eye(3)
        # C_cur = C_prev R^T; re-orthonormalised so that rounding does not drift over hours
        self.orientation = _orthonormal(self.orientation @ R.T)
        source = "image" if est.reliable else "none"
        self.last = EgoMotion(R, self.orientation.copy(), source, est.reliable, est.reason, _rate(R, dt), est.ms)
        return self.last

    def reset(self) -> None:
        """Forget the previous frame (a new run): the next frame's rotation is not measured against one from before a jump.
        The world orientation is kept: the best guess of where the camera points."""
        if self.estimator is not None:
            self.estimator.reset()
        self._external_prev = False

    def world_bearings(self, yaw_deg: np.ndarray, pitch_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Current-frame (yaw, pitch) in degrees -> world (yaw, pitch): ``w = C @ v``."""
        y, p = np.radians(np.asarray(yaw_deg, dtype=np.float64)), np.radians(np.asarray(pitch_deg, dtype=np.float64))
        v = np.stack([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)], axis=-1)
        w = v @ self.orientation.T
        return np.degrees(np.arctan2(w[..., 0], w[..., 2])), np.degrees(np.arcsin(np.clip(w[..., 1], -1.0, 1.0)))


def _rate(R: np.ndarray, dt: float) -> float:
    return rotation_angle_deg(R) / dt if dt > 0 and math.isfinite(dt) else 0.0


def _orthonormal(M: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(M)
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] *= -1
        R = u @ vt
    return R
