"""The camera's own motion, frame by frame: which rotation the tracks are carried through, and where "world" is.

Per frame the rotation comes from a heading a client pushed (fresh: the
service decides), else from the image estimate, else it is the identity (the
estimate said it is unsure, or estimation is off). The camera's orientation
``C`` (camera-to-world, relative to the heading at start, or to the pushed
heading) is kept, so that a track's bearing can be told in the world frame as
well as in the current frame.

The image estimate measures each frame against a key frame (``RotationEstimator``),
which gives the camera's orientation ``Q`` in the estimator's own frame; the world
orientation is ``C = A @ Q`` with ``A`` fixed at the start or by the last pushed
heading, so that the noise of the per-frame estimates does not add up and a
camera that stays put keeps its heading. The rotation of a frame is the change
of that orientation, ``R = C_cur.T @ C_prev``. ``uncertainty_deg`` says how far
``C`` may be off: 0 with a pushed heading, the estimator's own figure (key
frames taken, unsure frames) plus that of ``A``.

Conventions are those of ``appliance.rotation``: ``v_cur = R @ v_prev`` for a
static direction, ``v = C.T @ w`` for a world direction ``w``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Annotated

import numpy as np
from pydantic import Field

from ..config import EgoConfig
from ..rotation import matrix_to_ypr, nearest_rotation, rotation_angle_deg
from ..vision.egomotion import RotationEstimate, RotationEstimator

_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)

#: With an estimator that gives no orientation (the rotation between consecutive frames only), how much less
#: sure each integrated frame leaves the orientation: the frame-to-frame estimate's error, which adds up.
FRAME_TO_FRAME_DEG = 0.05
#: An unsure frame (no estimate): the camera may have turned at least this far, else twice its last turn.
UNSURE_DEG = 0.5
MAX_UNCERTAINTY_DEG = 180.0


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
    #: how far ``orientation`` may be off, degrees (0: a pushed heading, or no estimation: the camera is the world)
    uncertainty_deg: float = 0.0

    def report(self, position: tuple[float, float] | None = None) -> CameraReport:
        """What clients see of it, with the camera's pushed ``position`` (x, y) in metres."""
        yaw, pitch, roll = matrix_to_ypr(self.orientation)
        x, y = (None, None) if position is None else position
        return CameraReport(
            self.source, self.reliable, self.reason or None, self.rate_dps, yaw, pitch, roll, self.estimate_ms, self.uncertainty_deg, x, y
        )


@dataclass
class CameraReport:
    """What clients see of one frame's camera motion: the API's schema of it (``camera`` in ``/tracks``)."""

    source: Annotated[str, Field(description="where this frame's rotation came from: external, image, none (unsure: no rotation), off")]
    reliable: bool
    reason: str | None
    rotation_rate_dps: Annotated[float, Field(description="the camera's rotation rate, degrees per second")]
    yaw: Annotated[float, Field(description="the camera's heading in the world frame, degrees")]
    pitch: float
    roll: float
    estimate_ms: float
    uncertainty_deg: Annotated[
        float, Field(description="how far the heading may be off, degrees (0 with a pushed heading): privacy sectors widen by it")
    ]
    x_m: Annotated[float | None, Field(description="the camera's position in the world (pushed to POST /ego), metres forward")] = None
    y_m: Annotated[float | None, Field(description="metres to the left")] = None

    def as_dict(self) -> dict:
        return asdict(self)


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
        self.uncertainty_deg = 0.0
        # C = A Q: A takes the estimator's frame to the world (set at the first estimate, and by each pushed heading)
        self._anchor: np.ndarray | None = None
        self._anchor_u = 0.0
        self._external_prev = False
        self.pushed = False  # whether a heading was ever pushed
        self._last_turn_deg = 0.0  # the last measured rotation of one frame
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
        Q = est.orientation if est is not None else None
        if external is not None:
            C = np.asarray(external, dtype=np.float64)
            if self._external_prev:
                R = C.T @ self.orientation  # v_cur = C_cur^T w = C_cur^T C_prev v_prev
            else:  # the first pushed heading: this frame's rotation from the image, the world frame becomes the pushed one
                R = est.matrix if est is not None and est.reliable else np.eye(3)
            if Q is not None and est is not None:  # the estimate goes on from the pushed heading
                self._anchor, self._anchor_u = nearest_rotation(C) @ Q.T, est.uncertainty_deg
            self.orientation = C
            self.uncertainty_deg = 0.0
            self._external_prev = True
            self.pushed = True
            self._last_turn_deg = rotation_angle_deg(R)
            self.last = EgoMotion(R, C.copy(), "external", True, "", _rate(R, dt), est.ms if est else 0.0, 0.0)
            return self.last
        self._external_prev = False
        if est is None:
            # no estimator: a camera that was never given a heading is the world (the configured static camera);
            # one whose pushed heading went stale may have turned since
            if self.pushed:
                self._unsure()
            reason = "estimation off and no heading pushed"
            self.last = EgoMotion(_IDENTITY, self.orientation.copy(), "none", False, reason, 0.0, 0.0, self.uncertainty_deg)
            return self.last
        if Q is not None:  # measured against key frames: the orientation itself
            if self._anchor is None:
                self._anchor, self._anchor_u = self.orientation @ Q.T, self.uncertainty_deg + est.uncertainty_deg
            C = self._anchor @ Q  # both rotations (re-orthonormalised where they are made)
            # a first frame (a new run) has no rotation from the previous one: the tracks do not go across it
            R = C.T @ self.orientation if est.reliable else np.eye(3)
            self.orientation = C
            self.uncertainty_deg = min(MAX_UNCERTAINTY_DEG, self._anchor_u + est.uncertainty_deg)
        elif est.reliable:  # the rotation from the previous frame alone: integrated
            R = est.matrix
            # C_cur = C_prev R^T; re-orthonormalised so that rounding does not drift over hours
            self.orientation = nearest_rotation(self.orientation @ R.T)
            self.uncertainty_deg = min(MAX_UNCERTAINTY_DEG, self.uncertainty_deg + FRAME_TO_FRAME_DEG)
        else:
            R = np.eye(3)
            self._unsure()
        if est.reliable:
            self._last_turn_deg = rotation_angle_deg(R)
        source = "image" if est.reliable else "none"
        self.last = EgoMotion(R, self.orientation.copy(), source, est.reliable, est.reason, _rate(R, dt), est.ms, self.uncertainty_deg)
        return self.last

    def _unsure(self) -> None:
        """No measurement this frame: the orientation is held, and may be off by as much as the camera turned."""
        grow = max(UNSURE_DEG, 2.0 * self._last_turn_deg)
        self.uncertainty_deg = min(MAX_UNCERTAINTY_DEG, self.uncertainty_deg + grow)

    def reset(self) -> None:
        """Forget the previous frame (a new run): the next frame's rotation is not measured against one from before a jump.
        The world orientation is kept: the best guess of where the camera points; the estimator's key frames too, so
        the next frame is measured against them (a camera that did not move keeps its heading across the jump)."""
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
