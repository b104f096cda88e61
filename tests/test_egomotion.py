"""Camera rotation from equirect frames: real meeting frames re-rendered under known rotations."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from appliance import rotation as rot
from appliance.evaluation import motion_profiles as profiles
from appliance.vision.egomotion import RotationEstimate, RotationEstimator, RotationEstimatorParams

W, H = 1280, 720


def noisy(img: np.ndarray, rng: np.random.Generator, sigma: float = 1.5) -> np.ndarray:
    """Sensor noise, so consecutive frames are never bit-identical."""
    return np.clip(img + rng.normal(0.0, sigma, img.shape), 0, 255).astype(np.uint8)


def camera_sequence(frame: np.ndarray, orientations: list[tuple[float, float, float]], seed: int = 0):
    """Frames of a static scene seen by a camera at each (yaw, pitch, roll), and the true inter-frame rotations."""
    rng = np.random.default_rng(seed)
    r = rot.EquirectRotator()
    Cs = [rot.ypr_to_matrix(*o) for o in orientations]
    frames = [noisy(r.apply(frame, C.T), rng) for C in Cs]
    truths = [rot.inter_frame_rotation(Cs[k - 1], Cs[k]) for k in range(1, len(Cs))]
    return frames, truths


def run(est: RotationEstimator, frames: list[np.ndarray], boxes=None) -> list[RotationEstimate]:
    first = est.estimate(frames[0], boxes)
    assert not first.reliable and first.reason == "first frame"
    assert np.array_equal(first.matrix, np.eye(3))
    return [est.estimate(f, boxes) for f in frames[1:]]


def error_deg(e: RotationEstimate, R_true: np.ndarray) -> float:
    return rot.rotation_angle_deg(e.matrix.T @ R_true)


def test_stationary_scene_gives_identity(meeting_frames):
    rng = np.random.default_rng(1)
    frame = meeting_frames[1]
    results = run(RotationEstimator(), [noisy(frame, rng) for _ in range(4)])
    for e in results:
        assert e.reliable and e.method == "features"
        assert rot.rotation_angle_deg(e.matrix) < 0.1
        assert e.inliers >= 40 and e.ms > 0


@pytest.mark.parametrize(
    "name, orientations",
    [
        ("yaw 6 deg per frame", [(6.0 * k, 0.0, 0.0) for k in range(5)]),
        ("yaw, pitch and roll", [(3.0 * k, 2.0 * k, -1.5 * k) for k in range(4)]),
        ("inverted mount turning", [(-4.0 * k, 0.0, 180.0) for k in range(4)]),
        ("drone at 15 fps", [profiles.camera_orientation("drone", k * 2 / 29.97) for k in range(10, 15)]),
    ],
)
def test_known_rotations_are_recovered(meeting_frames, name, orientations):
    frames, truths = camera_sequence(meeting_frames[2], orientations)
    results = run(RotationEstimator(), frames)
    for e, R in zip(results, truths):
        assert e.reliable, f"{name}: {e.reason}"
        assert error_deg(e, R) < 0.5, name
        assert rot.rotation_angle_deg(R) > 0.5  # the test does ask for motion


def test_yaw_turn_tracks_across_the_seam(meeting_frames):
    step = 40 / W * 360.0  # 40 px per frame at 1280 px
    frames, truths = camera_sequence(meeting_frames[5], [(step * k, 0.0, 0.0) for k in range(6)])
    for e, R in zip(run(RotationEstimator(), frames), truths):
        assert e.reliable and e.method == "features", e.reason
        assert error_deg(e, R) < 0.5
    # Only x in [0, 40) and [W - 40, W) may be used: the scene moves left 40 px per frame, so every usable
    # point starts right of the seam and ends left of it. Without tracking across the seam none would survive.
    outside_strip = np.array([[40.0, 0.0, W - 80.0, H]])
    narrow = RotationEstimator(RotationEstimatorParams(min_inliers=8, max_features=300, min_distance=3, phase_fallback=False))
    results = run(narrow, frames, outside_strip)
    assert sum(e.reliable for e in results) >= 4, [e.reason for e in results]
    for e, R in zip(results, truths):
        assert not e.reliable or error_deg(e, R) < 0.5
    # A box that itself wraps the seam: the estimate then comes from the rest.
    seam_box = np.array([[W - 200.0, 0.0, 400.0, H]])
    for e, R in zip(run(RotationEstimator(), frames, seam_box), truths):
        assert e.reliable and error_deg(e, R) < 0.5


def test_blank_frames_are_unreliable():
    grey = np.full((H, W, 3), 128, np.uint8)
    results = run(RotationEstimator(), [grey, grey.copy(), noisy(grey, np.random.default_rng(2), 0.3)])
    for e in results:
        assert not e.reliable and e.method == "none"
        assert np.array_equal(e.matrix, np.eye(3))
        assert "blank" in e.reason


def test_heavily_blurred_frame_is_unreliable(meeting_frames):
    frames, _ = camera_sequence(meeting_frames[4], [(0, 0, 0), (3, 1, 0), (6, 2, 0)])
    frames[1] = cv2.GaussianBlur(frames[1], (0, 0), 16)
    for e in run(RotationEstimator(), frames):  # into the blurred frame, and out of it
        assert not e.reliable and np.array_equal(e.matrix, np.eye(3))
        assert "blurred" in e.reason


def moving_patch_scene(frame: np.ndarray, starts_moving: int, n: int = 6):
    """A few static textured patches on grey, and one big, strongly textured patch that moves 25 px per frame
    from frame ``starts_moving`` on. Returns the frames and each frame's box around the big patch."""
    rng = np.random.default_rng(3)
    base = np.full_like(frame, 110)
    for k in range(10):
        x, y = (k * 128 + 40) % W, 200 if k % 2 else 400
        base[y : y + 90, x : x + 100] = frame[y : y + 90, x : x + 100]
    patch = cv2.GaussianBlur(rng.integers(0, 255, (260, 360)).astype(np.uint8), (0, 0), 1.5)
    patch = cv2.cvtColor(cv2.normalize(patch, None, 0, 255, cv2.NORM_MINMAX), cv2.COLOR_GRAY2BGR)
    frames, boxes = [], []
    for k in range(n):
        img = base.copy()
        x = 500 + 25 * max(0, k - starts_moving)
        img[230:490, x : x + 360] = patch
        frames.append(noisy(img, rng, 1.0))
        boxes.append(np.array([[x - 8.0, 222.0, 376.0, 276.0]]))
    return frames, boxes


def test_points_inside_exclude_boxes_are_ignored(meeting_frames):
    frames, boxes = moving_patch_scene(meeting_frames[5], starts_moving=0)
    plain, boxed = RotationEstimator(), RotationEstimator()
    for k, img in enumerate(frames):
        e_plain, e_boxed = plain.estimate(img), boxed.estimate(img, boxes[k])
        if k == 0:
            continue
        assert e_boxed.reliable, e_boxed.reason
        assert rot.rotation_angle_deg(e_boxed.matrix) < 0.1
        # Control: left to itself the estimator takes the big patch's motion for a camera turn.
        assert e_plain.reliable and rot.rotation_angle_deg(e_plain.matrix) > 1.0


def test_tracked_points_that_fall_inside_a_new_box_are_dropped(meeting_frames):
    # The patch stands still for two frames, unboxed, so its corners are tracked; then it moves, boxed.
    frames, boxes = moving_patch_scene(meeting_frames[5], starts_moving=2, n=7)
    est = RotationEstimator()
    for k, img in enumerate(frames):
        e = est.estimate(img, boxes[k] if k >= 2 else None)
        if k == 0:
            continue
        assert e.reliable, e.reason
        assert rot.rotation_angle_deg(e.matrix) < 0.1


def test_phase_correlation_fallback_gives_a_pure_yaw_and_refuses_tilts(meeting_frames):
    # No corner is strong enough: the estimate must come from phase correlation of the central band.
    frame = meeting_frames[6]
    frames, truths = camera_sequence(frame, [(0, 0, 0), (-5, 0, 0), (-16.25, 0, 0)])
    for e, R in zip(run(RotationEstimator(RotationEstimatorParams(min_corner_quality=1e9)), frames), truths):
        assert e.reliable and e.method == "phase"
        assert error_deg(e, R) < 0.2
    frames, _ = camera_sequence(frame, [(0, 0, 0), (5, 2, 0), (10, 2, 1)])
    for e in run(RotationEstimator(RotationEstimatorParams(min_corner_quality=1e9)), frames):
        assert not e.reliable and np.array_equal(e.matrix, np.eye(3)) and "too few features" in e.reason
    frames, _ = camera_sequence(frame, [(0, 0, 0), (5, 0, 0)])
    e = run(RotationEstimator(RotationEstimatorParams(min_corner_quality=1e9, phase_fallback=False)), frames)[0]
    assert not e.reliable and e.method == "none"


def test_reset_and_size_change_start_over(meeting_frames):
    est = RotationEstimator()
    frame = meeting_frames[0]
    est.estimate(frame)
    assert est.estimate(frame).reliable
    est.reset()
    assert est.estimate(frame).reason == "first frame"
    small = cv2.resize(frame, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
    assert est.estimate(small).reason == "first frame"
    assert est.estimate(small).reliable


def test_the_keywords_replace_the_fields_of_the_params():
    est = RotationEstimator(RotationEstimatorParams(min_inliers=8, max_features=300), max_features=150, key_frames=False)
    assert est.params == RotationEstimatorParams(min_inliers=8, max_features=150, key_frames=False)
    assert RotationEstimator().params == RotationEstimatorParams()
    for name, value in (("work_width", 32), ("max_keys", 0), ("relocate_every", 0)):
        with pytest.raises(ValueError, match=name):
            RotationEstimatorParams(**{name: value})
    with pytest.raises(ValueError, match="work_width"):
        RotationEstimator(work_width=32)
