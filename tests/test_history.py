"""The track history: the SQLite store (paging, invocations, pruning, read-only), the batching writer, and a SIGKILL mid-write."""

from __future__ import annotations

import logging
import math
import os
import queue
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from service_helpers import track_view

from appliance.errors import ApplianceError
from appliance.pipeline import TrackReport
from appliance.pipeline.events import TrackEvents
from appliance.service.history import EventRow, HistoryError, HistoryStore, HistoryWriter, TrackRow

ROOT = Path(__file__).resolve().parents[1]
DAY = 86400.0


def view(tid: int, world_yaw: float = 0.0, seam: int = 0) -> TrackReport:
    return track_view(tid, yaw=world_yaw, world_yaw=world_yaw, width_deg=10.0, height_deg=30.0, seam_crossings=seam)


def wait_for(condition: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting")
        time.sleep(0.005)


def test_round_trip_pages_cursors_and_filters(tmp_path):
    with HistoryStore(tmp_path / "h.db") as store:
        assert store.invocation_id == 1
        types = ["new", "crossed_seam", "lost"]
        events = [EventRow(1000.0 + i, types[i % 3], i, 5.0 * i if i % 3 == 1 else None) for i in range(10)]
        store.write_batch([TrackRow(7, 1000.0, 1004.5, 2, (35, 0, 1))], events[:6])
        store.write_batch([TrackRow(8, 1005.0, 1009.0, 0, ())], events[6:])

        seen, after, pages = [], None, 0
        while True:
            page = store.events(limit=4, after=after)
            pages += 1
            seen += page.items
            if page.next is None:
                break
            assert page.next == page.items[-1]["seq"]
            after = page.next
        assert pages == 3
        assert [e["seq"] for e in seen] == list(range(1, 11))
        assert [e["id"] for e in seen] == list(range(10))
        assert seen[1] == {
            "seq": 2,
            "invocation": 1,
            "time": 1001.0,
            "type": "crossed_seam",
            "id": 1,
            "yaw": 5.0,
            "place": None,
            "direction": None,
            "dwell_s": None,
        }
        assert seen[0]["yaw"] is None

        assert [e["id"] for e in store.events(since=1003.0, until=1006.0).items] == [3, 4, 5, 6]
        assert [e["id"] for e in store.events(type="lost").items] == [2, 5, 8]
        assert [e["id"] for e in store.events(type="new", since=1001.0, limit=1).items] == [3]
        assert store.events(type="new", since=1001.0, limit=1).next == 4
        assert store.events(since=2000.0).items == []
        assert len(store.events(limit=0).items) == 1  # clamped to 1..1000
        assert len(store.events(limit=10**6).items) == 10

        tracks = store.tracks().items
        assert tracks == [
            {
                "seq": 1,
                "invocation": 1,
                "id": 7,
                "first_seen": 1000.0,
                "last_seen": 1004.5,
                "duration_s": 4.5,
                "seam_crossings": 2,
                "bearings": [0, 10, 350],
            },
            {
                "seq": 2,
                "invocation": 1,
                "id": 8,
                "first_seen": 1005.0,
                "last_seen": 1009.0,
                "duration_s": 4.0,
                "seam_crossings": 0,
                "bearings": [],
            },
        ]
        # since/until select the tracks that overlap the interval
        assert [t["id"] for t in store.tracks(since=1004.0, until=1004.9).items] == [7]
        assert [t["id"] for t in store.tracks(since=1004.8).items] == [8]
        assert [t["id"] for t in store.tracks(until=1004.9).items] == [7]
        page = store.tracks(limit=1)
        assert page.next == 1 and [t["id"] for t in store.tracks(limit=1, after=page.next).items] == [8]
        assert store.counts() == {"tracks": 2, "events": 10, "invocations": 1}


def test_unknown_event_type_is_refused(tmp_path):
    with HistoryStore(tmp_path / "h.db") as store, pytest.raises(ValueError, match="new, lost, crossed_seam"):
        store.events(type="appeared")


def test_a_track_written_again_in_the_same_invocation_is_widened(tmp_path):
    with HistoryStore(tmp_path / "h.db") as store:
        store.write_batch([TrackRow(1, 10.0, 11.0, 1, (3,))], [])
        store.write_batch([TrackRow(1, 10.5, 12.0, 0, (4,))], [])
        (row,) = store.tracks().items
        assert (row["first_seen"], row["last_seen"], row["seam_crossings"], row["bearings"]) == (10.0, 12.0, 1, [30, 40])


def test_a_restart_is_a_new_invocation_and_track_ids_do_not_clash(tmp_path):
    path = tmp_path / "h.db"
    with HistoryStore(path) as first:
        first.write_batch([TrackRow(1, 10.0, 20.0, 0, (0,))], [EventRow(10.0, "new", 1)])
        earlier = first.invocation_id
    with HistoryStore(path) as second:
        now = second.invocation_id
        assert now is not None and earlier is not None and now > earlier
        second.write_batch([TrackRow(1, 30.0, 40.0, 1, (9,))], [EventRow(30.0, "new", 1)])
        tracks = second.tracks().items
        assert [(t["invocation"], t["id"], t["first_seen"]) for t in tracks] == [(earlier, 1, 10.0), (now, 1, 30.0)]
        assert [(e["invocation"], e["id"]) for e in second.events().items] == [(earlier, 1), (now, 1)]
        assert second.counts() == {"tracks": 2, "events": 2, "invocations": 2}


def test_the_schema_is_wal_with_incremental_vacuum(tmp_path):
    path = tmp_path / "h.db"
    HistoryStore(path).close()
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # INCREMENTAL
    indices = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL")}
    assert {"events_time", "tracks_last_seen", "tracks_first_seen"} <= indices
    db.close()


def test_the_writer_aggregates_frames_into_tracks_and_events(tmp_path):
    path = tmp_path / "h.db"
    writer = HistoryWriter(lambda: HistoryStore(path), batch_s=0.02)
    events = TrackEvents()
    # track 1 passes north (world yaw 355 -> 12, wrapping through 0) and crosses the seam; track 2 lives two frames
    frames = [
        ([view(1, 355.0)], {1}),
        ([view(1, 358.0)], {1}),
        ([view(1, -2.0, seam=1), view(2, 181.0)], {1, 2}),
        ([view(1, 7.0, seam=1), view(2, 185.0)], {1, 2}),
        ([view(1, 12.0, seam=1)], {1}),
    ]
    t0 = float(int(time.time()))
    writer.start()
    for i, (tracks, alive) in enumerate(frames):
        writer.offer(tracks, events.update(tracks, alive), t0 + i)
        if i == 2:  # the rest in a later batch: the rows are widened, not repeated
            wait_for(lambda: writer.stats().batches >= 1)
    writer.stop()
    assert writer.stats().batches >= 2
    assert writer.stats().error is None
    assert 2 not in writer._tracks and 1 in writer._tracks  # an aggregate is forgotten once its "lost" is written

    with HistoryStore(path, readonly=True) as store:
        tracks = {t["id"]: t for t in store.tracks().items}
        assert tracks[1]["first_seen"] == t0 and tracks[1]["last_seen"] == t0 + 4
        assert tracks[1]["bearings"] == [0, 10, 350]
        assert tracks[1]["seam_crossings"] == 1
        assert (tracks[2]["first_seen"], tracks[2]["last_seen"], tracks[2]["bearings"]) == (t0 + 2, t0 + 3, [180])
        got = [(e["time"] - t0, e["type"], e["id"], e["yaw"]) for e in store.events().items]
        assert got == [(0, "new", 1, None), (2, "crossed_seam", 1, -2.0), (2, "new", 2, None), (4, "lost", 2, None)]
        counts = store.counts()
        assert writer.stats().rows_written >= counts["events"] + counts["tracks"] + 1  # track 1 in both batches
        assert writer.stats().bytes is not None and writer.stats().bytes > 0


class BlockingStore(HistoryStore):
    """Holds the writer inside write_batch until released."""

    def __init__(self, path: Path, entered: threading.Event, release: threading.Event):
        super().__init__(path)
        self.entered, self.release = entered, release

    def write_batch(self, tracks, events):
        self.entered.set()
        self.release.wait(10.0)
        super().write_batch(tracks, events)


def test_offer_never_blocks_and_counts_what_a_full_queue_drops(tmp_path):
    entered, release = threading.Event(), threading.Event()
    writer = HistoryWriter(lambda: BlockingStore(tmp_path / "h.db", entered, release), batch_s=0.01, queue_size=4)
    writer.start()
    try:
        writer.offer([view(1)], [{"type": "new", "id": 1}], 100.0)
        assert entered.wait(5.0)
        slowest = 0.0
        for i in range(50):
            start = time.perf_counter()
            writer.offer([view(1)], [], 101.0 + i)
            slowest = max(slowest, time.perf_counter() - start)
        assert slowest < 0.05
        assert writer.dropped_updates == 46
        assert writer.stats().dropped == 46 and writer.stats().queue == 4
    finally:
        release.set()
        writer.stop()
    with HistoryStore(tmp_path / "h.db", readonly=True) as store:
        (track,) = store.tracks().items
        assert (track["first_seen"], track["last_seen"]) == (100.0, 104.0)  # the four queued frames were kept


# Writes one track and two events per frame, as fast as it can, and says after each committed batch how many rows it wrote.
SIGKILL_SCRIPT = """
import sys, time
from appliance.pipeline import TrackReport
from appliance.service.history import HistoryStore, HistoryWriter
path = sys.argv[1]
writer = HistoryWriter(lambda: HistoryStore(path), batch_s=0.05, queue_size=10000)
writer.start()
reported, i = 0, 0
while True:
    i += 1
    track = TrackReport(i, [0.0, 0.0, 1.0, 1.0], 0.0, 0.0, float(i % 360), 0.0, 1.0, 1.0, 0.0, 0.0, 1, 0, 0.9, 0)
    writer.offer([track], [{"type": "new", "id": i}, {"type": "lost", "id": i - 1}], time.time())
    stats = writer.stats()
    if stats.batches != reported:
        reported = stats.batches
        print(reported, stats.rows_written, flush=True)
    time.sleep(0.0002)
"""


def test_a_sigkill_mid_write_loses_no_committed_batch(tmp_path):
    path = tmp_path / "h.db"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.Popen([sys.executable, "-c", SIGKILL_SCRIPT, str(path)], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout or []], daemon=True)
    reader.start()
    reports: list[tuple[int, int]] = []
    try:
        while len(reports) < 6:
            batches, rows = lines.get(timeout=20.0).split()
            reports.append((int(batches), int(rows)))
        proc.send_signal(signal.SIGKILL)
        proc.wait(10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    reader.join(5.0)
    while not lines.empty():  # what it printed between our last read and the kill
        batches, rows = lines.get().split()
        reports.append((int(batches), int(rows)))

    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    tracks = db.execute("SELECT count(*) FROM tracks").fetchone()[0]
    events = db.execute("SELECT count(*) FROM events").fetchone()[0]
    db.close()
    # every row written once: the file holds at least what was reported committed (at most one batch more)
    assert tracks + events >= reports[-1][1] > 0
    # a batch is all or nothing: each frame's track row and both its events, never a part
    assert events == 2 * tracks
    with HistoryStore(path) as store:
        assert store.invocation_id == 2


def test_retention_prunes_old_rows_and_empty_old_invocations(tmp_path):
    path = tmp_path / "h.db"
    now = time.time()
    with HistoryStore(path, retention_days=30.0) as store:
        store.write_batch(
            [TrackRow(1, now - 41 * DAY, now - 40 * DAY, 0, ()), TrackRow(2, now - 40 * DAY, now - DAY, 0, ())],
            [EventRow(now - 40 * DAY, "new", 1), EventRow(now - 31 * DAY, "lost", 1), EventRow(now - DAY, "new", 2)],
        )
        assert store.prune(now) == 3
        assert [t["id"] for t in store.tracks().items] == [2]
        assert [e["time"] for e in store.events().items] == [now - DAY]
    with HistoryStore(path, retention_days=30.0) as store:
        # a month on, nothing is left but the invocation writing now
        assert store.prune(now + 31 * DAY) == 3  # a track, an event, and invocation 1
        assert store.counts() == {"tracks": 0, "events": 0, "invocations": 1}


def test_max_mb_prunes_the_oldest_rows_until_the_file_fits(tmp_path):
    now = time.time()
    with HistoryStore(tmp_path / "h.db", max_mb=0.25) as store:
        for b in range(20):
            store.write_batch(
                [TrackRow(b * 50 + i, now - 100 + b, now - 99 + b, 0, (1, 2)) for i in range(50)],
                [EventRow(now - 100 + b + i / 1000, "crossed_seam", b * 50 + i, 1.5) for i in range(1000)],
            )
        before = store.counts()
        assert store.size_bytes() > 0.5 * 1024 * 1024
        removed = store.prune(now)
        after = store.counts()
        assert removed == before["events"] + before["tracks"] - after["events"] - after["tracks"] > 0
        assert store.size_bytes() <= 0.25 * 1024 * 1024
        assert after["events"] > 0 and after["tracks"] > 0
        # what is left is the newest
        events = store.events(limit=1000).items
        assert events[0]["seq"] > 1 and store.events(after=20000 - 1).items[0]["seq"] == 20000


def test_a_file_that_is_not_a_database_is_a_clear_error(tmp_path):
    path = tmp_path / "notes.db"
    path.write_bytes(b"this is not a SQLite file\n" * 200)
    for readonly in (False, True):
        with pytest.raises(HistoryError, match="notes.db") as info:
            HistoryStore(path, readonly=readonly)
        assert isinstance(info.value, ApplianceError)
    with pytest.raises(HistoryError, match="missing.db"):
        HistoryStore(tmp_path / "missing.db", readonly=True)


def test_the_writer_survives_a_store_that_cannot_be_opened(tmp_path, caplog):
    def factory() -> HistoryStore:
        raise HistoryError(f"{tmp_path / 'h.db'}: not a usable history database")

    writer = HistoryWriter(factory, batch_s=0.01)
    with caplog.at_level(logging.ERROR, logger="appliance.service.history"):
        writer.start()
        wait_for(lambda: writer.stats().error is not None)
        for i in range(5):
            writer.offer([view(1)], [{"type": "new", "id": 1}], float(i))
        wait_for(lambda: writer.stats().dropped == 5)
        time.sleep(0.05)  # a few more failed opens
        assert writer._thread.is_alive()
        writer.stop()
    stats = writer.stats()
    assert "h.db" in stats.error and stats.batches == 0 and stats.bytes is None
    assert len([r for r in caplog.records if "not a usable" in r.getMessage()]) == 1  # one line, not one per batch


class FailingStore(HistoryStore):
    """write_batch fails like a full disk while ``failing`` is set."""

    def __init__(self, path: Path, failing: threading.Event):
        super().__init__(path)
        self.failing = failing
        self.failures = 0

    def write_batch(self, tracks, events):
        if self.failing.is_set():
            self.failures += 1
            raise sqlite3.OperationalError("database or disk is full")
        super().write_batch(tracks, events)


def test_the_writer_keeps_rows_pending_while_writes_fail_and_bounds_them(tmp_path, caplog):
    failing = threading.Event()
    failing.set()
    stores: list[FailingStore] = []

    def factory() -> HistoryStore:
        stores.append(FailingStore(tmp_path / "h.db", failing))
        return stores[-1]

    writer = HistoryWriter(factory, batch_s=0.01, max_pending_events=5)
    for i in range(8):  # queued before the thread starts: the first batch takes them all
        writer.offer([view(1, 10.0 * i)], [{"type": "crossed_seam", "id": 1, "yaw": float(i)}], 100.0 + i)
    with caplog.at_level(logging.ERROR, logger="appliance.service.history"):
        writer.start()
        wait_for(lambda: bool(stores) and stores[0].failures >= 3)
    stats = writer.stats()
    assert stats.error == "OperationalError: database or disk is full"
    assert writer.dropped_events == 3 and stats.dropped == 3 and stats.batches == 0
    assert len([r for r in caplog.records if "disk is full" in r.getMessage()]) == 1
    assert writer._thread.is_alive()

    failing.clear()
    wait_for(lambda: writer.stats().batches == 1)
    writer.stop()
    assert writer.stats().error is None
    with HistoryStore(tmp_path / "h.db", readonly=True) as store:
        assert [e["yaw"] for e in store.events().items] == [3.0, 4.0, 5.0, 6.0, 7.0]  # the newest five
        (track,) = store.tracks().items
        assert (track["first_seen"], track["last_seen"], len(track["bearings"])) == (100.0, 107.0, 8)


def test_readonly_reads_a_file_another_connection_is_writing(tmp_path):
    path = tmp_path / "h.db"
    with HistoryStore(path) as live:
        live.write_batch([], [EventRow(1.0, "new", 1)])
        with HistoryStore(path, readonly=True) as reader:
            assert reader.invocation_id is None
            assert reader.counts() == {"tracks": 0, "events": 1, "invocations": 1}
            live.write_batch([TrackRow(1, 1.0, 2.0, 0, (0,))], [EventRow(2.0, "lost", 1)])
            assert [e["type"] for e in reader.events().items] == ["new", "lost"]
            # WAL: a writer holding its lock mid-transaction does not make the reader wait
            other = sqlite3.connect(path, isolation_level=None)
            other.execute("BEGIN IMMEDIATE")
            other.execute("INSERT INTO events (invocation_id, time, type, track_id) VALUES (1, 3.0, 'new', 2)")
            start = time.perf_counter()
            assert reader.counts()["events"] == 2
            assert time.perf_counter() - start < 0.5
            other.execute("COMMIT")
            other.close()
            assert reader.counts()["events"] == 3
            assert reader.size_bytes() > 0
            with pytest.raises(HistoryError, match="read-only"):
                reader.write_batch([], [EventRow(4.0, "new", 3)])


def _wal_peak(tmp_path: Path, name: str, checkpoint_every_s: float) -> int:
    """The largest WAL while a writer writes 200 batches of a busy scene."""
    path = tmp_path / name
    writer = HistoryWriter(lambda: HistoryStore(path), batch_s=0.005, checkpoint_every_s=checkpoint_every_s)
    events = TrackEvents()
    wal, peak = Path(f"{path}-wal"), 0
    writer.start()
    try:
        for i in range(200):
            tracks = [view(1000 * i + k, float(k * 30)) for k in range(12)]  # new people every frame: rows and events
            writer.offer(tracks, events.update(tracks, {t.id for t in tracks}), time.time())
            before = writer.stats().batches
            wait_for(lambda b=before: writer.stats().batches > b)
            peak = max(peak, wal.stat().st_size if wal.exists() else 0)
    finally:
        writer.stop()
    assert writer.stats().error is None
    return peak


def test_the_writer_keeps_the_wal_small_so_a_small_disk_does_not_fill():
    """SQLite's own checkpoint waits for 1000 pages (4 MiB) of WAL: on a 2 MiB filesystem the WAL filled it and every
    later batch failed. The writer checkpoints every checkpoint_every_s itself."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        unchecked = _wal_peak(Path(d), "a.db", checkpoint_every_s=math.inf)
        checked = _wal_peak(Path(d), "b.db", checkpoint_every_s=0.0)
    assert unchecked > 1_000_000, f"the scene writes too little to show it ({unchecked} bytes of WAL)"
    assert checked < unchecked / 5, f"WAL at most {checked} bytes with checkpoints, {unchecked} without"


def test_events_that_could_not_be_written_by_the_stop_are_counted(tmp_path, caplog):
    class FullDisk(HistoryStore):
        def write_batch(self, tracks, events):
            raise sqlite3.OperationalError("database or disk is full")

    writer = HistoryWriter(lambda: FullDisk(tmp_path / "f.db"), batch_s=0.01)
    events = TrackEvents()
    writer.start()
    writer.offer([view(1), view(2)], events.update([view(1), view(2)], {1, 2}), time.time())
    wait_for(lambda: writer.stats().error is not None)
    with caplog.at_level(logging.WARNING):
        writer.stop()
    assert writer.stats().dropped == 2  # the two "new" events
    assert "lost 2 events" in caplog.text
