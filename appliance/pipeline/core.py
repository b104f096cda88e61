"""One frame in, tracks out: detection, re-id embedding where needed, DeepSORT on the cylinder.

The stage between the parts (camera frames, vision, tracking) and their users
(the real-time service, the command line, the benchmarks): it wires a
detector, an embedder and a tracker from the config, and says what clients see
of each track (``TrackReport``).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from pydantic import Field

from .. import geometry
from ..charts import SphereBoxes, chart_centres, chart_velocity_to_panorama, direction_angles, directions_to_angles
from ..config import ApplianceConfig, TrackerConfig, with_overrides
from ..places.ground import FloorTracks, Ground
from ..places.privacy import PrivacyMask
from ..rotation import matrix_to_ypr, pixels_to_vectors
from ..tracking import Footprint, KalmanFilter, Tracker
from ..vision.detections import Detections, Detector, TileSelecting
from ..vision.factory import build_detector
from ..vision.reid import ReidEmbedder, build_embedder
from ..vision.schedule import TileScheduler
from .ego import CameraMotion, EgoMotion


@dataclass
class TrackReport:
    """What clients see of one track in one frame, in input-frame pixels and degrees: the API's schema of a track
    (``/tracks``, the WebSocket, MQTT and ``track --jsonl`` all send ``as_dict``)."""

    id: int
    box: Annotated[list[float], Field(description="x, y, w, h in panorama pixels; x in [0, W), x + w > W across the seam")]
    yaw: Annotated[float, Field(description="degrees, -180..180, of the box center in the current frame: where to point a camera now")]
    pitch: Annotated[float, Field(description="degrees, -90..90, of the box center in the current frame")]
    world_yaw: Annotated[float, Field(description="degrees, relative to the heading at start (or to the pushed heading)")]
    world_pitch: float
    width_deg: float
    height_deg: float
    yaw_rate: Annotated[float, Field(description="the person's own motion, degrees per second (frame timestamps)")]
    pitch_rate: Annotated[float, Field(description="degrees per second")]
    age: Annotated[int, Field(description="frames since the track started")]
    last_seen: Annotated[int, Field(description="source frame index (from 0) of its last detection")]
    confidence: float
    seam_crossings: int
    ground: Annotated[Ground | None, Field(description="where the person stands; null without mount.height_m or a usable box")] = None
    zones: Annotated[dict[str, float], Field(description="the zones the person is in: seconds since they entered each")] = field(
        default_factory=dict
    )

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["ground"] = None if self.ground is None else self.ground.as_dict()
        d["zones"] = {k: round(v, 2) for k, v in self.zones.items()}
        return d


@dataclass
class FrameTimes:
    detect_ms: float = 0.0
    reid_ms: float = 0.0
    track_ms: float = 0.0
    crops: int = 0  # re-id crops embedded this frame

    @property
    def total_ms(self) -> float:
        return self.detect_ms + self.reid_ms + self.track_ms


@dataclass
class TrackerInputs:
    """What one tracker update was given, the stages before it done: enough to make the same update again.

    ``detections``: the boxes after the privacy and pitch filters (M of them);
    ``features``: (M, D) float32 re-id embeddings, NaN rows where none was
    made (None: no embedder, or no detection); ``footprint``: the part of the
    panorama a partial detection looked at (None: all of it).
    """

    detections: Detections
    features: np.ndarray | None = None
    footprint: Footprint | None = None


@dataclass
class TrackedFrame:
    index: int
    timestamp: float
    size: tuple[int, int]
    tracks: list[TrackReport]
    detections: Detections
    times: FrameTimes = field(default_factory=FrameTimes)
    detected: bool = True
    ego: EgoMotion = field(default_factory=EgoMotion)
    #: the continuous stretch of input this frame belongs to (from 1); a new one begins at a discontinuity
    run: int = 1
    #: why a new run began at this frame ("" when it did not)
    new_run: str = ""
    #: the camera's position in the world (x forward, y left, metres): pushed, else the origin
    position: tuple[float, float] = (0.0, 0.0)
    #: the tracker update applied at this frame (a recording keeps it to replay), made on frame ``inputs_frame``:
    #: this one inline, an earlier one for a detection job's result
    inputs: TrackerInputs | None = None
    inputs_frame: int | None = None
    #: a detection job was started at this frame (``track`` with ``start_detection``)
    job_started: bool = False


@dataclass
class DetectionJob:
    """One frame handed to the detection worker, with a copy of the tracks as they were at that frame.

    ``tracker`` was copied after the camera's rotation was applied and before
    the frame's Kalman prediction: what an on-time update would have started from.
    """

    index: int
    timestamp: float
    image: np.ndarray
    tracker: Tracker
    #: the tiles to detect (the scheduler's plan); None: all, no scheduler
    tiles: tuple[int, ...] | None = None
    run: int = 1  # the pipeline's run when the job was made: a result from an earlier run has nothing to apply to
    #: the camera's world orientation at the frame (3, 3): where its privacy sectors with ignore = true lie
    orientation: np.ndarray | None = None
    #: the pipeline's clock at the frame (seconds): the time its update is made at; None: the tracker's frame count
    clock: float | None = None


@dataclass
class DetectionResult:
    """A job done: the copied tracker, predicted and updated with its frame's detections."""

    index: int
    tracker: Tracker
    detections: Detections
    times: FrameTimes
    tiles: tuple[int, ...] | None = None
    run: int = 1
    inputs: TrackerInputs | None = None


def config_for_mode(cfg: ApplianceConfig, mode: str | None) -> ApplianceConfig:
    """``proposed``: sections and the cylinder; ``baseline``: the whole band and plain DeepSORT."""
    if mode is None:
        return cfg
    return with_overrides(cfg, detection={"mode": mode}, tracker={"cylinder": mode == "proposed"})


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


#: the share of a frame's time a detector call may fill where ``tiles_per_call`` is 0: the rest is the margin for the
#: calls' jitter and the frame's own work, so that the detection worker, which takes a frame only when idle, is idle
#: again by the next one
TILE_BUDGET_SHARE = 0.8


class Pipeline:
    """Detector, embedder and tracker for one stream; ``process`` takes one frame."""

    def __init__(
        self, cfg: ApplianceConfig, detector: Detector | None = None, embedder: ReidEmbedder | None | str = "auto", fps: float = 30.0
    ):
        self.cfg = cfg
        self.detector: Detector = detector or build_detector(cfg)
        self.embedder: ReidEmbedder | None = build_embedder(cfg) if embedder == "auto" else embedder  # type: ignore[assignment]
        self.fps = fps
        self.cylinder = cfg.tracker.cylinder
        # The camera's rotation is carried on the cylinder only (the plain baseline knows no wrap-around).
        self.motion = CameraMotion(cfg.ego if self.cylinder else cfg.ego.model_copy(update={"enabled": False}))
        self._tracker: Tracker | None = None
        self._size: tuple[int, int] | None = None
        self._last_timestamp: float | None = None
        # seconds between processed frames, from their timestamps (fps 0 or None, a source that does not say: 1/30 until then)
        self.frame_interval = 1.0 / (fps or 30.0)
        # Seconds of frame time since the first frame, never going back (a looping file, a clock step): the scheduler's clock.
        self.clock = 0.0
        self._interval_measured = False
        # Delayed measurements: the camera rotations applied since the frame of the job in flight
        # (None where there was none), replayed onto that job's result when it comes back.
        self._replay_from: int | None = None
        self._replay: list[np.ndarray | None] = []
        # Which tiles (sections and views) each detection takes (a tile-selecting detector only); built with the tracker.
        self.scheduler: TileScheduler | None = None
        # What one detector call cost, seconds, from its tiles and its stages' times: the tile count follows it
        # (tiles_per_call 0). The wall clock's by default; a model of a detector's cost makes a run repeatable.
        self.call_cost_s = wall_clock_cost_s
        # A continuous stretch of input; a loop, a long gap or a new frame size begins the next (see _begin_frame).
        self.run = 1
        # Where people stand, with the lens's height known; the camera's position in the world (pushed, else the origin).
        self.floor = FloorTracks(cfg.ground, cfg.mount.height_m) if cfg.mount.height_m > 0 else None
        self.position = np.zeros(2)
        self._position_pushed = False
        # Privacy sectors with ignore = true: the people inside are not tracked at all (the neighbour's window).
        self.ignore = PrivacyMask(cfg.privacy) if any(s.ignore for s in cfg.privacy.sectors) else None
        self.detections_ignored = 0
        self.detections_above = 0  # centred above detection.max_pitch_deg in the world
        # The result apply_detection made the live tracks, until the next frame's TrackedFrame says so.
        self._applied: DetectionResult | None = None

    @property
    def tracker(self) -> Tracker | None:
        return self._tracker

    def set_position(self, position: np.ndarray) -> None:
        """The camera's position in the world (x forward, y left, metres) from now on. The first one moves the world's
        origin, so the floor filters start afresh rather than see everyone jump."""
        if not self._position_pushed and self.floor is not None:
            self.floor.reset()
        self._position_pushed = True
        self.position = np.asarray(position, dtype=np.float64).reshape(2)

    def _tracker_for(self, size: tuple[int, int]) -> Tracker:
        if self._tracker is None or self._size != size:
            first_id = self._tracker.next_id if self._tracker is not None else 1
            self._size = size
            self._tracker = build_tracker(self.cfg.tracker, float(size[0]) if self.cylinder else None, float(size[1]), first_id)
            self._replay_from = None  # a job for the old frame size has nothing to apply to
            self.scheduler = self._build_scheduler(size)
        return self._tracker

    def discontinuity(self, size: tuple[int, int], timestamp: float) -> str:
        """Why the frame of ``size`` at ``timestamp`` cannot continue the previous one ("" when it can): its time went
        back (a file that starts over, a clock step), more than ``tracker.max_age`` frames' time passed (a camera
        back after an absence longer than any track survives), or its size changed."""
        if self._tracker is None or self._last_timestamp is None:
            return ""
        if self._size is not None and size != self._size:
            return f"the frame size changed from {self._size[0]}x{self._size[1]} to {size[0]}x{size[1]}"
        dt = timestamp - self._last_timestamp
        if dt < 0.0:
            return "the input went back in time (a file that starts over)"
        gap = self.cfg.tracker.max_age * self.frame_interval
        if dt > gap and self._interval_measured:  # a slow source's first interval is its rate, not a gap
            return f"{dt:.1f} s without frames (tracks survive {gap:.1f} s)"
        return ""

    def new_run(self) -> None:
        """End every track and begin a new run: a fresh tracker (ids go on from the last run's, so an id never
        names two people), no detection in flight applied, no camera rotation measured across the jump. The tile
        scheduler stays: its ages are on the pipeline's clock, which never goes back, so every tile is still
        scanned within its period."""
        if self._tracker is not None:
            self._tracker = build_tracker(
                self.cfg.tracker, self._tracker.width, self._size[1] if self._size else None, first_id=self._tracker.next_id
            )
        self._replay_from, self._replay = None, []
        self._last_timestamp = None
        self.motion.reset()
        if self.floor is not None:
            self.floor.reset()
        self.run += 1

    def _begin_frame(self, size: tuple[int, int], timestamp: float) -> tuple[Tracker, str]:
        """The tracker for this frame, after a new run where the input jumped, and why it did ("" when not)."""
        reason = self.discontinuity(size, timestamp)
        if reason:
            self.new_run()
        tracker = self._tracker_for(size)
        self._frame_interval(timestamp)
        return tracker, reason

    def _build_scheduler(self, size: tuple[int, int]) -> TileScheduler | None:
        if not isinstance(self.detector, TileSelecting) or not self.cylinder:
            return None
        n, dc = self.detector.tile_count(*size), self.cfg.detection
        per_call = dc.tiles_per_call_for(n)  # tiles_per_call, or where it is 0 the coverage's floor share
        budget = None if dc.tiles_per_call else self._tile_budget_s()  # 0: as many as fit into a frame's time
        return TileScheduler(n, per_call=per_call, budget_s=budget, scan_period_s=dc.scan_period_s, track_period_s=dc.track_period_s)

    def _tile_budget_s(self) -> float:
        """The seconds one detector call (detection, re-id and the update) may take where ``tiles_per_call`` is 0:
        ``TILE_BUDGET_SHARE`` of a frame's time, measured from the timestamps; unbounded (every tile on every call) for
        a source that does not say its rate (``fps`` 0 or None)."""
        return TILE_BUDGET_SHARE * self.frame_interval if self.fps else float("inf")

    def _plan(self, tracker: Tracker) -> tuple[int, ...] | None:
        """The tiles the detection of this frame takes (None: no scheduler, all of them)."""
        if self.scheduler is None or self._size is None:
            return None
        occupied: dict[int, float] = {}
        if tracker.tracks and isinstance(self.detector, TileSelecting):
            owners = self.detector.tiles_of(tracker.directions(), *self._size)
            # a tile's claim: its tracks, each counted more the less sure its position (std of x over the box width)
            for t, k in zip(tracker.tracks, owners):
                box_w = max(float(t.mean[2] * t.mean[3]), 1.0)
                occupied[int(k)] = occupied.get(int(k), 0.0) + 1.0 + float(np.sqrt(max(t.cov[0, 0], 0.0))) / box_w
        if self.scheduler.budget_s is not None:  # the frame's time as measured now
            self.scheduler.budget_s = self._tile_budget_s()
        return self.scheduler.plan(self.clock, occupied).tiles

    def tile_ages(self) -> list[float | None]:
        """Seconds (frame time) since each tile was last detected; [] without a scheduler."""
        if self.scheduler is None:
            return []
        return self.scheduler.ages(self.clock)

    def _frame_interval(self, timestamp: float) -> float:
        """Seconds since the previous processed frame, smoothed: what turns per-step velocities into rates."""
        if self._last_timestamp is not None:
            dt = timestamp - self._last_timestamp
            if 0.0 < dt < 10.0:  # a file that starts over, or a clock step, says nothing about the rate
                self.frame_interval = dt if not self._interval_measured else self.frame_interval + 0.2 * (dt - self.frame_interval)
                self._interval_measured = True
                self.clock += dt
            else:
                self.clock += self.frame_interval
        self._last_timestamp = timestamp
        return self.frame_interval

    def _follow_camera(self, tracker: Tracker, image: np.ndarray, external: np.ndarray | None, given: EgoMotion | None = None) -> EgoMotion:
        """Estimate the camera's rotation since the last frame and carry every track through it (before predict);
        ``given``: the motion a recording kept for this frame, used instead of estimating (with ego on only)."""
        h, w = image.shape[:2]
        if not self.motion.cfg.enabled:
            return self.motion.update(image, self.frame_interval)
        if given is not None:
            m = self.motion  # the state the estimate would have left, which the reports and jobs read
            m.orientation, m.uncertainty_deg, m.last = np.array(given.orientation, dtype=np.float64), given.uncertainty_deg, given
            if tracker.tracks and _turned(given):
                tracker.rotate(given.rotation)
            return given
        people = None
        if tracker.tracks:  # where the people were: points on them move on their own; a margin for their motion
            people = tracker.panorama_boxes()
            people[:, 0] -= 0.1 * people[:, 2]
            people[:, 1] -= 0.1 * people[:, 3]
            people[:, 2:] *= 1.2
            people[:, 0] = np.mod(people[:, 0], w)
        ego = self.motion.update(image, self.frame_interval, people, external)
        if tracker.tracks and _turned(ego):
            tracker.rotate(ego.rotation)
        return ego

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
        ego = self._follow_camera(tracker, image, external, ego)
        job = None
        if start_detection:
            job = DetectionJob(
                index, timestamp, image, copy.deepcopy(tracker), self._plan(tracker), self.run, self.motion.orientation.copy(), self.clock
            )
            self._replay_from, self._replay = index, []
        elif self._replay_from is not None:
            self._replay.append(ego.rotation if _turned(ego) else None)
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
        applied, self._applied = self._applied, None
        if applied is not None:
            frame.inputs, frame.inputs_frame = applied.inputs, applied.index
        return frame, job

    def run_detection(self, job: DetectionJob, inputs: TrackerInputs | None = None) -> DetectionResult:
        """Detect, embed and update on the job's own copy of the tracks (the worker's thread; the live tracks are not touched);
        ``inputs``: the update a recording kept for the job's frame, made instead of detecting (a replay)."""
        used, times = self._detect_and_update(job.tracker, job.image, job.index, job.tiles, job.orientation, job.clock, inputs)
        return DetectionResult(job.index, job.tracker, used.detections, times, job.tiles, job.run, used)

    def _detect_and_update(
        self,
        tracker: Tracker,
        image: np.ndarray,
        index: int,
        tiles: tuple[int, ...] | None = None,
        orientation: np.ndarray | None = None,
        time_s: float | None = None,
        given: TrackerInputs | None = None,
    ) -> tuple[TrackerInputs, FrameTimes]:
        """One frame's detection (of ``tiles`` only, where given), the prediction, re-id where needed and the
        update of ``tracker`` at the frame's time ``time_s`` (the pipeline's clock then); what the update was given
        and the stages' times. ``given``: a recorded update, made again without detecting or embedding."""
        if given is not None:
            t0 = time.perf_counter()
            tracker.predict(footprint=given.footprint)
            self._update(tracker, given, index, time_s)
            return given, FrameTimes(track_ms=(time.perf_counter() - t0) * 1e3)
        times = FrameTimes()
        t0 = time.perf_counter()
        footprint = None
        partial = tiles is not None and self.scheduler is not None and len(tiles) < self.scheduler.n_tiles
        if partial and tiles is not None and isinstance(self.detector, TileSelecting):
            dets = self.detector.detect(image, tiles)
            h, w = image.shape[:2]
            seen, kept = self.detector.footprint_of(tracker.directions(), tiles, w, h) if tracker.tracks else (np.zeros(0, bool),) * 2
            footprint = Footprint(seen, kept)
        else:
            dets = self.detector.detect(image)
        if (self.ignore is not None or self.cfg.detection.max_pitch_deg < 90.0) and len(dets):
            dets = self._drop_unwanted(
                dets, image.shape[1], image.shape[0], self.motion.orientation if orientation is None else orientation
            )
        t1 = time.perf_counter()
        tracker.predict(footprint=footprint)
        features = None
        if self.embedder is not None and len(dets):
            need = tracker.needs_embedding(dets.boxes, self.cfg.reid.max_crops_per_frame, dets.sphere, time_s=time_s)
            features = np.full((len(dets), self.embedder.dim), np.nan, np.float32)
            if need.any():
                sphere = None if dets.sphere is None else dets.sphere.take(need)
                features[need] = self.embedder.embed(image, dets.boxes[need], cylinder=self.cylinder, sphere=sphere)
            times.crops = int(need.sum())
        t2 = time.perf_counter()
        used = TrackerInputs(dets, features, footprint)
        self._update(tracker, used, index, time_s)
        times.detect_ms, times.reid_ms, times.track_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3, (time.perf_counter() - t2) * 1e3
        return used, times

    def _update(self, tracker: Tracker, inputs: TrackerInputs, index: int, time_s: float | None) -> None:
        dets = inputs.detections
        # the tiles are the band's sections, then the views: a view's box starts a track that must prove itself longer
        from_view = dets.tiles >= self.cfg.detection.sections if len(dets.tiles) == len(dets) else None
        tracker.update(
            dets.boxes,
            dets.scores,
            inputs.features,
            frame_index=index,
            footprint=inputs.footprint,
            sphere=dets.sphere,
            from_view=from_view,
            time_s=time_s,
        )

    def _drop_unwanted(self, dets: Detections, w: int, h: int, orientation: np.ndarray) -> Detections:
        """``dets`` less the boxes centred in a privacy sector with ignore = true (nobody there is ever tracked) and
        those centred above ``detection.max_pitch_deg`` in the world (the camera's ``orientation`` (3, 3) turns them)."""
        sphere = dets.sphere if dets.sphere is not None else SphereBoxes.from_panorama(dets.boxes, w, h)
        keep = np.ones(len(dets), dtype=bool)
        if self.ignore is not None:
            yaw, pitch = directions_to_angles(sphere.centres)
            ignored = self.ignore.ignored(yaw, pitch, orientation)
            self.detections_ignored += int(ignored.sum())
            keep &= ~ignored
        if self.cfg.detection.max_pitch_deg < 90.0:
            world_up = (sphere.centres @ np.asarray(orientation, dtype=np.float64).T)[:, 1]
            above = keep & (np.degrees(np.arcsin(np.clip(world_up, -1.0, 1.0))) > self.cfg.detection.max_pitch_deg)
            self.detections_above += int(above.sum())
            keep &= ~above
        if keep.all():
            return dets
        tiles = dets.tiles[keep] if len(dets.tiles) == len(keep) else dets.tiles
        return Detections(dets.boxes[keep], dets.scores[keep], tiles, None if dets.sphere is None else dets.sphere.take(keep))

    def apply_detection(self, result: DetectionResult) -> int | None:
        """Make ``result``'s tracks the live ones, carried through the frames since its own; returns how many frames late it was.

        The frames between were tracked on the prediction alone, so replaying
        their camera rotations and predictions onto the updated copy gives the
        tracks an on-time update would have given. None: the result is not for
        the job in flight (superseded, or the frame size changed) and is dropped.
        """
        if result.index != self._replay_from or result.run != self.run or self._size is None:
            self.detection_unused(result)
            return None
        tracker = result.tracker
        for rotation in self._replay:
            if rotation is not None and tracker.tracks:
                tracker.rotate(rotation)
            tracker.predict(detection_follows=False)
        lag = len(self._replay)
        self._tracker, self._replay_from, self._replay = tracker, None, []
        self._applied = result
        if self.scheduler is not None and result.tiles is not None:
            # in use from now: that is its age's start
            self.scheduler.done(result.tiles, self.clock, cost_s=self.call_cost_s(result.tiles, result.times))
        return lag

    def detection_unused(self, result: DetectionResult) -> None:
        """``result`` is not applied (too late, superseded): what its call cost still sets the tiles per call, so a
        machine too slow for a first call on every tile takes fewer next time."""
        if self.scheduler is not None and result.tiles:
            self.scheduler.measured(len(result.tiles), self.call_cost_s(result.tiles, result.times))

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
        ego = self._follow_camera(tracker, image, external, ego)
        ego_ms = (time.perf_counter() - t_ego) * 1e3
        tiles = self._plan(tracker)
        used, times = self._detect_and_update(tracker, image, index, tiles, time_s=self.clock, given=inputs)
        dets = used.detections
        if self.scheduler is not None and tiles is not None:
            self.scheduler.done(tiles, self.clock, cost_s=self.call_cost_s(tiles, times))
        t0 = time.perf_counter()
        reports = self.reports(tracker, w, h)
        times.track_ms += (time.perf_counter() - t0) * 1e3 + ego_ms
        position = (float(self.position[0]), float(self.position[1]))
        frame = TrackedFrame(index, timestamp, (w, h), reports, dets, times, ego=ego, run=self.run, new_run=reason, position=position)
        frame.inputs, frame.inputs_frame = used, index
        return frame

    def reports(self, tracker: Tracker, w: int, h: int) -> list[TrackReport]:
        """What clients see of ``tracker``'s confirmed tracks in a ``w`` x ``h`` panorama."""
        out = []
        per_second = 1.0 / self.frame_interval  # Kalman velocities are per processed frame
        heading = matrix_to_ypr(self.motion.orientation)[0]
        if self.floor is not None:
            self.floor.forget({t.track_id for t in tracker.tracks})
        for t in tracker.output_tracks():
            box = geometry.clip_boxes(tracker.panorama_box(t)[None], w, h, cylinder=bool(tracker.width))[0]
            if t.chart is None:
                ((yaw, pitch),) = geometry.box_center_angles(box[None], w, h)
                ((wd, hd),) = geometry.box_angular_size(box[None], w, h)
                vx, vy = t.velocity()
            else:  # in a chart: its centre's direction, its size in arc, its motion as the panorama sees it
                yaw, pitch = direction_angles(chart_centres(t.mean[None, :2], t.chart[None], w, h)[0])
                wd, hd = float(t.mean[2] * t.mean[3]) * 360.0 / w, float(t.mean[3]) * 180.0 / h
                vx, vy = chart_velocity_to_panorama(t.mean, t.chart, w, h)
            world_yaw, world_pitch = self.motion.world_bearings(yaw, pitch)
            ground = None
            if self.floor is not None:
                ground = self._ground(t.track_id, int(t.last_seen), box, t.chart is None, yaw, pitch, hd, float(world_yaw), w, h, heading)
            out.append(
                TrackReport(
                    id=t.track_id,
                    box=[float(v) for v in box],
                    yaw=float(yaw),
                    pitch=float(pitch),
                    world_yaw=float(world_yaw),
                    world_pitch=float(world_pitch),
                    width_deg=float(wd),
                    height_deg=float(hd),
                    yaw_rate=float(vx * 360.0 / w * per_second),
                    pitch_rate=float(-vy * 180.0 / h * per_second),
                    age=int(t.age),
                    last_seen=int(t.last_seen),
                    confidence=float(t.score),
                    seam_crossings=int(t.seam_crossings),
                    ground=ground,
                )
            )
        return out

    def _ground(
        self,
        track_id: int,
        last_seen: int,
        box: np.ndarray,
        in_panorama: bool,
        yaw,
        pitch,
        height_deg,
        world_yaw: float,
        w: int,
        h: int,
        heading: float,
    ) -> Ground | None:
        """Where one track stands: its box's lowest and highest directions (the box's bottom and top centre in the
        panorama; along the meridian through a chart track's centre) turned into the world, then the floor filter."""
        assert self.floor is not None
        if in_panorama:
            cx = box[0] + box[2] / 2.0
            ends = pixels_to_vectors(np.array([cx, cx]), np.array([box[1] + box[3], box[1]]), w, h).reshape(2, 3)
            bottom_pitch, top_pitch_cam = 90.0 - (box[1] + box[3]) / h * 180.0, 90.0 - box[1] / h * 180.0
        else:
            ends = np.stack([_direction(yaw, max(pitch - height_deg / 2.0, -90.0)), _direction(yaw, min(pitch + height_deg / 2.0, 90.0))])
            bottom_pitch, top_pitch_cam = pitch - height_deg / 2.0, pitch + height_deg / 2.0
        world = ends @ self.motion.orientation.T
        foot_pitch, top_pitch = np.degrees(np.arcsin(np.clip(world[:, 1], -1.0, 1.0)))
        dc = self.cfg.detection
        # a box that ends at the detection band's edge was cut there: its bottom is not the feet, its top not the head
        # (with "below" or "sphere" the views find the rest of the person as a box of its own)
        feet_cut = abs(bottom_pitch - dc.band_pitch_bottom) <= 1.0
        head_cut = abs(top_pitch_cam - dc.band_pitch_top) <= 1.0
        return self.floor.step(
            track_id,
            last_seen,
            float(foot_pitch),
            float(top_pitch),
            world_yaw,
            feet_cut,
            head_cut,
            self.frame_interval,
            self.position,
            heading,
        )

    def close(self) -> None:
        self.detector.close()
        if self.embedder is not None:
            self.embedder.close()


def wall_clock_cost_s(tiles: tuple[int, ...], times: FrameTimes) -> float:
    """What a detector call on ``tiles`` cost: its wall-clock time, detection, re-id and the update (``Pipeline.call_cost_s``)."""
    return times.total_ms / 1e3


def _direction(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    y, p = np.radians(yaw_deg), np.radians(pitch_deg)
    return np.array([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)])


def _turned(ego: EgoMotion) -> bool:
    """Whether the tracks are carried through this frame's camera rotation."""
    return ego.source != "off" and not np.allclose(ego.rotation, np.eye(3))
