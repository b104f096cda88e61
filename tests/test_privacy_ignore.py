"""Privacy sectors with ignore = true: the people inside are never tracked, in the camera's or the world's frame."""

from __future__ import annotations

import math

from appliance.camera.synthetic import OverheadScene
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import red_detector
from appliance.pipeline import Pipeline
from appliance.rotation import ypr_to_matrix

# the overhead scene's third person stands at (-5, -5): yaw -135 degrees, for good
STANDING_YAW = -135.0


def _pipeline(sectors, estimate=False):
    cfg = with_overrides(
        ApplianceConfig(),
        detection={"coverage": "below"},
        ego={"enabled": True, "estimate": estimate},
        reid={"enabled": False},
        privacy={"sectors": sectors},
    )
    return Pipeline(cfg, detector=red_detector(cfg), embedder=None, fps=15.0)


def _yaws(sectors, external=None, frames=20):
    p = _pipeline(sectors)
    seen = []
    for frame in OverheadScene(frames=frames):
        out = p.process(frame.image, frame.index, frame.timestamp, external=external)
        seen += [t.yaw for t in out.tracks]
    return seen, p


def _near(yaws, target, within=10.0):
    return [y for y in yaws if abs((y - target + 180.0) % 360.0 - 180.0) < within]


def test_people_in_an_ignored_camera_sector_are_never_tracked():
    free, _ = _yaws([])
    assert _near(free, STANDING_YAW), "without the sector the standing person is tracked"
    hidden, p = _yaws([{"yaw_deg": [-150, -120], "frame": "camera", "ignore": True}])
    assert not _near(hidden, STANDING_YAW) and p.detections_ignored > 0
    assert len(hidden) > 0  # the others still are


def test_an_ignored_world_sector_follows_the_world_while_the_camera_is_turned():
    turned = ypr_to_matrix(90.0, 0.0, 0.0)  # the camera's heading: the person at camera yaw -135 is at world yaw -45
    world = [{"yaw_deg": [-60, -30], "frame": "world", "ignore": True}]
    seen, p = _yaws(world, external=turned)
    assert not _near(seen, STANDING_YAW) and p.detections_ignored > 0
    # the same sector in the camera's frame is elsewhere: the person is tracked
    seen, _ = _yaws([{"yaw_deg": [-60, -30], "frame": "camera", "ignore": True}], external=turned)
    assert _near(seen, STANDING_YAW)


def test_a_sector_without_ignore_only_masks_pictures():
    seen, p = _yaws([{"yaw_deg": [-150, -120], "frame": "camera"}])
    assert _near(seen, STANDING_YAW) and p.ignore is None and math.isfinite(p.detections_ignored)


def test_the_detection_worker_drops_them_too_with_the_orientation_of_its_frame():
    p = _pipeline([{"yaw_deg": [-60, -30], "frame": "world", "ignore": True}])
    turned = ypr_to_matrix(90.0, 0.0, 0.0)
    seen = []
    for frame in OverheadScene(frames=20):
        out, job = p.track(frame.image, frame.index, frame.timestamp, external=turned, start_detection=True)
        assert job is not None and job.orientation is not None
        p.apply_detection(p.run_detection(job))
        seen += [t.yaw for t in out.tracks]
    assert seen and not _near(seen, STANDING_YAW) and p.detections_ignored > 0


def test_a_camera_without_estimation_and_without_a_pushed_heading_stays_sure():
    """ego.estimate = false on a static camera: its world is its own frame, so privacy masks are not widened to everything;
    a pushed heading that goes stale makes it unsure."""
    p = _pipeline([])
    for frame in OverheadScene(frames=40):
        out = p.process(frame.image, frame.index, frame.timestamp)
    assert out.ego.uncertainty_deg == 0.0
    p.process(frame.image, 40, 40 / 15, external=ypr_to_matrix(10.0, 0.0, 0.0))
    for k in range(41, 60):
        out = p.process(frame.image, k, k / 15)
    assert out.ego.uncertainty_deg > 5.0


def test_nobody_is_tracked_above_max_pitch_in_the_world_the_camera_s_orientation_applied():
    """detection.max_pitch_deg judges each box's centre in the world: the overhead scene's people stand below the
    camera's horizon, so with the camera level and max_pitch_deg = 0 all are kept; with the same pictures and a
    pushed orientation 60 degrees nose up, those more than 60 degrees below the camera's horizon stay below the
    world's and the rest are above it: dropped, and counted."""

    def tracked(tilt_deg):
        cfg = with_overrides(
            ApplianceConfig(),
            detection={"coverage": "below", "max_pitch_deg": 0.0},
            ego={"enabled": True, "estimate": False},
            reid={"enabled": False},
        )
        p = Pipeline(cfg, detector=red_detector(cfg), embedder=None, fps=15.0)
        pitches = []
        for frame in OverheadScene(frames=12):
            out = p.process(frame.image, frame.index, frame.timestamp, external=ypr_to_matrix(0.0, tilt_deg, 0.0))
            pitches += [t.world_pitch for t in out.tracks]
        return pitches, p.detections_above

    level, dropped_level = tracked(0.0)
    assert level and dropped_level == 0
    tilted, dropped_tilted = tracked(60.0)
    assert dropped_tilted > 0 and len(tilted) < len(level)
    assert all(pitch <= 0.0 for pitch in tilted)
