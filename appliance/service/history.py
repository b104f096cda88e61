"""The track history: one row per track and per event in a SQLite file, kept across restarts and a SIGKILL.

The real-time loop only hands each published frame to ``HistoryWriter.offer``
(a non-blocking put on a bounded queue); a thread of its own folds the frames
into per-track aggregates and writes the changed tracks and the new events in
one transaction every ``batch_s``. The file is in WAL mode, so a committed
batch survives the process being killed and a reader (``HistoryStore`` with
``readonly=True``, as the command line opens a live daemon's file) never waits
for the writer. Every row carries the invocation (one start of the daemon) it
was written in: track ids start again at 1 after a restart without clashing
with the earlier rows.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

from .. import __version__
from ..errors import ApplianceError
from ..event_types import EVENT_TYPES
from ..pipeline import TrackReport
from .history_schema import EVENT_COLUMNS_2, NAMES_3, check_version, prepare_for_writing, read_layout, upgrade

log = logging.getLogger(__name__)

#: the most rows one page returns
MAX_LIMIT = 1000
#: events kept in memory while the database cannot be written; the oldest go first
MAX_PENDING_EVENTS = 10_000
#: track aggregates kept in memory at most (only a long failure to write lets them pile up)
MAX_TRACKS = 10_000
#: how long a statement waits for a lock another connection holds
BUSY_TIMEOUT_S = 2.0
_BIN_DEG = 10

# A second sighting of a track in a later batch widens what the row says rather than replacing it.
_UPSERT_TRACK = """
INSERT INTO tracks (invocation_id, track_id, first_seen, last_seen, seam_crossings, bearings) VALUES (?, ?, ?, ?, ?, ?)
ON CONFLICT (invocation_id, track_id) DO UPDATE SET
    first_seen = min(first_seen, excluded.first_seen),
    last_seen = max(last_seen, excluded.last_seen),
    seam_crossings = max(seam_crossings, excluded.seam_crossings),
    bearings = bearings | excluded.bearings
"""


class HistoryError(ApplianceError):
    """The history file cannot be opened or used; the message names the path."""


@dataclass(frozen=True)
class EventRow:
    time: float  # wall time, unix seconds
    type: str  # one of EVENT_TYPES
    track_id: int
    yaw: float | None = None
    place: str | None = None  # the zone or tripwire
    direction: str | None = None
    dwell_s: float | None = None


@dataclass(frozen=True)
class TrackRow:
    track_id: int
    first_seen: float  # wall time, unix seconds
    last_seen: float
    seam_crossings: int
    bearings: tuple[int, ...]  # 10-degree bins of world yaw covered, 0..35, sorted


@dataclass
class Page:
    """One page of rows; ``next`` is the ``after`` of the following page, None on the last."""

    items: list[dict]
    next: int | None


_UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}


def parse_when(text: str, now: float | None = None) -> float:
    """A point in time as unix seconds: ``1765650000.5``, an ISO 8601 date or time (UTC unless it says), or an age: ``90s``, ``15m``, ``2h``, ``7d`` ago."""
    value = text.strip()
    now = time.time() if now is None else now
    seconds = _number(value)
    if seconds is None and len(value) > 1 and value[-1] in _UNITS:
        age = _number(value[:-1])
        seconds = None if age is None else now - age * _UNITS[value[-1]]
    if seconds is not None:
        if not math.isfinite(seconds):  # nan, inf, 1e400: no row has such a time
            raise ValueError(f"{text!r} is not a finite time")
        return seconds
    try:
        when = datetime.fromisoformat(value)
    except ValueError:
        raise ValueError(
            f"{text!r} is not a time: give unix seconds, an ISO 8601 date (2026-12-13T18:00), or an age (90s, 15m, 2h, 7d)"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=timezone.utc)
    return when.timestamp()


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _mask(bins: Sequence[int]) -> int:
    mask = 0
    for b in bins:
        mask |= 1 << (int(b) % 36)
    return mask


def _bins(mask: int) -> list[int]:
    return [b for b in range(36) if mask >> b & 1]


class HistoryStore:
    """One SQLite database file; a connection per thread is not shared."""

    def __init__(self, path: str | Path, *, retention_days: float = 30.0, max_mb: float = 512.0, readonly: bool = False):
        self.path = Path(path)
        self.retention_days = retention_days
        self.max_bytes = int(max_mb * 1024 * 1024)
        self.readonly = readonly
        self.invocation_id: int | None = None
        self._event_columns: set[str] = set()
        # the invocations table and the column naming a row's invocation: a file older than schema 3, opened read-only, keeps its own
        self._invocations, self._invocation_column = NAMES_3
        try:
            if readonly:
                # mode=ro: reading a live daemon's file must never create it, change its journal mode or write a row.
                uri = self.path.resolve().as_uri() + "?mode=ro"
                self._db = sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_S, isolation_level=None)
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._db = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        except (sqlite3.Error, OSError) as e:
            raise HistoryError(f"{self.path}: cannot open the history database ({e})") from e
        try:
            self._prepare()
        except sqlite3.Error as e:
            self._db.close()
            # OperationalError: locked, read-only or full; any other DatabaseError: the file's content
            what = "cannot open the history database" if isinstance(e, sqlite3.OperationalError) else "not a usable history database"
            raise HistoryError(f"{self.path}: {what} ({e})") from e

    def _prepare(self) -> None:
        check_version(self._db)
        if self.readonly:
            self._invocations, self._invocation_column, self._event_columns = read_layout(self._db)
            return
        prepare_for_writing(self._db)
        with self._transaction():
            self._event_columns = upgrade(self._db)
            self.invocation_id = self._db.execute(
                "INSERT INTO invocations (started_at, version) VALUES (?, ?)", (time.time(), __version__)
            ).lastrowid

    def __enter__(self) -> HistoryStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        db = self._db
        # IMMEDIATE: take the write lock now, so a busy file fails here and not halfway through the batch.
        db.execute("BEGIN IMMEDIATE")
        try:
            yield db
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:  # a full disk may already have rolled it back
                db.execute("ROLLBACK")
            raise

    def _invocation(self) -> int:
        if self.invocation_id is None:
            raise HistoryError(f"{self.path}: opened read-only")
        return self.invocation_id

    def write_batch(self, tracks: Sequence[TrackRow], events: Sequence[EventRow]) -> None:
        """Writes the rows in one transaction; a track already written in this invocation is widened, not repeated."""
        invocation = self._invocation()
        if not tracks and not events:
            return
        with self._transaction() as db:
            db.executemany(
                _UPSERT_TRACK,
                [(invocation, t.track_id, t.first_seen, t.last_seen, t.seam_crossings, _mask(t.bearings)) for t in tracks],
            )
            db.executemany(
                "INSERT INTO events (invocation_id, time, type, track_id, yaw, place, direction, dwell_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [(invocation, e.time, e.type, e.track_id, e.yaw, e.place, e.direction, e.dwell_s) for e in events],
            )

    def events(
        self, *, since: float | None = None, until: float | None = None, type: str | None = None, limit: int = 100, after: int | None = None
    ) -> Page:
        """Events in the order written, with ``since <= time <= until``; ``after``: the ``next`` of the previous page."""
        if type is not None and type not in EVENT_TYPES:
            raise ValueError(f"unknown event type {type!r}: the types are {', '.join(EVENT_TYPES)}")
        where: list[str] = []
        args: list[object] = []
        for clause, value in (("seq > ?", after), ("time >= ?", since), ("time <= ?", until), ("type = ?", type)):
            if value is not None:
                where.append(clause)
                args.append(value)
        # an older file opened read-only has no place columns: they read as null
        extra = ", ".join(n if n in self._event_columns else f"NULL AS {n}" for n, _ in EVENT_COLUMNS_2)
        rows, cursor = self._page(
            f"SELECT seq, {self._invocation_column}, time, type, track_id, yaw, {extra} FROM events", where, args, limit
        )
        items = [
            {
                "seq": r[0],
                "invocation": r[1],
                "time": r[2],
                "type": r[3],
                "id": r[4],
                "yaw": r[5],
                "place": r[6],
                "direction": r[7],
                "dwell_s": r[8],
            }
            for r in rows
        ]
        return Page(items, cursor)

    def tracks(self, *, since: float | None = None, until: float | None = None, limit: int = 100, after: int | None = None) -> Page:
        """Tracks in the order first written that were seen between ``since`` and ``until``."""
        where: list[str] = []
        args: list[object] = []
        for clause, value in (("seq > ?", after), ("last_seen >= ?", since), ("first_seen <= ?", until)):
            if value is not None:
                where.append(clause)
                args.append(value)
        rows, cursor = self._page(
            f"SELECT seq, {self._invocation_column}, track_id, first_seen, last_seen, seam_crossings, bearings FROM tracks",
            where,
            args,
            limit,
        )
        items = [
            {
                "seq": r[0],
                "invocation": r[1],
                "id": r[2],
                "first_seen": r[3],
                "last_seen": r[4],
                "duration_s": r[4] - r[3],
                "seam_crossings": r[5],
                "bearings": [b * _BIN_DEG for b in _bins(r[6])],
            }
            for r in rows
        ]
        return Page(items, cursor)

    def _page(self, select: str, where: list[str], args: list[object], limit: int) -> tuple[list[tuple], int | None]:
        n = max(1, min(MAX_LIMIT, int(limit)))
        sql = select + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY seq LIMIT ?"
        # One row more than asked says whether there is a next page without a second query.
        rows = self._db.execute(sql, (*args, n + 1)).fetchall()
        if len(rows) > n:
            return rows[:n], rows[n - 1][0]
        return rows, None

    def prune(self, now: float | None = None) -> int:
        """Deletes what is older than ``retention_days``, then the oldest rows while over ``max_mb``; returns the rows removed."""
        invocation = self._invocation()
        cutoff = (time.time() if now is None else now) - self.retention_days * 86400.0
        with self._transaction() as db:
            removed = db.execute("DELETE FROM events WHERE time < ?", (cutoff,)).rowcount
            removed += db.execute("DELETE FROM tracks WHERE last_seen < ?", (cutoff,)).rowcount
        for _ in range(100):
            if self._used_bytes() <= self.max_bytes:
                break
            dropped = self._drop_oldest()
            if dropped == 0:
                break
            removed += dropped
        with self._transaction() as db:
            removed += db.execute(
                "DELETE FROM invocations WHERE id != ? AND started_at < ?"
                " AND id NOT IN (SELECT invocation_id FROM tracks) AND id NOT IN (SELECT invocation_id FROM events)",
                (invocation, cutoff),
            ).rowcount
        # Deleting only frees pages inside the file; these give them back to the file system.
        # executescript: execute() would step the pragma once, and each step frees a single page.
        self._db.executescript("PRAGMA incremental_vacuum;")
        self.checkpoint()
        return removed

    def checkpoint(self) -> None:
        """Copies the WAL into the file and truncates it: without it the WAL grows until SQLite's own checkpoint at
        1000 pages (4 MiB), which on a small disk is what fills it."""
        self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()

    def _used_bytes(self) -> int:
        pages = self._db.execute("PRAGMA page_count").fetchone()[0] - self._db.execute("PRAGMA freelist_count").fetchone()[0]
        return int(pages * self._page_size())

    def _drop_oldest(self) -> int:
        """Deletes the oldest share of each table, about the share by which the file is too large."""
        used = self._used_bytes()
        share = min(0.5, max(0.02, (used - self.max_bytes) / max(used, 1)))
        removed = 0
        with self._transaction() as db:
            for table in ("events", "tracks"):
                lo, hi = db.execute(f"SELECT min(seq), max(seq) FROM {table}").fetchone()
                if lo is None:
                    continue
                # seq grows by one per row, so the span stands for the count without a full scan.
                removed += db.execute(f"DELETE FROM {table} WHERE seq < ?", (lo + math.ceil((hi - lo + 1) * share),)).rowcount
        return removed

    def _page_size(self) -> int:
        return int(self._db.execute("PRAGMA page_size").fetchone()[0])

    def size_bytes(self) -> int:
        """The database's pages plus its WAL file."""
        size = int(self._db.execute("PRAGMA page_count").fetchone()[0]) * self._page_size()
        try:
            size += os.path.getsize(f"{self.path}-wal")
        except OSError:  # no WAL file: checkpointed and closed, or never written
            pass
        return size

    def counts(self) -> dict[str, int]:
        """Rows per table: tracks, events, invocations."""
        tables = {"tracks": "tracks", "events": "events", "invocations": self._invocations}
        return {name: int(self._db.execute(f"SELECT count(*) FROM {table}").fetchone()[0]) for name, table in tables.items()}

    def close(self) -> None:
        self._db.close()


@dataclass
class _Aggregate:
    """What the writer knows of one track until its last row is written."""

    first_seen: float
    last_seen: float
    seam_crossings: int = 0
    bearings: int = 0  # bit mask of 10-degree bins, as in the tracks table
    lost: bool = False

    def row(self, track_id: int) -> TrackRow:
        return TrackRow(track_id, self.first_seen, self.last_seen, self.seam_crossings, tuple(_bins(self.bearings)))


# wall time, (id, world yaw, seam crossings) per published track, the frame's events
_Update = tuple[float, tuple[tuple[int, float, int], ...], tuple[dict, ...]]


@dataclass(frozen=True)
class HistoryStats:
    """The history writer's figures; /stats shows each as ``history_<name>``."""

    rows_written: int
    batches: int
    queue: int  # updates waiting for the writer
    dropped: int  # updates and events the writer could not take
    bytes: int | None  # the database's size
    error: str | None

    def as_dict(self) -> dict:
        return {f"history_{k}": v for k, v in asdict(self).items()}


class HistoryWriter:
    """Takes each published frame from the loop without blocking; a thread aggregates and writes every batch_s."""

    def __init__(
        self,
        store_factory: Callable[[], HistoryStore],
        *,
        batch_s: float = 1.0,
        queue_size: int = 256,
        prune_every_s: float = 600.0,
        max_pending_events: int = MAX_PENDING_EVENTS,
        checkpoint_every_s: float = 10.0,
    ):
        self.store_factory = store_factory
        self.batch_s = batch_s
        self.prune_every_s = prune_every_s
        self.checkpoint_every_s = checkpoint_every_s
        self._checkpointed_at = time.monotonic()
        self.rows_written = 0
        self.batches = 0
        self.dropped_events = 0  # pending events pushed out while the database could not be written
        self.error: str | None = None
        self.size_bytes: int | None = None
        # Two counters for what dropped_updates sums: each is incremented by one thread only, so neither needs a lock.
        self._refused = 0  # the loop's thread: the queue was full
        self._discarded = 0  # the writer's thread: no store to fold them into
        self._queue: queue.Queue[_Update] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="history", daemon=True)
        self._store: HistoryStore | None = None
        self._tracks: dict[int, _Aggregate] = {}
        self._changed: set[int] = set()
        self._events: deque[EventRow] = deque(maxlen=max_pending_events)
        self._pruned_at = -math.inf
        self._logged: str | None = None

    @property
    def dropped_updates(self) -> int:
        """Frames offered that never reached the aggregates."""
        return self._refused + self._discarded

    def offer(self, tracks: Sequence[TrackReport], events: Sequence[dict], wall_time: float) -> None:
        """Queues one published frame and its events; when the queue is full the frame is dropped and counted."""
        update = (wall_time, tuple((t.id, t.world_yaw, t.seam_crossings) for t in tracks), tuple(events))
        try:
            self._queue.put_nowait(update)
        except queue.Full:
            self._refused += 1

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        """Writes what is pending and closes the store."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("the track history did not finish writing within %.1f s", timeout)

    def stats(self) -> HistoryStats:
        return HistoryStats(
            self.rows_written, self.batches, self._queue.qsize(), self.dropped_updates + self.dropped_events, self.size_bytes, self.error
        )

    def _run(self) -> None:
        try:
            while True:
                stopping = self._stop.wait(self.batch_s)
                try:
                    self._step()
                except Exception as e:  # whatever goes wrong, the history must not take the service down
                    self._fail(e)
                if stopping:
                    break
        finally:
            if self._events:  # the last batch could not be written: say so, and count them
                self.dropped_events += len(self._events)
                log.warning("the track history lost %d events it could not write before stopping", len(self._events))
            if self._store is not None:
                try:
                    self._store.close()
                except Exception as e:
                    self._fail(e)

    def _step(self) -> None:
        store = self._open()
        self._drain(store is not None)
        if store is None:
            return
        self._flush(store)
        if self.prune_every_s > 0 and time.monotonic() - self._pruned_at >= self.prune_every_s:
            self._pruned_at = time.monotonic()
            try:
                removed = store.prune()
            except Exception as e:  # as a failed batch: said once, tried again later
                self._fail(e)
            else:
                if removed:
                    log.info("the track history dropped %d old rows", removed)

    def _open(self) -> HistoryStore | None:
        if self._store is None:
            try:
                self._store = self.store_factory()
            except Exception as e:  # a corrupt file or a missing disk: said once, tried again next batch
                self._fail(e)
                return None
            self._recovered()
        return self._store

    def _drain(self, keep: bool) -> None:
        while True:
            try:
                wall, seen, events = self._queue.get_nowait()
            except queue.Empty:
                break
            if keep:
                self._fold(wall, seen, events)
            else:
                self._discarded += 1
        if len(self._tracks) > MAX_TRACKS:
            # Only a long outage gets here (aggregates go once their "lost" is written): forget the longest unseen.
            for tid in sorted(self._tracks, key=lambda t: self._tracks[t].last_seen)[: len(self._tracks) - MAX_TRACKS]:
                del self._tracks[tid]
                self._changed.discard(tid)

    def _fold(self, wall: float, seen: tuple[tuple[int, float, int], ...], events: tuple[dict, ...]) -> None:
        for tid, world_yaw, crossings in seen:
            agg = self._tracks.get(tid)
            if agg is None:
                agg = self._tracks[tid] = _Aggregate(wall, wall)
            agg.first_seen = min(agg.first_seen, wall)
            agg.last_seen = max(agg.last_seen, wall)
            agg.seam_crossings = max(agg.seam_crossings, int(crossings))
            if math.isfinite(world_yaw):
                # % 36: a yaw a hair below 0 wraps to exactly 360.0 in floating point
                agg.bearings |= 1 << (int(world_yaw % 360) // _BIN_DEG % 36)
            self._changed.add(tid)
        for e in events:
            kind = e.get("type")
            if kind not in EVENT_TYPES:
                continue
            tid = int(e["id"])
            yaw = e.get("yaw")
            if len(self._events) == self._events.maxlen:
                self.dropped_events += 1
            place = e.get("zone", e.get("tripwire"))
            dwell = e.get("dwell_s")
            row = EventRow(
                wall, kind, tid, None if yaw is None else float(yaw), place, e.get("direction"), None if dwell is None else float(dwell)
            )
            self._events.append(row)
            if kind == "lost" and tid in self._tracks:
                self._tracks[tid].lost = True

    def _flush(self, store: HistoryStore) -> None:
        if not self._changed and not self._events:
            return
        rows = [self._tracks[t].row(t) for t in sorted(self._changed) if t in self._tracks]
        events = list(self._events)
        try:
            store.write_batch(rows, events)
        except Exception as e:  # a full disk or a locked file: the rows stay pending for the next batch
            self._fail(e)
            return
        self._changed.clear()
        self._events.clear()
        for tid in [t for t, agg in self._tracks.items() if agg.lost]:
            del self._tracks[tid]
        self.rows_written += len(rows) + len(events)
        self.batches += 1
        try:
            if time.monotonic() - self._checkpointed_at >= self.checkpoint_every_s:
                self._checkpointed_at = time.monotonic()
                store.checkpoint()  # the rows are committed already: a failure here loses none
            self.size_bytes = store.size_bytes()
        except Exception as e:
            self._fail(e)
            return
        self._recovered()

    def _fail(self, e: Exception) -> None:
        message = f"{type(e).__name__}: {e}"
        self.error = message
        if message != self._logged:  # one line per distinct error, not one per batch
            log.error("the track history cannot be written: %s", message)
            self._logged = message

    def _recovered(self) -> None:
        if self.error is not None:
            log.info("the track history is written again")
        self.error = None
        self._logged = None
