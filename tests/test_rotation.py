"""Rotation math: conventions, fitting, equirect re-rendering, carrying Kalman states, footage profiles."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from appliance import geometry
from appliance import rotation as rot
from appliance.evaluation import motion_profiles as profiles

W, H = 1280, 720


def random_rotation(rng: np.random.Generator, max_deg: float = 180.0) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = math.radians(rng.uniform(0.0, max_deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


# -- conventions ------------------------------------------------------------------------------------------------
def test_ypr_axes_follow_the_documented_convention():
    z = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(rot.ypr_to_matrix(90, 0, 0) @ z, [1, 0, 0], atol=1e-12)  # yaw +90: forward -> right
    np.testing.assert_allclose(rot.ypr_to_matrix(0, 90, 0) @ z, [0, 1, 0], atol=1e-12)  # pitch +90: forward -> up
    np.testing.assert_allclose(rot.ypr_to_matrix(0, 0, 90) @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-12)  # roll: x -> y
    # The third column is the direction at (yaw, pitch), as equirect pixels define it.
    yaw, pitch = 37.0, -21.0
    x, y = geometry.angles_to_pixel(yaw, pitch, W, H)
    np.testing.assert_allclose(rot.ypr_to_matrix(yaw, pitch, 12.0)[:, 2], rot.pixels_to_vectors(x, y, W, H), atol=1e-12)


def test_ypr_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        ypr = rng.uniform([-180, -89.9, -180], [180, 89.9, 180])
        R = rot.ypr_to_matrix(*ypr)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(rot.matrix_to_ypr(R), ypr, atol=1e-7)
    for ypr in [(30.0, 90.0, 20.0), (-120.0, -90.0, 45.0), (0.0, 0.0, 180.0)]:  # gimbal lock and roll 180
        R = rot.ypr_to_matrix(*ypr)
        np.testing.assert_allclose(rot.ypr_to_matrix(*rot.matrix_to_ypr(R)), R, atol=1e-9)


def test_rotation_angle():
    assert rot.rotation_angle_deg(np.eye(3)) == pytest.approx(0.0, abs=1e-12)
    assert rot.rotation_angle_deg(rot.ypr_to_matrix(1e-4, 0, 0)) == pytest.approx(1e-4, rel=1e-6)
    assert rot.rotation_angle_deg(rot.ypr_to_matrix(0, 37, 0)) == pytest.approx(37.0)
    assert rot.rotation_angle_deg(rot.ypr_to_matrix(0, 0, 180)) == pytest.approx(180.0)
    rng = np.random.default_rng(2)
    for _ in range(20):
        R = random_rotation(rng)
        assert rot.rotation_angle_deg(R) == pytest.approx(rot.rotation_angle_deg(R.T))


def test_pixels_vectors_round_trip_and_seam():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(0, W, 500), [0.0, 1e-9, W - 1e-6, W / 2]])
    y = np.concatenate([rng.uniform(1, H - 1, 500), [H / 2, 10.0, H - 10.0, 0.5]])
    v = rot.pixels_to_vectors(x, y, W, H)
    assert v.shape == (len(x), 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    x2, y2 = rot.vectors_to_pixels(v, W, H)
    assert ((x2 >= 0) & (x2 < W)).all()
    np.testing.assert_allclose(geometry.circular_dx(x2, x, W), 0.0, atol=1e-6)
    np.testing.assert_allclose(y2, y, atol=1e-6)
    # Same angles as appliance.geometry.
    yaw, pitch = geometry.pixel_to_angles(x, y, W, H)
    yr, pr = np.radians(yaw), np.radians(pitch)
    np.testing.assert_allclose(v, np.stack([np.cos(pr) * np.sin(yr), np.sin(pr), np.cos(pr) * np.cos(yr)], axis=1), atol=1e-12)
    # Just left of the seam (yaw slightly below +180) and just right of it (x slightly negative) wrap into [0, W).
    xs, _ = rot.vectors_to_pixels(rot.pixels_to_vectors(np.array([-3.0, W + 3.0]), np.array([H / 2, H / 2]), W, H), W, H)
    np.testing.assert_allclose(xs, [W - 3.0, 3.0], atol=1e-6)


def test_inter_frame_convention_for_a_right_turn():
    C_prev = rot.ypr_to_matrix(0, 0, 0)
    C_cur = rot.ypr_to_matrix(10, 0, 0)  # the camera turned right
    R = rot.inter_frame_rotation(C_prev, C_cur)
    np.testing.assert_allclose(R, rot.ypr_to_matrix(-10, 0, 0), atol=1e-12)
    w = rot.pixels_to_vectors(700.0, 300.0, W, H)  # a static world direction
    np.testing.assert_allclose(C_cur.T @ w, R @ (C_prev.T @ w), atol=1e-12)
    x0, _ = rot.vectors_to_pixels(C_prev.T @ w, W, H)
    x1, _ = rot.vectors_to_pixels(C_cur.T @ w, W, H)
    assert x1 - x0 == pytest.approx(-10 / 360 * W)  # the scene moves left


# -- fitting ----------------------------------------------------------------------------------------------------
def test_fit_rotation_recovers_a_rotation_from_noisy_pairs():
    rng = np.random.default_rng(4)
    for _ in range(10):
        R = random_rotation(rng)
        a = random_directions(rng, 200)
        b = a @ R.T + rng.normal(scale=0.002, size=a.shape)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        R_fit = rot.fit_rotation(a, b)
        assert np.linalg.det(R_fit) == pytest.approx(1.0)
        assert rot.rotation_angle_deg(R_fit.T @ R) < 0.1


def test_fit_rotation_weights_and_reflections():
    rng = np.random.default_rng(5)
    R = random_rotation(rng)
    a = random_directions(rng, 50)
    b = a @ R.T
    b[:10] = random_directions(rng, 10)  # garbage, weighted out
    w = np.r_[np.zeros(10), np.ones(40)]
    assert rot.rotation_angle_deg(rot.fit_rotation(a, b, w).T @ R) < 1e-6
    # Data that a reflection fits best still gives a proper rotation.
    mirrored = a * np.array([-1.0, 1.0, 1.0])
    assert np.linalg.det(rot.fit_rotation(a, mirrored)) == pytest.approx(1.0)


def test_ransac_recovers_the_rotation_and_flags_outliers():
    rng = np.random.default_rng(6)
    for outlier_fraction in (0.3, 0.4):
        R = random_rotation(rng, 20.0)
        n = 150
        a = random_directions(rng, n)
        b = a @ R.T + rng.normal(scale=0.001, size=a.shape)
        is_out = rng.random(n) < outlier_fraction
        b[is_out] = random_directions(rng, int(is_out.sum()))
        R_fit, inliers = rot.fit_rotation_ransac(a, b, threshold_deg=0.5, iterations=64, rng=np.random.default_rng(0), min_inliers=20)
        assert R_fit is not None
        assert rot.rotation_angle_deg(R_fit.T @ R) < 0.05
        assert not (inliers & is_out).any()
        assert (inliers[~is_out]).mean() > 0.95


def test_ransac_says_no_fit():
    rng = np.random.default_rng(7)
    a, b = random_directions(rng, 100), random_directions(rng, 100)  # no common rotation
    R_fit, inliers = rot.fit_rotation_ransac(a, b, threshold_deg=0.5, iterations=64, rng=rng, min_inliers=20)
    assert R_fit is None and not inliers.any()
    R_fit, inliers = rot.fit_rotation_ransac(a[:5], a[:5], threshold_deg=0.5, iterations=64, rng=rng, min_inliers=20)
    assert R_fit is None and inliers.shape == (5,)


# -- re-rendering -----------------------------------------------------------------------------------------------
def marker_image(yaw: float, pitch: float, width: int = 720, height: int = 360) -> np.ndarray:
    img = np.zeros((height, width), np.uint8)
    x, y = geometry.angles_to_pixel(yaw, pitch, width, height)
    cv2.circle(img, (int(round(float(x) - 0.5)), int(round(float(y) - 0.5))), 3, 255, -1)
    return img


def centroid(img: np.ndarray) -> tuple[float, float]:
    """Continuous pixel centroid of the bright pixels (x the short way round, near the brightest one)."""
    ys, xs = np.nonzero(img > 64)
    wts = img[ys, xs].astype(np.float64)
    ref = xs[np.argmax(wts)]
    dx = geometry.circular_dx(xs, ref, img.shape[1])
    x = float(np.mod(ref + np.sum(dx * wts) / wts.sum() + 0.5, img.shape[1]))
    return x, float(np.sum(ys * wts) / wts.sum() + 0.5)


@pytest.mark.parametrize("ypr, marker", [((30, 10, 5), (20, 15)), ((5, 0, 0), (178, 0)), ((-40, -20, 30), (-100, -30))])
def test_rotator_moves_a_marker_where_R_says(ypr, marker):
    img = marker_image(*marker)
    h, w = img.shape
    R = rot.ypr_to_matrix(*ypr)
    out = rot.EquirectRotator().apply(img, R)
    x0, y0 = centroid(img)
    expected = rot.vectors_to_pixels(R @ rot.pixels_to_vectors(x0, y0, w, h), w, h)
    x1, y1 = centroid(out)
    assert abs(geometry.circular_dx(x1, expected[0], w)) < 0.6
    assert abs(y1 - expected[1]) < 0.6


def test_rotator_identity_and_inverted_twice(meeting_frames):
    frame = meeting_frames[0]
    r = rot.EquirectRotator()
    same = r.apply(frame, np.eye(3))
    assert np.abs(same.astype(int) - frame).max() <= 1
    flip = rot.ypr_to_matrix(0, 0, 180)
    once = r.apply(frame, flip)
    assert np.abs(once.astype(int) - frame).mean() > 10  # it did turn the picture over
    twice = r.apply(once, flip)
    assert np.abs(twice.astype(int) - frame).max() <= 1
    # A pure yaw of a quarter turn is a circular shift.
    np.testing.assert_array_equal(r.apply(frame, rot.ypr_to_matrix(90, 0, 0)), np.roll(frame, W // 4, axis=1))


def test_rotator_caches_maps_per_rotation_and_size():
    r = rot.EquirectRotator(cache_size=2)
    R = rot.ypr_to_matrix(10, 5, 0)
    m = r.maps(R, 320, 160)
    assert r.maps(R.copy(), 320, 160)[0] is m[0]
    assert r.maps(R, 640, 320)[0] is not m[0]
    r.maps(rot.ypr_to_matrix(1, 0, 0), 320, 160)  # evicts the oldest
    assert r.maps(R, 320, 160)[0] is not m[0]


# -- carrying track states --------------------------------------------------------------------------------------
def states(cx, cy, a=0.4, h=120.0, v=(0.0, 0.0)) -> np.ndarray:
    cx = np.atleast_1d(np.asarray(cx, dtype=np.float64))
    cy = np.broadcast_to(np.asarray(cy, dtype=np.float64), cx.shape)
    m = np.zeros((len(cx), 8))
    m[:, 0], m[:, 1], m[:, 2], m[:, 3] = cx, cy, a, h
    m[:, 4], m[:, 5] = v
    return m


def spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, 8, 8))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(8)


def test_carry_pure_yaw_shifts_cx_and_wraps():
    rng = np.random.default_rng(8)
    mean = states([100.0, 640.0, 1270.0], 360.0, v=(3.0, -1.0))
    mean[:, 1] = [300.0, 360.0, 420.0]
    cov = spd(rng, 3)
    out, cov2 = rot.carry_states_through_rotation(mean, cov, rot.ypr_to_matrix(10, 0, 0), W, H)
    shift = 10 / 360 * W
    np.testing.assert_allclose(out[:, 0], np.mod(mean[:, 0] + shift, W), atol=1e-6)
    assert out[2, 0] == pytest.approx(1270.0 + shift - W)  # across the seam
    np.testing.assert_allclose(out[:, 1:], mean[:, 1:], atol=1e-9)  # cy, a, h and all velocities unchanged
    np.testing.assert_allclose(cov2, cov, atol=1e-9)


def test_carry_pitch_moves_consistently_with_vectors_to_pixels():
    rng = np.random.default_rng(9)
    R = rot.ypr_to_matrix(0, 8, 0) @ rot.ypr_to_matrix(0, 0, 3)
    cx = np.array([200.0, 640.0, 900.0, 1279.0])
    cy = np.array([250.0, 360.0, 470.0, 300.0])
    v = np.array([2.5, -1.5])
    mean = states(cx, cy, v=tuple(v))
    mean[:, 1] = cy
    out, cov2 = rot.carry_states_through_rotation(mean, spd(rng, 4), R, W, H)
    ex, ey = rot.vectors_to_pixels(rot.pixels_to_vectors(cx, cy, W, H) @ R.T, W, H)
    np.testing.assert_allclose(out[:, 0], ex, atol=1e-9)
    np.testing.assert_allclose(out[:, 1], ey, atol=1e-9)
    assert np.abs(out[:, 1] - cy).max() > 5  # the pitch did move them
    # The velocity follows the map: where a point one frame of motion further lands, minus where it lands.
    fx, fy = rot.vectors_to_pixels(rot.pixels_to_vectors(cx + v[0] * 1e-3, cy + v[1] * 1e-3, W, H) @ R.T, W, H)
    np.testing.assert_allclose(out[:, 4], geometry.circular_dx(fx, ex, W) / 1e-3, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(out[:, 5], (fy - ey) / 1e-3, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(out[:, 3], mean[:, 3])  # h stays
    # Aspect follows the horizontal stretch cos(pitch) / cos(pitch').
    _, p0 = geometry.pixel_to_angles(cx, cy, W, H)
    _, p1 = geometry.pixel_to_angles(ex, ey, W, H)
    np.testing.assert_allclose(out[:, 2], mean[:, 2] * np.cos(np.radians(p0)) / np.cos(np.radians(p1)), rtol=1e-9)


def test_carry_keeps_covariance_symmetric_positive_definite_even_near_the_poles():
    rng = np.random.default_rng(10)
    n = 40
    mean = states(rng.uniform(0, W, n), 0.0, v=(1.0, 1.0))
    mean[:, 1] = np.r_[rng.uniform(0, H, n - 4), [0.01, 1.0, H - 1.0, H - 0.01]]
    cov = spd(rng, n)
    for _ in range(5):
        R = random_rotation(rng, 30.0)
        out, cov2 = rot.carry_states_through_rotation(mean, cov, R, W, H)
        assert np.isfinite(out).all() and np.isfinite(cov2).all()
        np.testing.assert_allclose(cov2, cov2.transpose(0, 2, 1), atol=1e-9)
        assert np.linalg.eigvalsh(cov2).min() > 0
        assert ((out[:, 0] >= 0) & (out[:, 0] < W)).all()
    out, cov2 = rot.carry_states_through_rotation(np.zeros((0, 8)), np.zeros((0, 8, 8)), np.eye(3), W, H)
    assert out.shape == (0, 8) and cov2.shape == (0, 8, 8)


# -- footage profiles -------------------------------------------------------------------------------------------
def test_profiles():
    assert profiles.camera_orientation("static", 3.0) == (0.0, 0.0, 0.0)
    t = np.arange(0, 15, 1 / 240)
    robot = np.array([profiles.camera_orientation("robot", s) for s in t])
    assert (robot[:, 1:] == 0).all()
    rate = np.diff(robot[:, 0]) * 240
    assert np.abs(rate).max() <= 180.0 + 1e-6
    assert np.abs(rate).max() > 179.0  # the fast turn is there
    assert (np.abs(rate) < 1e-9).mean() > 0.4  # and so are the rests
    assert np.abs(robot[:, 0]).max() == pytest.approx(90.0)
    assert profiles.camera_orientation("robot", 5.225)[0] == pytest.approx(0.0, abs=1e-9)  # the cycle turns back
    drone = np.array([profiles.camera_orientation("drone", s) for s in t])
    np.testing.assert_allclose(np.abs(drone).max(axis=0), [60, 10, 10], atol=0.05)
    inv = profiles.camera_orientation("inverted", 2.0)
    assert inv[2] == 180.0 and inv[1] == 0.0 and inv[0] > 0
    with pytest.raises(ValueError):
        profiles.camera_orientation("submarine", 0.0)
    np.testing.assert_allclose(profiles.camera_matrix("drone", 1.3), rot.ypr_to_matrix(*profiles.camera_orientation("drone", 1.3)))
