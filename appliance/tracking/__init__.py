"""Online multi-person tracking: DeepSORT on the cylinder of an equirectangular frame."""

from .kalman import KalmanFilter
from .tracker import Track, Tracker, TrackState

__all__ = ["KalmanFilter", "Track", "Tracker", "TrackState"]
