"""The detections nobody may track, dropped before the tracker sees them: those in a privacy sector with
ignore = true (the neighbour's window) and those centred above ``detection.max_pitch_deg`` in the world."""

from __future__ import annotations

import numpy as np

from ..charts import SphereBoxes, directions_to_angles
from ..config import ApplianceConfig
from ..places.privacy import PrivacyMask
from ..vision.detections import Detections


class DetectionFilter:
    """Drops the unwanted detections of each frame and counts them: ``ignored`` (in a sector with ignore = true;
    ``ignore`` is their mask, None without such a sector) and ``above`` (above the highest pitch)."""

    def __init__(self, cfg: ApplianceConfig):
        self.cfg = cfg
        self.ignore = PrivacyMask(cfg.privacy) if any(s.ignore for s in cfg.privacy.sectors) else None
        self.ignored = 0
        self.above = 0

    @property
    def active(self) -> bool:
        """Whether any detection can be dropped at all."""
        return self.ignore is not None or self.cfg.detection.max_pitch_deg < 90.0

    def apply(self, dets: Detections, w: int, h: int, orientation: np.ndarray) -> Detections:
        """``dets`` (in a ``w`` x ``h`` panorama) less the boxes centred in a privacy sector with ignore = true (nobody
        there is ever tracked) and those centred above ``detection.max_pitch_deg`` in the world (the camera's
        ``orientation`` (3, 3) turns them)."""
        sphere = dets.sphere if dets.sphere is not None else SphereBoxes.from_panorama(dets.boxes, w, h)
        keep = np.ones(len(dets), dtype=bool)
        if self.ignore is not None:
            yaw, pitch = directions_to_angles(sphere.centres)
            ignored = self.ignore.ignored(yaw, pitch, orientation)
            self.ignored += int(ignored.sum())
            keep &= ~ignored
        if self.cfg.detection.max_pitch_deg < 90.0:
            world_up = (sphere.centres @ np.asarray(orientation, dtype=np.float64).T)[:, 1]
            above = keep & (np.degrees(np.arcsin(np.clip(world_up, -1.0, 1.0))) > self.cfg.detection.max_pitch_deg)
            self.above += int(above.sum())
            keep &= ~above
        if keep.all():
            return dets
        tiles = dets.tiles[keep] if len(dets.tiles) == len(keep) else dets.tiles
        return Detections(dets.boxes[keep], dets.scores[keep], tiles, None if dets.sphere is None else dets.sphere.take(keep))
