"""A track's reach: the angle its person could have moved since the track was last hit.

Beyond DeepSORT, on the cylinder, a pair is matched only within the track's reach. The Kalman gate
alone does not bound it: the covariance grows while a track is unseen, so after a few seconds the
gate holds most of the panorama, and a lost track would be taken up by anyone who looks alike. The
reach is ``margin_deg + degrees(max_speed_mps * gap / distance)``, at most 180, with ``gap`` the
seconds since the last hit and ``distance`` the person's, estimated from the track's angular width
at that hit for a person ``person_width_m`` across (``reach_deg``). Each track remembers the
direction of its centre at its last hit (its birth until then): ``Reach.remember_hits``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import charts as sphere_charts
from ..charts import SphereBoxes
from . import kernels
from .track import Track


def reach_deg(width_deg: float, gap_s: float, max_speed_mps: float, person_width_m: float, margin_deg: float) -> float:
    """Degrees a person can have moved in ``gap_s`` seconds, seen ``width_deg`` wide when last hit.

    Their distance is that at which a person ``person_width_m`` across is ``width_deg`` wide,
    ``person_width_m / (2 tan(width / 2))``; walking at most ``max_speed_mps`` along the circle around the camera
    (the way that changes their direction most at that distance), they turn ``max_speed_mps * gap / distance``
    radians; ``margin_deg`` on top for the box's own jitter. At most 180: anywhere (``kernels.reach_deg``).
    """
    return float(kernels.reach_deg(float(width_deg), float(gap_s), float(max_speed_mps), float(person_width_m), float(margin_deg)))


@dataclass(frozen=True)
class Reach:
    """The reach of tracks on the sphere of a ``width`` x ``height`` panorama (``reach_deg``'s parameters)."""

    width: float
    height: float
    max_speed_mps: float
    person_width_m: float
    margin_deg: float

    def detection_directions(self, meas: np.ndarray, sphere: SphereBoxes | None) -> np.ndarray:
        """(M, 3) unit directions of the centres of detections ``meas`` (M, 4) (centre x, centre y, aspect, height
        in the panorama's pixels): the sphere's where given, else the panorama's."""
        if sphere is not None:
            if len(sphere) != len(meas):
                raise ValueError(f"{len(sphere)} sphere boxes for {len(meas)} boxes")
            return np.ascontiguousarray(sphere.centres, dtype=np.float64)
        return kernels.pixel_directions(meas, self.width, self.height)

    def beyond(self, tracks: list[Track], centres: np.ndarray, now: float) -> np.ndarray:
        """(N, M) bool: whether each detection centre (M, 3) lies beyond each track's reach of where it was last hit."""
        last = np.array([t.hit_direction for t in tracks])
        width = np.array([t.hit_width_deg for t in tracks])
        hit_time = np.array([t.hit_time_s for t in tracks])
        return kernels.beyond_reach(last, width, hit_time, float(now), centres, self.max_speed_mps, self.person_width_m, self.margin_deg)

    def remember_hits(self, tracks: list[Track], now: float) -> None:
        """Each of ``tracks`` (hit or born this frame) remembers its centre's direction and angular width, and ``now``."""
        if not tracks:
            return
        W, H = self.width, self.height
        mean = np.array([t.mean for t in tracks])
        dirs, width = kernels.hit_directions(mean, W, H)
        charted = [k for k, t in enumerate(tracks) if t.chart is not None]
        if charted:
            charts = np.stack([c for c in (tracks[k].chart for k in charted) if c is not None])
            dirs[charted] = sphere_charts.chart_centres(mean[charted, :2], charts, W, H)
            width[charted] = mean[charted, 2] * mean[charted, 3] * 360.0 / W
        now = float(now)
        for t, d, w in zip(tracks, dirs, width.tolist()):
            t.remember_hit(d, w, now)
