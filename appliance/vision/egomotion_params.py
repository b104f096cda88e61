"""The parameters of the camera-rotation estimator (``appliance.vision.egomotion``), in one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RotationEstimatorParams:
    """How ``RotationEstimator`` measures and when it takes key frames; the defaults are tuned on the meeting clip.

    The work image and its corners:

    * ``work_width``: width of the grey work image (its height keeps the input's aspect), at least 64;
    * ``max_features``, ``min_distance``: corner count and spacing (work pixels) when (re)detecting;
      ``redetect_fraction``: re-detect when fewer than this fraction of ``max_features`` survive;
    * ``min_corner_quality``: absolute floor on a corner's minimum-eigenvalue strength (that of
      ``cornerMinEigenVal``, 3x3 block): what makes a blank or blurred frame yield no corners;
    * ``min_texture``: fine detail of the usable band, mean |I - blur3x3(I)| in grey levels (the meeting clip:
      about 4.5; 0.7 after a Gaussian blur of sigma 8 px at 1280 px wide, 0.26 at sigma 16), below which a
      frame is "blank or blurred";
    * ``pole_limit_deg``: points with |pitch| beyond this are not used (equirect stretches them).

    One measurement:

    * ``lk_window``, ``lk_levels``: Lucas-Kanade window (work pixels) and pyramid levels;
      ``fb_threshold``: forward-backward disagreement (work pixels) above which a track is dropped;
      ``min_track_eig``: Lucas-Kanade's ``minEigThreshold`` (the window's gradient-matrix minimum eigenvalue
      per pixel), applied in both passes, so a point must be textured in both frames;
    * ``ransac_threshold_deg``, ``ransac_iterations``, ``min_inliers``, ``min_inlier_ratio``: the fit and its
      acceptance; ``min_spread``: smallest eigenvalue of mean(I - a a^T) over the inliers (0..2/3; about
      sin^2 of the patch's angular radius) below which the fit is ill-conditioned;
    * ``phase_fallback``, ``phase_min_response``, ``phase_max_dy``, ``phase_max_spread``: the yaw-only
      fallback and its acceptance (correlation peak, vertical shift and largest disagreement of the local
      shifts, both in work pixels);
    * ``seed``: RANSAC's random generator seed (results are reproducible).

    Key frames and the orientation's uncertainty:

    * ``key_frames``: measure against key frames; False: the rotation between consecutive frames only
      (``orientation`` None), whose sum drifts;
    * ``key_min_fraction``, ``key_min_points``: a new key frame is taken when fewer than this fraction of the key's
      corners, or fewer than this many, still match;
    * ``still_deg``: an orientation less than this from the last one is the estimator's noise and reads as no
      rotation (the meeting clip against its first frame: p99 0.04 deg, at most 0.06);
    * ``measure_deg``: how far the orientation may be off from its key frame's (``still_deg`` plus the measurement's
      own error); ``link_deg``: how much less sure a new key frame is than the one it was measured from (the
      measurement's error alone: the drone profile, within the tilt limit, p99 0.06 deg, at most 0.08);
      ``unsure_deg``: how far the camera may have turned in an unsure frame at least (else ``UNSURE_MARGIN`` times
      its fastest turn of late); ``jump_deg``: what a new run adds when no key frame is found again (180: unknown);
    * ``key_max_tilt_deg``: a new key frame is also taken when the camera's vertical is tilted more than this from
      the key frame's (a turn about the vertical only shifts the panorama, which Lucas-Kanade follows exactly; a
      tilt distorts it: measured on the drone profile, the error against the key frame is below 0.06 deg up to
      8 deg of tilt, 0.1-0.3 deg beyond 12 deg);
    * ``max_keys``: key frames kept (at least 1); ``relocate_every``: the key frames within the tilt limit of the
      current orientation are tried when the key frame is lost, and every this many frames (at least 1) when one of
      them is surer than the key frame in use.
    """

    work_width: int = 320
    max_features: int = 120
    min_distance: int = 7
    redetect_fraction: float = 0.6
    min_corner_quality: float = 2e-3
    min_texture: float = 0.5
    pole_limit_deg: float = 65.0
    lk_window: int = 9
    lk_levels: int = 3
    fb_threshold: float = 0.5
    min_track_eig: float = 1e-2
    ransac_threshold_deg: float = 0.75
    ransac_iterations: int = 64
    min_inliers: int = 20
    min_inlier_ratio: float = 0.5
    min_spread: float = 0.05
    phase_fallback: bool = True
    phase_min_response: float = 0.5
    phase_max_dy: float = 0.5
    phase_max_spread: float = 0.3
    seed: int = 0
    key_frames: bool = True
    key_min_fraction: float = 0.5
    key_min_points: int = 40
    still_deg: float = 0.1
    measure_deg: float = 0.2
    link_deg: float = 0.1
    unsure_deg: float = 0.5
    jump_deg: float = 180.0
    max_keys: int = 48
    key_max_tilt_deg: float = 6.0
    relocate_every: int = 30

    def __post_init__(self) -> None:
        if self.work_width < 64:
            raise ValueError(f"work_width must be at least 64 (got {self.work_width})")
        if self.max_keys < 1:
            raise ValueError(f"max_keys must be at least 1 (got {self.max_keys})")
        if self.relocate_every < 1:
            raise ValueError(f"relocate_every must be at least 1 (got {self.relocate_every})")
