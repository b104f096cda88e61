"""Where people stand: the floor geometry, the choice between feet and head, the floor filter, and the pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appliance.config import GroundConfig, parse_config
from appliance.errors import ConfigError
from appliance.places.ground import FloorTrack, floor_distance, floor_point

G = GroundConfig()


def _pitches(hc: float, d: float, hidden_below: float = 0.0, height: float = 1.7) -> tuple[float, float]:
    """The world pitches of a standing person's box bottom and top (a point person: radius 0)."""
    return math.degrees(math.atan2(-(hc - hidden_below), d)), math.degrees(math.atan2(height - hc, d))


@pytest.mark.parametrize("hc", [1.0, 4.0, 10.0])
@pytest.mark.parametrize("d", [1.0, 3.0, 8.0])
def test_exact_directions_give_the_distance(hc, d):
    g = G.model_copy(update={"person_radius_m": 0.0})
    foot, top = _pitches(hc, d)
    dist = floor_distance(foot, top, hc, g)
    assert dist is not None and dist.metres == pytest.approx(d, rel=1e-6)
    assert dist.feet_visible


def test_hidden_feet_are_noticed_and_the_head_is_used():
    g = G.model_copy(update={"person_radius_m": 0.0})
    foot, top = _pitches(4.0, 4.0, hidden_below=0.9)
    dist = floor_distance(foot, top, 4.0, g)
    assert dist is not None and dist.source == "head" and not dist.feet_visible
    assert dist.metres == pytest.approx(4.0, rel=1e-6)
    # the feet alone would have put the person 29% farther
    feet_only = floor_distance(foot, top, 4.0, g, head_cut=True)
    assert feet_only is not None and feet_only.metres > 5.0


def test_a_box_cut_at_both_ends_gives_no_position():
    foot, top = _pitches(1.0, 1.0)
    assert floor_distance(foot, top, 1.0, G, feet_cut=True, head_cut=True) is None
    # a head level with the lens says nothing either
    assert floor_distance(*_pitches(1.7, 3.0), 1.7, G, feet_cut=True) is None


def test_the_feet_error_grows_with_the_square_of_the_distance_at_the_horizon():
    stds = []
    for d in (2.0, 4.0, 8.0, 16.0):
        foot, top = _pitches(1.0, d)
        dist = floor_distance(foot, top, 1.0, G, head_cut=True)
        assert dist is not None
        stds.append(dist.std)
    ratios = np.array(stds[1:]) / np.array(stds[:-1])
    assert np.all(ratios > 3.0)  # (1 + d^2): close to 4 when the distance doubles


def test_floor_point_conventions():
    # yaw 0 forward (x), yaw +90 to the right (y negative: y is left)
    assert np.allclose(floor_point(2.0, 0.0), [2.0, 0.0])
    assert np.allclose(floor_point(2.0, 90.0), [0.0, -2.0], atol=1e-9)


def test_the_floor_filter_smooths_a_walk_into_its_speed_and_direction():
    rng = np.random.default_rng(1)
    dt, v = 1 / 15, np.array([1.2, -0.5])
    f = FloorTrack(np.zeros(2), np.eye(2) * 0.01, accel_std=2.0)
    for k in range(1, 60):
        f.predict(dt)
        f.update(v * k * dt + rng.normal(0, 0.1, 2), np.eye(2) * 0.01)
    assert np.allclose(f.velocity, v, atol=0.25)
    assert np.allclose(f.position, v * 59 * dt, atol=0.15)


def test_a_person_standing_still_stays_put_and_a_jump_is_believed_less():
    f = FloorTrack(np.array([3.0, 1.0]), np.eye(2) * 0.01, accel_std=2.0)
    for _ in range(20):
        f.predict(1 / 15)
        f.update(np.array([3.0, 1.0]), np.eye(2) * 0.01)
    f.predict(1 / 15)
    f.update(np.array([8.0, 1.0]), np.eye(2) * 0.01)  # someone else's box for one frame
    assert f.position[0] < 3.5


def test_floor_zones_need_the_mount_height():
    with pytest.raises(ConfigError, match="mount.height_m"):
        parse_config({"zones": [{"name": "desk", "polygon_m": [[0, 0], [1, 0], [1, 1]]}]})


def test_the_pipeline_puts_people_where_they_stand():
    """The overhead scene at 4 m and at robot height (1 m): every person at 2 to 8 m within 0.4 m, feet seen or not."""
    from appliance.devkit.floor_scene import floor_position_errors as run

    for height in (4.0, 1.0):
        rows = run(height, 24)
        for r in rows:
            if r["distance_m"] >= 2.0:
                assert r["frames"] >= 12, r
                assert r["median_m"] < 0.4, r
        hidden = [r for r in rows if r["feet"] == "hidden" and r["distance_m"] in (2.0, 4.0)]
        assert all(r["source"] == "head" for r in hidden), hidden


def test_no_height_no_positions():
    from appliance.camera.synthetic import OverheadScene
    from appliance.devkit.blobs import overhead_pipeline

    p = overhead_pipeline("below")
    scene = OverheadScene(frames=6)
    for frame in scene:
        out = p.process(frame.image, frame.index, frame.timestamp)
    assert out.tracks and all(t.ground is None for t in out.tracks)
    assert all(t.as_dict()["ground"] is None for t in out.tracks)
