"""The camera's world orientation holds still: a static camera keeps its start, a turn and return comes back,
and ``uncertainty_deg`` covers the true error."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import need_shared

from appliance import rotation as rot
from appliance.config import EgoConfig
from appliance.pipeline import CameraMotion
from appliance.vision.egomotion import RotationEstimator

CLIP_FRAMES = 160


@pytest.fixture(scope="module")
def clip() -> list[np.ndarray]:
    """The first frames of the real meeting clip (a static camera; people move), grey, at half size (640 x 360)."""
    cap = cv2.VideoCapture(str(need_shared("media/app360_meeting.mp4")))
    out: list[np.ndarray] = []
    while len(out) < CLIP_FRAMES:
        ok, frame = cap.read()
        if not ok:
            break
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        out.append(cv2.resize(grey, (grey.shape[1] // 2, grey.shape[0] // 2), interpolation=cv2.INTER_AREA))
    cap.release()
    return out


def turn_and_return(clip: list[np.ndarray], steps: int = 24, trips: int = 1, away=(100.0, 12.0, -9.0)):
    """A camera that turns away (yaw, pitch, roll ``away`` in degrees), holds for 4 frames and comes back, ``trips``
    times, over the clip's frames: the frames and the true orientations (relative to the first)."""
    r = rot.EquirectRotator(cache_size=1)
    s = np.sin(np.linspace(0.0, np.pi / 2, steps)) ** 2
    path = np.tile(np.concatenate([s, np.ones(4), s[::-1]]), trips)
    orientations = [rot.ypr_to_matrix(*(a * np.array(away))) for a in path]
    frames = [r.apply(clip[k % len(clip)], C.T) for k, C in enumerate(orientations)]
    return frames, orientations


def test_a_static_camera_keeps_its_heading_through_noise_and_new_runs(clip):
    """The real clip, no people excluded (they move), twice over with a new run in between: the heading reads its start.

    Integrated frame to frame, the same frames turn the heading by about 2.5 deg (5.4 deg per loop of the clip)."""
    cam = CameraMotion(EgoConfig())
    worst = 0.0
    for loop in range(2):
        if loop:
            cam.reset()  # the pipeline's new run when the file starts over
        for img in clip:
            ego = cam.update(img, 1 / 29.97)
            worst = max(worst, rot.rotation_angle_deg(ego.orientation))
    assert worst < 0.02, worst
    assert np.allclose(cam.orientation, np.eye(3))
    assert cam.estimator.keys_made == 1  # a camera that stays put keeps its first key frame


def test_a_turn_and_return_ends_where_it_started(clip):
    """Three trips away and back in 10 s: integrated frame to frame, the heading came back 1.6 deg off."""
    frames, truth = turn_and_return(clip, trips=3)
    cam = CameraMotion(EgoConfig())
    errors = []
    for k, img in enumerate(frames):
        ego = cam.update(img, 1 / 15)
        errors.append(rot.rotation_angle_deg(truth[k].T @ ego.orientation))
        assert ego.source == "image" if k else ego.source == "none"
    assert rot.rotation_angle_deg(truth[-1]) < 1e-9  # the camera is back at its start
    assert errors[-1] < 0.1, errors[-1]
    assert max(errors) < 0.3, max(errors)


def test_uncertainty_covers_the_error_and_grows_while_unsure(clip):
    frames, truth = turn_and_return(clip)
    blank = np.full_like(frames[0], 128)
    lost = set(range(10, 13))  # three blank frames in mid-turn: no measurement while the camera turns on
    cam = CameraMotion(EgoConfig())
    u, errors = [], []
    for k, img in enumerate(frames):
        ego = cam.update(blank if k in lost else img, 1 / 15)
        assert ego.report().as_dict()["uncertainty_deg"] == ego.uncertainty_deg
        u.append(ego.uncertainty_deg)
        errors.append(rot.rotation_angle_deg(truth[k].T @ ego.orientation))
        if k in lost:
            assert not ego.reliable and np.allclose(ego.rotation, np.eye(3))
    assert u[0] == 0.0 and 0.0 < u[5] < 1.0  # the start defines the world; then key frames' noise
    assert u[12] > u[9] + 3.0 and errors[12] > 1.0  # the camera turned on while unsure
    assert u[-1] < 2.0 and errors[-1] < 0.3  # measured again against the key frames kept
    assert all(e <= v for e, v in zip(errors, u)), [(k, e, v) for k, (e, v) in enumerate(zip(errors, u)) if e > v]


def test_the_rotation_is_the_change_of_the_orientation(clip):
    """What the tracks are carried through agrees with the world orientation (R = C_cur^T C_prev), and with the truth."""
    frames, truth = turn_and_return(clip, steps=12)
    cam = CameraMotion(EgoConfig())
    prev = cam.orientation.copy()
    for k, img in enumerate(frames):
        ego = cam.update(img, 1 / 15)
        assert rot.rotation_angle_deg(ego.rotation.T @ (ego.orientation.T @ prev)) < 1e-6
        if k:
            assert rot.rotation_angle_deg(ego.rotation.T @ rot.inter_frame_rotation(truth[k - 1], truth[k])) < 0.3
        prev = ego.orientation.copy()


def test_a_pushed_heading_is_certain_and_the_estimate_goes_on_from_it(clip):
    frames, truth = turn_and_return(clip, steps=10)
    cam = CameraMotion(EgoConfig())
    pushed = rot.ypr_to_matrix(40.0, 0.0, 0.0)  # the world as a client sees it: turned 40 deg from the start
    for k, img in enumerate(frames):
        ego = cam.update(img, 1 / 15, external=pushed @ truth[k] if k < 5 else None)
        if k < 5:
            assert ego.source == "external" and ego.uncertainty_deg == 0.0
        else:
            assert ego.source == "image" and 0.0 < ego.uncertainty_deg < 1.0
            assert rot.rotation_angle_deg((pushed @ truth[k]).T @ ego.orientation) <= ego.uncertainty_deg


def test_frame_to_frame_mode_gives_no_orientation(clip):
    """The comparison mode (tools/heading_check.py --modes consecutive): the old integration, and its drift."""
    est = RotationEstimator(key_frames=False)
    cam = CameraMotion(EgoConfig(), estimator=est)
    for img in clip[:120]:
        ego = cam.update(img, 1 / 29.97)
    assert est.estimate(clip[120]).orientation is None
    assert rot.rotation_angle_deg(ego.orientation) > 0.3  # drifted within four seconds
