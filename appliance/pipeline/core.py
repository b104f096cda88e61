"""One frame in, tracks out: the camera's own motion, detection, re-id where needed, DeepSORT on the cylinder.

The stage between the parts (camera frames, vision, tracking) and their users
(the real-time service, the command line, the benchmarks). ``Pipeline`` runs one
stream's frames through the rooms beside it: the camera's rotation followed
(``camera_follow``), the runs of continuous input and their live tracker
(``continuity``), the tiles each detection takes (``tile_plan``), the detection
and the tracker's update (``detection_stage``, which drops what
``detection_filter`` says nobody may track), the late detection job
(``in_flight``), where people stand (``floor_positions``) and what clients see
of each track (``reports``).
"""

from __future__ import annotations

import copy
import time

import numpy as np

from ..config import ApplianceConfig, with_overrides
from ..places.privacy import PrivacyMask
from ..tracking import Tracker
from ..vision.detections import Detections, Detector
from ..vision.factory import build_detector
from ..vision.reid import ReidEmbedder, build_embedder
from ..vision.schedule import TileScheduler
from .camera_follow import follow_camera, turned
from .continuity import RunContinuity
from .detection_stage import DetectionStage
from .ego import CameraMotion, EgoMotion
from .floor_positions import FloorPositions
from .frames import DetectionJob, DetectionResult, FrameTimes, TrackedFrame, TrackerInputs
from .in_flight import DetectionInFlight
from .reports import TrackReport, track_reports
from .tile_plan import TILE_BUDGET_SHARE, CallCost, TilePlanner, wall_clock_cost_s
from .trackers import build_tracker

__all__ = [
    "TILE_BUDGET_SHARE",
    "DetectionJob",
    "DetectionResult",
    "FrameTimes",
    "Pipeline",
    "TrackReport",
    "TrackedFrame",
    "TrackerInputs",
    "build_tracker",
    "config_for_mode",
    "wall_clock_cost_s",
]


def config_for_mode(cfg: ApplianceConfig, mode: str | None) -> ApplianceConfig:
    """``proposed``: sections and the cylinder; ``baseline``: the whole band and plain DeepSORT."""
    if mode is None:
        return cfg
    return with_overrides(cfg, detection={"mode": mode}, tracker={"cylinder": mode == "proposed"})


class Pipeline:
    """One stream's frames in, its tracks out: the camera's motion followed, then a detector, an embedder and a
    tracker; ``process`` takes one frame (``track``, ``run_detection`` and ``apply_detection`` where the detection
    runs on a worker's thread). A new run begins where the input jumps (``new_run``); the detections nobody may track
    are dropped before the update; each report says where the person stands, with ``mount.height_m``."""

    def __init__(
        self, cfg: ApplianceConfig, detector: Detector | None = None, embedder: ReidEmbedder | None | str = "auto", fps: float = 30.0
    ):
        self.cfg = cfg
        detector = detector or build_detector(cfg)
        reid: ReidEmbedder | None = build_embedder(cfg) if embedder == "auto" else embedder  # type: ignore[assignment]
        self.fps = fps
        self.cylinder = cfg.tracker.cylinder
        # The camera's rotation is carried on the cylinder only (the plain baseline knows no wrap-around).
        self.motion = CameraMotion(cfg.ego if self.cylinder else cfg.ego.model_copy(update={"enabled": False}))
        self.detection = DetectionStage(cfg, detector, reid, self.motion)
        # The live tracker, the frames' interval and clock, and the run: a loop, a long gap or a new size begins the next.
        self.continuity = RunContinuity(cfg.tracker, fps)
        # Delayed measurements: the job in flight and the camera rotations since its frame, replayed onto its result.
        self.in_flight = DetectionInFlight()
        # Which tiles (sections and views) each detection takes (a tile-selecting detector only); built with the tracker.
        self.planner = TilePlanner(cfg, detector, fps)
        # Where people stand, with the lens's height known; the camera's position in the world (pushed, else the origin).
        self.floor = FloorPositions(cfg)

    @property
    def detector(self) -> Detector:
        return self.detection.detector

    @property
    def embedder(self) -> ReidEmbedder | None:
        return self.detection.embedder

    @property
    def tracker(self) -> Tracker | None:
        return self.continuity.tracker

    @property
    def scheduler(self) -> TileScheduler | None:
        return self.planner.scheduler

    @property
    def call_cost_s(self) -> CallCost:
        """What one detector call cost, seconds (``TilePlanner.call_cost_s``): the wall clock's unless set."""
        return self.planner.call_cost_s

    @call_cost_s.setter
    def call_cost_s(self, cost_s: CallCost) -> None:
        self.planner.call_cost_s = cost_s

    @property
    def frame_interval(self) -> float:
        """Seconds between processed frames, from their timestamps (1/30 until then for a source that does not say)."""
        return self.continuity.frame_interval

    @property
    def clock(self) -> float:
        """Seconds of frame time since the first frame, never going back (a looping file, a clock step): the scheduler's clock."""
        return self.continuity.clock

    @property
    def run(self) -> int:
        return self.continuity.run

    @property
    def position(self) -> np.ndarray:
        return self.floor.position

    @property
    def ignore(self) -> PrivacyMask | None:
        """The privacy sectors with ignore = true: the people inside are not tracked at all (None without one)."""
        return self.detection.unwanted.ignore

    @property
    def detections_ignored(self) -> int:
        return self.detection.unwanted.ignored

    @property
    def detections_above(self) -> int:
        """Detections centred above detection.max_pitch_deg in the world."""
        return self.detection.unwanted.above

    def set_position(self, position: np.ndarray) -> None:
        """The camera's position in the world (x forward, y left, metres) from now on. The first one moves the world's
        origin, so the floor filters start afresh rather than see everyone jump."""
        self.floor.set_position(position)

    def discontinuity(self, size: tuple[int, int], timestamp: float) -> str:
        """Why the frame of ``size`` at ``timestamp`` cannot continue the previous one ("" when it can): its time went
        back, more than ``tracker.max_age`` frames' time passed, or its size changed (``RunContinuity.discontinuity``)."""
        return self.continuity.discontinuity(size, timestamp)

    def new_run(self) -> None:
        """End every track and begin a new run: a fresh tracker (ids go on from the last run's, so an id never
        names two people), no detection in flight applied, no camera rotation measured across the jump. The tile
        scheduler stays: its ages are on the pipeline's clock, which never goes back, so every tile is still
        scanned within its period."""
        self.continuity.next_run()
        self.in_flight.forget()
        self.motion.reset()
        self.floor.reset()

    def _begin_frame(self, size: tuple[int, int], timestamp: float) -> tuple[Tracker, str]:
        """The tracker for this frame, after a new run where the input jumped, and why it did ("" when not)."""
        reason = self.discontinuity(size, timestamp)
        if reason:
            self.new_run()
        tracker, resized = self.continuity.tracker_for(size)
        if resized:
            self.in_flight.forget()  # a job for the old frame size has nothing to apply to
            self.planner.rebuild(size, self.frame_interval)
        self.continuity.advance(timestamp)
        return tracker, reason

    def _plan(self, tracker: Tracker) -> tuple[int, ...] | None:
        """The tiles the detection of this frame takes (None: no scheduler, all of them)."""
        return self.planner.plan(tracker, self.continuity.size, self.clock, self.frame_interval)

    def tile_ages(self) -> list[float | None]:
        """Seconds (frame time) since each tile was last detected; [] without a scheduler."""
        return self.planner.ages(self.clock)

    # -- every frame, detection elsewhere (the real-time loop's async mode) --------------------------
    def track(
        self,
        image: np.ndarray,
        index: int,
        timestamp: float,
        external: np.ndarray | None = None,
        start_detection: bool = False,
        ego: EgoMotion | None = None,
    ) -> tuple[TrackedFrame, DetectionJob | None]:
        """Track one frame on the prediction alone; with ``start_detection``, also a job for the detection worker.

        The job carries a copy of the tracks as they are now (after the
        camera's rotation, before the prediction). Only one job is in flight:
        starting one forgets an earlier one whose result has not been applied.
        ``ego``: the camera's motion recorded for this frame (a replay), instead of estimating it.
        """
        h, w = image.shape[:2]
        times = FrameTimes()
        tracker, reason = self._begin_frame((w, h), timestamp)
        t0 = time.perf_counter()
        ego = follow_camera(self.motion, tracker, image, self.frame_interval, external, ego)
        job = None
        if start_detection:
            job = DetectionJob(
                index, timestamp, image, copy.deepcopy(tracker), self._plan(tracker), self.run, self.motion.orientation.copy(), self.clock
            )
            self.in_flight.start(index)
        elif self.in_flight.frame is not None:
            self.in_flight.carry(ego.rotation if turned(ego) else None)
        tracker.predict(detection_follows=False)
        reports = self.reports(tracker, w, h)
        times.track_ms = (time.perf_counter() - t0) * 1e3
        frame = TrackedFrame(
            index,
            timestamp,
            (w, h),
            reports,
            Detections.empty(),
            times,
            detected=False,
            ego=ego,
            run=self.run,
            new_run=reason,
            position=(float(self.position[0]), float(self.position[1])),
            job_started=job is not None,
        )
        applied = self.in_flight.take_applied()
        if applied is not None:
            frame.inputs, frame.inputs_frame = applied.inputs, applied.index
        return frame, job

    def run_detection(self, job: DetectionJob, inputs: TrackerInputs | None = None) -> DetectionResult:
        """Detect, embed and update on the job's own copy of the tracks (the worker's thread; the live tracks are not touched);
        ``inputs``: the update a recording kept for the job's frame, made instead of detecting (a replay)."""
        used, times = self.detection.detect_and_update(
            job.tracker, job.image, job.index, self.scheduler, job.tiles, job.orientation, job.clock, inputs
        )
        return DetectionResult(job.index, job.tracker, used.detections, times, job.tiles, job.run, used)

    def apply_detection(self, result: DetectionResult) -> int | None:
        """Make ``result``'s tracks the live ones, carried through the frames since its own; returns how many frames late it was.

        The frames between were tracked on the prediction alone, so replaying
        their camera rotations and predictions onto the updated copy gives the
        tracks an on-time update would have given. None: the result is not for
        the job in flight (superseded, or the frame size changed) and is dropped.
        """
        if result.index != self.in_flight.frame or result.run != self.run or self.continuity.size is None:
            self.detection_unused(result)
            return None
        self.continuity.tracker, lag = self.in_flight.catch_up(result)
        self.planner.done(result.tiles, self.clock, result.times)  # in use from now: that is its age's start
        return lag

    def detection_unused(self, result: DetectionResult) -> None:
        """``result`` is not applied (too late, superseded): what its call cost still sets the tiles per call, so a
        machine too slow for a first call on every tile takes fewer next time."""
        self.planner.unused(result.tiles, result.times)

    def process(
        self,
        image: np.ndarray,
        index: int,
        timestamp: float,
        detect: bool = True,
        external: np.ndarray | None = None,
        ego: EgoMotion | None = None,
        inputs: TrackerInputs | None = None,
    ) -> TrackedFrame:
        """Track one frame.

        The tracks are first carried through the camera's rotation since the
        previous frame (``external``: the camera's orientation from a pushed
        heading, used instead of the image estimate). ``detect=False`` runs no
        detector and carries the tracks on their Kalman prediction (the
        real-time loop's way to stay within its budget). A replay gives what a
        recording kept of the frame: the camera's motion ``ego`` and the
        update's ``inputs``, used instead of estimating and detecting.
        """
        if not detect:
            return self.track(image, index, timestamp, external, ego=ego)[0]
        h, w = image.shape[:2]
        tracker, reason = self._begin_frame((w, h), timestamp)
        t_ego = time.perf_counter()
        ego = follow_camera(self.motion, tracker, image, self.frame_interval, external, ego)
        ego_ms = (time.perf_counter() - t_ego) * 1e3
        tiles = self._plan(tracker)
        used, times = self.detection.detect_and_update(tracker, image, index, self.scheduler, tiles, time_s=self.clock, given=inputs)
        dets = used.detections
        self.planner.done(tiles, self.clock, times)
        t0 = time.perf_counter()
        reports = self.reports(tracker, w, h)
        times.track_ms += (time.perf_counter() - t0) * 1e3 + ego_ms
        position = (float(self.position[0]), float(self.position[1]))
        frame = TrackedFrame(index, timestamp, (w, h), reports, dets, times, ego=ego, run=self.run, new_run=reason, position=position)
        frame.inputs, frame.inputs_frame = used, index
        return frame

    def reports(self, tracker: Tracker, w: int, h: int) -> list[TrackReport]:
        """What clients see of ``tracker``'s confirmed tracks in a ``w`` x ``h`` panorama."""
        return track_reports(tracker, w, h, self.motion, self.floor, self.frame_interval)

    def close(self) -> None:
        self.detection.close()
