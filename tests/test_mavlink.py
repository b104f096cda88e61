"""service/mavlink.py with pymavlink on both ends: a simulated flight controller on loopback, the appliance's listener."""

import logging
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_config, fast_service, wait_for

from appliance.config import MavlinkConfig, with_overrides
from appliance.errors import ConfigError
from appliance.evaluation.autopilot import SimulatedAutopilot
from appliance.pipeline.attitude import ned_to_camera
from appliance.rotation import matrix_to_ypr, rotation_angle_deg, ypr_to_matrix
from appliance.service.api import create_app
from appliance.service.mavlink import MavlinkListener

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tools"))

from mavlink_check import free_udp_port, measure  # noqa: E402
from mavlink_tracking_check import CLIP_FPS, errors, stream  # noqa: E402


def test_offset_recovered_and_slerp_beats_the_nearest_sample():
    out = measure(seconds=3.0, fps=30.0, rate_hz=50.0, jitter_s=0.004)
    assert out["messages"] > 100 and 40 < out["rate_hz"] < 60
    assert abs(out["offset_error_ms"]) < 3.0  # 4 ms of mean jitter, 1 ms ticks of time_boot_ms
    assert out["slerp"]["median_deg"] < 0.2 and out["slerp"]["p95_deg"] < 0.5
    assert out["slerp"]["median_deg"] < out["nearest"]["median_deg"] / 3  # 90 deg/s at 50 Hz: 0.45 deg median nearest
    assert out["live_extrapolated"]["median_deg"] < out["live_held"]["median_deg"]
    assert out["fallback_s"] < 1.0


def test_the_quaternion_message_and_a_reboot_through_the_listener():
    port = free_udp_port()
    stop = threading.Event()
    listener = MavlinkListener(MavlinkConfig(enabled=True, url=f"udpin:127.0.0.1:{port}"), stop)
    listener.start()
    try:
        assert wait_for(lambda: listener.connected, timeout=5)
        pilot = SimulatedAutopilot(f"udpout:127.0.0.1:{port}", jitter_s=0.0, quaternion=True)
        try:
            now = time.time()
            for i in range(10):  # the newest sampled now: the clock offset is read from it
                pilot.send_at(now - pilot.boot_at - 0.18 + i * 0.02)
            assert wait_for(lambda: listener.messages == 10, timeout=5)
            t = now - 0.09  # between the samples
            found = listener.orientation_at(t, time.time())
            truth = ned_to_camera(pilot.truth(listener.offset.to_sender(t)))  # on the listener's clock: the message alone
            assert found is not None and rotation_angle_deg(found.T @ truth) < 0.1
            pilot.send_at(1.0)  # the controller rebooted: 1 s since its boot
            assert wait_for(lambda: listener.offset.resets == 1, timeout=5)
            assert len(listener.timeline) == 1
            assert listener.stats(time.time()).clock_offset_s == pytest.approx(time.time() - 1.0, abs=0.1)
        finally:
            pilot.stop()
    finally:
        stop.set()
        listener.join(2)


def test_a_bad_url_is_a_clear_error():
    with pytest.raises(ConfigError, match="mavlink.url.*not a MAVLink connection"):
        with_overrides(fast_config(), mavlink={"url": "14550"})
    with pytest.raises(ConfigError, match="mavlink.url.*HOST:PORT"):
        with_overrides(fast_config(), mavlink={"url": "udpin:0.0.0.0"})


def test_a_missing_port_is_one_log_line_and_retries(caplog):
    cfg = MavlinkConfig(enabled=True, url="/dev/ttyNOPE0,57600", reconnect_initial_s=0.02, reconnect_max_s=0.05)
    stop = threading.Event()
    tries = []

    def connect(url, system, component):
        tries.append(url)
        from pymavlink import mavutil

        return mavutil.mavlink_connection(url, source_system=system, source_component=component)

    listener = MavlinkListener(cfg, stop, connect=connect)
    with caplog.at_level(logging.WARNING, logger="appliance.service.mavlink"):
        listener.start()
        assert wait_for(lambda: len(tries) >= 4, timeout=5)
        stop.set()
        listener.join(2)
    lines = [r.getMessage() for r in caplog.records if r.name == "appliance.service.mavlink"]
    assert len(lines) == 1 and "cannot open /dev/ttyNOPE0,57600" in lines[0], lines
    st = listener.stats(time.time())
    assert st.state == "stale" and not st.connected and st.opens == 0 and "cannot open" in st.error


def test_the_service_uses_the_attitude_and_falls_back_when_it_goes_stale():
    port = free_udp_port()
    cfg = fast_config(mavlink={"enabled": True, "url": f"udpin:127.0.0.1:{port}", "max_age_s": 0.3})
    svc = fast_service(cfg)
    with TestClient(create_app(svc)) as c:
        assert c.get("/health").json()["attitude"] == "stale"  # nothing heard yet
        assert wait_for(lambda: svc.mavlink.connected, timeout=5)
        pilot = SimulatedAutopilot(f"udpout:127.0.0.1:{port}").start()
        try:
            assert wait_for(lambda: c.get("/stats").json()["attitude_source"] == "mavlink", timeout=10)
            assert wait_for(lambda: c.get("/stats").json()["ego_source"] == "external", timeout=5)  # that frame, published
            st = c.get("/stats").json()
            assert st["mavlink_state"] == "ok" and st["mavlink_messages"] > 0
            assert abs(st["mavlink_clock_offset_s"] - pilot.boot_at) < 0.02
            assert c.get("/health").json()["attitude"] == "ok"
            assert wait_for(lambda: svc.mavlink.messages > 25, timeout=5)  # half a second: the rate is known
            seq = svc.published.seq
            assert wait_for(lambda: svc.published.seq > seq + 1, timeout=5)
            pub = svc.published
            truth = ned_to_camera(pilot.truth(pub.captured_at - pilot.boot_at))
            # extrapolated from the newest sample to the capture time (90 deg/s: 1 deg is 11 ms of error)
            assert rotation_angle_deg(pub.result.ego.orientation.T @ truth) < 1.5
            assert matrix_to_ypr(pub.result.ego.orientation)[0] == pytest.approx(matrix_to_ypr(truth)[0], abs=1.5)
        finally:
            pilot.stop()
        stopped = time.time()
        assert wait_for(lambda: c.get("/health").json()["attitude"] == "stale", timeout=3)
        assert wait_for(lambda: c.get("/stats").json()["attitude_source"] is None, timeout=3)
        assert time.time() - stopped < 1.0  # max_age_s 0.3, and a frame or two
        st = c.get("/stats").json()
        assert st["mavlink_state"] == "stale" and st["ego_source"] in ("image", "none")
        # a pushed heading serves when the stream is stale
        assert c.post("/ego", json={"yaw": 30.0}).status_code == 200
        assert wait_for(lambda: c.get("/stats").json()["attitude_source"] == "pushed", timeout=3)


def test_without_mavlink_the_stats_and_health_say_off():
    svc = fast_service()
    assert svc.mavlink is None and svc.attitude_state() == "off"
    assert svc.stats().as_dict()["mavlink_state"] == "off"


def test_pushed_headings_are_slerped_at_frame_time():
    svc = fast_service()
    now = time.time()
    svc.heading.push(10.0, 0.0, 0.0, timestamp=now - 0.2, now=now)
    svc.heading.push(30.0, 0.0, 0.0, timestamp=now - 0.1, now=now)
    mid = svc.external_orientation(now - 0.15, now)
    assert svc.attitude_source == "pushed" and matrix_to_ypr(mid)[0] == pytest.approx(20.0, abs=1e-3)
    assert np.allclose(svc.external_orientation(now, now), ypr_to_matrix(30.0))  # the newest, held
    assert svc.external_orientation(now, now + 0.5) is None and svc.attitude_source is None  # stale


def test_a_camera_profile_is_sent_as_the_attitude_whose_orientation_it_is():
    from appliance.evaluation.autopilot import camera_motion
    from appliance.evaluation.motion_profiles import camera_matrix
    from appliance.pipeline.attitude import attitude_from_euler

    motion = camera_motion("drone", clip_start_boot=100.0)
    for t_boot in (100.0, 101.3, 104.9, 109.2):
        sent = ned_to_camera(attitude_from_euler(*motion(t_boot)))
        assert rotation_angle_deg(sent.T @ camera_matrix("drone", t_boot - 100.0)) < 1e-6
    before = ned_to_camera(attitude_from_euler(*motion(50.0)))  # before the clip: held at its first orientation
    assert rotation_angle_deg(before.T @ camera_matrix("drone", 0.0)) < 1e-6


def test_a_link_that_drops_out_is_answered_with_nothing_within_a_second():
    """tools/mavlink_tracking_check.py's stream: slerped beats the newest sample; the gap gives None, then it comes back."""
    rec = stream("drone", frames=60, rate_hz=50.0, jitter_s=0.004, gap=(0.8, 1.4), delay_s=0.033)
    in_gap = [rec.slerped[i] is None for i in range(60) if 1.0 <= i / CLIP_FPS < 1.4]
    assert rec.fallback_s is not None and rec.fallback_s < 1.0
    assert any(in_gap)  # stale (or too far from the newest sample) before the gap ends
    assert all(m is not None for m in rec.slerped[:20])  # before the gap, every frame has its attitude
    assert rec.slerped[-1] is not None  # after the gap the stream serves again
    slerped, newest = errors(rec.slerped, rec.truth, 1), errors(rec.newest, rec.truth, 1)
    assert np.median(slerped) < np.median(newest)  # the drone turns up to 113 deg/s: the newest sample lags the frame


def test_moving_footage_tracked_with_an_external_orientation(meeting_clip):
    """evaluation.moving takes an orientation per frame, as the daemon passes the flight controller's."""
    from appliance.config import load_config
    from appliance.evaluation import moving
    from appliance.evaluation.motion_profiles import camera_matrix

    frames = 8
    truth: list[np.ndarray | None] = [camera_matrix("drone", i / 29.97) for i in range(frames)]
    truth[5] = None  # a frame without a fresh attitude
    cfg = with_overrides(load_config(None), ego={"estimate": False})
    run = moving.track(cfg, moving.clip_frames(meeting_clip, 1, frames), 29.97, "drone", external=truth)
    assert run.sources == ["external"] * 5 + ["none"] + ["external"] * 2
    assert len(run.rows) > 0
