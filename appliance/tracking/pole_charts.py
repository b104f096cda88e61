"""Tracks near the poles, each in a chart of its own (``appliance.charts``).

Beyond ``beyond_deg`` of pitch a track keeps its state in a chart: the sphere turned so that the
track sits at the chart's centre, where pixels are square. There the detections are measured by
their centre's direction and angular size, so a person who walks under the camera moves smoothly
through their chart instead of crossing every yaw. A track is moved to a new chart when it drifts
``RECENTRE_DEG`` from its chart's centre, and back to the panorama ``CHART_HYSTERESIS_DEG`` inside
the limit; a track born beyond the limit starts in a chart centred on its box.
"""

from __future__ import annotations

import numpy as np

from .. import charts as sphere_charts
from ..charts import SphereBoxes
from ..rotation import carry_states_through_rotation, pixels_to_vectors
from .track import Track

#: a track in a chart returns to the panorama this far (degrees) inside ``chart_beyond_deg``
CHART_HYSTERESIS_DEG = 5.0


class PoleCharts:
    """The pixels each track's state lives in on a ``width`` x ``height`` panorama: the panorama's, or beyond
    ``beyond_deg`` of pitch a chart of the track's own (90: never; charts are off without both sizes)."""

    def __init__(self, width: float | None, height: float | None, beyond_deg: float):
        self.width = float(width or 0.0)
        self.height = float(height or 0.0)
        self.beyond_deg = beyond_deg
        self.on = bool(width and height and beyond_deg < 90.0)

    @staticmethod
    def charted(tracks: list[Track]) -> list[int]:
        """Indices of the tracks in charts."""
        return [i for i, t in enumerate(tracks) if t.chart is not None]

    @staticmethod
    def charts(tracks: list[Track], rows: list[int]) -> np.ndarray:
        """(len(rows), 3, 3) the charts of those tracks (all in charts)."""
        return np.stack([c for c in (tracks[i].chart for i in rows) if c is not None])

    def sphere(self, boxes: np.ndarray, sphere: SphereBoxes | None, tracks: list[Track]) -> SphereBoxes | None:
        """Detections ``boxes`` (M, 4) on the sphere where charts need them (one of ``tracks`` in a chart, or a box
        beyond the limit): ``sphere`` where given, else from the panorama boxes; None where charts need none."""
        if not self.on or not len(boxes):
            return None
        if sphere is not None:
            if len(sphere) != len(boxes):
                raise ValueError(f"{len(sphere)} sphere boxes for {len(boxes)} boxes")
            return sphere
        # every frame: the boxes' centre rows tell whether any lies beyond the limit before any sphere is built
        centre_pitch = 90.0 - (boxes[:, 1] + boxes[:, 3] / 2.0) / self.height * 180.0
        if self.charted(tracks) or (np.abs(centre_pitch) > self.beyond_deg).any():
            return SphereBoxes.from_panorama(boxes, self.width, self.height)
        return None

    def directions(self, tracks: list[Track], mean: np.ndarray) -> np.ndarray:
        """(N, 3) unit directions of the centres of states ``mean`` (N, 8) of ``tracks``, in the panorama's frame, in the
        panorama's pixels or in each track's chart."""
        out = pixels_to_vectors(mean[:, 0], mean[:, 1], self.width, self.height).reshape(-1, 3)
        charted = self.charted(tracks)
        if charted:
            out[charted] = sphere_charts.chart_centres(mean[charted, :2], self.charts(tracks, charted), self.width, self.height)
        return out

    def turn(self, tracks: list[Track], R: np.ndarray) -> None:
        """The camera turned by R (``v_cur = R @ v_prev``, ``appliance.rotation``): the states of ``tracks`` in the
        panorama are carried through it (``carry_states_through_rotation``), a track in a chart keeps its state and
        its chart turns with it; where each was last hit turns too."""
        plain = [i for i, t in enumerate(tracks) if t.chart is None]
        if plain:
            mean = np.stack([tracks[i].mean for i in plain])
            cov = np.stack([tracks[i].cov for i in plain])
            mean, cov = carry_states_through_rotation(mean, cov, R, self.width, self.height)
            for i, m, c in zip(plain, mean, cov):
                tracks[i].mean, tracks[i].cov = m, c  # last_cx stays: a turn that carries a person over the seam counts
        R = np.asarray(R, dtype=np.float64)
        for t in tracks:
            t.hit_direction = R @ t.hit_direction  # where it was last hit, in the turned camera's frame
            if t.chart is not None:
                t.chart = R @ t.chart

    def settle(self, tracks: list[Track]) -> None:
        """Tracks beyond the limit into charts, back into the panorama once well inside it, and a chart re-centred
        on its track once it drifted ``RECENTRE_DEG``; each state carried through the change of pixels."""
        W, H = self.width, self.height
        for t in tracks:
            if t.chart is None:
                pitch = 90.0 - t.mean[1] / H * 180.0
                if abs(pitch) <= self.beyond_deg:
                    continue
                chart = sphere_charts.chart_at(pixels_to_vectors(t.mean[0], t.mean[1], W, H).reshape(3))
                # panorama -> chart: c = C^T d; widths shrink by cos(pitch) to their arc, as a chart measures them
                m, c = carry_states_through_rotation(t.mean[None], t.cov[None], chart.T, W, H)
                t.mean, t.cov, t.chart = m[0], c[0], chart
                continue
            d = sphere_charts.chart_centres(t.mean[None, :2], t.chart[None], W, H)[0]
            if abs(sphere_charts.direction_angles(d)[1]) < self.beyond_deg - CHART_HYSTERESIS_DEG:
                m, c = carry_states_through_rotation(t.mean[None], t.cov[None], t.chart, W, H)
                t.mean, t.cov, t.chart = m[0], c[0], None
                t.last_cx = float(t.mean[0])
            elif float(t.chart[:, 2] @ d) < np.cos(np.radians(sphere_charts.RECENTRE_DEG)):
                chart = sphere_charts.chart_at(d)
                m, c = carry_states_through_rotation(t.mean[None], t.cov[None], chart.T @ t.chart, W, H, scale_aspect=False)
                t.mean, t.cov, t.chart = m[0], c[0], chart

    def starts(self, rows: list[int], meas: np.ndarray, sphere: SphereBoxes | None) -> tuple[np.ndarray, list[np.ndarray | None]]:
        """Where tracks born of detections ``rows`` start: (len(rows), 4) xyah, each from ``meas`` (M, 4) (the
        detections in the panorama's pixels) or, for one beyond the limit on ``sphere``, measured in a chart centred
        on it; and each start's chart (None: the panorama)."""
        starts = meas[rows].copy()
        start_charts: list[np.ndarray | None] = [None] * len(rows)
        if sphere is not None:
            beyond = np.abs(sphere.pitch_deg()[rows]) > self.beyond_deg
            for k in map(int, np.flatnonzero(beyond)):
                chart = sphere_charts.chart_at(sphere.centres[rows[k]])
                start_charts[k] = chart
                starts[k] = sphere_charts.measure_in_charts(chart, sphere.take([rows[k]]), self.width, self.height)[0][0, 0]
        return starts, start_charts

    def panorama_hull(self, t: Track) -> np.ndarray:
        """(4,) the box of a track in a chart, carried to the panorama: the hull of its chart box (the whole width,
        down to the bottom, around the nadir)."""
        assert t.chart is not None
        hull, _ = sphere_charts.chart_box_to_panorama(t.mean[:4], t.chart, int(self.width), int(self.height))
        return np.array(hull, dtype=np.float64)
