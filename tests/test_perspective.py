"""Virtual cameras: the view <-> sphere projection, rendering (markers, the seam, the poles), map caching, following."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from appliance import geometry
from appliance import perspective as P
from appliance.rotation import pixels_to_vectors, vectors_to_pixels

W, H = 1280, 720


def random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def pixel_centre_directions(width: int, height: int) -> np.ndarray:
    """(H, W, 3) directions of the panorama's pixel centres."""
    xs = np.arange(width) + 0.5
    ys = np.arange(height) + 0.5
    return pixels_to_vectors(xs[None, :], ys[:, None], width, height)


def blob_panorama(yaw: float, pitch: float, sigma_deg: float = 1.5) -> np.ndarray:
    """(H, W) uint8: a round Gaussian marker on the sphere at (yaw, pitch), black elsewhere."""
    mx, my = geometry.angles_to_pixel(yaw, pitch, W, H)
    m = pixels_to_vectors(mx, my, W, H)
    ang = np.degrees(np.arccos(np.clip(pixel_centre_directions(W, H) @ m, -1.0, 1.0)))
    return np.round(255.0 * np.exp(-0.5 * (ang / sigma_deg) ** 2)).astype(np.uint8)


def centroid(img: np.ndarray) -> tuple[float, float]:
    """Intensity-weighted centroid in continuous pixel coordinates (pixel centres at +0.5)."""
    wgt = img.astype(np.float64)
    wgt[wgt < 8] = 0.0  # the blob's far tail is quantised; it only adds noise
    ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]] + 0.5
    return float((wgt * xs).sum() / wgt.sum()), float((wgt * ys).sum() / wgt.sum())


# -- the projection -------------------------------------------------------------------------------------------
def test_view_axes_follow_the_conventions():
    v = P.View(30.0, 10.0, 0.0, 90.0, 640, 480)
    centre = P.view_pixels_to_vectors(320.0, 240.0, v)
    np.testing.assert_allclose(centre, v.matrix[:, 2], atol=1e-12)  # the optical axis at (yaw, pitch)
    right = P.view_pixels_to_vectors(640.0, 240.0, v)  # the right edge: 45 deg to the right, yaw grows
    yaw, pitch = geometry.pixel_to_angles(*vectors_to_pixels(right, W, H), W, H)
    assert float(yaw) > 30.0 + 40.0 and float(pitch) < 10.0
    top = P.view_pixels_to_vectors(320.0, 0.0, v)  # up in the image is up in the world
    assert float(top[1]) > float(centre[1])
    assert v.vfov_deg == pytest.approx(2 * math.degrees(math.atan(0.75)))


def test_round_trip_direction_to_view_pixel_and_back_for_random_views_with_roll():
    rng = np.random.default_rng(1)
    for _ in range(20):
        view = P.View(
            rng.uniform(-180, 180), rng.uniform(-90, 90), rng.uniform(-180, 180), rng.uniform(10, 160), int(rng.integers(64, 1500)), 480
        )
        d = random_directions(rng, 2000)
        x, y, front = P.view_vectors_to_pixels(d, view)
        assert front.any() and not front.all()
        np.testing.assert_array_equal(front, d @ view.matrix[:, 2] > 0)
        back = P.view_pixels_to_vectors(x[front], y[front], view)
        np.testing.assert_allclose(back, d[front], atol=1e-9)
        assert np.isnan(x[~front]).all()
        # and pixel -> direction -> pixel, through the panorama too
        px, py = rng.uniform(0, view.width, 500), rng.uniform(0, view.height, 500)
        ex, ey = P.view_to_panorama(px, py, view, W, H)
        assert ((ex >= 0) & (ex < W) & (ey >= 0) & (ey <= H)).all()
        qx, qy, ok = P.panorama_to_view(ex, ey, view, W, H)
        assert ok.all()
        np.testing.assert_allclose(qx, px, atol=1e-6)
        np.testing.assert_allclose(qy, py, atol=1e-6)


# -- rendering ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("yaw", "pitch"), [(179.9, 0.0), (-179.9, 5.0), (0.0, -60.0), (75.0, 35.0)])
def test_marker_appears_at_the_view_centre_when_the_view_points_at_it(yaw: float, pitch: float):
    pano = blob_panorama(yaw, pitch)
    view = P.View(yaw, pitch, 0.0, 60.0, 320, 240)
    img = P.ViewRenderer().render(pano, view)
    assert img.shape == (240, 320) and img.dtype == np.uint8
    cx, cy = centroid(img)
    assert cx == pytest.approx(160.0, abs=0.3) and cy == pytest.approx(120.0, abs=0.3)
    assert img.max() > 200  # the marker is whole, not cut by the seam


def test_off_centre_marker_lands_where_the_projection_says_even_with_roll():
    # The renderer and the pure functions agree: a marker 12 deg off the axis of a rolled view.
    yaw, pitch = 171.0, -20.0
    pano = blob_panorama(yaw, pitch)
    view = P.View(-177.0, -28.0, 25.0, 70.0, 400, 300)
    img = P.ViewRenderer().render(pano, view)
    ex, ey, ok = P.panorama_to_view(*geometry.angles_to_pixel(yaw, pitch, W, H), view, W, H)
    assert bool(ok)
    cx, cy = centroid(img)
    assert cx == pytest.approx(float(ex), abs=0.5) and cy == pytest.approx(float(ey), abs=0.5)


def person_scene() -> np.ndarray:
    """(H, W, 3) uint8: a textured person-like figure at yaw -90 on a textured background."""
    d = pixel_centre_directions(W, H)
    yaw = np.degrees(np.arctan2(d[..., 0], d[..., 2]))
    pitch = np.degrees(np.arcsin(np.clip(d[..., 1], -1, 1)))
    img = np.zeros((H, W, 3), np.float64)
    img[..., 0] = 60 + 40 * np.sin(np.radians(yaw) * 7) * np.cos(np.radians(pitch) * 5)
    img[..., 1] = 80 + 30 * np.cos(np.radians(pitch) * 11)
    dy = yaw + 90.0
    body = (np.abs(dy) < 5.0) & (pitch > -35.0) & (pitch < 5.0)
    head = (dy / 2.5) ** 2 + ((pitch - 9.0) / 3.5) ** 2 < 1.0
    person = body | head
    img[person, 2] = 200 + 40 * np.sin(np.radians(dy[person]) * 90)  # fine stripes: a cut shows
    img[person, 0] = 120 + 60 * np.cos(np.radians(pitch[person]) * 40)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def test_person_standing_on_the_seam_is_rendered_whole():
    off_seam = person_scene()  # the person at yaw -90
    on_seam = np.roll(off_seam, (3 * W) // 4, axis=1)  # the same scene turned by 270 deg: the person at yaw 180
    assert (on_seam[:, -3:, 2] > 150).any() and (on_seam[:, :3, 2] > 150).any()  # it really straddles the seam
    renderer = P.ViewRenderer()
    a = renderer.render(on_seam, P.View(180.0, -10.0, 0.0, 45.0, 320, 360)).astype(np.int32)
    b = renderer.render(off_seam, P.View(-90.0, -10.0, 0.0, 45.0, 320, 360)).astype(np.int32)
    diff = np.abs(a - b)
    assert diff.mean() < 0.05 and diff.max() <= 12  # fixed-point rounding only
    # The middle columns (where the seam passes) show the person like everywhere else.
    np.testing.assert_array_less(np.abs(a[:, 150:170] - b[:, 150:170]).max(), 13)
    cols = np.flatnonzero((a[..., 2] > 150).sum(axis=0) > 20)
    assert cols.min() < 160 < cols.max() and len(cols) == cols.max() - cols.min() + 1  # one piece, about the centre


def test_the_maps_agree_with_the_projection_to_a_fraction_of_a_pixel():
    rng = np.random.default_rng(2)
    ys, xs = np.mgrid[0:120, 0:160] + 0.5
    for pitch in (rng.uniform(-90, 90), 90.0, -90.0, 0.0):
        view = P.View(rng.uniform(-180, 180), pitch, rng.uniform(-180, 180), rng.uniform(20, 160), 160, 120)
        mx, my = cv2.convertMaps(*P.ViewRenderer.build_maps(view, W, H), cv2.CV_32FC1)
        px, py = P.view_to_panorama(xs, ys, view, W, H)
        away = (py > 2) & (py < H - 2)  # x means little right at a pole
        assert np.abs(geometry.circular_dx(mx + 0.5, px, W))[away].max() < 0.02  # the fixed point's 1/32 px
        assert np.abs(my - np.clip(py - 0.5, 0, H - 1)).max() < 0.02
        assert ((mx >= -0.51) & (mx < W - 0.49)).all()  # modulo W: the seam is BORDER_WRAP's


def test_poles_render_safely():
    rng = np.random.default_rng(3)
    pano = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    renderer = P.ViewRenderer()
    for pitch in (90.0, -90.0, 89.99):
        img = renderer.render(pano, P.View(17.0, pitch, 0.0, 120.0, 160, 120))
        assert img.shape == (120, 160, 3)
    # a marker just off the nadir shows near the centre of a view looking straight down
    img = renderer.render(blob_panorama(40.0, -89.0), P.View(40.0, -90.0, 0.0, 40.0, 200, 200))
    cx, cy = centroid(img)
    f = P.View(40.0, -90.0, 0.0, 40.0, 200, 200).focal_px
    assert math.hypot(cx - 100.0, cy - 100.0) == pytest.approx(f * math.tan(math.radians(1.0)), abs=0.6)


def test_maps_are_reused_for_a_tiny_change_and_rebuilt_for_a_larger_one():
    renderer = P.ViewRenderer(cache_size=2)
    v = P.View(10.0, 5.0, 0.0, 60.0, 640, 480)
    first = renderer.maps(v, W, H)
    assert renderer.builds == 1
    assert renderer.maps(dataclasses.replace(v, yaw_deg=10.01), W, H) is first  # 0.1 px: reused
    assert renderer.maps(dataclasses.replace(v, hfov_deg=60.01), W, H) is first
    assert renderer.builds == 1
    moved = renderer.maps(dataclasses.replace(v, yaw_deg=10.5), W, H)  # ~5 px: rebuilt
    assert renderer.builds == 2 and moved is not first
    assert renderer.maps(v, W, H) is first and renderer.builds == 2  # still cached
    renderer.maps(v, 640, 320)  # another panorama size is another map
    assert renderer.builds == 3
    renderer.maps(dataclasses.replace(v, yaw_deg=10.5), W, H)  # evicted (least recently used)
    assert renderer.builds == 4
    # the cached maps are those of the view (built from its parameters, not stale ones)
    np.testing.assert_array_equal(renderer.maps(v, W, H)[0], P.ViewRenderer.build_maps(v, W, H)[0])
    assert P.view_change_px(v, dataclasses.replace(v, width=600)) == math.inf


# -- boxes ----------------------------------------------------------------------------------------------------
def dense_hull(box, view: P.View) -> tuple[float, float, float, float]:
    """Reference hull of a view box: every point of a dense grid inside it, unwrapped about its centre."""
    x, y, w, h = box
    gx, gy = np.meshgrid(np.linspace(x, x + w, 241), np.linspace(y, y + h, 241))
    px, py = P.view_to_panorama(gx.ravel(), gy.ravel(), view, W, H)
    cx, _ = P.view_to_panorama(x + w / 2, y + h / 2, view, W, H)
    ux = float(cx) + geometry.circular_dx(px, float(cx), W)
    return float(np.mod(ux.min(), W)), float(py.min()), float(ux.max() - ux.min()), float(py.max() - py.min())


@pytest.mark.parametrize(
    ("view", "box"),
    [
        (P.View(180.0, 0.0, 0.0, 60.0, 640, 480), (290.0, 150.0, 60.0, 200.0)),  # across the seam
        (P.View(-60.0, -70.0, 0.0, 90.0, 640, 480), (100.0, 300.0, 120.0, 100.0)),  # near the nadir, not round it
        (P.View(30.0, 40.0, 20.0, 80.0, 480, 480), (50.0, 60.0, 200.0, 150.0)),  # rolled
    ],
)
def test_box_to_panorama_matches_a_dense_reference(view: P.View, box):
    got = P.box_to_panorama(box, view, W, H)
    ref = dense_hull(box, view)
    assert got.pole == 0
    assert geometry.circular_dx(got.box[0], ref[0], W) == pytest.approx(0.0, abs=0.3)
    np.testing.assert_allclose(got.box[1:], ref[1:], atol=0.3)
    assert 0.0 <= got.box[0] < W


def test_box_across_the_seam_maps_to_a_wrapping_box_with_its_angles():
    view = P.View(180.0, 0.0, 0.0, 60.0, 640, 480)
    got = P.box_to_panorama((300.0, 140.0, 40.0, 200.0), view, W, H)
    x, _, w, _ = got.box
    assert x < W < x + w  # runs across the seam
    assert (x + w / 2) % W == pytest.approx(0.0, abs=0.01) or (x + w / 2) % W == pytest.approx(W, abs=0.01)
    assert abs(geometry.wrap_yaw(got.yaw_deg + 180.0)) < 1e-6 and got.pitch_deg == pytest.approx(0.0, abs=1e-9)
    f = view.focal_px
    assert got.width_deg == pytest.approx(2 * math.degrees(math.atan(20.0 / f)), abs=1e-9)
    assert got.height_deg == pytest.approx(2 * math.degrees(math.atan(100.0 / f)), abs=1e-9)


def test_box_around_the_nadir_spans_the_width_down_to_the_bottom():
    view = P.View(25.0, -90.0, 0.0, 90.0, 640, 480)
    s = 60.0
    got = P.box_to_panorama((320.0 - s, 240.0 - s, 2 * s, 2 * s), view, W, H)
    assert got.pole == -1
    x, y, w, h = got.box
    assert (x, w) == (0.0, W) and y + h == pytest.approx(H)
    pitch_top = -90.0 + math.degrees(math.atan(s * math.sqrt(2.0) / view.focal_px))  # the corners are farthest out
    assert y == pytest.approx((90.0 - pitch_top) / 180.0 * H, abs=1e-6)
    assert got.pitch_deg == pytest.approx(-90.0)
    # The nadir off the view's centre: a view at pitch -70 sees it 20 deg below its centre.
    view = P.View(-100.0, -70.0, 0.0, 90.0, 640, 480)
    ny = 240.0 + view.focal_px * math.tan(math.radians(20.0))
    got = P.box_to_panorama((250.0, ny - 50.0, 140.0, 100.0), view, W, H)
    assert got.pole == -1 and got.box[0] == 0.0 and got.box[2] == W
    # ... and a box beside it does not contain it
    assert P.box_to_panorama((250.0, ny + 10.0, 140.0, 60.0), view, W, H).pole == 0
    # the zenith, for symmetry
    up = P.box_to_panorama((300.0, 220.0, 40.0, 40.0), P.View(0.0, 90.0, 0.0, 60.0, 640, 480), W, H)
    assert up.pole == 1 and up.box[1] == 0.0


def test_fit_view_to_box_centres_on_a_box_across_the_seam_and_holds_it_with_the_margin():
    box = (1260.0, 280.0, 40.0, 120.0)  # 20 px each side of the seam
    view = P.fit_view_to_box(box, W, H, margin=0.25, aspect=4 / 3)
    assert abs(geometry.wrap_yaw(view.yaw_deg - 180.0)) < 1e-9 and view.roll_deg == 0.0
    assert (view.width, view.height) == (640, 480)
    xs = np.array([1260.0, 1300.0 - W, 1260.0, 1300.0 - W, 0.0])
    ys = np.array([280.0, 280.0, 400.0, 400.0, 280.0])
    vx, vy, ok = P.panorama_to_view(np.mod(xs, W), ys, view, W, H)
    assert ok.all()
    # the tallest extent fills 1 / (1 + margin) of the half height (the box is tall), nothing leaves the view
    half = np.max(np.abs(vy - 240.0))
    assert half == pytest.approx(240.0 / 1.25, rel=1e-6)
    assert (np.abs(vx - 320.0) < 320.0 / 1.25 + 1e-6).all()
    tiny = P.fit_view_to_box((600.0, 300.0, 2.0, 4.0), W, H, min_fov=20.0)
    assert tiny.hfov_deg == 20.0
    huge = P.fit_view_to_box((0.0, 100.0, 900.0, 500.0), W, H, max_fov=110.0)
    assert huge.hfov_deg == 110.0
    nadir = P.fit_view_to_box((0.0, 650.0, float(W), 70.0), W, H)
    assert nadir.pitch_deg == -90.0


# -- following ------------------------------------------------------------------------------------------------
def person_box(yaw: float, pitch: float = -5.0, w: float = 40.0, h: float = 110.0) -> tuple[float, float, float, float]:
    x, y = geometry.angles_to_pixel(yaw, pitch, W, H)
    return float(np.mod(float(x) - w / 2, W)), float(y) - h / 2, w, h


def test_follow_view_of_a_still_person_moves_far_less_than_the_box_noise():
    rng = np.random.default_rng(5)
    follow = P.FollowView(W, H)
    x0, y0, w0, h0 = person_box(30.0)
    yaws, fovs, meas_yaw, meas_fov = [], [], [], []
    for k in range(240):  # 8 s at 30 fps
        box = (x0 + rng.normal(0, 3), y0 + rng.normal(0, 3), w0 * (1 + rng.normal(0, 0.03)), h0 * (1 + rng.normal(0, 0.03)))
        frame = follow.update(box, k / 30.0)
        assert frame.state == "following"
        if k >= 30:
            yaws.append(frame.view.yaw_deg)
            fovs.append(frame.view.hfov_deg)
            fit = P.fit_view_to_box(box, W, H)
            meas_yaw.append(fit.yaw_deg)
            meas_fov.append(fit.hfov_deg)
    assert np.ptp(yaws) < 0.1 * np.std(meas_yaw)  # the noise is about 0.85 deg
    assert np.ptp(fovs) < 0.1 * np.std(meas_fov)
    assert abs(np.mean(yaws) - 30.0) < 2.0


def test_follow_view_follows_a_walking_person_across_the_seam_with_bounded_lag():
    rng = np.random.default_rng(6)
    follow = P.FollowView(W, H)
    speed = 20.0  # deg / s: 1 m/s at 3 m
    lags = []
    for k in range(180):  # 6 s: yaw 120 -> 240, across the seam at 180
        t = k / 30.0
        yaw = 120.0 + speed * t
        box = person_box(yaw)
        frame = follow.update((box[0] + rng.normal(0, 2), box[1] + rng.normal(0, 2), box[2], box[3]), t)
        lag = float(geometry.wrap_yaw(yaw - frame.view.yaw_deg))
        if t > 1.0:
            lags.append(lag)
            assert abs(lag) < frame.view.hfov_deg / 2 - 6.0  # the person stays in the view
    lags_a = np.asarray(lags)
    assert np.abs(lags_a).max() < speed * (0.15 + 2 * 0.15) + 0.04 * 60  # the documented lag, with a 60 deg fov
    assert (lags_a > 0).all()  # it trails the person the short way round, never the long way


def test_follow_view_holds_the_last_bearing_then_reports_lost():
    follow = P.FollowView(W, H, hold_s=1.5)
    assert follow.update(None, 0.0).state == "lost"  # nobody seen yet
    for k in range(60):
        last = follow.update(person_box(-150.0), k / 30.0)
    assert last.state == "following"
    t0 = 59 / 30.0
    states = []
    for k in range(1, 90):
        frame = follow.update(None, t0 + k / 30.0)
        states.append(frame.state)
        assert abs(geometry.wrap_yaw(frame.view.yaw_deg - last.view.yaw_deg)) < 0.5
    assert states[:44] == ["holding"] * 44 and states[-40:] == ["lost"] * 40
    assert follow.update(person_box(-140.0), t0 + 3.1).state == "following"


# -- bad parameters -------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hfov_deg": 0.5}, "fov"),
        ({"hfov_deg": 170.0}, "fov"),
        ({"hfov_deg": float("nan")}, "fov"),
        ({"width": 5000}, "width"),
        ({"height": 0}, "height"),
        ({"width": 640.0}, "width"),
        ({"pitch_deg": 91.0}, "pitch"),
        ({"yaw_deg": float("inf")}, "yaw"),
        ({"hfov_deg": 160.0, "width": 100, "height": 1000}, "vertical fov"),
    ],
)
def test_bad_view_parameters_raise_clear_errors(kwargs, message):
    params = {"yaw_deg": 0.0, "pitch_deg": 0.0, "roll_deg": 0.0, "hfov_deg": 60.0, "width": 640, "height": 480} | kwargs
    with pytest.raises(ValueError, match=message):
        P.View(**params)


def test_bad_helper_parameters_raise_clear_errors():
    view = P.View(0.0, 0.0, 0.0, 60.0, 640, 480)
    with pytest.raises(ValueError, match="w > 0"):
        P.box_to_panorama((10.0, 10.0, 0.0, 5.0), view, W, H)
    with pytest.raises(ValueError, match="min_fov"):
        P.fit_view_to_box((10.0, 10.0, 5.0, 5.0), W, H, min_fov=90.0, max_fov=60.0)
    with pytest.raises(ValueError, match="margin"):
        P.fit_view_to_box((10.0, 10.0, 5.0, 5.0), W, H, margin=-1.0)
    with pytest.raises(ValueError, match="cache_size"):
        P.ViewRenderer(cache_size=0)
    with pytest.raises(ValueError, match="panorama"):
        P.ViewRenderer().render(np.zeros((1, 5), np.uint8), view)
    with pytest.raises(ValueError, match="smooth_s and filter_s"):
        P.FollowView(W, H, smooth_s=0.0)
    with pytest.raises(ValueError, match="fov"):
        P.FollowView(W, H, max_fov=200.0)
    follow = P.FollowView(W, H)
    follow.update(None, 2.0)
    with pytest.raises(ValueError, match="backwards"):
        follow.update(None, 1.0)


def test_renders_colour_and_grey_panoramas_alike():
    grey = blob_panorama(10.0, 0.0)
    colour = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    r = P.ViewRenderer()
    v = P.View(10.0, 0.0, 0.0, 40.0, 64, 48)
    np.testing.assert_array_equal(r.render(colour, v)[..., 1], r.render(grey, v))


def test_one_renderer_serves_many_threads_at_once():
    """The API's render threads share one renderer: its map cache must not be changed under a reader (an
    OrderedDict mutated during iteration was a 500 under the dashboard's own thumbnails)."""
    import sys
    import threading

    renderer = P.ViewRenderer(cache_size=4)
    pano = np.zeros((64, 128, 3), np.uint8)
    errors: list[BaseException] = []
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: the race shows at once if it is there

    def work(k: int) -> None:
        try:
            for i in range(150):
                renderer.render(pano, P.View(float((7 * k + 3 * i) % 360 - 180), 0.0, 0.0, 60.0, 16 + i % 6, 16))
        except BaseException as exc:  # noqa: BLE001 - the test reports whatever a thread met
            errors.append(exc)

    try:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
    finally:
        sys.setswitchinterval(interval)
    assert not errors, f"{len(errors)} threads failed, first: {errors[0]!r}"
    assert len(renderer._cache) <= 4
