"""service.history_table: the history as ``appliance history`` prints it (rows across pages, a plain-text table)."""

from __future__ import annotations

import pytest

from appliance.service import history_table
from appliance.service.history import EventRow, HistoryStore, TrackRow
from appliance.service.history_table import bearing_span, collect_rows, format_history, utc_time

T0 = 1_765_650_000.0  # 2025-12-13 18:20:00 UTC


def test_utc_time_and_bearing_span():
    assert utc_time(T0) == "2025-12-13 18:20:00"
    assert bearing_span([0, 10, 350]) == "30 deg" and bearing_span([]) == "-"


def test_events_are_laid_out_in_aligned_columns_with_a_count():
    rows = [
        {"seq": 1, "invocation": 1, "time": T0, "type": "new", "id": 7, "yaw": None},
        {"seq": 12, "invocation": 2, "time": T0 + 61.0, "type": "crossed_seam", "id": 123, "yaw": 179.54},
    ]
    lines = format_history("events", rows).splitlines()
    assert lines[0].split() == ["seq", "invocation", "time", "(UTC)", "type", "id", "yaw"]
    assert lines[1].split() == ["1", "1", "2025-12-13", "18:20:00", "new", "7"]  # no yaw: an empty cell, no trailing space
    assert lines[2].split() == ["12", "2", "2025-12-13", "18:21:01", "crossed_seam", "123", "179.5"]
    assert lines[1].index("new") == lines[2].index("crossed_seam") == lines[0].index("type")  # aligned
    assert not any(line.endswith(" ") for line in lines) and lines[-1] == "(2 events)"


def test_tracks_show_their_span_of_bearings():
    rows = [
        {
            "seq": 3,
            "invocation": 1,
            "id": 7,
            "first_seen": T0,
            "last_seen": T0 + 25.04,
            "duration_s": 25.04,
            "seam_crossings": 1,
            "bearings": [0, 10, 350],
        }
    ]
    lines = format_history("tracks", rows).splitlines()
    assert lines[0].split()[:3] == ["seq", "invocation", "id"] and lines[0].endswith("bearings")
    assert lines[1].split() == ["3", "1", "7", "2025-12-13", "18:20:00", "2025-12-13", "18:20:25", "25.0", "1", "30", "deg"]
    assert lines[-1] == "(1 tracks)"
    assert format_history("tracks", []).splitlines()[-1] == "(0 tracks)"


@pytest.fixture
def store(tmp_path):
    with HistoryStore(tmp_path / "h.db") as s:
        s.write_batch(
            [TrackRow(k, T0 + k, T0 + k + 5, 0, (k % 36,)) for k in range(1, 8)],
            [EventRow(T0 + k, "new" if k % 2 else "lost", k) for k in range(1, 11)],
        )
    with HistoryStore(tmp_path / "h.db", readonly=True) as s:
        yield s


def test_rows_are_collected_across_pages_up_to_the_limit(store, monkeypatch):
    monkeypatch.setattr(history_table, "PAGE_ROWS", 3)  # several pages
    events = collect_rows(store, "events", limit=100)
    assert [r["id"] for r in events] == list(range(1, 11))
    assert [r["id"] for r in collect_rows(store, "events", limit=4)] == [1, 2, 3, 4]
    assert [r["id"] for r in collect_rows(store, "events", type="lost", limit=100)] == [2, 4, 6, 8, 10]
    assert [r["id"] for r in collect_rows(store, "events", since=T0 + 5, until=T0 + 7)] == [5, 6, 7]
    tracks = collect_rows(store, "tracks", limit=5)
    assert [r["id"] for r in tracks] == [1, 2, 3, 4, 5] and tracks[0]["bearings"] == [10]
    assert [r["id"] for r in collect_rows(store, "tracks", since=T0 + 11)] == [6, 7]  # last seen since
