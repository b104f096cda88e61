"""The history file's schema: its tables, its version, and the upgrade of a file an older version wrote (columns
added, the daemon's starts renamed to invocations), so that every row written before is kept."""

from __future__ import annotations

import sqlite3

#: the WAL file is truncated back to this after a checkpoint (it is otherwise reused at its largest size)
WAL_LIMIT_BYTES = 4 * 1024 * 1024
# 2: events name their zone or tripwire (place), a tripwire's direction and a stay's dwell
# 3: one start of the daemon is an invocation ("run" is the pipeline's): table runs -> invocations, run_id -> invocation_id
SCHEMA_VERSION = 3

SCHEMA = (
    "CREATE TABLE IF NOT EXISTS invocations (id INTEGER PRIMARY KEY AUTOINCREMENT, started_at REAL NOT NULL, version TEXT NOT NULL)",
    # bearings: bit b set when world yaw [10 b, 10 b + 10) degrees was covered
    "CREATE TABLE IF NOT EXISTS tracks (seq INTEGER PRIMARY KEY AUTOINCREMENT, invocation_id INTEGER NOT NULL,"
    " track_id INTEGER NOT NULL, first_seen REAL NOT NULL, last_seen REAL NOT NULL, seam_crossings INTEGER NOT NULL,"
    " bearings INTEGER NOT NULL, UNIQUE (invocation_id, track_id))",
    "CREATE INDEX IF NOT EXISTS tracks_last_seen ON tracks (last_seen)",
    "CREATE INDEX IF NOT EXISTS tracks_first_seen ON tracks (first_seen)",
    "CREATE TABLE IF NOT EXISTS events (seq INTEGER PRIMARY KEY AUTOINCREMENT, invocation_id INTEGER NOT NULL,"
    " time REAL NOT NULL, type TEXT NOT NULL, track_id INTEGER NOT NULL, yaw REAL)",
    "CREATE INDEX IF NOT EXISTS events_time ON events (time)",
)
#: columns added since the first schema: a file written by an older version gains them on opening
EVENT_COLUMNS_2 = (("place", "TEXT"), ("direction", "TEXT"), ("dwell_s", "REAL"))
#: what schema 3 renamed: (the table of invocations, the column naming a row's invocation) before and after
NAMES_2 = ("runs", "run_id")
NAMES_3 = ("invocations", "invocation_id")


def tables(db: sqlite3.Connection) -> set[str]:
    return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}


def columns(db: sqlite3.Connection, table: str) -> set[str]:
    return {r[1] for r in db.execute(f"PRAGMA table_info({table})")}


def check_version(db: sqlite3.Connection) -> None:
    """A DatabaseError for a file that is not SQLite (reading the header fails) or of a newer schema than this one."""
    version = db.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        raise sqlite3.DatabaseError(f"schema version {version} is newer than this program's {SCHEMA_VERSION}")


def read_layout(db: sqlite3.Connection) -> tuple[str, str, set[str]]:
    """For reading a file as it is: its table of invocations, the column naming a row's invocation (a file older than
    schema 3 keeps its own until the daemon renames them on its next start) and the events' columns."""
    names = tables(db)
    table, column = NAMES_2 if NAMES_3[0] not in names and NAMES_2[0] in names else NAMES_3
    missing = {table, "tracks", "events"} - names
    if missing:
        raise sqlite3.DatabaseError(f"no {', '.join(sorted(missing))} table")
    return table, column, columns(db, "events")


def prepare_for_writing(db: sqlite3.Connection) -> None:
    """The connection's settings for writing: WAL, NORMAL sync, a bounded WAL file."""
    # auto_vacuum takes effect only before the first table exists; an older file keeps what it has.
    db.execute("PRAGMA auto_vacuum = INCREMENTAL")
    if db.execute("PRAGMA journal_mode = WAL").fetchone()[0].lower() != "wal":
        raise sqlite3.DatabaseError("WAL mode is not available")
    # NORMAL in WAL mode: a commit survives the process being killed; only a power cut can lose the last ones.
    db.execute("PRAGMA synchronous = NORMAL")
    db.execute(f"PRAGMA journal_size_limit = {WAL_LIMIT_BYTES}")


def upgrade(db: sqlite3.Connection) -> set[str]:
    """Inside the caller's transaction: the file at SCHEMA_VERSION, whatever version wrote it (none: a new file);
    the events' columns."""
    if NAMES_2[0] in tables(db):
        rename_runs_to_invocations(db)
    for statement in SCHEMA:
        db.execute(statement)
    have = columns(db, "events")
    for name, kind in EVENT_COLUMNS_2:
        if name not in have:
            db.execute(f"ALTER TABLE events ADD COLUMN {name} {kind}")
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
    return columns(db, "events")


def rename_runs_to_invocations(db: sqlite3.Connection) -> None:
    """Schema 2 and older to 3: every row stays, under the new names. SQLite carries the UNIQUE constraint, its index
    and the AUTOINCREMENT counter (sqlite_sequence) along."""
    (old_table, old_column), (new_table, new_column) = NAMES_2, NAMES_3
    db.execute(f"ALTER TABLE {old_table} RENAME TO {new_table}")
    for table in ("tracks", "events"):
        db.execute(f"ALTER TABLE {table} RENAME COLUMN {old_column} TO {new_column}")
