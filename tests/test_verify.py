"""The second look at a view's small boxes (vision.verify): the zoomed view, the match in it, the cascade."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_coverage import red_person

from appliance.charts import angles_to_directions
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import RedBlobBackend, red_detector
from appliance.errors import ConfigError
from appliance.perspective import View, view_pixels_to_vectors, view_vectors_to_pixels
from appliance.vision.coverage import CoverageDetector
from appliance.vision.detect import SectionedDetector
from appliance.vision.factory import person_rules, zoom_check
from appliance.vision.verify import NEAR_SIZE, ZoomCheck, found_in_zoom, needs_zoom, verify, zoom_fov_deg, zoom_view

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


@pytest.mark.parametrize("key, value", [("size", 100), ("fill", 0.0), ("below_deg", 91.0), ("min_score", -0.1)])
def test_a_bad_zoom_setting_is_a_config_error_that_names_it(key, value):
    with pytest.raises(ConfigError, match=key):
        with_overrides(ApplianceConfig(), detection={"coverage": "below", "zoom": {key: value}})


def test_the_config_gives_the_check_with_the_rules_only():
    cfg = with_overrides(ApplianceConfig(), detection={"coverage": "below", "zoom": {"size": 320, "fill": 0.3}})
    assert zoom_check(cfg) == ZoomCheck(below_deg=12.0, fill=0.3, size=320, min_score=0.4)
    assert zoom_check(with_overrides(cfg, detection={"rules": {"enabled": False}})) is None
    assert zoom_check(with_overrides(cfg, detection={"zoom": {"below_deg": 0.0}})) is None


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
    off = with_overrides(cfg, detection={"zoom": {"below_deg": 0.0}})
    assert len(CoverageDetector(band, blind, off.detection, 1, zoom=zoom_check(off)).detect(img)) == 2


class BlindInNearLooks(RedBlobBackend):
    """The red stand-in, and a box filling every ring view looking down at ``ghost_yaw``, found in no look again (told
    apart by their size: near looks are ``NEAR_SIZE`` pixels, every other picture here is not): a ghost of floor."""

    def __init__(self, ghost_yaw: float | None = None):
        super().__init__()
        self.ghost_yaw = ghost_yaw
        self.view_of: dict[int, float] = {}

    def infer(self, images, intra_threads):
        found = super().infer(images, intra_threads)
        return [np.zeros((0, 5)) if img.shape[0] == NEAR_SIZE else f for img, f in zip(images, found)]


def near_detector(mount_height_m: float = 0.0, ghost_yaw: float | None = None) -> CoverageDetector:
    """``below`` on the red stand-in with the person rules and both second looks; the poles' views at the rings' size
    (so that only a near look is ``NEAR_SIZE`` pixels); with ``ghost_yaw``, the ring view there sees a view-filling box."""
    cfg = with_overrides(ApplianceConfig(), detection={"coverage": "below", "views": {"pole_size": 0}}, mount={"height_m": mount_height_m})
    backend = BlindInNearLooks(ghost_yaw)
    band = SectionedDetector(backend, cfg.detection, cfg.detector, "sequential", 1)
    det = CoverageDetector(band, backend, cfg.detection, 1, person_rules(cfg), zoom_check(cfg))
    if ghost_yaw is not None:
        ring = [k for k, v in enumerate(det.views) if v.pitch_deg == cfg.detection.views.pitch_deg and abs(v.yaw_deg - ghost_yaw) < 1.0]
        inner = det._infer

        def with_ghost(batch):
            out = inner(batch)
            for k, img in enumerate(batch):  # the whole-frame call renders every view in order
                if len(batch) == len(det.views) and k in ring:
                    out[k] = np.array([[1.0, 1.0, img.shape[1] - 2.0, img.shape[0] - 2.0, 0.6]])
            return out

        det._infer = with_ghost  # type: ignore[method-assign]
    return det


@pytest.mark.parametrize("mount_height_m", [0.0, 1.6])
def test_a_person_beside_the_camera_wider_than_the_caps_is_kept_through_the_seam(mount_height_m):
    # 64 x 30 deg below the band, on the seam: wider than any person the caps allow (50 deg), found again in a near
    # look; before, the views whose edges cut the person off gave two 47-deg parts of them, and the whole was refused
    img = np.full((H, W, 3), 90, np.uint8)
    red_person(img, 180.0, -62.0, width_deg=64.0, height_deg=30.0)
    det = red_detector(with_overrides(ApplianceConfig(), detection={"coverage": "below"}, mount={"height_m": mount_height_m}))
    dets = det.detect(img)
    assert len(dets) == 1, f"{len(dets)} boxes for the person beside the camera"
    (w_deg, h_deg), pitch = dets.sphere.sizes_deg[0], dets.sphere.pitch_deg()[0]
    assert w_deg > 60.0 and h_deg > 25.0 and pitch == pytest.approx(-62.0, abs=8.0)
    assert det.near_looked >= 1 and det.rejected["near"] == 0
    yaw = math.degrees(math.atan2(dets.sphere.centres[0, 0], dets.sphere.centres[0, 2]))
    assert abs(abs(yaw) - 180.0) < 8.0


def test_a_floor_box_the_mount_rule_passes_is_dropped_when_no_second_look_finds_a_person():
    det = near_detector(1.6, ghost_yaw=0.0)
    ring = next(v for v in det.views if v.pitch_deg < -10 and abs(v.yaw_deg) < 1.0)
    from appliance.perspective import box_to_panorama
    from appliance.vision.plausibility import PlausibilityRules, plausible

    pb = box_to_panorama((1.0, 1.0, ring.width - 2.0, ring.height - 2.0), ring, W, H, samples_per_edge=8)
    rules = PlausibilityRules(mount_height_m=1.6)
    assert plausible([pb.pitch_deg], [pb.width_deg], [pb.height_deg], [0.6], [True], rules).keep[0]  # the hole: it passes
    img = np.full((H, W, 3), 90, np.uint8)
    assert len(det.detect(img)) == 0 and det.rejected["near"] >= 1
    assert len(near_detector(0.0, ghost_yaw=0.0).detect(img)) == 0  # without the mount's height: refused, looked at or not


def test_a_person_walking_beside_the_camera_across_the_seam_keeps_one_id():
    # 64 x 30 deg below the band, walking from yaw 160 to -160 (across the seam) at 2 deg a frame, 15 fps
    from appliance.pipeline import Pipeline

    cfg = with_overrides(
        ApplianceConfig(),
        detection={"coverage": "below", "schedule": {"tiles_per_call": 0}},
        ego={"enabled": False},
        reid={"enabled": False},
    )
    pipe = Pipeline(cfg, detector=red_detector(cfg), embedder=None, fps=15.0)
    # the real model's cost per tile (about 12 ms), not the stand-in's wall clock: the tiles a call takes do not hang
    # on how loaded the machine is
    pipe.call_cost_s = lambda tiles, times: 0.012 * len(tiles)
    ids: list[list[int]] = []
    try:
        for i in range(21):
            img = np.full((H, W, 3), 90, np.uint8)
            red_person(img, 160.0 + 2.0 * i, -62.0, width_deg=64.0, height_deg=30.0)
            ids.append([t.id for t in pipe.process(img, i, i / 15.0).tracks])
    finally:
        pipe.close()
    shown = [f for f in ids if f]
    assert len(shown) >= 15, ids  # confirmed within a few frames, then every frame
    assert all(len(f) == 1 for f in shown) and len({f[0] for f in shown}) == 1, ids
