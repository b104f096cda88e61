"""A lost track is taken up again only within the angle its person could have moved while unseen (``reach_deg``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appliance.charts import directions_to_angles
from appliance.config import ApplianceConfig, TrackerConfig, with_overrides
from appliance.pipeline import Pipeline, build_tracker
from appliance.rotation import pixels_to_vectors, ypr_to_matrix
from appliance.tracking import Tracker
from appliance.tracking.tracker import reach_deg
from appliance.vision.detections import Detections
from appliance.vision.motion import MotionDetector

W, H = 1280.0, 640.0
FPS = 30.0
FEATURE = np.eye(8, dtype=np.float32)[:1]  # one person's appearance, the same at every sighting


def box(yaw: float, width_deg: float, height_deg: float = 30.0, pitch: float = -5.0) -> np.ndarray:
    """(1, 4) the panorama box of a person centred at (yaw, pitch), ``width_deg`` of yaw wide."""
    cx, cy = (yaw + 180.0) / 360.0 * W, (90.0 - pitch) / 180.0 * H
    w, h = width_deg / 360.0 * W, height_deg / 180.0 * H
    return np.array([[np.mod(cx - w / 2.0, W), cy - h / 2.0, w, h]])


def tracker(**kw) -> Tracker:
    kw.setdefault("max_age", 200)  # the misses of a 4 s absence at 30 fps: only the reach decides here
    return Tracker(W, height=H, n_init=3, **kw)


class Clock:
    """Frames at ``FPS``, each given its time: a detection, a miss (no detection) or a coasting frame."""

    def __init__(self, tr: Tracker):
        self.tr, self.k = tr, 0

    def see(self, boxes: np.ndarray, features: np.ndarray | None = FEATURE) -> None:
        self.tr.predict()
        self.tr.update(boxes, np.full(len(boxes), 0.9), features, time_s=self.k / FPS)
        self.k += 1

    def miss(self, frames: int) -> None:
        for _ in range(frames):
            self.see(np.zeros((0, 4)), None)


def seen_then_lost(tr: Tracker, yaw: float, width_deg: float, lost_s: float, **box_kw) -> tuple[Clock, int]:
    """A person standing at ``yaw`` confirmed over 10 frames, then missed for ``lost_s`` seconds; (clock, their id)."""
    c = Clock(tr)
    for _ in range(10):
        c.see(box(yaw, width_deg, **box_kw))
    (t,) = tr.output_tracks()
    c.miss(round(lost_s * FPS))
    assert [x.track_id for x in tr.tracks] == [t.track_id]  # still held, unseen
    return c, t.track_id


def ids_after(c: Clock, boxes: np.ndarray) -> list[int]:
    c.see(boxes)
    return [t.track_id for t in c.tr.tracks if t.time_since_update == 0]


def test_the_defaults_hold_a_seated_person_and_let_a_near_one_swing_round():
    cfg = TrackerConfig()
    args = cfg.max_speed_mps, cfg.person_width_m, cfg.reach_margin_deg
    # a person 2.5 m away, seated, a box about 11 degrees wide, unseen 4 s: not on the far side
    distance = cfg.person_width_m / (2.0 * math.tan(math.radians(11.0) / 2.0))
    assert distance == pytest.approx(2.6, abs=0.05)
    assert reach_deg(11.0, 4.0, *args) < 170.0
    # a person 0.5 m away, a box 60 degrees wide, unseen half a second: anywhere within 90 degrees
    assert reach_deg(60.0, 0.5, *args) >= 90.0
    # seen last frame: the margin, about
    assert reach_deg(11.0, 1.0 / FPS, *args) == pytest.approx(cfg.reach_margin_deg, abs=1.5)
    assert reach_deg(11.0, 1e4, *args) == 180.0
    # the tracker's defaults are the config's
    t = Tracker(W, height=H)
    assert (t.max_speed_mps, t.person_width_m, t.reach_margin_deg) == args
    built = build_tracker(with_overrides(ApplianceConfig(), tracker={"max_speed_mps": 1.2}).tracker, W, H)
    assert built.max_speed_mps == 1.2


def test_a_track_lost_4_s_is_not_taken_up_on_the_far_side_however_alike():
    tr = tracker()
    c, old = seen_then_lost(tr, 169.0, 11.0, 4.0)
    new = ids_after(c, box(-4.0, 11.0))
    assert new and old not in new
    # the Kalman gate alone would have taken it up: with the reach unbounded the old id comes back
    tr = tracker(max_speed_mps=1000.0)
    c, old = seen_then_lost(tr, 169.0, 11.0, 4.0)
    assert ids_after(c, box(-4.0, 11.0)) == [old]


def test_the_same_person_within_reach_after_4_s_keeps_the_id():
    tr = tracker()
    c, old = seen_then_lost(tr, 169.0, 11.0, 4.0)
    assert ids_after(c, box(149.0, 11.0)) == [old]


def test_a_near_person_after_half_a_second_60_degrees_away_keeps_the_id():
    tr = tracker()
    c, old = seen_then_lost(tr, 30.0, 60.0, 0.5, height_deg=100.0, pitch=-20.0)
    assert ids_after(c, box(90.0, 60.0, height_deg=100.0, pitch=-20.0)) == [old]


def test_the_reach_turns_with_the_camera():
    # a far person (5 degrees wide, about 5.7 m): unseen 1 s, their reach is about 25 degrees
    tr = tracker()
    c, old = seen_then_lost(tr, 0.0, 5.0, 0.5)
    R = ypr_to_matrix(90.0, 0.0, 0.0)  # the camera turns 90 degrees of yaw while they are unseen
    tr.rotate(R)
    c.miss(15)
    last = pixels_to_vectors(W / 2.0, (90.0 + 5.0) / 180.0 * H, W, H).reshape(3)
    np.testing.assert_allclose(tr.tracks[0].hit_direction, R @ last, atol=1e-9)
    (yaw,), (pitch,) = directions_to_angles((R @ last)[None])
    assert abs(abs(yaw) - 90.0) < 1e-6
    assert ids_after(c, box(float(yaw), 5.0, pitch=float(pitch))) == [old]


def test_max_age_still_ends_a_track_within_reach():
    tr = tracker(max_age=30)
    c, old = seen_then_lost(tr, 20.0, 11.0, 0.0)
    c.miss(32)
    assert tr.tracks == []
    new = ids_after(c, box(20.0, 11.0))
    assert new and old not in new


def test_the_iou_stage_is_bounded_by_the_reach_too():
    """With no appearance at all, a box 8 degrees off a 20-degree-wide track overlaps it well enough for the IoU
    stage; a reach of 5 degrees refuses it, the default takes it."""
    for margin, same in ((5.0, False), (10.0, True)):
        tr = tracker(reach_margin_deg=margin, max_speed_mps=0.01)
        c = Clock(tr)
        for _ in range(10):
            c.see(box(0.0, 20.0, height_deg=40.0), None)
        (t,) = tr.output_tracks()
        c.see(box(8.0, 20.0, height_deg=40.0), None)
        assert (t.track_id in [x.track_id for x in tr.tracks if x.time_since_update == 0]) is same


def test_without_a_time_the_frame_count_over_fps_is_the_clock():
    tr = Tracker(W, height=H, n_init=1, fps=10.0)
    tr.step(box(0.0, 11.0), np.array([0.9]), FEATURE)
    for _ in range(4):
        tr.step(box(0.0, 11.0), np.array([0.9]), FEATURE)
    assert tr.tracks[0].hit_time_s == pytest.approx(0.5)


class Scripted(MotionDetector):
    """One person standing still at yaw 0 in every frame."""

    def detect(self, frame: np.ndarray) -> Detections:
        h, w = frame.shape[:2]
        return Detections(np.array([[w / 2 - 10.0, h / 2 - 30.0, 20.0, 60.0]]), np.array([0.9]))


def test_the_pipeline_updates_at_its_clock_and_a_late_detection_at_its_own_frame():
    cfg = with_overrides(ApplianceConfig(), ego={"enabled": False}, reid={"enabled": False})
    image = np.zeros((320, 640, 3), np.uint8)
    p = Pipeline(cfg, detector=Scripted(cfg.detection), embedder=None)
    for i in range(6):  # two frames a second: the clock runs 15 times slower than 30 frames a second would
        p.process(image, i, 100.0 + 0.5 * i)
    assert p.clock == pytest.approx(2.5)
    assert p.tracker is not None and p.tracker.tracks[0].hit_time_s == pytest.approx(2.5)
    # the async path: a job made at frame 6 is updated at frame 6's time, applied two frames later
    _, job = p.track(image, 6, 103.0, start_detection=True)
    assert job is not None and job.clock == pytest.approx(3.0)
    result = p.run_detection(job)
    for i in (7, 8):
        p.track(image, i, 100.0 + 0.5 * i)
    assert p.apply_detection(result) == 2
    assert p.tracker.tracks[0].hit_time_s == pytest.approx(3.0)


def steady_track(gate: str) -> Tracker:
    """A seated person's track, 30 frames at the same box (29 pixels high, as the seam person of panoramic_meeting_a)."""
    tr = tracker(gate=gate)
    c = Clock(tr)
    for _ in range(30):
        c.see(np.array([[1273.0, 319.0, 25.0, 29.0]]))
    return tr


@pytest.mark.parametrize("gate,inside", [("box", False), ("position", True), ("either", True)])
def test_a_box_whose_height_jitters_stays_in_its_own_tracks_gate_unless_the_gate_is_the_whole_box(gate, inside):
    # the next detection of the same person: 2 pixels aside, 40 high (the detector's jitter there: 25 to 41)
    tr = steady_track(gate)
    tr.predict()
    ctx = tr._context(np.array([[1271.0, 317.0, 28.0, 40.0]]), None, 30 / FPS)
    assert bool(ctx.gating[0, 0] <= tr.gating_threshold) is inside
    # far from the centre, no gate holds it, whatever the height
    far = tr._context(np.array([[1150.0, 317.0, 28.0, 36.0]]), None, 30 / FPS)
    assert far.gating[0, 0] > tr.gating_threshold


def test_the_gate_defaults_to_either_and_the_old_key_still_loads_with_a_warning(tmp_path, caplog):
    import logging

    from appliance.config import load_config
    from appliance.errors import ConfigError

    assert TrackerConfig().gate == "either" and build_tracker(TrackerConfig(), W, H).gate == "either"
    path = tmp_path / "old.toml"
    for old, new in (("true", "position"), ("false", "box")):
        path.write_text(f"[tracker]\ngate_position_only = {old}\n")
        with caplog.at_level(logging.WARNING, logger="appliance.config"):
            assert load_config(path).tracker.gate == new
        assert f'tracker.gate_position_only is deprecated, it is now tracker.gate = "{new}"' in caplog.text
    path.write_text('[tracker]\ngate_position_only = true\ngate = "box"\n')
    with pytest.raises(ConfigError, match="gate_position_only is the old form of gate"):
        load_config(path)
    with pytest.raises(ValueError, match="gate must be one of"):
        Tracker(W, gate="wide")
