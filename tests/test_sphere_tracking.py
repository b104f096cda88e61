"""Tracking where the panorama is distorted: charts near the poles, boxes around the nadir, a walker under the camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appliance.camera.synthetic import GroundWalker, OverheadScene
from appliance.charts import (
    SphereBoxes,
    chart_at,
    chart_box_to_panorama,
    chart_centres,
    direction_angles,
    measure_in_charts,
)
from appliance.charts import angles_to_directions as direction
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import overhead_pipeline
from appliance.errors import ConfigError
from appliance.pipeline import Pipeline
from appliance.rotation import pixels_to_vectors, ypr_to_matrix
from appliance.tracking import Tracker

W, H = 960, 480


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b)))))


def test_a_box_measured_in_its_own_chart_sits_at_the_centre_and_keeps_its_arc():
    for yaw, pitch in [(30.0, -70.0), (-179.0, -89.0), (120.0, 80.0)]:
        d = direction(yaw, pitch)
        chart = chart_at(d)
        boxes = SphereBoxes(d[None], np.array([[6.0, 18.0]]))
        (xyah,), (near,) = measure_in_charts(chart, boxes, W, H)
        assert near[0]
        np.testing.assert_allclose(xyah[0, :2], [W / 2, H / 2], atol=1e-6)
        assert xyah[0, 3] == pytest.approx(18.0 * H / 180) and xyah[0, 2] * xyah[0, 3] == pytest.approx(6.0 * W / 360)
        # and back: the chart's centre is that direction
        np.testing.assert_allclose(chart_centres(xyah[None, 0, :2], chart[None], W, H)[0], d, atol=1e-9)
    # a box on the other side of the sphere is not measured in it
    (_, (near,)) = measure_in_charts(chart_at(direction(0.0, -80.0)), SphereBoxes(direction(0.0, 40.0)[None], np.ones((1, 2))), W, H)
    assert not near[0]


def test_a_chart_box_around_the_nadir_and_one_across_the_seam_map_back_to_the_panorama():
    # a person right under the camera: the hull takes the whole width down to the bottom row
    chart = chart_at(direction(40.0, -85.0))
    hull, pole = chart_box_to_panorama(np.array([W / 2, H / 2, 1.0, 12.0 * H / 180]), chart, W, H)
    assert pole == -1 and hull[0] == 0.0 and hull[2] == W and hull[1] + hull[3] == pytest.approx(H)
    # its top edge: the far corner, 5 + 6 * sqrt(2) degrees from the nadir
    assert 90.0 - hull[1] / H * 180.0 == pytest.approx(-90.0 + 5.0 + 6.0 * math.sqrt(2.0), abs=1.5)
    # a person at yaw 180 (on the seam), pitch -60: one box written across the seam, about their own width of arc
    chart = chart_at(direction(180.0, -60.0))
    (x, y, w, h), pole = chart_box_to_panorama(np.array([W / 2, H / 2, 0.5, 12.0 * H / 180]), chart, W, H)
    assert pole == 0 and x + w > W and x < W
    assert w / W * 360.0 * math.cos(math.radians(60.0)) == pytest.approx(6.0, rel=0.25)


def tracker(**kw) -> Tracker:
    return Tracker(float(W), height=float(H), chart_beyond_deg=kw.pop("chart_beyond_deg", 50.0), n_init=1, **kw)


def measure(yaw: float, pitch: float, size=(6.0, 18.0)) -> tuple[np.ndarray, SphereBoxes]:
    """A detection at (yaw, pitch): the panorama box as a detector writes it, and the same box on the sphere."""
    x = (yaw + 180.0) / 360.0 * W
    y = (90.0 - pitch) / 180.0 * H
    bw = size[0] * W / 360.0 / max(math.cos(math.radians(pitch)), 0.05)
    bh = size[1] * H / 180.0
    return np.array([[x - bw / 2, y - bh / 2, bw, bh]]), SphereBoxes(direction(yaw, pitch)[None], np.array([size]))


def step(t: Tracker, yaw: float, pitch: float, size=(6.0, 18.0)) -> None:
    boxes, sphere = measure(yaw, pitch, size)
    t.predict()
    t.update(boxes, np.array([0.9]), sphere=sphere)


def test_a_track_goes_into_a_chart_beyond_the_limit_and_back_out_inside_it():
    t = tracker()
    path = [(10.0, p) for p in np.linspace(-20.0, -75.0, 40)] + [(10.0, p) for p in np.linspace(-75.0, -20.0, 40)]
    charted = []
    for yaw, pitch in path:
        step(t, yaw, pitch)
        assert len(t.tracks) == 1
        charted.append(t.tracks[0].chart is not None)
        d = pixels_to_vectors(*_centre_pixel(t), W, H).reshape(3)
        assert angle_deg(d, direction(yaw, pitch)) < 1.5  # the state follows, in whichever pixels it lives
    assert not charted[0] and charted[40] and not charted[-1]
    assert t.tracks[0].track_id == 1


def _centre_pixel(t: Tracker) -> tuple[float, float]:
    tr = t.tracks[0]
    if tr.chart is None:
        return float(tr.mean[0]), float(tr.mean[1])
    d = chart_centres(tr.mean[None, :2], tr.chart[None], W, H)[0]
    yaw, pitch = direction_angles(d)
    return (yaw + 180.0) / 360.0 * W, (90.0 - pitch) / 180.0 * H


def test_a_walk_under_the_camera_keeps_one_track_and_its_course():
    """Straight under the camera, 2 degrees beside the nadir: in panorama pixels yaw swings by 180 degrees. In its
    chart the track's constant-velocity prediction stays on the walker's course."""
    t = tracker()
    yaws, pitches, worst = [], [], 0.0
    for k in range(60):
        along = -30.0 + k  # degrees along a great circle through 2 degrees beside the nadir
        d = ypr_to_matrix(0.0, -90.0, 0.0) @ ypr_to_matrix(along, 2.0, 0.0)[:, 2]
        yaw, pitch = direction_angles(d)
        yaws.append(yaw)
        pitches.append(pitch)
        boxes, sphere = measure(yaw, pitch, size=(8.0, 8.0))
        t.predict()
        if k >= 5:  # the prediction, before this frame's detection: where the walker is now
            worst = max(worst, angle_deg(pixels_to_vectors(*_centre_pixel(t), W, H).reshape(3), d))
        t.update(boxes, np.array([0.9]), sphere=sphere)
        assert [tr.track_id for tr in t.tracks] == [1], k
    assert max(yaws) - min(yaws) > 150.0 and min(pitches) < -87.0
    assert worst < 0.5, worst
    assert t.panorama_boxes().shape == (1, 4)


def test_turning_the_camera_turns_a_chart_and_carries_the_panorama_tracks():
    t = tracker()
    step(t, 10.0, -70.0)
    step(t, -100.0, -10.0, size=(6.0, 20.0))
    step(t, 10.0, -70.0)
    step(t, -100.0, -10.0, size=(6.0, 20.0))
    charted = [tr for tr in t.tracks if tr.chart is not None]
    plain = [tr for tr in t.tracks if tr.chart is None]
    assert len(charted) == 1 and len(plain) == 1
    before = charted[0].mean.copy()
    R = ypr_to_matrix(-15.0, 0.0, 0.0)  # the camera turned right by 15 degrees: the scene moves left
    t.rotate(R)
    np.testing.assert_array_equal(charted[0].mean, before)  # the state is the chart's; the chart turned
    yaw, pitch = direction_angles(chart_centres(charted[0].mean[None, :2], charted[0].chart[None], W, H)[0])
    assert yaw == pytest.approx(-5.0, abs=0.5) and pitch == pytest.approx(-70.0, abs=0.5)
    assert float(plain[0].mean[0]) == pytest.approx((-115.0 + 180.0) / 360.0 * W, abs=2.0)


def test_the_chart_limit_is_validated():
    assert ApplianceConfig().tracker.chart_beyond_deg == 50.0
    with pytest.raises(ConfigError, match="chart_beyond_deg"):
        with_overrides(ApplianceConfig(), tracker={"chart_beyond_deg": 5.0})


def ids_of_people(p: Pipeline, scene: OverheadScene) -> tuple[dict[int, set[int]], dict[int, int]]:
    """Per person: the ids of the tracks nearest them (within their size), and the frames they had one."""
    ids: dict[int, set[int]] = {}
    seen: dict[int, int] = {}
    for frame in scene:
        out = p.process(frame.image, frame.index, frame.timestamp)
        for k, (yaw, pitch, wd, hd) in enumerate(scene.truth(frame.timestamp)):
            near = [(angle_deg(direction(v.yaw, v.pitch), direction(yaw, pitch)), v.id) for v in out.tracks]
            near = [n for n in near if n[0] < max(wd, hd)]
            if near:
                ids.setdefault(k, set()).add(min(near)[1])
                seen[k] = seen.get(k, 0) + 1
    return ids, seen


def test_a_person_walking_under_the_camera_keeps_one_id():
    """The overhead scene at 4 m: the walker passes 0.2 m beside the point under the camera (pitch -86)."""
    scene = OverheadScene(W, H, camera_height_m=4.0, frames=150)
    ids, seen = ids_of_people(overhead_pipeline("below"), scene)
    assert ids[0] == {min(ids[0])} and seen[0] >= 145, (ids, seen)  # one id, from the third frame to the last
    assert all(len(v) == 1 for v in ids.values()) and len(ids) == 3
    # tracked in panorama pixels the same walk falls apart at the nadir
    ids_plain, _ = ids_of_people(overhead_pipeline("below", chart_beyond_deg=90.0), OverheadScene(W, H, camera_height_m=4.0, frames=150))
    assert len(ids_plain[0]) > 1
    # and the band alone loses them for the whole walk below -40
    _, seen_band = ids_of_people(overhead_pipeline("band"), OverheadScene(W, H, camera_height_m=4.0, frames=150))
    assert seen_band[0] < 100


def test_the_overhead_scene_renders_a_person_right_under_the_camera():
    scene = OverheadScene(W, H, camera_height_m=4.0, walkers=[GroundWalker(0.0, 0.0, 0.0, 0.0)], frames=1)
    img = scene.render(0.0)
    red = (img[..., 2] > 200) & (img[..., 1] < 50)
    rows = np.flatnonzero(red.any(axis=1))
    assert red[-1].all()  # every column of the bottom row: the person covers the nadir
    assert 90.0 - rows.min() / H * 180.0 == pytest.approx(-90.0 + math.degrees(math.atan2(0.25, 2.3)), abs=1.0)
    ((yaw, pitch, wd, hd),) = scene.truth(0.0)
    assert pitch == pytest.approx(-90.0)
    with pytest.raises(ValueError, match="camera_height_m"):
        OverheadScene(camera_height_m=0.0)


def test_the_scheduler_spends_detector_calls_on_views_as_on_sections():
    """Six of the 20 sources (6 sections, the nadir in 6 turned views and a ring of 8) per call: the views of the
    walker are taken more often than the empty ones, and everyone keeps one id."""
    p = overhead_pipeline("below", per_call=6)
    backend = p.detector.backend  # type: ignore[attr-defined]
    scene = OverheadScene(W, H, camera_height_m=4.0, frames=150)
    ids, seen = ids_of_people(p, scene)
    # six model inputs per call, views included, and the zoomed views of the small boxes looked at again
    assert p.detector.zoomed > 0 and backend.images == 6 * 150 + p.detector.zoomed  # type: ignore[attr-defined]
    assert all(len(v) == 1 for v in ids.values()) and min(seen.values()) >= 140, (ids, seen)
    counts = p.scheduler.counts
    # the source that keeps the person standing 7 m away is taken every call, the empty ones at their scan's pace
    (standing,) = p.detector.tiles_of(direction(*scene.truth(0.0)[2][:2])[None], W, H)  # type: ignore[attr-defined]
    assert len(counts) == 20 and counts[standing] >= 140 > 2 * min(counts), counts
    # the tracks tell the scheduler where they are: under the camera, the nadir's view in which they stand upright,
    # the one whose box the detection keeps
    from test_coverage import red_person

    owners = []
    for yaw in (0.0, 120.0, -120.0):
        img = np.full((H, W, 3), 90, np.uint8)
        red_person(img, yaw, -80.0, width_deg=6.0, height_deg=12.0)
        dets = p.detector.detect(img)
        (owner,) = p.detector.tiles_of(direction(yaw, -80.0)[None], W, H).tolist()  # type: ignore[attr-defined]
        assert len(dets) == 1 and dets.tiles.tolist() == [owner], (yaw, dets.tiles, owner)
        owners.append(owner)
    assert len(set(owners)) == 3 and all(6 <= k < 12 for k in owners)
    d = direction(0.0, -80.0)[None]
    seen_d, kept_d = p.detector.footprint_of(d, [6], W, H)  # type: ignore[attr-defined]
    assert seen_d.tolist() == [True] and kept_d.tolist() == [True]
    seen_b, kept_b = p.detector.footprint_of(d, [0, 1, 2, 3, 4, 5], W, H)  # type: ignore[attr-defined]
    assert seen_b.tolist() == [False] and kept_b.tolist() == [False]
