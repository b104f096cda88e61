"""vision.plausibility: the physical rules a box beyond the band must meet to be a person."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appliance.vision.plausibility import (
    RULES,
    PlausibilityRules,
    SizeBounds,
    angular_size_ok,
    below_max_pitch,
    person_extent_deg,
    plausible,
    size_fits_mount,
    size_within_bounds,
    view_score_ok,
)


def person_box(distance_m: float, mount_m: float, height_m: float = 1.75, width_m: float = 0.5) -> tuple[float, float, float]:
    """(centre pitch, angular width, angular height) of the box around a standing person, from the geometry."""
    lo, hi = person_extent_deg(distance_m, mount_m, height_m, width_m)
    lens_level = min(mount_m, height_m)  # the body's closest point to the lens
    width = math.degrees(2 * math.asin(width_m / 2 / math.hypot(distance_m, mount_m - lens_level)))
    return float((lo + hi) / 2 - 90.0), width, float(hi - lo)


def test_the_extent_is_the_exact_angle_not_a_small_angle_one():
    # brute force: the outline of the cylinder in the vertical plane through it, densely sampled
    for x, h, hp, w in [(3.0, 1.0, 1.75, 0.5), (0.6, 1.0, 1.75, 0.5), (0.1, 3.0, 1.7, 0.5), (8.0, 10.0, 1.2, 0.3)]:
        s = np.linspace(0.0, 1.0, 2001)
        xs = np.concatenate([x - w / 2 + w * s, x - w / 2 + w * s, np.full_like(s, x - w / 2), np.full_like(s, x + w / 2)])
        ys = np.concatenate([np.zeros_like(s), np.full_like(s, hp), hp * s, hp * s])
        angles = np.degrees(np.arctan2(xs, h - ys))
        lo, hi = person_extent_deg(x, h, hp, w)
        assert lo == pytest.approx(angles.min(), abs=1e-6) and hi == pytest.approx(angles.max(), abs=1e-6)
    # 0.6 m from a 1 m lens a 1.75 m person spans 110 deg (a small-angle H / d would say 167)
    lo, hi = person_extent_deg(0.6, 1.0, 1.75, 0.0)
    assert hi - lo == pytest.approx(math.degrees(math.atan2(0.6, 1.0 - 1.75) - math.atan2(0.6, 1.0)), abs=1e-9)
    assert 105.0 < hi - lo < 115.0


def test_a_standing_person_at_3_m_from_a_1_m_lens_passes():
    rules = PlausibilityRules(mount_height_m=1.0)
    pitch, width, height = person_box(3.0, 1.0)
    assert -10.0 < pitch < 0.0 and 30.0 < height < 36.0 and 8.0 < width < 11.0
    assert size_fits_mount([pitch], [width], [height], rules).tolist() == [True]
    assert plausible([pitch], [width], [height], [0.8], [True], rules).keep.tolist() == [True]
    # so do people of other heights, nearer and further, and seen from a ceiling or a mast
    for d, h, hp in [(1.5, 1.0, 1.2), (6.0, 1.0, 1.9), (0.4, 3.0, 1.7), (4.0, 3.0, 1.7), (0.2, 6.0, 1.7), (8.0, 10.0, 1.8)]:
        p, w, hh = person_box(d, h, hp)
        assert size_fits_mount([p], [w], [hh], PlausibilityRules(mount_height_m=h)).tolist() == [True], (d, h, hp)


def test_a_box_too_big_or_too_small_for_anyone_there_fails():
    rules = PlausibilityRules(mount_height_m=3.0)
    pitch, width, height = person_box(4.0, 3.0)
    bottom = pitch - height / 2  # the feet stay where they are; the box's top moves
    heights = np.array([height, 2.0 * height, height, 0.15 * height])
    widths = [width, width, 3.0 * width, width]
    assert size_fits_mount(bottom + heights / 2, widths, heights, rules).tolist() == [
        True,
        False,  # twice as tall as the tallest person standing there
        False,  # three times as wide
        False,  # a sliver: a seated person there spans 12 deg, the box 3
    ]


def test_a_70_degree_high_box_at_pitch_minus_40_fails():
    # a ghost filling a view: without the mount height it is bigger than any person measured in a view
    assert angular_size_ok([-40.0], [60.0], [70.0], PlausibilityRules()).tolist() == [False]
    assert plausible([-40.0], [60.0], [70.0], [0.6], [True]).rejected_by["size"].tolist() == [True]
    # under a 3 m ceiling camera its bottom (pitch -75) puts the feet 0.8 m out, where nobody is 70 degrees tall
    assert size_fits_mount([-40.0], [30.0], [70.0], PlausibilityRules(mount_height_m=3.0)).tolist() == [False]
    # beside a lens 1 m up it is what a person 0.3 m away spans: physics allows it there
    assert size_fits_mount([-40.0], [30.0], [70.0], PlausibilityRules(mount_height_m=1.0)).tolist() == [True]


def test_feet_at_or_above_the_horizon_are_nobody_with_the_mount_height_known():
    rules = PlausibilityRules(mount_height_m=2.0)
    # a box in a ceiling (centre +40, 70 high: its bottom at +5) and a small one above the lens
    assert size_fits_mount([40.0, 20.0, 3.0], [60.0, 5.0, 5.0], [70.0, 10.0, 5.0], rules).tolist() == [False, False, False]


def test_without_the_height_the_aspect_is_loose_near_the_nadir_only():
    bounds = SizeBounds()
    # a blob wider than tall: a person seen from above at the nadir, nobody at the horizon
    assert size_within_bounds([-88.0, -5.0], [18.0, 18.0], [10.0, 10.0], bounds).tolist() == [True, False]
    # a person standing, taller than wide, passes at both
    assert size_within_bounds([-88.0, -5.0], [8.0, 8.0], [20.0, 20.0], bounds).tolist() == [True, True]
    mw, mh, lo, hi = bounds.at(np.array([0.0, 75.0, -90.0]))
    assert hi.tolist() == pytest.approx([1.5, 2.0, 2.5]) and (lo < hi).all() and (mw > 0).all() and (mh > 0).all()


def test_a_box_above_the_max_pitch_fails_wherever_it_came_from():
    rules = PlausibilityRules(max_pitch_deg=30.0)
    assert below_max_pitch([29.0, 31.0, -80.0], rules).tolist() == [True, False, True]
    v = plausible([35.0, 35.0, 10.0], [10.0, 10.0, 10.0], [20.0, 20.0, 20.0], [0.9, 0.9, 0.9], [True, False, True], rules)
    assert v.keep.tolist() == [False, False, True]
    assert v.rejected_by["max_pitch"].tolist() == [True, True, False]
    # None: anywhere
    assert below_max_pitch([89.0], PlausibilityRules()).tolist() == [True]


def test_the_band_keeps_its_boxes_the_views_need_size_and_score():
    rules = PlausibilityRules(view_min_score=0.5)
    pitch, width, height, score = [-40.0, -40.0, -50.0, -50.0], [60.0, 60.0, 8.0, 8.0], [70.0, 70.0, 20.0, 20.0], [0.3, 0.3, 0.4, 0.6]
    v = plausible(pitch, width, height, score, [False, True, True, True], rules)
    assert v.keep.tolist() == [True, False, False, True]
    assert set(v.rejected_by) == set(RULES)
    assert v.rejected_by["size"].tolist() == [False, True, False, False]
    assert v.rejected_by["view_score"].tolist() == [False, True, True, False]
    assert view_score_ok([0.1, 0.1], [False, True], rules).tolist() == [True, False]
    empty = plausible([], [], [], [], [])
    assert empty.keep.shape == (0,) and all(r.shape == (0,) for r in empty.rejected_by.values())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"mount_height_m": 0.0}, "mount_height_m"),
        ({"mount_height_m": float("nan")}, "mount_height_m"),
        ({"person_height_m": (2.1, 1.0)}, "person_height_m"),
        ({"person_height_m": (1.0,)}, "person_height_m"),
        ({"person_width_m": (0.0, 0.8)}, "person_width_m"),
        ({"size_tolerance": 0.9}, "size_tolerance"),
        ({"size_margin_deg": -1.0}, "size_margin_deg"),
        ({"max_pitch_deg": 95.0}, "max_pitch_deg"),
        ({"max_pitch_deg": -90.0}, "max_pitch_deg"),
        ({"view_min_score": 1.5}, "view_min_score"),
    ],
)
def test_bad_rules_say_which_parameter_and_why(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PlausibilityRules(**kwargs)


def test_bad_size_bounds_say_what_is_wrong():
    with pytest.raises(ValueError, match="increase strictly from 0 to 90"):
        SizeBounds(pitch_deg=(0.0, 60.0, 60.0, 90.0))
    with pytest.raises(ValueError, match="one value per pitch knot"):
        SizeBounds(max_width_deg=(50.0, 50.0))
    with pytest.raises(ValueError, match="positive"):
        SizeBounds(max_height_deg=(62.0, -1.0, 62.0))
    with pytest.raises(ValueError, match="below max_aspect"):
        SizeBounds(min_aspect=(2.0, 0.15, 0.4))
    with pytest.raises(ValueError, match="one length"):
        plausible([1.0, 2.0], [1.0], [1.0], [1.0], [True])
    with pytest.raises(ValueError, match="mount_height_m"):
        size_fits_mount([1.0], [1.0], [1.0], PlausibilityRules())


def test_on_real_footage_the_ghost_goes_and_the_people_stay(yolox_path, meeting_frames):
    """The meeting clip's first frame turned 55 degrees about the axis at yaw 225 (as tools/coverage_check.py turns
    it): the ring's view at yaw 90 sees tables and floor and calls the whole view a person (about 68 x 69 deg at
    pitch -40). With detection.rules.enabled (the default) the detector publishes no such box (the near look finds
    nobody in it), and every person the views find without the rules is still found."""
    from appliance.config import ApplianceConfig, with_overrides
    from appliance.rotation import EquirectRotator, ypr_to_matrix
    from appliance.vision.factory import build_detector

    base = with_overrides(ApplianceConfig(), models_dir=str(yolox_path.parent))
    band = build_detector(with_overrides(base, detection={"coverage": "band"}))
    ruled = build_detector(with_overrides(base, detection={"coverage": "below"}))
    unruled = build_detector(with_overrides(base, detection={"coverage": "below", "rules": {"enabled": False}}))
    frame = meeting_frames[0]
    h, w = frame.shape[:2]
    ghosts = people = 0
    try:
        from appliance.charts import SphereBoxes

        ref = SphereBoxes.from_panorama(band.detect(frame).boxes, w, h)
        for axis in (225.0, 45.0):
            R = ypr_to_matrix(axis, 0.0, 0.0) @ ypr_to_matrix(0.0, -55.0, 0.0) @ ypr_to_matrix(axis, 0.0, 0.0).T
            turned = EquirectRotator().apply(frame, R)
            before, after = unruled.detect(turned), ruled.detect(turned)
            ghosts += int((before.sphere.sizes_deg[:, 1] > 60.0).sum())
            assert not (after.sphere.sizes_deg[:, 1] > 60.0).any(), after.sphere.sizes_deg
            # too large for the caps: a second look, which finds nobody there, drops it
            assert ruled.rejected["size"] + ruled.rejected["near"] >= 1 or not ghosts
            # each reference person, carried through the turn, found (a box centred within 0.6 of their width) before
            # the rules, is found after them
            for found in (before, after):
                angle = np.degrees(np.arccos(np.clip((ref.centres @ R.T) @ found.sphere.centres.T, -1.0, 1.0)))
                hit = (angle < 0.6 * ref.sizes_deg[:, :1]).any(axis=1) if len(found) else np.zeros(len(ref), bool)
                if found is before:
                    was = hit
                else:
                    assert hit[was].all(), (axis, np.flatnonzero(was & ~hit))
                    people += int(was.sum())
    finally:
        for d in (band, ruled, unruled):
            d.close()
    assert ghosts >= 1, "the view at yaw 90 no longer calls the whole view a person, as it did when this test was written"
    assert people >= 2


def test_the_near_look_takes_the_boxes_beyond_the_caps_that_only_size_refuses():
    from appliance.vision.plausibility import near_look

    # (pitch, width, height, score): a person beside the camera, a flat speck, a seated person or a chair within the
    # caps, wider than arm's reach, beside the camera but unsure, the mount rule's box of floor
    boxes = [(-45.0, 70.0, 40.0, 0.8), (-65.0, 9.0, 4.0, 0.8), (-53.0, 32.7, 35.7, 0.6), (-40.0, 160.0, 60.0, 0.8)]
    boxes += [(-45.0, 70.0, 40.0, 0.3), (-55.0, 127.0, 70.0, 0.6)]
    p, w, h, s = (np.array(c) for c in zip(*boxes))
    view = np.ones(len(p), bool)
    bare = PlausibilityRules()
    assert near_look(p, w, h, plausible(p, w, h, s, view, bare), bare).tolist() == [True, False, False, False, False, True]
    mount = PlausibilityRules(mount_height_m=1.6)
    verdict = plausible(p, w, h, s, view, mount)
    assert verdict.keep[5]  # the floor passes the mount's rule: the look is what drops it
    assert near_look(p, w, h, verdict, mount).tolist() == [True, False, False, False, False, True]
