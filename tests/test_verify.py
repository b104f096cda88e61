"""The second look at a view's small boxes (vision.verify): the zoomed view, the match in it, the cascade."""

from __future__ import annotations

import math

import numpy as np
import pytest
from blob_detector import RedBlobBackend, red_detector
from test_coverage import red_person

from appliance.charts import angles_to_directions
from appliance.config import ApplianceConfig, with_overrides
from appliance.errors import ConfigError
from appliance.perspective import View, view_pixels_to_vectors, view_vectors_to_pixels
from appliance.vision.coverage import CoverageDetector
from appliance.vision.detect import SectionedDetector
from appliance.vision.factory import zoom_check
from appliance.vision.verify import ZoomCheck, found_in_zoom, needs_zoom, verify, zoom_fov_deg, zoom_view

W, H = 1280, 640


def test_the_zoomed_view_is_centred_on_the_box_and_the_box_fills_its_share():
    check = ZoomCheck(fill=0.4, size=256)
    d = angles_to_directions(30.0, -60.0).reshape(3)
    v = zoom_view(d, np.array([0.0, 1.0, 0.0]), 6.0, 5.0, check)
    x, y, front = view_vectors_to_pixels(d, v)
    assert bool(front) and float(x) == pytest.approx(128.0, abs=1e-6) and float(y) == pytest.approx(128.0, abs=1e-6)
    assert (v.width, v.height) == (256, 256)
    # the box's larger side (6 deg) spans 0.4 of the view
    assert math.tan(math.radians(3.0)) / math.tan(math.radians(v.hfov_deg / 2)) == pytest.approx(0.4)
    assert zoom_fov_deg(6.0, 5.0, 0.4) == pytest.approx(v.hfov_deg)
    assert zoom_fov_deg(0.1, 0.1, 0.4) == 5.0  # a speck is not magnified without end


def test_the_zoomed_view_is_turned_as_the_view_that_found_the_box():
    # a turned view of the nadir: a person upright in it stays upright in the zoomed view
    source = View(0.0, -90.0, 120.0, 90.0, 416, 416)
    d = view_pixels_to_vectors(np.array([300.0]), np.array([150.0]), source)[0]
    v = zoom_view(d, source.matrix[:, 1], 5.0, 12.0, ZoomCheck())
    up_src = source.matrix[:, 1] - (source.matrix[:, 1] @ d) * d
    assert v.matrix[:, 1] @ (up_src / np.linalg.norm(up_src)) == pytest.approx(1.0, abs=1e-9)
    assert v.matrix[:, 2] @ d == pytest.approx(1.0, abs=1e-9)


def test_a_person_where_the_box_is_confirms_it_and_nothing_else_does():
    v = View(0.0, -60.0, 0.0, zoom_fov_deg(5.0, 10.0, 0.4), 256, 256)
    box_h = 0.4 * 256  # the box's height in the zoomed view
    person = [128 - 20, 128 - box_h / 2, 40, box_h, 0.7]
    assert found_in_zoom(np.array([person]), v, 5.0, 10.0, 0.4)
    assert not found_in_zoom(np.zeros((0, 5)), v, 5.0, 10.0, 0.4)  # nothing found
    assert not found_in_zoom(np.array([[*person[:4], 0.3]]), v, 5.0, 10.0, 0.4)  # too unsure
    assert not found_in_zoom(np.array([[0, 0, 40, box_h, 0.9]]), v, 5.0, 10.0, 0.4)  # someone else, in a corner
    assert not found_in_zoom(np.array([[118, 118, 20, 20, 0.9]]), v, 5.0, 10.0, 0.4)  # a speck, a fifth of the height
    assert found_in_zoom(np.array([[60, 20, 130, 2 * box_h, 0.9]]), v, 5.0, 10.0, 0.4)  # the whole person, the box a part


def stub_renderer():
    seen: list[View] = []

    def render(frame, view):
        seen.append(view)
        return np.zeros((view.height, view.width, 3), np.uint8)

    return render, seen


def test_verify_drops_a_small_box_the_zoomed_view_does_not_find_and_keeps_one_it_does():
    check = ZoomCheck(below_deg=12.0, fill=0.4, size=256, min_score=0.4)
    # two small boxes, one large, and a second view's copy of the first small one (2 deg off: on the sphere, 1 deg)
    dirs = angles_to_directions(np.array([10.0, 50.0, 90.0, 12.0]), np.full(4, -60.0)).reshape(-1, 3)
    sizes = np.array([[6.0, 5.0], [6.0, 5.0], [10.0, 25.0], [5.0, 4.5]])
    ups = np.tile([0.0, 1.0, 0.0], (4, 1))
    render, seen = stub_renderer()
    calls = []

    def infer(batch):
        calls.append(len(batch))
        centre = [128 - 30, 128 - 40, 60, 80, 0.8]
        return [np.array([centre]), np.zeros((0, 5))]  # the first small box is found again, the second is not

    keep, looked = verify(np.zeros((H, W, 3), np.uint8), dirs, sizes, ups, check, render, infer)
    assert keep.tolist() == [True, False, True, True] and looked == 2  # the copy shares the first one's look
    assert calls == [2] and len(seen) == 2  # the large box is not looked at again
    assert needs_zoom(sizes, check).tolist() == [True, True, False, True]
    assert not needs_zoom(sizes, ZoomCheck(below_deg=0.0)).any()


@pytest.mark.parametrize(
    "bad, message",
    [({"below_deg": -1.0}, "below_deg"), ({"fill": 0.0}, "fill"), ({"size": 100}, "size"), ({"min_score": 1.5}, "min_score")],
)
def test_a_bad_zoom_check_says_which_value(bad, message):
    with pytest.raises(ValueError, match=message):
        ZoomCheck(**bad)


@pytest.mark.parametrize("key, value", [("zoom_size", 100), ("zoom_fill", 0.0), ("zoom_below_deg", 91.0), ("zoom_min_score", -0.1)])
def test_a_bad_zoom_setting_is_a_config_error_that_names_it(key, value):
    with pytest.raises(ConfigError, match=key):
        with_overrides(ApplianceConfig(), detection={"coverage": "below", key: value})


def test_the_config_gives_the_check_with_the_rules_only():
    cfg = with_overrides(ApplianceConfig(), detection={"coverage": "below", "zoom_size": 320, "zoom_fill": 0.3})
    assert zoom_check(cfg) == ZoomCheck(below_deg=12.0, fill=0.3, size=320, min_score=0.4)
    assert zoom_check(with_overrides(cfg, detection={"person_rules": False})) is None
    assert zoom_check(with_overrides(cfg, detection={"zoom_below_deg": 0.0})) is None


class ViewsOnly(RedBlobBackend):
    """The red stand-in, blind in the zoomed views (told apart by their size): what a chair back does."""

    def infer(self, images, intra_threads):
        found = super().infer(images, intra_threads)
        return [np.zeros((0, 5)) if img.shape[0] == 256 else f for img, f in zip(images, found)]


def small_person_below() -> np.ndarray:
    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, 30.0, -60.0, width_deg=4.0, height_deg=9.0)  # small: under zoom_below_deg
    red_person(img, -100.0, -60.0)  # 8 x 20 deg: not looked at again
    return img


def test_the_coverage_detector_looks_again_at_small_boxes_beyond_the_band():
    cfg = with_overrides(ApplianceConfig(), detection={"coverage": "below"})
    img = small_person_below()
    det = red_detector(cfg)
    assert len(det.detect(img)) == 2 and det.zoomed == 1 and det.rejected["zoom"] == 0  # red again when zoomed in
    blind = ViewsOnly()
    band = SectionedDetector(blind, cfg.detection, cfg.detector, "sequential", 1)
    det = CoverageDetector(band, blind, cfg.detection, 1, zoom=zoom_check(cfg))
    dets = det.detect(img)
    assert len(dets) == 1 and det.zoomed == 1 and det.rejected["zoom"] >= 1  # each view's copy of it dropped
    assert dets.sphere.pitch_deg()[0] == pytest.approx(-60.0, abs=2.5)
    off = with_overrides(cfg, detection={"zoom_below_deg": 0.0})
    assert len(CoverageDetector(band, blind, off.detection, 1, zoom=zoom_check(off)).detect(img)) == 2
