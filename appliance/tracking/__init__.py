"""Online multi-person tracking: DeepSORT on the cylinder of an equirectangular frame.

One concept per module: ``kalman`` (the motion model), ``distances`` (association
costs), ``matching`` (Hungarian matching and the cascade), ``track`` (one
person's state), ``tracker`` (the frame-by-frame DeepSORT loop).
"""

from .kalman import KalmanFilter
from .track import Track, TrackState
from .tracker import Footprint, Tracker

__all__ = ["Footprint", "KalmanFilter", "Track", "Tracker", "TrackState"]
