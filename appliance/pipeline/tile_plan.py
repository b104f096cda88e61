"""Which tiles (sections and views) each detection takes, for a tile-selecting detector on the cylinder: the
scheduler, its plan for a frame from where the tracks are, and what each detector call cost."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..config import ApplianceConfig
from ..tracking import Tracker
from ..vision.detections import Detector, TileSelecting
from ..vision.schedule import TileScheduler
from .frames import FrameTimes

#: the share of a frame's time a detector call may fill where ``tiles_per_call`` is 0: the rest is the margin for the
#: calls' jitter and the frame's own work, so that the detection worker, which takes a frame only when idle, is idle
#: again by the next one
TILE_BUDGET_SHARE = 0.8

#: what a detector call on some tiles cost, seconds, from the call's stages' times
CallCost = Callable[[tuple[int, ...], FrameTimes], float]


def wall_clock_cost_s(tiles: tuple[int, ...], times: FrameTimes) -> float:
    """What a detector call on ``tiles`` cost: its wall-clock time, detection, re-id and the update (``Pipeline.call_cost_s``)."""
    return times.total_ms / 1e3


class TilePlanner:
    """The tile plan of one stream: ``scheduler`` (None: not a tile-selecting detector on the cylinder, or no frame
    yet), built afresh for each frame size, and ``call_cost_s``, what one detector call cost, seconds, from its tiles
    and its stages' times: the tile count follows it (tiles_per_call 0). The wall clock's by default; a model of a
    detector's cost makes a run repeatable."""

    def __init__(self, cfg: ApplianceConfig, detector: Detector, fps: float | None):
        self.cfg = cfg
        self.detector = detector
        self.fps = fps
        self.scheduler: TileScheduler | None = None
        self.call_cost_s: CallCost = wall_clock_cost_s

    def budget_s(self, frame_interval: float) -> float:
        """The seconds one detector call (detection, re-id and the update) may take where ``tiles_per_call`` is 0:
        ``TILE_BUDGET_SHARE`` of a frame's time, measured from the timestamps; unbounded (every tile on every call) for
        a source that does not say its rate (``fps`` 0 or None)."""
        return TILE_BUDGET_SHARE * frame_interval if self.fps else float("inf")

    def rebuild(self, size: tuple[int, int], frame_interval: float) -> None:
        """A scheduler for frames of ``size``: every tile due."""
        self.scheduler = self._build_scheduler(size, frame_interval)

    def _build_scheduler(self, size: tuple[int, int], frame_interval: float) -> TileScheduler | None:
        if not isinstance(self.detector, TileSelecting) or not self.cfg.tracker.cylinder:
            return None
        n, dc = self.detector.tile_count(*size), self.cfg.detection
        per_call = dc.tiles_per_call_for(n)  # tiles_per_call, or where it is 0 the coverage's floor share
        budget = None if dc.schedule.tiles_per_call else self.budget_s(frame_interval)  # 0: as many as fit into a frame's time
        return TileScheduler(
            n, per_call=per_call, budget_s=budget, scan_period_s=dc.schedule.scan_period_s, track_period_s=dc.schedule.track_period_s
        )

    def plan(self, tracker: Tracker, size: tuple[int, int] | None, clock: float, frame_interval: float) -> tuple[int, ...] | None:
        """The tiles the detection of the frame at ``clock`` takes, the tiles ``tracker``'s tracks are in claiming
        their share (None: no scheduler, all of them)."""
        if self.scheduler is None or size is None:
            return None
        occupied: dict[int, float] = {}
        if tracker.tracks and isinstance(self.detector, TileSelecting):
            owners = self.detector.tiles_of(tracker.directions(), *size)
            # a tile's claim: its tracks, each counted more the less sure its position (std of x over the box width)
            for t, k in zip(tracker.tracks, owners):
                box_w = max(float(t.mean[2] * t.mean[3]), 1.0)
                occupied[int(k)] = occupied.get(int(k), 0.0) + 1.0 + float(np.sqrt(max(t.cov[0, 0], 0.0))) / box_w
        if self.scheduler.budget_s is not None:  # the frame's time as measured now
            self.scheduler.budget_s = self.budget_s(frame_interval)
        return self.scheduler.plan(clock, occupied).tiles

    def done(self, tiles: tuple[int, ...] | None, clock: float, times: FrameTimes) -> None:
        """A detection of ``tiles`` is in use from ``clock`` on (their age's start), at the cost its ``times`` say."""
        if self.scheduler is not None and tiles is not None:
            self.scheduler.done(tiles, clock, cost_s=self.call_cost_s(tiles, times))

    def unused(self, tiles: tuple[int, ...] | None, times: FrameTimes) -> None:
        """A detection of ``tiles`` not applied (too late, superseded): what its call cost still sets the tiles per
        call, so a machine too slow for a first call on every tile takes fewer next time."""
        if self.scheduler is not None and tiles:
            self.scheduler.measured(len(tiles), self.call_cost_s(tiles, times))

    def ages(self, clock: float) -> list[float | None]:
        """Seconds (frame time) since each tile was last detected at ``clock``; [] without a scheduler."""
        if self.scheduler is None:
            return []
        return self.scheduler.ages(clock)
