"""Where each tracked person stands on the floor (with ``mount.height_m``), and where the camera is in the world."""

from __future__ import annotations

import numpy as np

from ..config import ApplianceConfig
from ..places.ground import FloorTracks, Ground
from ..rotation import pixels_to_vectors


class FloorPositions:
    """The floor filter of every track, the lens's height known (``tracks`` None without it), and the camera's
    position in the world (x forward, y left, metres): pushed, else the origin."""

    def __init__(self, cfg: ApplianceConfig):
        self.cfg = cfg
        self.tracks = FloorTracks(cfg.ground, cfg.mount.height_m) if cfg.mount.height_m > 0 else None
        self.position = np.zeros(2)
        self._position_pushed = False

    def set_position(self, position: np.ndarray) -> None:
        """The camera's position from now on. The first one moves the world's origin, so the floor filters start
        afresh rather than see everyone jump."""
        if not self._position_pushed and self.tracks is not None:
            self.tracks.reset()
        self._position_pushed = True
        self.position = np.asarray(position, dtype=np.float64).reshape(2)

    def reset(self) -> None:
        """Every floor filter forgotten (a new run)."""
        if self.tracks is not None:
            self.tracks.reset()

    def ground(
        self,
        track_id: int,
        last_seen: int,
        box: np.ndarray,
        in_panorama: bool,
        yaw,
        pitch,
        height_deg,
        world_yaw: float,
        w: int,
        h: int,
        heading: float,
        orientation: np.ndarray,
        frame_interval: float,
    ) -> Ground | None:
        """Where one track stands: its box's lowest and highest directions (the box's bottom and top centre in the
        panorama; along the meridian through a chart track's centre) turned into the world by the camera's
        ``orientation`` (3, 3), then the floor filter."""
        assert self.tracks is not None
        if in_panorama:
            cx = box[0] + box[2] / 2.0
            ends = pixels_to_vectors(np.array([cx, cx]), np.array([box[1] + box[3], box[1]]), w, h).reshape(2, 3)
            bottom_pitch, top_pitch_cam = 90.0 - (box[1] + box[3]) / h * 180.0, 90.0 - box[1] / h * 180.0
        else:
            ends = np.stack([_direction(yaw, max(pitch - height_deg / 2.0, -90.0)), _direction(yaw, min(pitch + height_deg / 2.0, 90.0))])
            bottom_pitch, top_pitch_cam = pitch - height_deg / 2.0, pitch + height_deg / 2.0
        world = ends @ orientation.T
        foot_pitch, top_pitch = np.degrees(np.arcsin(np.clip(world[:, 1], -1.0, 1.0)))
        dc = self.cfg.detection
        # a box that ends at the detection band's edge was cut there: its bottom is not the feet, its top not the head
        # (with "below" or "sphere" the views find the rest of the person as a box of its own)
        feet_cut = abs(bottom_pitch - dc.band.pitch_bottom) <= 1.0
        head_cut = abs(top_pitch_cam - dc.band.pitch_top) <= 1.0
        return self.tracks.step(
            track_id,
            last_seen,
            float(foot_pitch),
            float(top_pitch),
            world_yaw,
            feet_cut,
            head_cut,
            frame_interval,
            self.position,
            heading,
        )


def _direction(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    return np.array([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)])
