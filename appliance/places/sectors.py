"""Sectors of the sphere: a yaw range taken clockwise (it may wrap past +-180) and a pitch range.

Pure functions on arrays of degrees, shared by zones and privacy masks. Yaw grows to the right
(the panorama's x), pitch upward; a world sector is turned into the current frame by the caller.
"""

from __future__ import annotations

import numpy as np


def wrap_deg(a: np.ndarray | float) -> np.ndarray:
    """Degrees wrapped into [-180, 180)."""
    return np.mod(np.asarray(a, dtype=np.float64) + 180.0, 360.0) - 180.0


def sector_span(yaw_from: float, yaw_to: float) -> float:
    """How wide the clockwise sector from ``yaw_from`` to ``yaw_to`` is, in (0, 360] degrees (equal ends: the whole circle)."""
    span = float(np.mod(yaw_to - yaw_from, 360.0))
    return 360.0 if span == 0.0 else span


def yaw_in_sector(yaw: np.ndarray | float, yaw_from: float, yaw_to: float, margin: float = 0.0) -> np.ndarray:
    """Whether each yaw lies in the clockwise sector [yaw_from, yaw_to], widened by ``margin`` degrees on each side."""
    span = sector_span(yaw_from, yaw_to) + 2.0 * margin
    if span >= 360.0:
        return np.ones(np.shape(yaw), bool)
    return np.mod(np.asarray(yaw, dtype=np.float64) - (yaw_from - margin), 360.0) <= span


def in_sector(
    yaw: np.ndarray | float,
    pitch: np.ndarray | float,
    yaw_range: tuple[float, float],
    pitch_range: tuple[float, float] | None = None,
    margin: float = 0.0,
) -> np.ndarray:
    """Whether each direction (yaw, pitch in degrees) lies in the sector, widened by ``margin`` degrees."""
    inside = yaw_in_sector(yaw, yaw_range[0], yaw_range[1], margin)
    if pitch_range is not None:
        p = np.asarray(pitch, dtype=np.float64)
        inside = inside & (p >= pitch_range[0] - margin) & (p <= pitch_range[1] + margin)
    return inside
