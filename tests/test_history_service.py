"""The history in the daemon: written as the service tracks, served by GET /events and /history/tracks, printed by `appliance history`."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.service.api import create_app
from appliance.service.history import EventRow, HistoryStore, TrackRow, parse_when


def test_the_service_writes_what_it_tracks_and_the_api_pages_through_it(tmp_path):
    db = tmp_path / "history.db"
    cfg = fast_config(history={"path": str(db), "batch_s": 0.1})
    svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: len(c.get("/events").json().get("events", [])) >= 2, timeout=30, step=0.2)
        first = c.get("/events", params={"limit": 1})
        assert first.status_code == 200
        body = first.json()
        assert len(body["events"]) == 1 and body["events"][0]["type"] == "new"
        # the service goes on writing: the ids of the "new" events so far, read before what must hold them
        new_ids = {e["id"] for e in c.get("/events", params={"type": "new"}).json()["events"]}
        rest = c.get("/events", params={"after": body["next"], "limit": 1000}).json()
        assert all(e["seq"] > body["events"][0]["seq"] for e in rest["events"]) and rest["next"] is None
        tracks = c.get("/history/tracks", params={"since": "1h"}).json()["tracks"]
        assert tracks and all(t["invocation"] == tracks[0]["invocation"] and t["last_seen"] >= t["first_seen"] for t in tracks)
        assert all(t["bearings"] and all(b % 10 == 0 and 0 <= b < 360 for b in t["bearings"]) for t in tracks)
        # the walkers of the synthetic scene: the ids the service published are in the history
        assert new_ids <= {t["id"] for t in tracks} | {e["id"] for e in rest["events"]}
        assert c.get("/events", params={"since": "the day before yesterday"}).status_code == 422
        assert c.get("/events", params={"type": "teleported"}).status_code == 422
        assert c.get("/events", params={"limit": 0}).status_code == 422
        assert c.get("/events", params={"until": "2000-01-01"}).json() == {"events": [], "next": None}
        metrics = c.get("/metrics").text
    assert "appliance_history_rows_written_total" in metrics


def test_history_off_is_404_and_unwritten_is_503(tmp_path):
    with TestClient(create_app(fast_service(), manage_service=False)) as c:
        r = c.get("/events")
        assert r.status_code == 404 and "history.path" in r.json()["detail"]
    cfg = fast_config(history={"path": str(tmp_path / "not-yet.db")})
    with TestClient(create_app(fast_service(cfg), manage_service=False)) as c:
        r = c.get("/history/tracks")
        assert r.status_code == 503 and "not-yet.db" in r.json()["detail"]


def test_a_restart_continues_the_history_without_clashes(tmp_path):
    db = tmp_path / "history.db"
    cfg = fast_config(history={"path": str(db), "batch_s": 0.1})
    for _ in range(2):
        svc = fast_service(cfg, factory=synthetic_factory(fps=30.0))
        svc.start()
        try:
            assert wait_for(lambda svc=svc: svc.stats().as_dict().get("history_rows_written", 0) >= 6, timeout=30)
        finally:
            svc.stop()
    with HistoryStore(db, readonly=True) as store:
        tracks = store.tracks(limit=1000).items
    invocations = sorted({t["invocation"] for t in tracks})
    assert len(invocations) == 2
    # the second invocation's ids start again from the bottom: ids of the first come again, told apart by the invocation
    first, second = ({t["id"] for t in tracks if t["invocation"] == i} for i in invocations)
    assert min(second) <= max(first) and len({(t["invocation"], t["id"]) for t in tracks}) == len(tracks)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "appliance.cli", "history", *args], capture_output=True, text=True, timeout=60)


def test_the_command_line_prints_a_table_and_json(tmp_path):
    db = tmp_path / "h.db"
    now = time.time()
    with HistoryStore(db) as store:
        store.write_batch(
            [TrackRow(7, now - 30, now - 5, 1, (0, 1, 35))], [EventRow(now - 30, "new", 7), EventRow(now - 12, "crossed_seam", 7, 179.5)]
        )
    table = _cli("--db", str(db))
    assert table.returncode == 0, table.stderr
    lines = table.stdout.splitlines()
    assert lines[0].split() == ["seq", "invocation", "time", "(UTC)", "type", "id", "yaw"]
    assert "crossed_seam" in lines[2] and "179.5" in lines[2] and lines[-1] == "(2 events)"
    js = _cli("tracks", "--db", str(db), "--json", "--since", "1m")
    rows = json.loads(js.stdout)["tracks"]
    assert rows[0]["id"] == 7 and rows[0]["bearings"] == [0, 10, 350] and rows[0]["seam_crossings"] == 1
    only = json.loads(_cli("--db", str(db), "--json", "--type", "new").stdout)["events"]
    assert [e["type"] for e in only] == ["new"]
    bad = _cli("--db", str(db), "--since", "soon")
    assert bad.returncode == 2 and "not a time" in bad.stderr
    missing = _cli("--db", str(tmp_path / "none.db"))
    assert missing.returncode == 2 and "none.db" in missing.stderr and "Traceback" not in missing.stderr


def test_parse_when():
    assert parse_when("1765650000.5") == 1765650000.5
    assert parse_when("2h", now=10000.0) == 10000.0 - 7200
    assert parse_when("2026-12-13T00:00:00") == parse_when("2026-12-13T01:00:00+01:00")
    with pytest.raises(ValueError, match="not a time"):
        parse_when("yesterday")


def test_every_query_parameter_is_bounded_and_every_event_type_is_served(tmp_path):
    """`after` past SQLite's 64 bits and non-finite times are 422, never a 500; each type the docs name is accepted."""
    from appliance.event_types import EVENT_TYPES

    db = tmp_path / "history.db"
    now = time.time()
    with HistoryStore(db) as store:
        store.write_batch(
            [TrackRow(1, now - 5, now, 0, (3,))],
            [
                EventRow(now - 5, "new", 1),
                EventRow(now - 4, "zone_enter", 1, place="door"),
                EventRow(now - 3, "tripwire", 1, place="line", direction="left_to_right"),
            ],
        )
    cfg = fast_config(history={"path": str(db)})
    with TestClient(create_app(fast_service(cfg), manage_service=False), raise_server_exceptions=False) as c:
        for path in ("/events", "/history/tracks"):
            for params in (
                {"after": "1e20"},
                {"after": str(2**63)},
                {"after": "-1"},
                {"since": "nan"},
                {"until": "1e400"},
                {"since": "inf"},
            ):
                r = c.get(path, params=params)
                assert r.status_code == 422, (path, params, r.status_code, r.text)
            assert c.get(path, params={"after": str(2**63 - 1)}).status_code == 200
        for kind in EVENT_TYPES:
            r = c.get("/events", params={"type": kind})
            assert r.status_code == 200, (kind, r.text)
        zone = c.get("/events", params={"type": "zone_enter"}).json()["events"]
        assert [e["place"] for e in zone] == ["door"]


def test_the_event_types_are_one_list_named_everywhere():
    """The history, the API's filter, MQTT and the docs name the same types as appliance.event_types."""
    import typing
    from pathlib import Path

    from appliance.event_types import EVENT_TYPES
    from appliance.service.api import history as api_history

    root = Path(__file__).resolve().parent.parent
    literal, _none = typing.get_args(typing.get_type_hints(api_history.get_events)["type"])
    assert set(typing.get_args(literal)) == set(EVENT_TYPES)
    api_md = (root / "docs" / "api.md").read_text()
    deploy_md = (root / "docs" / "deploy.md").read_text()
    for name in EVENT_TYPES:
        assert f'"{name}"' in api_md, f"docs/api.md: the /events type filter does not name {name}"
        assert f"`{name}`" in deploy_md, f"docs/deploy.md does not name the event type {name}"
