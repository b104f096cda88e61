"""MQTT against a real Mosquitto broker on loopback, checked by a real subscriber."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time

import pytest
from mqtt_helpers import Broker, make_test_ca
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.config import MqttConfig
from appliance.devkit import Subscriber, free_port
from appliance.errors import ConfigError
from appliance.service.credentials import resolve_mqtt_password
from appliance.service.mqtt import MqttPublisher, device_name, discovery_messages


@pytest.fixture
def broker(tmp_path):
    b = Broker(tmp_path).start()
    yield b
    b.stop()


def mqtt_cfg(port: int, **kw) -> MqttConfig:
    base = {"enabled": True, "port": port, "device": "robot1", "stats_s": 0.3, "reconnect_min_s": 1.0, "reconnect_max_s": 2.0}
    return MqttConfig(**{**base, **kw})


def tracks_json(frame: int, ids: list[int]) -> bytes:
    body = {
        "frame": frame,
        "seq": frame,
        "timestamp": time.time(),
        "size": [640, 320],
        "detected": True,
        "tracks": [{"id": i} for i in ids],
    }
    return json.dumps(body).encode()


def all_topics() -> list[str]:
    return ["appliance/robot1/#", "homeassistant/#"]


@pytest.mark.parametrize("protocol", ["5", "3.1.1"])
def test_topics_schema_retained_availability_and_discovery(broker, protocol):
    pub = MqttPublisher(mqtt_cfg(broker.port, protocol=protocol), stats_fn=lambda: {"processed_fps": 15.0})
    pub.start()
    try:
        assert wait_for(lambda: pub.connected, timeout=10)
        pub.offer(tracks_json(1, [1, 2]), [{"type": "new", "id": 1}, {"type": "new", "id": 2}], 2, time.time())
        pub.offer(tracks_json(2, [1, 2]), [{"type": "crossed_seam", "id": 2, "yaw": 179.0}], 2, time.time())
        assert wait_for(lambda: pub.stats().events_sent == 3)
        # a subscriber that comes later gets what is retained: availability, discovery, the head count
        late = Subscriber(broker.port, all_topics())
        late.wait_for("/available")
        late.wait_for("/occupancy")
        late.wait_for("people/config")
        late.wait_for("occupancy/config")
        pub.offer(tracks_json(3, [1]), [{"type": "lost", "id": 2}], 1, time.time())
        late.wait_for("/tracks")
        late.wait_for("/events")
        late.wait_for("/stats")
        late.wait_for("/occupancy", lambda m: len(m) >= 2)
    finally:
        pub.stop()
    avail = late.on("/available")
    assert avail[0][1] == b"online" and avail[0][2] is True  # retained
    assert [m[1] for m in late.on("/occupancy")][:2] == [b"2", b"1"]
    tracks = late.json_on("/tracks")[-1]
    assert tracks["frame"] == 3 and tracks["tracks"] == [{"id": 1}]
    ev = late.json_on("/events")
    assert [e["type"] for e in ev] == ["lost"] and ev[0]["id"] == 2 and ev[0]["event_id"].endswith("-4")
    assert late.json_on("/stats")[-1]["processed_fps"] == 15.0
    config = {m[0]: json.loads(m[1]) for m in late.on("/config")}
    people = config["homeassistant/sensor/robot1/people/config"]
    assert people["state_topic"] == "appliance/robot1/occupancy" and people["availability_topic"] == "appliance/robot1/available"
    assert config["homeassistant/binary_sensor/robot1/occupancy/config"]["device_class"] == "occupancy"
    # said on the clean stop (the broker passes it on to the subscriber a moment later)
    assert late.wait_for("/available", lambda m: m[-1][1] == b"offline")[-1][1] == b"offline"
    late.close()


def test_events_each_once_with_ids_in_order(broker):
    sub = Subscriber(broker.port, ["appliance/robot1/events"])
    pub = MqttPublisher(mqtt_cfg(broker.port))
    pub.start()
    try:
        assert wait_for(lambda: pub.connected)
        for i in range(200):
            pub.offer(tracks_json(i, [i]), [{"type": "new", "id": i}], 1, time.time())
        sub.wait_for("/events", lambda m: len(m) >= 200)
        assert wait_for(lambda: pub.stats().events_sent == 200)
    finally:
        pub.stop()
    ids = [e["event_id"] for e in sub.json_on("/events")]
    assert len(ids) == 200 and len(set(ids)) == 200
    assert [e["id"] for e in sub.json_on("/events")] == list(range(200))
    assert pub.stats().queue == 0
    sub.close()


def test_events_kept_while_the_broker_is_away_and_sent_after(broker):
    pub = MqttPublisher(mqtt_cfg(broker.port, reconnect_min_s=2.0, reconnect_max_s=2.0))
    pub.start()
    try:
        assert wait_for(lambda: pub.connected)
        broker.stop()
        assert wait_for(lambda: not pub.connected, timeout=10)
        t0 = time.monotonic()
        for i in range(50):
            pub.offer(tracks_json(i, [i]), [{"type": "new", "id": i}], 1, time.time())
        offered_s = time.monotonic() - t0
        assert pub.stats().queue == 50 and pub.stats().connected is False
        broker.start()
        sub = Subscriber(broker.port, ["appliance/robot1/events"])  # before the publisher's 2 s reconnect
        sub.wait_for("/events", lambda m: len(m) >= 50, timeout=20)
        assert wait_for(lambda: pub.stats().queue == 0)
    finally:
        pub.stop()
    assert [e["id"] for e in sub.json_on("/events")] == list(range(50))
    assert pub.stats().connects == 2 and pub.stats().events_dropped == 0
    assert offered_s < 1.0  # nothing waited on the absent broker
    sub.close()


def test_pending_events_are_bounded_oldest_dropped_and_counted():
    pub = MqttPublisher(mqtt_cfg(free_port(), max_pending_events=10))  # nothing listens there
    pub.start()
    try:
        for i in range(50):
            pub.offer(tracks_json(i, []), [{"type": "new", "id": i}], 0, time.time())
        st = pub.stats()
    finally:
        pub.stop(timeout=0.5)
    assert st.queue == 10 and st.events_dropped == 40 and st.connected is False
    assert [json.loads(e)["id"] for e in pub._events] == list(range(40, 50))  # the newest are kept


def test_wrong_password_is_one_clear_log_line_and_no_crash(tmp_path, caplog):
    b = Broker(tmp_path, passwords={"robot": "right"}).start()
    try:
        pub = MqttPublisher(mqtt_cfg(b.port, username="robot", reconnect_min_s=1.0, reconnect_max_s=1.0), password="wrong")
        with caplog.at_level(logging.WARNING, logger="appliance.service.mqtt"):
            pub.start()
            time.sleep(3.5)  # several refused attempts
            st = pub.stats()
            pub.stop(timeout=0.5)
        good = MqttPublisher(mqtt_cfg(b.port, username="robot"), password="right")
        good.start()
        try:
            assert wait_for(lambda: good.connected)
        finally:
            good.stop()
    finally:
        b.stop()
    assert st.connected is False and "refused" in st.error and "password" in st.error
    refused = [r for r in caplog.records if "refused" in r.getMessage()]
    assert len(refused) == 1, [r.getMessage() for r in caplog.records]  # one line, not one per attempt


def test_tls_with_a_test_ca(tmp_path):
    certs = make_test_ca(tmp_path)
    b = Broker(tmp_path, tls=certs).start()
    try:
        sub = Subscriber(b.port, ["appliance/robot1/available"], tls_ca=certs["ca"])
        pub = MqttPublisher(mqtt_cfg(b.port, tls=True, ca_file=str(certs["ca"])))
        pub.start()
        try:
            sub.wait_for("/available")
        finally:
            pub.stop()
        assert sub.on("/available")[0][1] == b"online"
        # without the CA the broker's certificate is refused: no connection, an error in stats
        other = tmp_path / "other"
        other.mkdir()
        untrusted = MqttPublisher(mqtt_cfg(b.port, tls=True, ca_file=str(make_test_ca(other)["ca"])))
        untrusted.start()
        try:
            time.sleep(1.5)
            assert untrusted.stats().connected is False
        finally:
            untrusted.stop(timeout=0.5)
        sub.close()
    finally:
        b.stop()


def test_the_daemon_publishes_and_its_last_will_follows_sigkill(tmp_path, broker):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        '[source]\nuri = "synthetic"\n[detector]\nbackend = "motion"\n[reid]\nenabled = false\n'
        f'[mqtt]\nenabled = true\nport = {broker.port}\ndevice = "robot1"\nstats_s = 0.5\n'
    )
    sub = Subscriber(broker.port, ["appliance/robot1/#"])
    proc = subprocess.Popen(
        [sys.executable, "-m", "appliance.cli", "serve", "--config", str(cfg), "--port", str(free_port())],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        sub.wait_for("/available", lambda m: m and m[-1][1] == b"online", timeout=60)
        msgs = sub.wait_for("/tracks", lambda m: len(m) >= 5, timeout=30)
        stats = json.loads(sub.wait_for("/stats", timeout=10)[-1][1])
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        sub.wait_for("/available", lambda m: m[-1][1] == b"offline", timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    body = json.loads(msgs[-1][1])
    assert {"frame", "seq", "timestamp", "size", "detected", "camera", "tracks"} <= set(body)
    assert stats["mqtt_connected"] is True and stats["frames_processed"] > 0
    # the will is retained: a subscriber arriving now learns the appliance is offline
    later = Subscriber(broker.port, ["appliance/robot1/available"])
    assert later.wait_for("/available")[-1][1:3] == (b"offline", True)
    later.close()
    sub.close()


def test_service_reports_the_mqtt_state_in_stats_and_metrics(broker):
    from fastapi.testclient import TestClient

    from appliance.service.api import create_app

    cfg = fast_config(mqtt={"enabled": True, "port": broker.port, "device": "unit"})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    sub = Subscriber(broker.port, ["appliance/unit/tracks"])
    with TestClient(create_app(svc)) as client:
        assert wait_for(lambda: svc.figures.frames_processed > 10 and svc.stats().as_dict()["mqtt_connected"], timeout=20)
        sub.wait_for("/tracks", lambda m: len(m) >= 5)
        st = client.get("/stats").json()
        metrics = client.get("/metrics").text
        typed = svc.stats().mqtt
    assert st["mqtt_connected"] is True and st["mqtt_messages_sent"] > 0
    assert typed is not None and typed.connected and typed.messages_sent > 0
    assert "appliance_mqtt_connected 1.0" in metrics
    sub.close()


def test_mqtt_config_is_validated():
    with pytest.raises(ValueError, match="reconnect_max_s"):
        MqttConfig(reconnect_min_s=5, reconnect_max_s=1)
    with pytest.raises(ValueError, match="tls"):
        MqttConfig(ca_file="/etc/ca.pem")
    with pytest.raises(ValueError):
        MqttConfig(topic_prefix="a/#")
    with pytest.raises(ValueError):
        MqttConfig(device="robot/1")


def test_a_missing_ca_file_is_a_clear_config_error(tmp_path):
    with pytest.raises(ConfigError, match="mqtt: cannot set up TLS"):
        MqttPublisher(mqtt_cfg(1883, tls=True, ca_file=str(tmp_path / "no-such-ca.pem")))
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[source]\nuri = "synthetic"\n[mqtt]\nenabled = true\ntls = true\nca_file = "{tmp_path / "no-such-ca.pem"}"\n')
    r = subprocess.run([sys.executable, "-m", "appliance.cli", "serve", "--config", str(cfg)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot set up TLS" in r.stderr and "Traceback" not in r.stderr


def test_the_password_comes_from_a_file_the_environment_or_the_config(tmp_path):
    f = tmp_path / "pw"
    f.write_text("s3cret\n")
    assert resolve_mqtt_password(MqttConfig(password_file=str(f)), {}) == "s3cret"
    assert resolve_mqtt_password(MqttConfig(password="cfg"), {"APPLIANCE_MQTT_PASSWORD": "env"}) == "env"
    assert resolve_mqtt_password(MqttConfig(password="cfg"), {}) == "cfg"
    with pytest.raises(ConfigError, match="MQTT password"):
        resolve_mqtt_password(MqttConfig(password_file=str(tmp_path / "missing")), {})


def test_device_name_and_discovery_ids_are_topic_safe(monkeypatch):
    monkeypatch.setattr("socket.gethostname", lambda: "robot.lab/7")
    cfg = MqttConfig()
    assert device_name(cfg) == "robot_lab_7"
    topics = [t for t, _ in discovery_messages(cfg, "robot_lab_7", "appliance/robot_lab_7")]
    assert topics == ["homeassistant/sensor/robot_lab_7/people/config", "homeassistant/binary_sensor/robot_lab_7/occupancy/config"]
    assert os.sep not in "".join(topics).replace("/", "")
