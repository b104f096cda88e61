import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from appliance import geometry as g

SIZES = [(1280, 720), (1920, 960), (3840, 1920)]


@pytest.mark.parametrize("w,h", SIZES)
def test_pixel_angle_round_trip(w, h):
    rng = np.random.default_rng(0)
    x = rng.uniform(0, w, 1000)
    y = rng.uniform(0, h, 1000)
    yaw, pitch = g.pixel_to_angles(x, y, w, h)
    assert yaw.min() >= -180 and yaw.max() < 180
    assert pitch.max() <= 90 and pitch.min() >= -90
    x2, y2 = g.angles_to_pixel(yaw, pitch, w, h)
    np.testing.assert_allclose(x2, x, atol=1e-6)
    np.testing.assert_allclose(y2, y, atol=1e-6)


@pytest.mark.parametrize("w,h", SIZES)
def test_conventions_at_edges(w, h):
    yaw, pitch = g.pixel_to_angles([0, w / 2, w], [0, h / 2, h], w, h)
    np.testing.assert_allclose(yaw, [-180, 0, 180])
    np.testing.assert_allclose(pitch, [90, 0, -90])
    # yaw beyond +-180 wraps around the seam
    x, _ = g.angles_to_pixel([190.0, -190.0, 180.0], [0, 0, 0], w, h)
    np.testing.assert_allclose(x, [w * 370 / 360 - w, w * 350 / 360 - 0, 0.0])


@pytest.mark.parametrize("w,h", SIZES)
def test_wrap_helpers(w, h):
    assert g.wrap_x(-1, w) == w - 1
    assert g.wrap_x(w + 5, w) == 5
    assert g.circular_dx(5, w - 5, w) == 10  # from just left of the seam to just right of it
    assert g.circular_dx(w - 5, 5, w) == -10
    np.testing.assert_allclose(g.wrap_yaw([180, -180, 190, -370]), [-180, -180, -170, -10])


@pytest.mark.parametrize("w,h", SIZES)
def test_seam_box_iou(w, h):
    a = np.array([[w - 20, 100, 40, 80]])  # straddles the seam
    b = np.array([[-20, 100, 40, 80]])  # the same box written with negative x
    c = np.array([[0, 100, 20, 80]])  # its right half, after the seam
    assert g.cylinder_iou(a, b, w)[0, 0] == pytest.approx(1.0)
    assert g.cylinder_iou(a, c, w)[0, 0] == pytest.approx(0.5)
    assert g.box_iou(a, c)[0, 0] == 0.0  # plain IoU does not see it


def test_nms_merges_seam_duplicates():
    w = 1280
    boxes = np.array([[1260, 300, 40, 100], [-19, 302, 40, 98], [600, 300, 40, 100]], float)
    keep = g.nms_cylinder(boxes, np.array([0.9, 0.8, 0.7]), 0.5, w)
    assert keep.tolist() == [0, 2]
    assert g.nms_cylinder(boxes, np.array([0.9, 0.8, 0.7]), 0.5, None).tolist() == [0, 1, 2]


def test_split_at_seam():
    assert g.split_at_seam((1270, 5, 20, 10), 1280) == [(1270, 5, 10, 10), (0.0, 5, 10, 10)]
    assert g.split_at_seam((-10, 5, 20, 10), 1280) == [(1270, 5, 10, 10), (0.0, 5, 10, 10)]
    assert g.split_at_seam((100, 5, 20, 10), 1280) == [(100, 5, 20, 10)]


@given(x=st.floats(-5000, 5000), w=st.sampled_from([1280, 1920, 3840]))
def test_center_angles_are_wrapped(x, w):
    yaw = g.box_center_angles(np.array([[x, 10, 30, 40]]), w, w // 2)[0, 0]
    assert -180 <= yaw < 180


def test_band_rows_default_1280x720():
    assert g.band_rows(40, -40, 720) == (200, 520)
    with pytest.raises(ValueError):
        g.band_rows(-40, 40, 720)


@pytest.mark.parametrize("w,h,rows", [(1280, 720, (200, 520)), (1920, 960, (267, 693)), (3840, 1920, (533, 1387))])
def test_section_layout(w, h, rows):
    secs = g.section_layout(w, h, 40, -40, 2880, 6, 960, 480, 0.5)
    assert len(secs) == 6
    assert all((s.y0, s.y0 + s.height) == rows for s in secs)
    # a section is a third of the panorama, at a sixth stride; the last one wraps around the seam
    for k, s in enumerate(secs):
        assert s.width == pytest.approx(w / 3)
        assert s.x0 == pytest.approx(k * w / 6)
    assert secs[-1].x0 + secs[-1].width > w
    # the middle parts tile the whole circle exactly once
    xs = np.linspace(0, w, 5000, endpoint=False)
    owners = np.array([[g.in_keep_zone(xs, s, w)[i] for s in secs] for i in range(len(xs))])
    assert (owners.sum(axis=1) == 1).all()
    assert secs[0].keep_x0 == pytest.approx(w / 12)
