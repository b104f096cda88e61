"""pipeline/attitude.py: the clock offset, the timeline's slerp and its limits, MAVLink's frame in the appliance's."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from appliance.camera.mount import mount_matrix
from appliance.config import MountConfig
from appliance.pipeline.attitude import (
    AttitudeTimeline,
    ClockOffset,
    attitude_from_euler,
    attitude_from_quaternion,
    camera_orientation,
    ned_to_camera,
)
from appliance.rotation import matrix_to_ypr, rotation_angle_deg, ypr_to_matrix

FORWARD, RIGHT, UP = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


def angle_deg(a, b):
    return rotation_angle_deg(np.asarray(a).T @ np.asarray(b))


def test_mavlink_attitudes_in_the_appliances_frame():
    # a 90 deg yaw to the right (clockwise from above, heading east): the camera's forward is the world's east (+x)
    east = ned_to_camera(attitude_from_euler(0.0, 0.0, math.radians(90.0)))
    assert np.allclose(east @ FORWARD, RIGHT) and np.allclose(east, ypr_to_matrix(90.0, 0.0, 0.0))
    # 10 deg nose up: forward rises
    up = ned_to_camera(attitude_from_euler(0.0, math.radians(10.0), 0.0))
    assert np.allclose(up @ FORWARD, [0.0, math.sin(math.radians(10)), math.cos(math.radians(10))])
    assert matrix_to_ypr(up) == pytest.approx((0.0, 10.0, 0.0), abs=1e-9)
    # 20 deg roll, right wing down: the camera's right points below the horizon; the appliance's roll turns right up
    rolled = ned_to_camera(attitude_from_euler(math.radians(20.0), 0.0, 0.0))
    assert (rolled @ RIGHT)[1] == pytest.approx(-math.sin(math.radians(20.0)))
    assert matrix_to_ypr(rolled) == pytest.approx((0.0, 0.0, -20.0), abs=1e-9)
    # all three together are ypr_to_matrix(yaw, pitch, -roll), and the quaternion message says the same
    r, p, y = np.radians([15.0, -7.0, 130.0])
    euler = attitude_from_euler(r, p, y)
    w_last = euler.as_quat()  # scipy: x, y, z, w
    quat = attitude_from_quaternion(w_last[3], w_last[0], w_last[1], w_last[2])
    assert np.allclose(ned_to_camera(euler), ypr_to_matrix(130.0, -7.0, -15.0))
    assert np.allclose(ned_to_camera(quat), ned_to_camera(euler))


def test_the_mount_is_in_the_frames_or_in_the_orientation():
    body = ypr_to_matrix(30.0, 5.0, 0.0)
    inverted = mount_matrix(MountConfig(orientation="inverted"))
    # the service's frames were turned upright by the mount: their orientation is the vehicle's
    assert np.allclose(camera_orientation(body, inverted), body)
    raw = camera_orientation(body, inverted, frames_upright=False)
    w = np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9])
    v_raw = raw.T @ w  # where the raw (upside-down) camera sees the world direction w
    assert np.allclose(inverted @ v_raw, body.T @ w)  # turned upright: where the vehicle's frame has it
    assert np.allclose(camera_orientation(body, None, frames_upright=False), body)


def test_clock_offset_from_jittered_arrivals():
    rng = np.random.default_rng(1)
    offset = 1.7e9 - 12.3456  # wall clock minus time since boot
    clock = ClockOffset(window_s=10.0)
    for i in range(1000):  # 20 s at 50 Hz
        sent = 12.3456 + i * 0.02
        delay = 0.002 + rng.exponential(0.008)  # 2 ms at least, often far more
        clock.update(math.floor(sent * 1e3) / 1e3, sent + offset + delay)
    assert abs(clock.offset() - (offset + 0.002)) < 0.002  # the minimum delay is part of the offset
    assert abs(clock.to_receiver(20.0) - (20.0 + offset + 0.002)) < 0.002
    assert abs(clock.to_sender(clock.to_receiver(20.0)) - 20.0) < 1e-6


def test_clock_offset_follows_drift_and_resets_on_a_boot():
    rng = np.random.default_rng(2)
    clock = ClockOffset(window_s=10.0)
    drift = 200e-6  # 200 ppm: 2 ms in 10 s
    for i in range(1500):
        sent = i * 0.02
        clock.update(sent, 1000.0 + sent * (1 + drift) + rng.exponential(0.005))
    truth = 1000.0 + 30.0 * drift
    assert abs(clock.offset() - truth) < 0.001
    assert clock.drift * 1e6 == pytest.approx(200.0, abs=60.0)
    assert clock.resets == 0
    assert clock.update(0.5, 2000.0)  # the controller rebooted: its clock starts again
    assert clock.resets == 1 and clock.offset() == pytest.approx(1999.5)
    assert not clock.update(0.49, 2000.01)  # a little jitter backwards is no boot
    with pytest.raises(ValueError, match="no clock offset"):
        ClockOffset().offset()


def test_slerp_between_samples_beats_the_nearest_sample():
    rate = np.radians([0.0, 0.0, 90.0])  # 90 deg/s of yaw with a wobble below
    truth = lambda t: Rotation.from_euler("ZYX", [rate[2] * t, 0.2 * math.sin(3 * t), 0.1 * math.cos(2 * t)])  # noqa: E731
    timeline = AttitudeTimeline(max_samples=100, max_extrapolation_s=0.05)
    for i in range(51):
        timeline.add(i * 0.02, ned_to_camera(truth(i * 0.02)))
    errors, nearest = [], []
    for t in np.linspace(0.013, 0.987, 40):
        true = ned_to_camera(truth(t))
        found = timeline.at(t)
        assert found is not None and found.how == "interpolated"
        errors.append(angle_deg(found.matrix, true))
        nearest.append(angle_deg(ned_to_camera(truth(round(t / 0.02) * 0.02)), true))
    assert max(errors) < 0.05 and np.median(nearest) > 0.3
    assert len(timeline) == 51 and timeline.newest == pytest.approx(1.0)


def test_extrapolation_limit_hold_and_late_samples():
    timeline = AttitudeTimeline(max_samples=4, max_extrapolation_s=0.1)
    assert timeline.at(0.0) is None
    for i, yaw in enumerate([0.0, 10.0, 20.0]):
        timeline.add(i * 0.1, ypr_to_matrix(yaw))
    ahead = timeline.at(0.25)  # at 100 deg/s, 0.05 s on
    assert ahead.how == "extrapolated" and matrix_to_ypr(ahead.matrix)[0] == pytest.approx(25.0)
    assert matrix_to_ypr(timeline.at(-0.05).matrix)[0] == pytest.approx(-5.0)  # before the first, backwards
    assert timeline.at(0.31) is None and timeline.at(-0.11) is None  # beyond the limit: refused
    held = AttitudeTimeline(max_extrapolation_s=0.5, extrapolate=False)
    held.add(1.0, ypr_to_matrix(45.0))
    assert held.at(1.4).how == "held" and matrix_to_ypr(held.at(1.4).matrix)[0] == pytest.approx(45.0)
    assert held.at(1.0).how == "exact"
    timeline.add(0.05, ypr_to_matrix(7.0))  # late: put in its place
    assert matrix_to_ypr(timeline.at(0.05).matrix)[0] == pytest.approx(7.0)
    assert len(timeline) == 4
    timeline.add(0.3, ypr_to_matrix(30.0))  # bounded: the oldest goes
    assert len(timeline) == 4 and timeline.at(-0.06) is None  # 0.11 s before the oldest kept (0.05)
    timeline.add(0.3, ypr_to_matrix(31.0))  # the same time: replaced
    assert matrix_to_ypr(timeline.at(0.3).matrix)[0] == pytest.approx(31.0) and len(timeline) == 4
