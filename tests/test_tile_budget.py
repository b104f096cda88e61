"""The budget decides the tiles: with ``tiles_per_call = 0`` a call takes as many tiles as fit into a frame's time."""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest
from service_helpers import synthetic_factory
from test_schedule import adversarial

from appliance.camera.frames import Frame
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import red_detector
from appliance.pipeline import Pipeline
from appliance.pipeline.core import TILE_BUDGET_SHARE
from appliance.service.loop import Service
from appliance.vision.schedule import TileScheduler

N_BELOW = 20  # the band's six sections and the 14 views of "below"
SHARE = 8  # the coverage's floor share (config.DEFAULT_TILES_PER_CALL)
TILE_S = 0.008  # what one tile costs


def run_calls(sched: TileScheduler, fps: float, calls: int, tile_s=lambda k: TILE_S) -> list[int]:
    """One call per frame, ``1 / fps`` apart (or as soon as the previous one is done), each costing ``tile_s(k)``
    a tile it takes; the tiles each call took."""
    taken, free_at = [], 0.0
    for k in range(calls):
        start = max(k / fps, free_at)
        plan = sched.plan(start, {})
        taken.append(len(plan.tiles))
        free_at = start + tile_s(k) * len(plan.tiles)
        sched.done(plan.tiles, free_at)
    return taken


def adaptive(fps: float, n: int = N_BELOW, share: int = SHARE) -> TileScheduler:
    return TileScheduler(n, per_call=share, budget_s=1.0 / fps)


# -- the scheduler, on synthetic times -----------------------------------------------------------------------


def test_a_slow_camera_gets_every_tile_on_every_call():
    assert run_calls(adaptive(1.0), 1.0, 10) == [N_BELOW] * 10  # 1 s holds 125 tiles of 8 ms


def test_a_fast_camera_gets_the_floor_share():
    sched = adaptive(30.0)  # 33 ms holds 4 tiles of 8 ms: fewer than the share
    assert run_calls(sched, 30.0, 10) == [N_BELOW] + [SHARE] * 9  # the first call, no cost known yet, looks everywhere
    assert sched.tile_cost_s() == pytest.approx(TILE_S) and sched.tiles_now() == SHARE


def test_in_between_the_budget_decides():
    sched = adaptive(10.0)  # 100 ms holds 12 tiles of 8 ms
    assert run_calls(sched, 10.0, 10) == [N_BELOW] + [12] * 9
    assert sched.tiles_now() == 12


def test_a_positive_tiles_per_call_stays_fixed():
    fixed = TileScheduler(N_BELOW, per_call=5)  # no budget: the count it is given, whatever the calls cost
    assert run_calls(fixed, 1.0, 6) == [5] * 6
    assert run_calls(TileScheduler(N_BELOW, per_call=5), 30.0, 6, lambda k: 0.1) == [5] * 6
    assert fixed.budget_s is None and fixed.tiles_now() == 5


def test_a_slower_call_lowers_the_count_at_the_next_plan_and_a_faster_machine_raises_it():
    sched = adaptive(10.0)
    # 4 ms a tile: 25 would fit, all 20 are taken; one call at 10 ms a tile: 10 fit from the very next plan
    slow_at = 5
    taken = run_calls(sched, 10.0, 12, lambda k: 0.010 if k == slow_at else 0.004)
    assert taken[: slow_at + 1] == [N_BELOW] * (slow_at + 1)
    assert taken[slow_at + 1] == 10
    # the slow call is the costliest of the last four for four plans, then the count is back
    assert taken[slow_at + 1 : slow_at + 5] == [10] * 4 and taken[slow_at + 5 :] == [N_BELOW] * (12 - slow_at - 5)
    # a machine twice as slow from some call on: the count halves at the next plan and stays there
    sched = adaptive(10.0)
    taken = run_calls(sched, 10.0, 8, lambda k: 0.004 if k < 3 else 0.008)
    assert taken == [N_BELOW] * 4 + [12] * 4


def test_never_fewer_than_the_share_nor_more_than_every_tile():
    sched = adaptive(30.0)
    assert run_calls(sched, 30.0, 5, lambda k: 1.0) == [N_BELOW] + [SHARE] * 4  # a second a tile: still the share
    sched = TileScheduler(6, per_call=6, budget_s=1.0 / 30.0)  # the band: the share is every section
    assert run_calls(sched, 30.0, 5, lambda k: 1.0) == [6] * 5
    sched = TileScheduler(N_BELOW, per_call=SHARE, budget_s=math.inf)  # a source that does not say its rate
    assert run_calls(sched, 30.0, 5) == [N_BELOW] * 5
    assert all(r == "all" for r in sched.plan(1.0, {}).reasons.values())


def test_the_budget_can_change_between_plans():
    sched = adaptive(1.0)
    assert run_calls(sched, 1.0, 3) == [N_BELOW] * 3
    sched.budget_s = 0.1  # the camera turned out to run at 10 fps
    assert len(sched.plan(10.0, {}).tiles) == 12


def test_a_cost_reported_apart_from_the_clock():
    sched = adaptive(30.0)
    plan = sched.plan(0.0, {})
    sched.done(plan.tiles, 0.0, cost_s=N_BELOW * TILE_S)  # a frame clock: the call took no frame time, 160 ms of the machine's
    assert sched.tile_cost_s() == pytest.approx(TILE_S) and len(sched.plan(1 / 30, {}).tiles) == SHARE
    sched = adaptive(30.0)
    sched.plan(0.0, {})
    sched.measured(N_BELOW, N_BELOW * TILE_S)  # a call whose result was not used
    assert len(sched.plan(1 / 30, {}).tiles) == SHARE


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_the_budget_must_be_a_positive_time(value):
    with pytest.raises(ValueError, match="budget_s"):
        TileScheduler(N_BELOW, per_call=SHARE, budget_s=value)
    sched = adaptive(30.0)
    with pytest.raises(ValueError, match="budget_s"):
        sched.budget_s = value


def test_a_call_cost_must_be_a_time_on_some_tiles():
    sched = adaptive(30.0)
    with pytest.raises(ValueError, match="at least one tile"):
        sched.measured(0, 0.1)
    with pytest.raises(ValueError, match="cost"):
        sched.measured(3, -0.1)
    with pytest.raises(ValueError, match="cost"):
        sched.measured(3, math.inf)


@pytest.mark.parametrize("n, share", [(20, 8), (34, 8), (6, 2), (7, 3)])
@pytest.mark.parametrize("q", [0.033, 0.1, 0.3])
def test_the_scan_bound_holds_whatever_the_count(n, share, q):
    """Calls one per frame, their cost per tile jumping about so that the count moves between the share and every
    tile: the gap between two detections of any tile stays within worst_case_gap_s."""
    rng = random.Random(n * 1000 + share + int(q * 1000))
    sched = TileScheduler(n, per_call=share, budget_s=q, scan_period_s=0.5, track_period_s=0.2)
    occupancy = adversarial(n, n + share)
    last: list[float | None] = [None] * n
    max_gap = 0.0
    counts = set()
    for k in range(800):
        now = k * q
        plan = sched.plan(now, occupancy(k))
        counts.add(len(plan.tiles))
        end = now + q
        for i in plan.tiles:
            if last[i] is not None:
                max_gap = max(max_gap, end - last[i])
            last[i] = end
        per_tile = q / rng.choice([share, n, rng.randint(share, n), 1000])
        sched.done(plan.tiles, end, cost_s=per_tile * len(plan.tiles))
    assert min(counts) == share and max(counts) == n
    bound = sched.worst_case_gap_s(q)
    assert bound == pytest.approx(max(0.5, q) + (math.ceil(n / share) - 1) * q)
    assert max_gap <= bound + 1e-9
    assert sched.worst_case_scan_s(q) == pytest.approx(bound + q)


def test_a_larger_call_before_can_overrun_the_fixed_shares_bound():
    """Why the bound with a budget is not the fixed share's: after every tile was taken at once, the share comes back
    to the empty ones together, when they are all due, while the occupied ones take the calls in between."""
    n, share, q = 20, 8, 0.033
    sched = TileScheduler(n, per_call=share, budget_s=q, scan_period_s=0.5, track_period_s=0.2)
    occupied = dict.fromkeys(range(share), 1.0)
    last: list[float | None] = [None] * n
    max_gap = 0.0
    for k in range(60):
        plan = sched.plan(k * q, occupied)
        end = (k + 1) * q
        for i in plan.tiles:
            if last[i] is not None:
                max_gap = max(max_gap, end - last[i])
            last[i] = end
        sched.done(plan.tiles, end, cost_s=len(plan.tiles) * q / share)  # after the first call, every tile: the share fits
    fixed = max(0.5, math.ceil(n / share) * q)
    assert fixed < max_gap <= sched.worst_case_gap_s(q) + 1e-9


# -- the pipeline: the frames' timestamps give the budget, the detector's time the cost ----------------------


def counting_pipeline(fps: float | None, per_call: int = 0, sleep_s: float = 0.0, **sections):
    """coverage "below" on the red stand-in; the tiles of each call. ``sleep_s``: each call sleeps that long a tile
    and the pipeline measures the wall clock; 0: each call costs ``TILE_S`` a tile, as ``call_cost_s`` says."""
    cfg = with_overrides(
        ApplianceConfig(),
        detection={"coverage": "below", "schedule": {"tiles_per_call": per_call}},
        ego={"enabled": False},
        reid={"enabled": False},
        **sections,
    )
    detector = red_detector(cfg)
    taken: list[int] = []
    inner = detector.detect

    def counted(frame, tiles=None):
        chosen = range(detector.tiles_per_frame) if tiles is None else tiles
        taken.append(len(chosen))
        time.sleep(sleep_s * len(chosen))
        return inner(frame, tiles)

    detector.detect = counted  # type: ignore[method-assign]
    pipe = Pipeline(cfg, detector=detector, embedder=None, fps=fps)  # type: ignore[arg-type]
    if not sleep_s:
        pipe.call_cost_s = lambda tiles, times: TILE_S * len(tiles)
    return cfg, pipe, taken


FRAME = np.full((320, 640, 3), 90, np.uint8)


@pytest.mark.parametrize(
    "fps, expected",
    [
        (1.0, [N_BELOW] * 4),  # frames 1 s apart: every tile of every frame
        (30.0, [N_BELOW] + [SHARE] * 4),  # 33 ms: the share (after the first frame, looked at everywhere)
    ],
)
@pytest.mark.parametrize("sleep_s", [0.0, TILE_S])
def test_the_pipeline_takes_what_fits_into_a_frames_time(fps, expected, sleep_s):
    """The cost modelled (``call_cost_s``), and measured on the wall clock of a detector that sleeps 8 ms a tile (a
    busy machine only makes it dearer: 0.8 s still holds every tile, 27 ms never more than the share)."""
    _, pipe, taken = counting_pipeline(fps, sleep_s=sleep_s)
    for i in range(len(expected)):
        pipe.process(FRAME, i, i / fps)
    assert taken == expected
    assert pipe.scheduler is not None and pipe.scheduler.budget_s == pytest.approx(TILE_BUDGET_SHARE / fps)
    cost = pipe.scheduler.tile_cost_s()
    assert cost is not None and (cost >= TILE_S if sleep_s else cost == pytest.approx(TILE_S))


def test_the_budget_follows_the_timestamps_not_the_nominal_rate():
    _, pipe, taken = counting_pipeline(30.0)  # says 30 fps, runs at 1
    for i in range(4):
        pipe.process(FRAME, i, float(i))
    assert taken == [N_BELOW] * 4


def test_a_source_without_a_rate_gets_every_tile():
    _, pipe, taken = counting_pipeline(0.0)  # a source that does not say its rate, whatever its timestamps
    for i in range(4):
        pipe.process(FRAME, i, i / 30.0)
    assert taken == [N_BELOW] * 4
    assert pipe.scheduler is not None and pipe.scheduler.budget_s == math.inf


def test_a_positive_tiles_per_call_is_what_the_pipeline_takes():
    _, pipe, taken = counting_pipeline(1.0, per_call=5)
    for i in range(4):
        pipe.process(FRAME, i, float(i))
    assert taken == [5] * 4


def test_the_detection_worker_path_counts_the_calls_cost_applied_or_not():
    _, pipe, taken = counting_pipeline(30.0)
    _, job = pipe.track(FRAME, 0, 0.0, start_detection=True)
    assert job is not None
    pipe.detection_unused(pipe.run_detection(job))  # too late to apply: its cost still counts
    _, job = pipe.track(FRAME, 1, 1 / 30, start_detection=True)
    assert job is not None
    result = pipe.run_detection(job)
    assert pipe.apply_detection(result) == 0
    _, job = pipe.track(FRAME, 2, 2 / 30, start_detection=True)
    assert job is not None
    pipe.run_detection(job)
    assert taken == [N_BELOW, SHARE, SHARE]


class SameStepWorker:
    """The detection worker, done at once: each job's result is there for the next step to take."""

    def __init__(self, pipe: Pipeline):
        self.pipe, self.result, self.failed = pipe, None, 0

    @property
    def idle(self) -> bool:
        return self.result is None

    def submit(self, job) -> bool:
        self.result = self.pipe.run_detection(job)
        return True

    def take(self):
        result, self.result = self.result, None
        return result

    def stop(self, timeout: float = 0.0) -> None:
        pass


def test_the_daemon_counts_late_results_and_stats_report_the_count_the_budget_and_the_cost():
    cfg, pipe, taken = counting_pipeline(30.0, pipeline={"detection": "async", "max_detection_lag": 1})
    svc = Service(cfg, synthetic_factory(), pipe)
    svc.worker = SameStepWorker(pipe)  # type: ignore[assignment]
    before = svc.stats().as_dict()
    assert before["tiles_per_call"] is None and before["tile_budget_ms"] is None and before["tile_cost_ms"] is None
    # frames 1/30 s apart whose indices jump by 3: each result is more than max_detection_lag frames late when the
    # next step takes it, and is dropped; what it cost still sets the next call's count
    for i in range(4):
        svc.step((Frame(3 * i, i / 30.0, FRAME), 0.0), float(i))
    st = svc.stats().as_dict()
    assert taken == [N_BELOW] + [SHARE] * 3 and st["detections_late"] == 3
    assert st["tiles_per_call"] == SHARE
    assert st["tile_budget_ms"] == pytest.approx(TILE_BUDGET_SHARE * 1e3 / 30.0, abs=1e-3)
    assert st["tile_cost_ms"] == pytest.approx(TILE_S * 1e3)
