"""Detection off the loop: late results applied as delayed measurements, the worker, the async service."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.camera.frames import Frame
from appliance.config import with_overrides
from appliance.pipeline import DetectionJob, DetectionResult, Pipeline
from appliance.rotation import ypr_to_matrix
from appliance.service.detection import DetectionWorker
from appliance.vision.detections import Detections
from appliance.vision.motion import MotionDetector

W, H = 640, 320


def walker_box(i: int) -> list[float]:
    """A walker at 2 px per frame, across the seam at about frame 40, and a second one standing still."""
    return [(560.0 + 2.0 * i) % W, 140.0, 24.0, 60.0]


class IndexedDetector(MotionDetector):
    """Reads the frame index written into the image and returns the scripted boxes of that frame."""

    def detect(self, frame: np.ndarray) -> Detections:
        i = int(frame[0, 0, 0]) + 256 * int(frame[0, 0, 1])
        boxes = np.array([walker_box(i), [100.0, 150.0, 20.0, 50.0]], np.float64)
        return Detections(boxes, np.array([0.9, 0.8]))


def image(i: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    img[0, 0, 0], img[0, 0, 1] = i % 256, i // 256
    return img


def pipeline() -> Pipeline:
    cfg = with_overrides(fast_config(), ego={"estimate": False})
    return Pipeline(cfg, detector=IndexedDetector(cfg.detection), embedder=None)


def heading(i: int) -> np.ndarray:
    return ypr_to_matrix(0.3 * i, 0.2 * np.sin(i / 10), 0.0)  # a robot turning at 9 degrees per second, rocking a little


def track_copy(views) -> dict[int, tuple]:
    return {v.id: (tuple(v.box), v.seam_crossings, v.age) for v in views}


@pytest.mark.parametrize(("k", "lag"), [(3, 1), (3, 2), (5, 4)])
def test_a_late_detection_gives_the_tracks_an_on_time_one_gives(k, lag):
    """Detect every k-th frame: on time (process) against late by ``lag`` frames (track / run_detection / apply_detection)."""
    n = 90
    sync, late = pipeline(), pipeline()
    pending: tuple[int, DetectionResult] | None = None
    compared = 0
    for i in range(n):
        on_time = sync.process(image(i), i, i / 30, detect=i % k == 0, external=heading(i))
        if pending is not None and i == pending[0] + lag:
            assert late.apply_detection(pending[1]) == lag - 1  # frames replayed after the result's own
            pending = None
        frame, job = late.track(image(i), i, i / 30, external=heading(i), start_detection=i % k == 0)
        if job is not None:
            pending = (i, late.run_detection(job))
        caught_up = i % k >= lag  # this frame's tracks include the last detection in both
        if caught_up and i >= k:
            a, b = track_copy(on_time.tracks), track_copy(frame.tracks)
            assert a.keys() == b.keys(), (i, a, b)
            for tid in a:
                np.testing.assert_allclose(a[tid][0], b[tid][0], atol=1e-6)
                assert a[tid][1:] == b[tid][1:]
            compared += len(a) > 0
    assert compared >= 12
    # nothing applied twice: each track was corrected exactly as often in both
    hits = lambda p: sorted((t.track_id, t.hits) for t in p.tracker.tracks)  # noqa: E731
    assert hits(sync) == hits(late)
    assert any(v.seam_crossings == 1 for v in frame.tracks)  # the walker crossed the seam in both


def test_a_superseded_or_stale_result_is_dropped():
    p = pipeline()
    _, first = p.track(image(0), 0, 0.0, start_detection=True)
    assert first is not None
    old = p.run_detection(first)
    _, second = p.track(image(1), 1, 1 / 30, start_detection=True)  # a newer job replaced it
    assert second is not None
    assert p.apply_detection(old) is None
    assert p.apply_detection(p.run_detection(second)) == 0
    assert p.tracker is not None and len(p.tracker.tracks) == 2


class Slow:
    def __init__(self, delay: float, fail_on: int | None = None):
        self.delay, self.fail_on, self.calls = delay, fail_on, 0

    def __call__(self, job: DetectionJob) -> DetectionResult:
        self.calls += 1
        time.sleep(self.delay)
        if job.index == self.fail_on:
            raise RuntimeError("boom")
        return DetectionResult(job.index, job.tracker, Detections.empty(), None)  # type: ignore[arg-type]


def job(i: int) -> DetectionJob:
    return DetectionJob(i, i / 30, image(i), None)  # type: ignore[arg-type]


def test_the_worker_takes_one_job_at_a_time_and_each_result_once():
    run = Slow(0.05)
    w = DetectionWorker(run)
    w.start()
    try:
        assert w.idle and w.submit(job(1))
        assert not w.submit(job(2)) and not w.idle  # busy: refused, the loop keeps tracking
        assert wait_for(lambda: w._result is not None, timeout=5)
        assert not w.submit(job(3))  # a result waits to be taken
        r = w.take()
        assert r is not None and r.index == 1 and w.take() is None
        assert w.idle and w.submit(job(4))
        assert wait_for(lambda: run.calls == 2, timeout=5)
    finally:
        w.stop()


def test_a_failing_detection_is_counted_and_the_worker_goes_on():
    w = DetectionWorker(Slow(0.0, fail_on=1))
    w.start()
    try:
        assert w.submit(job(1))
        assert wait_for(lambda: w.failed == 1 and w.idle, timeout=5)
        assert w.take() is None
        assert w.submit(job(2))
        assert wait_for(lambda: not w.idle and w._result is not None, timeout=5)
        assert w.take().index == 2
    finally:
        w.stop()


class ImmediateWorker:
    """The worker's interface, doing each job at once: its result is picked up at the next frame."""

    def __init__(self, run):
        self.run, self.result, self.failed = run, None, 0

    @property
    def idle(self) -> bool:
        return self.result is None

    def submit(self, j) -> bool:
        self.result = self.run(j)
        return True

    def take(self):
        r, self.result = self.result, None
        return r

    def stop(self, timeout=0.0) -> None:
        pass


def test_the_async_step_tracks_every_frame_and_applies_each_result_once():
    cfg = fast_config(pipeline={"detection": "async"}, ego={"estimate": False})
    svc = fast_service(cfg, detector=IndexedDetector(cfg.detection), factory=synthetic_factory())
    svc.worker = ImmediateWorker(svc.pipeline.run_detection)
    published = [svc.step((Frame(i, i / 30, image(i)), time.time()), now=i / 30) for i in range(60)]
    assert all(r is not None for r in published)  # every frame published, no rate cap by default
    st = svc.stats().as_dict()
    # a job at frame i is applied at frame i + 1, where the next job starts: a detection applied at every frame but the first
    assert st["frames_processed"] == 60 and st["frames_detected"] == 59 and st["detect_interval"] == 1
    assert st["detection"] == "async" and st["detections_late"] == 0
    assert st["detection_lag_frames"] == pytest.approx(1.0, abs=1e-3)
    assert not published[0].detected and all(r.detected for r in published[1:])
    assert published[-1].tracks and len(svc.pipeline.tracker.tracks) == 2


def test_a_slow_detector_no_longer_slows_the_loop():
    """A 90 ms detector and a 30 fps camera: every frame is tracked; detections come as fast as the worker goes."""
    cfg = fast_config(pipeline={"detection": "async"})
    from test_daemon import SlowDetector

    svc = fast_service(cfg, detector=SlowDetector(cfg.detection, 0.09), factory=synthetic_factory(fps=30.0))
    svc.start()
    try:
        assert wait_for(lambda: svc.figures.frames_processed > 90, timeout=30)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    assert st["frames_processed"] >= 0.85 * st["frames_captured"], st
    assert 0 < st["frames_detected"] < st["frames_processed"]
    assert st["detect_interval"] >= 2 and st["detection_lag_frames"] >= 1.5
    assert st["tracks"] >= 1


def test_the_worker_thread_stops_with_the_service():
    svc = fast_service(fast_config(pipeline={"detection": "async"}), factory=synthetic_factory(fps=30.0))
    svc.start()
    assert wait_for(lambda: svc.figures.frames_detected > 3, timeout=20)
    svc.stop()
    assert not any(t.name == "detection" and t.is_alive() for t in threading.enumerate())


class PriorityDetector(MotionDetector):
    """Notes the niceness of the thread each detection runs on."""

    seen: list[int]

    def detect(self, frame: np.ndarray) -> Detections:
        self.seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        return super().detect(frame)


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="thread priorities are a POSIX feature")
def test_detection_runs_below_the_loop_at_its_own_niceness():
    """The loop gets a core first when a frame comes (pipeline.nice); detection takes what is left (detection_nice)."""
    cfg = fast_config(pipeline={"detection": "async", "nice": 3, "detection_nice": 11})
    det = PriorityDetector(cfg.detection)
    det.seen = []
    svc = fast_service(cfg, detector=det, factory=synthetic_factory(fps=30.0))
    loop_nice: list[int] = []
    step = svc.step

    def noting_step(item, now):
        loop_nice.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        return step(item, now)

    svc.step = noting_step  # type: ignore[method-assign]
    svc.start()
    try:
        assert wait_for(lambda: len(det.seen) > 2 and len(loop_nice) > 2, timeout=20)
    finally:
        svc.stop()
    floor = os.getpriority(os.PRIO_PROCESS, 0)  # a thread is never niced below the process it is in
    assert set(loop_nice) == {max(3, floor)}
    assert set(det.seen) == {max(11, floor)}
