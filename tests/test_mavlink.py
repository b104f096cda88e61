"""service/mavlink.py with pymavlink on both ends: a simulated flight controller on loopback, the appliance's listener."""

import hashlib
import logging
import math
import os
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_config, fast_service, wait_for

from appliance.config import MavlinkConfig, with_overrides
from appliance.devkit import free_udp_port
from appliance.devkit.attitude import CLIP_FPS, errors, measure, stream
from appliance.errors import ConfigError
from appliance.evaluation.autopilot import SimulatedAutopilot
from appliance.pipeline.attitude import attitude_from_euler, ned_to_camera
from appliance.rotation import matrix_to_ypr, rotation_angle_deg, ypr_to_matrix
from appliance.service.api import create_app
from appliance.service.mavlink import REFUSALS, MavlinkListener, read_signing_key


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
            assert st["mavlink_refused"] == dict.fromkeys(REFUSALS, 0)  # the simulated autopilot is system 1, component 1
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


# -- who may turn the camera ----------------------------------------------------------------------------------------------
PASSPHRASE = "the vehicle's passphrase"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # MAVProxy's "signing setup PASSPHRASE"


class Sender:
    """ATTITUDE and ATTITUDE_QUATERNION to the listener's port from one MAVLink system and component, signed with ``key``."""

    def __init__(self, port: int, system: int = 1, component: int = 1, key: bytes | None = None):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system, source_component=component)
        if key is not None:
            if self.conn.WIRE_PROTOCOL_VERSION != "2.0":
                self.conn.auto_mavlink_version(b"\xfd")  # signing is MAVLink 2's
            self.conn.setup_signing(key, sign_outgoing=True)
        self.boot = time.time() - 100.0
        self.last_ms = 0

    def _ms(self) -> int:
        self.last_ms = max(self.last_ms + 20, int((time.time() - self.boot) * 1e3))
        return self.last_ms

    def attitude(self, yaw_deg: float, n: int = 1, roll: float = 0.0) -> None:
        for _ in range(n):
            self.conn.mav.attitude_send(self._ms(), roll, 0.0, math.radians(yaw_deg), 0.0, 0.0, 0.0)

    def quaternion(self, w: float, x: float, y: float, z: float) -> None:
        self.conn.mav.attitude_quaternion_send(self._ms(), w, x, y, z, 0.0, 0.0, 0.0)

    def close(self) -> None:
        self.conn.close()


@contextmanager
def listening(**overrides):
    """A listener on a free loopback port (stale only after 10 s); yields it and the port."""
    port = free_udp_port()
    stop = threading.Event()
    cfg = MavlinkConfig(enabled=True, url=f"udpin:127.0.0.1:{port}", max_age_s=10.0, max_extrapolation_s=2.0, **overrides)
    listener = MavlinkListener(cfg, stop)
    listener.start()
    try:
        assert wait_for(lambda: listener.connected, timeout=5)
        yield listener, port
    finally:
        stop.set()
        listener.join(2)


def heading_off_deg(listener: MavlinkListener, yaw_deg: float) -> float:
    """How far the listener's orientation at its newest attitude is from a level camera facing ``yaw_deg`` (NED)."""
    assert listener.last_arrival is not None
    found = listener.orientation_at(listener.last_arrival, time.time())
    assert found is not None
    return rotation_angle_deg(found.T @ ned_to_camera(attitude_from_euler(0.0, 0.0, math.radians(yaw_deg))))


def refused(**counts: int) -> dict:
    return {**dict.fromkeys(REFUSALS, 0), **counts}


def key_file(tmp_path: Path, text: str, mode: int = 0o600) -> Path:
    path = tmp_path / "mavlink_key"
    path.write_text(text)
    os.chmod(path, mode)
    return path


def test_the_defaults_listen_on_loopback_for_the_autopilot_only():
    cfg = MavlinkConfig()
    assert cfg.url == "udpin:127.0.0.1:14550" and cfg.system_id == 1 and cfg.component_id == 1 and cfg.signing_key_file == ""


def test_a_stranger_on_the_link_does_not_turn_the_camera(caplog):
    with listening() as (listener, port), caplog.at_level(logging.WARNING, logger="appliance.service.mavlink"):
        vehicle, stranger, camera = Sender(port), Sender(port, system=42), Sender(port, system=1, component=100)
        try:
            vehicle.attitude(0.0, n=10)
            assert wait_for(lambda: listener.messages == 10, timeout=5)
            stranger.attitude(150.0, n=40)  # another system id
            camera.attitude(150.0, n=5)  # the vehicle's id, another component (a gimbal, a camera)
            assert wait_for(lambda: sum(listener.refused.values()) == 45, timeout=5)
            assert listener.messages == 10 and heading_off_deg(listener, 0.0) < 0.5
            st = listener.stats(time.time()).as_dict()
            assert st["mavlink_refused"] == refused(wrong_system=40, wrong_component=5)
            vehicle.attitude(150.0, n=3)
            assert wait_for(lambda: listener.messages == 13, timeout=5)
            assert heading_off_deg(listener, 150.0) < 0.5
        finally:
            for s in (vehicle, stranger, camera):
                s.close()
    lines = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(lines) == 2 and "system 42" in lines[0], lines  # one line per reason, not one per message


def test_a_nan_or_a_non_unit_attitude_is_dropped_and_the_link_kept():
    with listening() as (listener, port):
        vehicle = Sender(port)
        try:
            vehicle.attitude(0.0, n=5)
            assert wait_for(lambda: listener.messages == 5, timeout=5)
            vehicle.attitude(math.nan, n=3)
            vehicle.attitude(150.0, roll=math.inf)
            vehicle.quaternion(math.nan, 0.0, 0.0, 1.0)
            half = math.radians(150.0) / 2
            vehicle.quaternion(2 * math.cos(half), 0.0, 0.0, 2 * math.sin(half))  # yaw 150, twice too long
            vehicle.quaternion(0.0, 0.0, 0.0, 0.0)
            assert wait_for(lambda: sum(listener.refused.values()) == 7, timeout=5)
            assert listener.refused == refused(not_finite=5, not_unit=2)
            assert listener.messages == 5 and heading_off_deg(listener, 0.0) < 0.5
            st = listener.stats(time.time())
            assert st.connected and st.opens == 1 and st.error is None  # the link was kept
            vehicle.quaternion(1.004 * math.cos(half), 0.0, 0.0, 1.004 * math.sin(half))  # a little long: normalised
            assert wait_for(lambda: listener.messages == 6, timeout=5)
            assert heading_off_deg(listener, 150.0) < 0.5
        finally:
            vehicle.close()


def test_with_a_key_only_messages_signed_with_it_turn_the_camera(tmp_path):
    with listening(signing_key_file=str(key_file(tmp_path, PASSPHRASE + "\n"))) as (listener, port):
        vehicle = Sender(port, key=KEY)
        unsigned = Sender(port)  # the vehicle's ids, no signature
        forger = Sender(port, key=hashlib.sha256(b"another passphrase").digest())
        try:
            vehicle.attitude(0.0, n=10)
            assert wait_for(lambda: listener.messages == 10, timeout=5)
            unsigned.attitude(150.0, n=40)
            forger.attitude(150.0, n=40)
            assert wait_for(lambda: sum(listener.refused.values()) == 80, timeout=5)
            assert listener.stats(time.time()).refused == refused(unsigned=40, bad_signature=40)
            assert listener.messages == 10 and heading_off_deg(listener, 0.0) < 0.5
            vehicle.attitude(150.0, n=3)
            assert wait_for(lambda: listener.messages == 13, timeout=5)
            assert heading_off_deg(listener, 150.0) < 0.5
            assert listener.stats(time.time()).connected
        finally:
            for s in (vehicle, unsigned, forger):
                s.close()


def test_a_forged_timestamp_does_not_shut_the_vehicle_out(tmp_path):
    """A badly signed message with the vehicle's link id and a timestamp far ahead: the vehicle's next ones still count."""
    with listening(signing_key_file=str(key_file(tmp_path, KEY.hex()))) as (listener, port):
        vehicle = Sender(port, key=KEY)
        forger = Sender(port, key=hashlib.sha256(b"another passphrase").digest())
        try:
            vehicle.attitude(0.0, n=5)
            assert wait_for(lambda: listener.messages == 5, timeout=5)
            forger.conn.mav.signing.link_id = vehicle.conn.mav.signing.link_id
            forger.conn.mav.signing.timestamp = vehicle.conn.mav.signing.timestamp + 10**12  # some four months ahead
            forger.attitude(150.0)
            assert wait_for(lambda: listener.refused["bad_signature"] == 1, timeout=5)
            vehicle.attitude(90.0, n=3)
            assert wait_for(lambda: listener.messages == 8, timeout=5)
            assert heading_off_deg(listener, 90.0) < 0.5
        finally:
            vehicle.close()
            forger.close()


def test_the_signing_key_file(tmp_path):
    assert read_signing_key(str(key_file(tmp_path, KEY.hex().upper() + "\n"))) == KEY  # 64 hex digits: the key itself
    assert read_signing_key(str(key_file(tmp_path, f"  {PASSPHRASE}\n"))) == KEY  # else a passphrase, hashed
    with pytest.raises(ConfigError, match="cannot read the MAVLink signing key from mavlink.signing_key_file"):
        read_signing_key(str(tmp_path / "missing"))
    with pytest.raises(ConfigError, match="is empty"):
        read_signing_key(str(key_file(tmp_path, "\n")))
    with pytest.raises(ConfigError, match="open to every user"):
        read_signing_key(str(key_file(tmp_path, PASSPHRASE, mode=0o644)))
    # read when the listener is built, so that the service does not start without it
    cfg = MavlinkConfig(enabled=True, signing_key_file=str(tmp_path / "missing"))
    with pytest.raises(ConfigError, match="mavlink.signing_key_file"):
        MavlinkListener(cfg, threading.Event())


def test_the_old_target_system_loads_as_system_id_with_a_warning(tmp_path, caplog):
    from appliance.config import load_config

    path = tmp_path / "old.toml"
    path.write_text("[mavlink]\ntarget_system = 7\n")
    with caplog.at_level(logging.WARNING, logger="appliance.config"):
        assert load_config(path).mavlink.system_id == 7
    assert "mavlink.target_system is deprecated, it is now mavlink.system_id" in caplog.text
    caplog.clear()
    path.write_text("[mavlink]\ntarget_system = 0\n")  # it meant any system: that is no longer offered
    with caplog.at_level(logging.WARNING, logger="appliance.config"):
        assert load_config(path).mavlink.system_id == 1
    assert "mavlink.system_id = 1" in caplog.text
    path.write_text("[mavlink]\ntarget_system = 7\nsystem_id = 3\n")
    with pytest.raises(ConfigError, match="target_system is the old name of system_id"):
        load_config(path)


def test_listening_on_the_network_without_a_key_is_a_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="appliance.service.mavlink"):
        MavlinkListener(MavlinkConfig(enabled=True, url="udpin:0.0.0.0:14550"), threading.Event())
        MavlinkListener(MavlinkConfig(enabled=True), threading.Event())
        MavlinkListener(MavlinkConfig(enabled=True, url="/dev/ttyACM0,57600"), threading.Event())
    lines = [r.getMessage() for r in caplog.records if r.name == "appliance.service.mavlink"]
    assert len(lines) == 1 and "udpin:0.0.0.0:14550" in lines[0] and "signing_key_file" in lines[0], lines


def test_the_signing_key_comes_from_the_systemd_credential_when_no_file_is_named(tmp_path):
    from appliance.service.credentials import mavlink_key_path

    (tmp_path / "mavlink_key").write_text("PASSPHRASE\n")
    assert mavlink_key_path("", {"CREDENTIALS_DIRECTORY": str(tmp_path)}) == str(tmp_path / "mavlink_key")
    assert mavlink_key_path("/etc/appliance/key", {"CREDENTIALS_DIRECTORY": str(tmp_path)}) == "/etc/appliance/key"
    assert mavlink_key_path("", {"CREDENTIALS_DIRECTORY": str(tmp_path / "none")}) == ""
    assert mavlink_key_path("", {}) == ""
