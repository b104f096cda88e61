"""Births: a tentative track for each detection no track took, and the ids tracks are given.

A track is confirmed after ``n_init`` hits, or ``n_init_views`` for one born of a detection a
perspective view found beyond the band (where the model's false boxes are likelier). Ids count up
from ``first_id`` and are never given twice: no id means two people.
"""

from __future__ import annotations

import numpy as np

from .detections import Detections
from .kalman import KalmanFilter
from .track import Track


class Births:
    """New tracks from the motion model ``kf``, with galleries of ``nn_budget`` features, numbered from ``first_id``."""

    def __init__(self, kf: KalmanFilter, n_init: int, n_init_views: int, nn_budget: int, first_id: int):
        self.kf = kf
        self.n_init = n_init
        self.n_init_views = n_init_views
        self.nn_budget = nn_budget
        #: the id the next new track gets
        self.next_id = first_id

    def start(
        self, rows: list[int], starts: np.ndarray, start_charts: list[np.ndarray | None], dets: Detections, seen: int, frame: int
    ) -> list[Track]:
        """A tentative track for each of the detections ``rows`` (indices into ``dets``), starting at ``starts``
        (len(rows), 4) xyah in the pixels of ``start_charts`` (``PoleCharts.starts``), last seen at the caller's frame
        index ``seen``, its first feature taken at the tracker's ``frame``; in ``rows`` order."""
        new_mean, new_cov = self.kf.initiate(starts)
        born = []
        for k, d in enumerate(rows):
            n_init = self.n_init_views if dets.from_view is not None and dets.from_view[d] else self.n_init
            t = Track(self.next_id, new_mean[k], new_cov[k], float(dets.scores[d]), seen, n_init, self.nn_budget)
            t.chart = start_charts[k]
            self.next_id += 1
            if dets.has_feat[d]:
                t.add_feature(dets.feats[d], frame)
            born.append(t)
        return born
