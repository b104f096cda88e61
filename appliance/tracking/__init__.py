"""Online multi-person tracking: DeepSORT on the cylinder of an equirectangular frame.

One concept per module: ``kalman`` (the motion model), ``distances`` (association
costs), ``matching`` (Hungarian matching and the cascade), ``track`` (one
person's state), ``detections`` (a frame's detections as the tracker reads them),
``association`` (the gates, the cost matrices and the cascade of one frame),
``births`` (new tracks and their ids), ``pole_charts`` (tracks near the poles in
charts of their own), ``reach`` (how far a track's person can have moved since it
was last hit), ``tracker`` (the frame-by-frame DeepSORT loop).
"""

from .kalman import KalmanFilter
from .track import Track, TrackState
from .tracker import Footprint, Tracker

__all__ = ["Footprint", "KalmanFilter", "Track", "Tracker", "TrackState"]
