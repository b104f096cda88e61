"""Zones in the daemon: GET /zones, zone events in the WebSocket message, MQTT (a real Mosquitto) and the history."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from mqtt_helpers import Broker
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.config import with_overrides
from appliance.devkit import Subscriber
from appliance.service.api import create_app
from appliance.service.history import HistoryStore

ZONES = [
    {"name": "everywhere", "yaw_deg": [-180, 180], "inertia": 1},
    {"name": "ceiling", "yaw_deg": [0, 90], "pitch_deg": [80, 90], "inertia": 1},
]


@pytest.fixture
def broker(tmp_path):
    b = Broker(tmp_path).start()
    yield b
    b.stop()


def test_zones_occupancy_events_mqtt_counts_and_history(tmp_path, broker):
    db = tmp_path / "history.db"
    cfg = fast_config(mqtt={"enabled": True, "port": broker.port, "device": "unit"}, history={"path": str(db), "batch_s": 0.1})
    cfg = with_overrides(cfg, zones=ZONES, tripwires=[{"name": "back", "yaw_deg": 180}])
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    sub = Subscriber(broker.port, ["appliance/unit/#", "homeassistant/#"])
    messages: list[dict] = []
    with TestClient(create_app(svc)) as client:
        svc.add_listener(lambda m: messages.append(json.loads(m)))
        assert wait_for(lambda: client.get("/zones").json()["zones"][0]["count"] >= 1, timeout=30)
        zones = client.get("/zones").json()
        tracks = client.get("/tracks").json()["tracks"]
    by_name = {z["name"]: z for z in zones["zones"]}
    assert [w["name"] for w in zones["tripwires"]] == ["back"] and zones["tripwires"][0]["yaw_deg"] == 180.0
    assert by_name["everywhere"]["yaw_deg"] == [-180.0, 180.0]
    assert by_name["ceiling"]["count"] == 0 and by_name["ceiling"]["kind"] == "sector"
    inside = by_name["everywhere"]["people"]
    assert inside and all(p["dwell_s"] >= 0 for p in inside)
    assert any("everywhere" in t["zones"] for t in tracks)
    assert messages[-1]["zones"]["ceiling"] == 0 and messages[-1]["zones"]["everywhere"] >= 0
    events = [e for m in messages for e in m["events"]]
    enters = [e for e in events if e["type"] == "zone_enter"]
    assert enters and all(e["zone"] == "everywhere" for e in enters)
    # MQTT: each zone's count retained, a Home Assistant sensor per zone, the zone events with the rest
    sub.wait_for("/zones/everywhere", lambda m: any(int(x[1]) >= 1 for x in m))
    assert sub.wait_for("/zones/ceiling")[0][1] == b"0"
    late = Subscriber(broker.port, ["appliance/unit/zones/#"])  # what a subscriber that comes later gets: retained
    assert all(m[2] for m in late.wait_for("/zones/ceiling") + late.wait_for("/zones/everywhere"))
    late.close()
    config = {m[0]: json.loads(m[1]) for m in sub.wait_for("zone_ceiling/config")} | {
        m[0]: json.loads(m[1]) for m in sub.on("zone_everywhere/config")
    }
    assert config["homeassistant/sensor/unit/zone_everywhere/config"]["state_topic"] == "appliance/unit/zones/everywhere"
    assert sub.wait_for("/events", lambda m: any(json.loads(x[1])["type"] == "zone_enter" for x in m))
    sub.close()
    # the history keeps them, with the zone's name
    with HistoryStore(db, readonly=True) as store:
        rows = store.events(type="zone_enter").items
    assert rows and rows[0]["place"] == "everywhere"


def test_no_zones_configured_gives_an_empty_list():
    svc = fast_service(fast_config())
    with TestClient(create_app(svc)) as client:
        body = client.get("/zones").json()
    assert body["zones"] == [] and body["tripwires"] == []


def test_a_pushed_position_moves_the_world_positions_and_bad_positions_are_refused():
    cfg = fast_config(mount={"height_m": 1.2}, ego={"external_max_age_s": 5.0})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)) as client:
        assert client.post("/ego", json={"yaw": 0.0, "x_m": 1.0}).status_code == 422  # x without y
        assert (
            client.post("/ego", content=b'{"yaw": 0, "x_m": NaN, "y_m": 1}', headers={"content-type": "application/json"}).status_code
            == 422
        )

        def placed():
            client.post("/ego", json={"yaw": 0.0, "x_m": 10.0, "y_m": -4.0})
            tracks = client.get("/tracks").json()["tracks"]
            return [t for t in tracks if t["ground"] is not None and t["age"] > 5] or None

        assert wait_for(placed, timeout=30)
        camera = client.get("/tracks").json()["camera"]
        assert (camera["x_m"], camera["y_m"]) == (10.0, -4.0)
        for t in placed():
            g = t["ground"]
            assert g["world_x_m"] - g["x_m"] == pytest.approx(10.0, abs=0.05)
            assert g["world_y_m"] - g["y_m"] == pytest.approx(-4.0, abs=0.05)
            assert g["distance_m"] == pytest.approx((g["x_m"] ** 2 + g["y_m"] ** 2) ** 0.5, rel=1e-3)
