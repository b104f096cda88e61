"""Where each person stands on a flat floor, in metres, from the directions of their feet and head.

A camera ``hc`` metres above the floor sees a person's feet at depression angle ``a`` below the
horizon: they stand ``hc / tan(a)`` away. Where the feet are hidden (cut by a table, the band's
edge, another person in front) the top of the head still gives the distance, for a person of the
nominal height ``H``: ``(H - hc) / tan(top)``. Each estimate carries its standard deviation, from a
box edge's angular noise ``s`` (``d(distance)/d(angle) = (hc^2 + d^2) / hc``: it grows with the
square of the distance toward the horizon, and is least straight below the camera) and, for the
head, from the spread of people's heights. Both are combined by their variances where they agree;
where they do not, the feet are taken as hidden when they say "farther" (a box cut short from
below always moves its bottom toward the horizon) and the person as shorter or seated otherwise.

Each track's position is then filtered on the floor (``FloorTrack``: a constant-velocity Kalman
filter in the world frame), so that speed and heading are smooth.

Frames: world x forward at the start's (or the pushed) heading, y to the left; the camera frame is
the world turned by the camera's heading. Distances and positions in metres, angles in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import Field

from ..config import GroundConfig

#: chi-square 95% for one degree of freedom: two distance estimates further apart than this disagree
_AGREE_CHI2 = 3.84
#: chi-square 99.9% for two degrees of freedom: a floor measurement beyond this is an outlier (down-weighted)
_OUTLIER_CHI2 = 13.8


@dataclass(frozen=True)
class Distance:
    """One person's distance along the floor from the point below the camera."""

    metres: float
    std: float
    #: "feet", "head" or "both": what the distance came from
    source: str
    feet_visible: bool


def _from_feet(foot_pitch_deg: float, hc: float, g: GroundConfig) -> tuple[float, float] | None:
    a = math.radians(-foot_pitch_deg)  # depression below the horizon
    if a <= math.radians(0.2):
        return None
    d0 = hc / math.tan(a)
    std = (hc * hc + d0 * d0) / hc * math.radians(g.edge_std_deg)
    return d0 + g.person_radius_m, std


def _from_head(top_pitch_deg: float, hc: float, g: GroundConfig) -> tuple[float, float] | None:
    rel = g.person_height_m - hc  # the head's height relative to the lens
    t = math.tan(math.radians(top_pitch_deg))
    if abs(rel) < 0.05 or abs(t) < 1e-3 or (rel > 0) != (t > 0):
        return None  # the head level with the lens, or on the wrong side of the horizon: it says nothing
    d0 = rel / t
    s_angle = (rel * rel + d0 * d0) / abs(rel) * math.radians(g.edge_std_deg)
    s_height = d0 * g.person_height_std_m / abs(rel)
    # seen from above, the box's top is the far edge of the head; from below, the near edge of its crown
    d = d0 - g.person_radius_m if rel < 0 else d0 + g.person_radius_m
    return max(d, 0.0), math.hypot(s_angle, s_height)


def floor_distance(
    foot_pitch_deg: float, top_pitch_deg: float, camera_height_m: float, g: GroundConfig, feet_cut: bool = False, head_cut: bool = False
) -> Distance | None:
    """The distance to a person whose box's lowest direction is at ``foot_pitch_deg`` and highest at ``top_pitch_deg``
    (world pitches: the horizon at 0), seen from ``camera_height_m``; ``feet_cut`` / ``head_cut``: the box is known to
    end short of the feet / the head (a detection band's edge). None where neither gives a distance."""
    feet = None if feet_cut else _from_feet(foot_pitch_deg, camera_height_m, g)
    head = None if head_cut else _from_head(top_pitch_deg, camera_height_m, g)
    if feet is None and head is None:
        return None
    if head is None:
        assert feet is not None
        return Distance(feet[0], feet[1], "feet", True)
    if feet is None:
        return Distance(head[0], head[1], "head", False)
    (df, sf), (dh, sh) = feet, head
    if (df - dh) ** 2 <= _AGREE_CHI2 * (sf * sf + sh * sh):
        wf, wh = 1.0 / (sf * sf), 1.0 / (sh * sh)
        return Distance((wf * df + wh * dh) / (wf + wh), math.sqrt(1.0 / (wf + wh)), "both", True)
    if df > dh:  # the box ends above the feet: something hides them
        return Distance(dh, sh, "head", False)
    return Distance(df, sf, "feet", True)  # a shorter or seated person: the feet are where they are


def floor_point(distance_m: float, world_yaw_deg: float) -> np.ndarray:
    """(2,) x forward, y left, on the floor, of a point ``distance_m`` away at world yaw ``world_yaw_deg`` (yaw grows to the right)."""
    y = math.radians(world_yaw_deg)
    return np.array([distance_m * math.cos(y), -distance_m * math.sin(y)])


def measurement_covariance(distance: Distance, world_yaw_deg: float, yaw_std_deg: float) -> np.ndarray:
    """(2, 2) the floor point's covariance: ``distance.std`` along the bearing, the bearing's noise across it."""
    y = math.radians(world_yaw_deg)
    radial = np.array([math.cos(y), -math.sin(y)])
    across = np.array([math.sin(y), math.cos(y)])
    s_across = max(distance.metres, 0.1) * math.radians(yaw_std_deg)
    return distance.std**2 * np.outer(radial, radial) + s_across**2 * np.outer(across, across)


class FloorTrack:
    """One person's position and velocity on the floor: a constant-velocity Kalman filter, state (x, y, vx, vy).

    The process noise is white acceleration of ``accel_std`` m/s^2; a measurement far outside the
    gate (a box taken over by someone else for a frame) is believed a hundred times less.
    """

    def __init__(self, position: np.ndarray, cov: np.ndarray, accel_std: float):
        self.x = np.array([position[0], position[1], 0.0, 0.0])
        self.P = np.zeros((4, 4))
        self.P[:2, :2] = cov
        self.P[2:, 2:] = np.eye(2) * 1.0  # a person's walking speed, about 1 m/s, before any motion is seen
        self.accel_std = accel_std
        self.updates = 1

    def predict(self, dt: float) -> None:
        if dt <= 0.0:
            return
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.accel_std**2
        G = np.array([[0.5 * dt * dt, 0.0], [0.0, 0.5 * dt * dt], [dt, 0.0], [0.0, dt]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + q * G @ G.T

    def update(self, z: np.ndarray, R: np.ndarray) -> None:
        Hm = np.zeros((2, 4))
        Hm[0, 0] = Hm[1, 1] = 1.0
        innovation = z - Hm @ self.x
        S = Hm @ self.P @ Hm.T + R
        if float(innovation @ np.linalg.solve(S, innovation)) > _OUTLIER_CHI2 and self.updates > 2:
            S = Hm @ self.P @ Hm.T + 100.0 * R
        K = self.P @ Hm.T @ np.linalg.inv(S)
        self.x = self.x + K @ innovation
        self.P = (np.eye(4) - K @ Hm) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1

    @property
    def position(self) -> np.ndarray:
        return self.x[:2].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[2:].copy()

    @property
    def position_std(self) -> float:
        """The position's standard deviation, metres (the root of the covariance's larger axis)."""
        return float(math.sqrt(max(float(np.linalg.eigvalsh(self.P[:2, :2])[-1]), 0.0)))


@dataclass(frozen=True)
class Ground:
    """What clients see of where one person stands (``TrackReport.ground``): the API's schema of it."""

    x_m: Annotated[float, Field(description="metres forward of the camera (its yaw 0), on the floor")]
    y_m: Annotated[float, Field(description="metres to the camera's left")]
    world_x_m: Annotated[
        float, Field(description="metres forward in the world frame (the start's or the pushed heading), plus the pushed position")
    ]
    world_y_m: Annotated[float, Field(description="metres to the left in the world frame")]
    distance_m: Annotated[float, Field(description="from the point below the camera")]
    speed_mps: Annotated[float, Field(description="the person's speed on the floor, metres per second")]
    heading_deg: Annotated[float, Field(description="the direction they move in, world yaw (0 forward, positive to the right)")]
    uncertainty_m: Annotated[float, Field(description="one standard deviation of the position")]
    feet_visible: Annotated[bool, Field(description="false where the box ends above the feet (cut, hidden): the head gave the distance")]
    source: Annotated[str, Field(description="feet, head or both: what the last measurement came from")]

    def as_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


class FloorTracks:
    """Every track's floor filter, keyed by track id; measured when the track had a new detection, predicted otherwise."""

    def __init__(self, cfg: GroundConfig, camera_height_m: float):
        self.cfg = cfg
        self.camera_height_m = camera_height_m
        self._tracks: dict[int, FloorTrack] = {}
        self._last_seen: dict[int, int] = {}
        self._last: dict[int, Distance] = {}

    def reset(self) -> None:
        self._tracks.clear()
        self._last_seen.clear()
        self._last.clear()

    def step(
        self,
        track_id: int,
        last_seen: int,
        foot_pitch_deg: float,
        top_pitch_deg: float,
        world_yaw_deg: float,
        feet_cut: bool,
        head_cut: bool,
        dt: float,
        origin: np.ndarray,
        heading_deg: float,
    ) -> Ground | None:
        """One frame of one track: ``foot_pitch_deg`` / ``top_pitch_deg`` the box's lowest and highest world pitch,
        ``world_yaw_deg`` its bearing, ``origin`` (2,) the camera's position in the world, ``heading_deg`` its yaw."""
        floor = self._tracks.get(track_id)
        if floor is not None:
            floor.predict(dt)
        if self._last_seen.get(track_id) != last_seen:  # a new detection of this track: measure
            self._last_seen[track_id] = last_seen
            distance = floor_distance(foot_pitch_deg, top_pitch_deg, self.camera_height_m, self.cfg, feet_cut, head_cut)
            if distance is not None and distance.metres <= self.cfg.max_distance_m:
                z = origin + floor_point(distance.metres, world_yaw_deg)
                R = measurement_covariance(distance, world_yaw_deg, self.cfg.edge_std_deg)
                if floor is None:
                    floor = self._tracks[track_id] = FloorTrack(z, R, self.cfg.accel_std)
                else:
                    floor.update(z, R)
                self._last[track_id] = distance
        if floor is None:
            return None
        world = floor.position
        rel = world - origin
        h = math.radians(heading_deg)
        # the camera frame: the world turned by the camera's heading (yaw grows to the right, y to the left)
        x_c = rel[0] * math.cos(h) - rel[1] * math.sin(h)
        y_c = rel[0] * math.sin(h) + rel[1] * math.cos(h)
        v = floor.velocity
        last = self._last[track_id]
        return Ground(
            x_m=float(x_c),
            y_m=float(y_c),
            world_x_m=float(world[0]),
            world_y_m=float(world[1]),
            distance_m=float(np.hypot(*rel)),
            speed_mps=float(np.hypot(*v)),
            heading_deg=float(math.degrees(math.atan2(-v[1], v[0]))),
            uncertainty_m=floor.position_std,
            feet_visible=last.feet_visible,
            source=last.source,
        )

    def forget(self, alive: set[int]) -> None:
        """Drop the filters of tracks the tracker no longer holds."""
        for tid in [t for t in self._tracks if t not in alive]:
            self._tracks.pop(tid, None)
            self._last_seen.pop(tid, None)
            self._last.pop(tid, None)
