"""The DeepSORT tracker a config describes, on the cylinder of a panorama's width or on a plain image."""

from __future__ import annotations

from ..config import TrackerConfig
from ..tracking import KalmanFilter, Tracker


def build_tracker(tc: TrackerConfig, width: float | None, height: float | None = None, first_id: int = 1) -> Tracker:
    """A DeepSORT tracker with the config's parameters, on a cylinder of circumference ``width`` (None: a plain image);
    with the panorama's ``height``, tracks near the poles keep their state in charts (``tracker.chart_beyond_deg``)."""
    kalman = KalmanFilter(width, tc.std_weight_position, tc.std_weight_velocity)
    return Tracker(
        width,
        max_age=tc.max_age,
        n_init=tc.n_init,
        n_init_views=tc.n_init_views or None,
        max_iou_distance=tc.max_iou_distance,
        max_cosine_distance=tc.max_cosine_distance,
        nn_budget=tc.nn_budget,
        gate=tc.gate,
        reid_skip_unambiguous=tc.reid_skip_unambiguous,
        reid_refresh_frames=tc.reid_refresh_frames,
        kalman=kalman,
        height=height if width else None,
        first_id=first_id,
        chart_beyond_deg=tc.chart_beyond_deg,
        max_speed_mps=tc.max_speed_mps,
        person_width_m=tc.person_width_m,
        reach_margin_deg=tc.reach_margin_deg,
    )
