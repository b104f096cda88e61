"""The loop's logic, one ``Service.step(item, now)`` at a time: no threads, no sleeps, a fake clock."""

from __future__ import annotations

import numpy as np
from service_helpers import fast_config, synthetic_factory, track_view

from appliance.camera.frames import Frame
from appliance.pipeline import FrameTimes, TrackedFrame
from appliance.service.loop import Service
from appliance.vision.detections import Detections, StageTimes


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class FakeDetector:
    mode, is_fallback, description = "proposed", False, "fake proposed"
    timing = StageTimes()

    def __init__(self, sections=6):
        self.tiles_per_frame = sections

    def detect(self, frame):
        return Detections.empty()

    def close(self):
        pass


class ScriptedPipeline:
    """Costs ``detect_ms`` on the fake clock when it detects, 1 ms when it coasts; tracks as scripted per call."""

    def __init__(self, clock, detect_ms, script=None):
        self.clock, self.detect_ms = clock, detect_ms
        self.detector, self.embedder, self.tracker, self.scheduler = FakeDetector(), None, None, None
        self.script = script or (lambda n: [])
        self.calls = []
        self.detections_above = 0  # Pipeline's counter, read by /stats
        self.fps = 30.0  # Pipeline's frame rate, which the recorder's replay is built with

    def process(self, image, index, timestamp, detect=True, external=None):
        self.calls.append(detect)
        self.external = external
        self.clock.t += (self.detect_ms if detect else 1.0) / 1e3
        tracks = self.script(len(self.calls))
        return TrackedFrame(index, timestamp, (64, 32), tracks, Detections.empty(), FrameTimes(self.detect_ms if detect else 0.0), detect)

    def close(self):
        pass


def view(tid, seam=0):
    return track_view(tid, seam_crossings=seam)


def service(detect_ms, target_fps=10.0, script=None):
    clock = FakeClock()
    cfg = fast_config(pipeline={"detection": "inline", "target_fps": target_fps, "max_detect_interval": 6})
    pipe = ScriptedPipeline(clock, detect_ms, script)
    return Service(cfg, synthetic_factory(), pipe, timer=clock), pipe


def frame(i):
    return (Frame(i, i / 30, np.zeros((32, 64, 3), np.uint8)), 0.0)


def test_a_detector_within_budget_detects_every_frame():
    svc, pipe = service(detect_ms=40.0)  # budget 100 ms
    for i in range(20):
        svc.step(frame(i), now=i * 0.1)
    assert all(pipe.calls) and svc.figures.detect_interval == 1
    assert svc.figures.frames_detected == 20 and svc.figures.frames_coasted == 0


def test_a_slow_detector_detects_every_kth_frame_and_coasts_between():
    svc, pipe = service(detect_ms=250.0)  # 2.5 budgets: every third frame
    for i in range(60):
        svc.step(frame(i), now=i * 0.1)
    assert svc.figures.detect_interval == 3
    tail = pipe.calls[-12:]
    assert tail.count(True) == 4 and tail.count(False) == 8
    st = svc.stats().as_dict()
    assert st["frames_processed"] == st["frames_detected"] + st["frames_not_detected"] == 60
    assert st["tiles_skipped"] == st["frames_not_detected"] * 6


def test_frames_faster_than_the_target_rate_are_left_out_and_counted():
    svc, pipe = service(detect_ms=10.0, target_fps=10.0)
    for i in range(30):  # 1 s of a 30 fps camera: the loop settles on its period
        svc.step(frame(i), now=i / 30)
    before, left_out = len(pipe.calls), svc.figures.frames_over_rate
    for i in range(30, 90):
        svc.step(frame(i), now=i / 30)
    assert len(pipe.calls) - before == 20 and svc.figures.frames_over_rate - left_out == 40  # one frame in three


def test_events_new_crossed_and_lost_are_said_once():
    def script(n):
        if n <= 3:
            return [view(1, seam=0)]
        if n <= 5:
            return [view(1, seam=1)]
        return []

    svc, pipe = service(detect_ms=10.0, script=script)
    seen = []
    svc.add_listener(lambda msg: seen.append(msg))
    alive = {1}
    pipe.tracker = type("T", (), {"tracks": property(lambda self: [type("X", (), {"track_id": i})() for i in alive])})()
    for i in range(8):
        if i == 6:
            alive.clear()
        svc.step(frame(i), now=i * 0.1)
    import json

    events = [e for m in seen for e in json.loads(m)["events"]]
    assert events == [{"type": "new", "id": 1}, {"type": "crossed_seam", "id": 1, "yaw": 0.0}, {"type": "lost", "id": 1}]
