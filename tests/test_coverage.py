"""Detection beyond the band: perspective views below and above it, boxes carried to the sphere, merged there."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appliance import geometry
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import red_detector
from appliance.errors import ConfigError
from appliance.perspective import View, view_vectors_to_pixels
from appliance.rotation import pixels_to_vectors
from appliance.vision.coverage import CoverageDetector, coverage_views, drop_contained, merge_on_sphere
from appliance.vision.detect import SectionedDetector

W, H = 1280, 640


def red_person(img: np.ndarray, yaw: float, pitch: float, width_deg: float = 8.0, height_deg: float = 20.0) -> None:
    """Paint the directions of an upright person (a patch of yaw x pitch seen from the camera) red."""
    h, w = img.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    # a person standing below the camera: a patch of the ground-facing sphere, in a view looking at them upright
    view = View(yaw, pitch, 0.0, 90.0, 400, 400)
    vx, vy, front = view_vectors_to_pixels(pixels_to_vectors(xs, ys, w, h).reshape(-1, 3), view)
    f = view.focal_px
    half_w, half_h = f * math.tan(math.radians(width_deg / 2)), f * math.tan(math.radians(height_deg / 2))
    inside = front & (np.abs(vx - 200) < half_w) & (np.abs(vy - 200) < half_h)
    img[inside.reshape(h, w)] = (0, 0, 255)


def detector(coverage: str, **detection) -> CoverageDetector | SectionedDetector:
    return red_detector(with_overrides(ApplianceConfig(), detection={"coverage": coverage, **detection}))


def centres(dets, w=W, h=H):
    yaw, pitch = geometry.pixel_to_angles(np.mod(dets.boxes[:, 0] + dets.boxes[:, 2] / 2, w), dets.boxes[:, 1] + dets.boxes[:, 3] / 2, w, h)
    return np.stack([yaw, pitch], axis=1)


def contains(boxes, yaw, pitch, w=W, h=H) -> bool:
    x, y = geometry.angles_to_pixel(yaw, pitch, w, h)
    return any(float(np.mod(x - b[0], w)) <= b[2] and b[1] <= y <= b[1] + b[3] for b in boxes)


def test_the_layouts():
    dc = ApplianceConfig().detection
    assert coverage_views(dc) == []
    below = coverage_views(dc.model_copy(update={"coverage": "below", "views": dc.views.model_copy(update={"pole_rotations": 1})}))
    assert len(below) == 9 and below[0].pitch_deg == -90.0 and {v.pitch_deg for v in below[1:]} == {-40.0}
    assert sorted(round(v.yaw_deg) for v in below[1:]) == [-180, -135, -90, -45, 0, 45, 90, 135]
    sphere = coverage_views(dc.model_copy(update={"coverage": "sphere", "views": dc.views.model_copy(update={"pole_rotations": 1})}))
    assert len(sphere) == 18 and sphere[-1].pitch_deg == 90.0 and sum(v.pitch_deg == 40.0 for v in sphere) == 8
    # by default each pole in six views turned in 60-degree steps
    below = coverage_views(dc.model_copy(update={"coverage": "below"}))
    assert len(below) == 14 and [v.roll_deg for v in below if v.pitch_deg == -90.0] == [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
    assert len(coverage_views(dc.model_copy(update={"coverage": "sphere"}))) == 28
    with pytest.raises(ConfigError, match="coverage"):
        with_overrides(ApplianceConfig(), detection={"coverage": "everywhere"})
    # the scheduler's tiles: 6 sections and 14 views below
    assert (
        len(with_overrides(ApplianceConfig(), detection={"coverage": "below", "schedule": {"tiles_per_call": 20}}).detection.view_aims())
        == 14
    )
    with pytest.raises(ConfigError, match="must not exceed the tiles"):
        with_overrides(ApplianceConfig(), detection={"coverage": "below", "schedule": {"tiles_per_call": 21}})
    with pytest.raises(ConfigError, match="pole_rotations"):
        with_overrides(ApplianceConfig(), detection={"views": {"pole_rotations": 0}})
    with pytest.raises(ConfigError, match="views.size"):
        with_overrides(ApplianceConfig(), detection={"views": {"size": 400}})


def test_the_poles_views_have_their_own_size():
    dc = with_overrides(ApplianceConfig(), detection={"coverage": "sphere", "views": {"pole_size": 256}}).detection
    views = coverage_views(dc)
    poles = [(v.width, v.height) for v in views if abs(v.pitch_deg) == 90.0]
    rings = [(v.width, v.height) for v in views if abs(v.pitch_deg) != 90.0]
    assert len(poles) == 12 and set(poles) == {(256, 256)}
    assert len(rings) == 16 and set(rings) == {(416, 416)}
    # 0: the rings' size; by default 320
    assert {v.width for v in coverage_views(dc.model_copy(update={"views": dc.views.model_copy(update={"pole_size": 0})}))} == {416}
    below = coverage_views(with_overrides(ApplianceConfig(), detection={"coverage": "below"}).detection)
    assert sorted({(v.pitch_deg, v.width) for v in below}) == [(-90.0, 320), (-40.0, 416)]
    for bad in (32, 48, 100, -32, 1312):
        with pytest.raises(ConfigError, match="pole_size"):
            with_overrides(ApplianceConfig(), detection={"views": {"pole_size": bad}})


def test_the_detector_gets_each_view_at_its_size_and_finds_a_person_under_the_camera():
    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, 30.0, -80.0)
    det = detector("below", views={"pole_size": 288})
    sizes = []
    infer = det.backend.infer
    det.backend.infer = lambda images, threads: sizes.extend(im.shape[:2] for im in images) or infer(images, threads)
    dets = det.detect(img)
    assert sizes.count((288, 288)) == 6 and sizes.count((416, 416)) == 8  # the band's sections are 320 x 416
    assert len(dets) == 1 and contains(dets.boxes, 30.0, -80.0), dets.boxes


def test_a_person_below_the_band_is_found_by_the_views_once():
    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, 30.0, -60.0)
    red_person(img, -100.0, 0.0)  # one in the band as well
    assert len(detector("band").detect(img)) == 1
    dets = detector("below").detect(img)
    assert len(dets) == 2, dets.boxes
    got = sorted(centres(dets).tolist())
    assert got[0] == pytest.approx([-100.0, 0.0], abs=1.5)
    # below the band the hull is the view box's outline in the panorama (wider at its foot): it holds the person
    assert contains(dets.boxes, 30.0, -60.0) and got[1][1] == pytest.approx(-60.0, abs=2.5)


def test_a_person_below_on_the_seam_is_one_box_across_it():
    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, 180.0, -55.0)
    dets = detector("below").detect(img)
    assert len(dets) == 1
    x, _, w, _ = dets.boxes[0]
    assert x + w > W  # written across the seam, as the band writes such boxes
    ((yaw, pitch),) = centres(dets)
    assert abs(geometry.wrap_yaw(yaw - 180.0)) < 2.0 and pitch == pytest.approx(-55.0, abs=2.0)


def test_a_person_above_is_seen_with_the_sphere_only():
    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, -60.0, 55.0)
    assert len(detector("below").detect(img)) == 0
    dets = detector("sphere").detect(img)
    assert len(dets) == 1 and contains(dets.boxes, -60.0, 55.0)


def test_duplicates_merge_on_the_sphere_and_parts_go():
    from appliance.charts import angles_to_directions as _directions

    # one person seen by three sources (centres 1-2 degrees apart), a neighbour 8 degrees away (16 of yaw at -60)
    yaw, pitch = np.array([30.0, 31.5, 29.0, 47.5]), np.array([-60.0, -59.0, -61.0, -60.0])
    sizes = np.array([[8.0, 20.0], [7.5, 19.0], [8.5, 21.0], [8.0, 20.0]])
    placement = np.array([0.8, 0.5, 0.9, 0.6])  # the second is the best placed of the three
    keep = merge_on_sphere(_directions(yaw, pitch), sizes, placement)
    assert keep.tolist() == [False, True, False, True]
    # a part of a person (its centre 7 degrees up the person, 20 tall) merges into the person; a neighbour beside does not
    part = merge_on_sphere(_directions(np.array([30.0, 30.0, 41.0]), np.array([-60.0, -53.0, -60.0])), sizes[:3], np.array([0.1, 0.5, 0.2]))
    assert part.tolist() == [True, False, True]
    # the band's own boxes were settled by its NMS: a person half behind another stays two
    behind = _directions(np.array([30.0, 32.0]), np.array([-10.0, -12.0]))
    assert merge_on_sphere(behind, sizes[:2], np.array([0.1, 0.2])).tolist() == [True, False]
    assert merge_on_sphere(behind, sizes[:2], np.array([0.1, 0.2]), settled=np.array([True, True])).tolist() == [True, True]
    boxes = np.array([[100.0, 100.0, 50.0, 100.0], [110.0, 120.0, 20.0, 40.0], [1270.0, 100.0, 30.0, 60.0], [1275.0, 120.0, 10.0, 20.0]])
    # the second lies inside the first; the fourth inside the third, across the seam
    assert drop_contained(boxes, 1280.0).tolist() == [True, False, True, False]
    # settled boxes (the band's) stay whatever holds them, and a box that holds one goes
    assert drop_contained(boxes, 1280.0, settled=np.array([False, True, False, True])).tolist() == [False, True, False, True]


def test_a_real_person_turned_below_the_band_is_found_by_the_real_model(yolox_path, meeting_frames):
    """The meeting clip's first frame with the sphere turned 55 degrees: the man at yaw 48 sits at pitch -53."""
    from appliance.rotation import EquirectRotator, ypr_to_matrix
    from appliance.vision.factory import build_detector

    turned = EquirectRotator().apply(meeting_frames[0], ypr_to_matrix(0.0, -55.0, 0.0))
    h, w = turned.shape[:2]
    base = with_overrides(ApplianceConfig(), models_dir=str(yolox_path.parent))
    band, below = (build_detector(with_overrides(base, detection={"coverage": c})) for c in ("band", "below"))
    try:
        assert isinstance(below, CoverageDetector) and "14 views (below)" in below.description
        assert not contains(band.detect(turned).boxes, 48.0, -53.0, w, h)
        assert contains(below.detect(turned).boxes, 48.0, -53.0, w, h)
    finally:
        band.close()
        below.close()


def test_a_ceiling_camera_sees_a_person_below_through_the_same_pipeline():
    """One fisheye looking down (ceiling-fisheye): stitched to the lower hemisphere, where the views find the person."""
    from appliance.camera.profiles import load_profile
    from appliance.camera.stitch import Stitcher, render_dual_fisheye

    scene = np.full((H, W, 3), 90, np.uint8)
    red_person(scene, -120.0, -55.0)
    prof = load_profile("ceiling-fisheye")
    frame = render_dual_fisheye(scene, prof, (720, 720))
    pano = Stitcher(prof, (720, 720), (W, H))(frame)
    assert len(detector("band").detect(pano)) == 0
    dets = detector("below").detect(pano)
    assert len(dets) == 1 and contains(dets.boxes, -120.0, -55.0)


def test_re_id_crops_below_the_band_come_from_a_perspective_view():
    """A person at pitch -60: the panorama stretches them sideways; the crop the model gets shows them upright."""
    from appliance.perspective import box_to_panorama
    from appliance.vision.reid import CROP_SIZE, crop_for_embedding, crop_wrapped

    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, 20.0, -60.0, width_deg=8.0, height_deg=24.0)
    view = View(20.0, -60.0, 0.0, 90.0, 400, 400)
    f = view.focal_px
    hw, hh = f * math.tan(math.radians(4.0)), f * math.tan(math.radians(12.0))
    box = box_to_panorama((200 - hw, 200 - hh, 2 * hw, 2 * hh), view, W, H).box
    flat = crop_wrapped(img, box, W)
    upright = crop_for_embedding(img, box, W, beyond_deg=45.0)
    assert upright.shape[:2] == (CROP_SIZE[1], CROP_SIZE[0])

    def red_aspect(c):  # height / width of the red region
        ys, xs = np.nonzero((c[..., 2] > 200) & (c[..., 1] < 60))
        return (ys.max() - ys.min() + 1) / (xs.max() - xs.min() + 1)

    assert red_aspect(flat) < 1.5 < 2.3 < red_aspect(upright)  # 24 x 8 degrees: about 3 to 1 when upright
    # in the band, or with the limit at 90, it is the panorama's crop as before
    np.testing.assert_array_equal(crop_for_embedding(img, box, W, beyond_deg=90.0), flat)
