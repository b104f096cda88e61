"""The history file across versions: a file written before schema 3 (``runs``, ``run_id``) opens with nothing lost."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from appliance.service.history import EventRow, HistoryError, HistoryStore, TrackRow
from appliance.service.history_schema import SCHEMA_VERSION

DAY = 86400.0
T0 = 1_765_650_000.0

# A file written by schema 2: the statements of that version, as it ran them on a new file.
SCHEMA_2 = (
    "CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY AUTOINCREMENT, started_at REAL NOT NULL, version TEXT NOT NULL)",
    "CREATE TABLE IF NOT EXISTS tracks (seq INTEGER PRIMARY KEY AUTOINCREMENT, run_id INTEGER NOT NULL, track_id INTEGER NOT NULL,"
    " first_seen REAL NOT NULL, last_seen REAL NOT NULL, seam_crossings INTEGER NOT NULL, bearings INTEGER NOT NULL,"
    " UNIQUE (run_id, track_id))",
    "CREATE INDEX IF NOT EXISTS tracks_last_seen ON tracks (last_seen)",
    "CREATE INDEX IF NOT EXISTS tracks_first_seen ON tracks (first_seen)",
    "CREATE TABLE IF NOT EXISTS events (seq INTEGER PRIMARY KEY AUTOINCREMENT, run_id INTEGER NOT NULL, time REAL NOT NULL,"
    " type TEXT NOT NULL, track_id INTEGER NOT NULL, yaw REAL)",
    "CREATE INDEX IF NOT EXISTS events_time ON events (time)",
)
# schema 2 added these to the events of schema 1
PLACE_COLUMNS_2 = (
    "ALTER TABLE events ADD COLUMN place TEXT",
    "ALTER TABLE events ADD COLUMN direction TEXT",
    "ALTER TABLE events ADD COLUMN dwell_s REAL",
)


def old_file(path: Path, version: int) -> Path:
    """A history file as schema ``version`` (1 or 2) left it: three daemon starts, the last one pruned away."""
    db = sqlite3.connect(path, isolation_level=None)
    db.execute("PRAGMA auto_vacuum = INCREMENTAL")
    db.execute("PRAGMA journal_mode = WAL")
    for statement in SCHEMA_2 + (PLACE_COLUMNS_2 if version >= 2 else ()):
        db.execute(statement)
    db.execute(f"PRAGMA user_version = {version}")
    db.executemany("INSERT INTO runs (started_at, version) VALUES (?, ?)", [(T0, "0.1"), (T0 + 100, "0.2"), (T0 + 200, "0.2")])
    db.execute("DELETE FROM runs WHERE id = 3")  # AUTOINCREMENT: the next start is 4 all the same
    db.executemany(
        "INSERT INTO tracks (run_id, track_id, first_seen, last_seen, seam_crossings, bearings) VALUES (?, ?, ?, ?, ?, ?)",
        [(1, 1, T0, T0 + 10, 1, 0b11), (2, 1, T0 + 100, T0 + 150, 0, 1 << 35)],
    )
    db.executemany(
        "INSERT INTO events (run_id, time, type, track_id, yaw) VALUES (?, ?, ?, ?, ?)",
        [(1, T0, "new", 1, None), (1, T0 + 5, "crossed_seam", 1, 179.5), (2, T0 + 100, "new", 1, None)],
    )
    if version >= 2:
        db.execute("UPDATE events SET place = 'door', dwell_s = 4.5 WHERE seq = 3")
    db.close()
    return path


def expected_tracks() -> list[tuple]:
    return [(1, 1, 1, T0, T0 + 10, 1, [0, 10]), (2, 2, 1, T0 + 100, T0 + 150, 0, [350])]


def expected_events(version: int) -> list[tuple]:
    place, dwell = ("door", 4.5) if version >= 2 else (None, None)
    return [(1, 1, "new", 1, None, None, None), (2, 1, "crossed_seam", 1, 179.5, None, None), (3, 2, "new", 1, None, place, dwell)]


def track_tuples(store: HistoryStore) -> list[tuple]:
    keys = ("seq", "invocation", "id", "first_seen", "last_seen", "seam_crossings", "bearings")
    return [tuple(t[k] for k in keys) for t in store.tracks().items]


def event_tuples(store: HistoryStore) -> list[tuple]:
    keys = ("seq", "invocation", "type", "id", "yaw", "place", "dwell_s")
    return [tuple(e[k] for k in keys) for e in store.events().items]


def schema_of(path: Path) -> tuple[int, set[str], set[str], set[str]]:
    """user_version, the tables, and the columns of tracks and of events."""
    db = sqlite3.connect(path)
    try:
        version = db.execute("PRAGMA user_version").fetchone()[0]
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        tracks, events = ({r[1] for r in db.execute(f"PRAGMA table_info({t})")} for t in ("tracks", "events"))
    finally:
        db.close()
    return version, tables, tracks, events


@pytest.mark.parametrize("version", [1, 2])
def test_an_older_file_is_renamed_on_opening_with_every_row_kept(tmp_path, version):
    path = old_file(tmp_path / "h.db", version)
    with HistoryStore(path) as store:
        assert store.invocation_id == 4
        assert track_tuples(store) == expected_tracks()
        assert event_tuples(store) == expected_events(version)
        assert store.counts() == {"tracks": 2, "events": 3, "invocations": 3}
    schema_version, tables, tracks, events = schema_of(path)
    assert schema_version == SCHEMA_VERSION == 3
    assert "invocations" in tables and "runs" not in tables
    assert "invocation_id" in tracks and "run_id" not in tracks
    assert {"invocation_id", "place", "direction", "dwell_s"} <= events and "run_id" not in events
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()


def test_an_older_file_takes_new_rows_after_the_rename(tmp_path):
    path = old_file(tmp_path / "h.db", 2)
    with HistoryStore(path, retention_days=30.0) as store:
        # track 1 again: a third (invocation, track) pair, and the UNIQUE pair, renamed with its column, widens it
        store.write_batch([TrackRow(1, T0 + 300, T0 + 310, 0, (2,))], [EventRow(T0 + 300, "new", 1)])
        store.write_batch([TrackRow(1, T0 + 305, T0 + 320, 2, (3,))], [EventRow(T0 + 320, "lost", 1)])
        new = [t for t in store.tracks().items if t["invocation"] == 4]
        assert [(t["id"], t["first_seen"], t["last_seen"], t["seam_crossings"], t["bearings"]) for t in new] == [
            (1, T0 + 300, T0 + 320, 2, [20, 30])
        ]
        assert [(e["invocation"], e["type"]) for e in store.events().items][3:] == [(4, "new"), (4, "lost")]
        # a month on: the old rows go, then invocations 1 and 2 with nothing left in them; the one writing now stays
        assert store.prune(T0 + 31 * DAY) == 3 + 5 + 2  # tracks, events, invocations
        assert store.counts() == {"tracks": 0, "events": 0, "invocations": 1}
    with HistoryStore(path) as again:  # renamed once: the next start is just the next invocation
        assert again.invocation_id == 5


@pytest.mark.parametrize("version", [1, 2])
def test_an_older_file_opened_read_only_is_read_under_the_new_names_and_left_as_it_is(tmp_path, version):
    path = old_file(tmp_path / "h.db", version)
    before = schema_of(path)
    with HistoryStore(path, readonly=True) as reader:
        assert reader.invocation_id is None
        assert track_tuples(reader) == expected_tracks()
        assert event_tuples(reader) == expected_events(version)
        assert [e["seq"] for e in reader.events(since=T0 + 1, type="new").items] == [3]
        assert reader.counts() == {"tracks": 2, "events": 3, "invocations": 2}
        with pytest.raises(HistoryError, match="read-only"):
            reader.write_batch([], [EventRow(T0 + 400, "new", 2)])
    assert schema_of(path) == before  # the daemon renames it on its next start, not a reader


def test_a_failed_rename_changes_nothing(tmp_path):
    """The renames are one transaction: where the last of them fails, the first are undone too."""
    path = old_file(tmp_path / "h.db", 2)
    db = sqlite3.connect(path)
    db.execute("ALTER TABLE events ADD COLUMN invocation_id INTEGER")  # the events' rename will clash with it
    db.commit()
    db.close()
    before = schema_of(path)
    with pytest.raises(HistoryError, match="h.db"):
        HistoryStore(path)
    assert schema_of(path) == before
    assert "runs" in before[1] and "run_id" in before[2]


@pytest.mark.parametrize("readonly", [False, True])
def test_a_file_newer_than_this_program_is_refused(tmp_path, readonly):
    path = tmp_path / "h.db"
    HistoryStore(path).close()
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(HistoryError, match=f"schema version {SCHEMA_VERSION + 1} is newer than this program's {SCHEMA_VERSION}"):
        HistoryStore(path, readonly=readonly)
