"""A discontinuity in the input (a file that starts over, a camera back after a long absence, a new frame size)
ends every track with a `lost` event and begins a new run: no track of the old stretch is matched onto other people."""

from __future__ import annotations

import json

import pytest
from service_helpers import fast_config, fast_service

from appliance.camera.frames import Frame
from appliance.camera.synthetic import SyntheticSource
from appliance.pipeline import Pipeline
from appliance.vision.motion import MotionDetector

FPS = 15.0


def scene_frames(first: int, count: int, t0: float = 0.0, size=(640, 320)) -> list[Frame]:
    src = SyntheticSource(*size, fps=FPS)
    return [Frame(i, t0 + i / FPS, src.render(i / FPS)) for i in range(first, first + count)]


def inline_service():
    cfg = fast_config(pipeline={"detection": "inline", "target_fps": 0})
    svc = fast_service(cfg)
    messages: list[dict] = []
    svc.add_listener(lambda m: messages.append(json.loads(m)))
    return svc, messages


def step_all(svc, frames, clock):
    for f in frames:
        clock[0] += 1.0 / FPS
        svc.step((f, 1e9 + clock[0]), clock[0])


def test_a_file_that_starts_over_ends_every_track_and_begins_a_new_run():
    svc, messages = inline_service()
    clock = [0.0]
    # the end of the clip: people mid-walk, then the file starts over where they stand elsewhere
    step_all(svc, scene_frames(30, 45), clock)
    before = {t["id"] for t in messages[-1]["tracks"]}
    assert len(before) >= 2, "the scene's walkers are tracked before the jump"
    n_before = len(messages)
    step_all(svc, scene_frames(0, 40), clock)
    jump = messages[n_before]
    lost = {e["id"] for e in jump["events"] if e["type"] == "lost"}
    assert before <= lost, f"tracks {sorted(before - lost)} were carried across the jump"
    after = {t["id"] for m in messages[n_before:] for t in m["tracks"]}
    assert after, "people are tracked again after the jump"
    assert not after & before, f"ids {sorted(after & before)} of the old run sit on people of the new one"
    assert min(after) > max(before), "ids go on from the last run's: an id never names two people"
    assert jump.get("run") == 2 and messages[n_before - 1].get("run") == 1
    stats = svc.stats().as_dict()
    assert stats["runs"] == 2 and "back in time" in stats["new_run_reason"]


def test_a_camera_back_after_longer_than_max_age_begins_a_new_run_and_a_short_gap_does_not():
    cfg = fast_config(tracker={"max_age": 30})
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None, fps=FPS)
    for f in scene_frames(0, 40, t0=1000.0):
        out = pipe.process(f.image, f.index, f.timestamp)
    ids = {t.id for t in out.tracks}
    assert ids and out.run == 1
    # a reconnect of half a second: the same run, the same people
    for f in scene_frames(48, 5, t0=1000.0):
        out = pipe.process(f.image, f.index, f.timestamp)
    assert out.run == 1 and out.new_run == ""
    assert ids & {t.id for t in out.tracks}
    # back after 10 s (tracks survive 30 frames, 2 s): a new run, nothing of the old one left
    f = scene_frames(60, 1, t0=1010.0)[0]
    out = pipe.process(f.image, f.index, f.timestamp)
    assert out.run == 2 and "without frames" in out.new_run
    assert pipe.tracker is not None
    assert all(t.track_id > max(ids) for t in pipe.tracker.tracks), "only tracks born in the new run"


def test_a_new_frame_size_begins_a_new_run_and_ids_go_on():
    cfg = fast_config()
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None, fps=FPS)
    for f in scene_frames(0, 30):
        out = pipe.process(f.image, f.index, f.timestamp)
    assert out.tracks
    last_id = max(t.id for t in out.tracks)
    for f in scene_frames(30, 30, size=(800, 400)):
        out = pipe.process(f.image, f.index, f.timestamp)
        if out.index == 30:
            assert out.run == 2 and "size changed" in out.new_run
    assert out.tracks and min(t.id for t in out.tracks) > last_id


def test_a_detection_from_before_the_jump_is_not_applied_to_the_new_run():
    cfg = fast_config()
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None, fps=FPS)
    frames = scene_frames(0, 20)
    for f in frames:
        pipe.process(f.image, f.index, f.timestamp)
    f = frames[-1]
    _, job = pipe.track(f.image, 20, 20 / FPS, start_detection=True)
    assert job is not None
    result = pipe.run_detection(job)
    # the file starts over while the job is in flight; the next job happens to have the same frame index
    first = scene_frames(0, 1)[0]
    pipe.track(first.image, 0, 0.0)
    assert pipe.run == 2
    pipe.in_flight.frame = result.index  # the worst case: the index matches
    assert pipe.apply_detection(result) is None


@pytest.mark.parametrize("dt", [0.0, 1 / FPS])
def test_no_discontinuity_for_frames_in_order(dt):
    cfg = fast_config()
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None, fps=FPS)
    f = scene_frames(0, 1)[0]
    pipe.process(f.image, 0, 5.0)
    assert pipe.discontinuity((640, 320), 5.0 + dt) == ""
    assert "size" in pipe.discontinuity((320, 160), 5.0 + dt)


def test_a_slow_source_is_one_run():
    """A camera that sends a frame every two seconds (slower than max_age frames of the assumed 30 fps) is a slow
    source, not one discontinuity after another: the gap is judged on its measured interval."""
    cfg = fast_config(tracker={"max_age": 10})
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None, fps=30.0)
    f = scene_frames(0, 1)[0]
    for k in range(8):
        out = pipe.process(f.image, k, 100.0 + 2.0 * k)
    assert out.run == 1 and pipe.frame_interval == pytest.approx(2.0)
    out = pipe.process(f.image, 8, 100.0 + 14.0 + 25.0)  # then 25 s without frames: 10 frames of 2 s have passed
    assert out.run == 2
