"""The daemon's track history (SQLite, ``[history]``) read back from outside: its events, its integrity, and the
history's events looked for among what an MQTT subscriber received."""

from __future__ import annotations

import sqlite3
from pathlib import Path


def history_events(db: Path, invocation: int | None = None) -> list[tuple[float, str, int]]:
    """(time, type, track id) of the history's events in the order written, of ``invocation`` (one start of the daemon;
    default: the last)."""
    con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)
    try:
        if invocation is None:
            invocation = con.execute("SELECT max(id) FROM invocations").fetchone()[0]
        rows = con.execute("SELECT time, type, track_id FROM events WHERE invocation_id = ? ORDER BY seq", (invocation,)).fetchall()
    finally:
        con.close()
    return [(float(t), str(k), int(i)) for t, k, i in rows]


def integrity(db: Path) -> str:
    """SQLite's PRAGMA integrity_check of the file: "ok", or what is wrong."""
    con = sqlite3.connect(db)
    try:
        return ",".join(r[0] for r in con.execute("PRAGMA integrity_check").fetchall())
    finally:
        con.close()


def compare_events(history: list[tuple[float, str, int]], mqtt: list[tuple[dict, float]]) -> dict:
    """The history's events looked for among those the MQTT subscriber got (by time, type and id; the same wall time
    goes to both), and the subscriber's duplicates by event_id."""
    ids = [e.get("event_id") for e, _ in mqtt]
    seen = {(round(float(e["time"]), 6), e["type"], int(e["id"])) for e, _ in mqtt if "time" in e}
    want = [(round(t, 6), k, i) for t, k, i in history]
    missing = [w for w in want if w not in seen]
    seqs = sorted({int(e["seq"]) for e, _ in mqtt if "seq" in e})
    return {
        "history": len(want),
        "received": len(mqtt),
        "distinct": len(set(ids)),
        "duplicates": len(ids) - len(set(ids)),
        "missing": len(missing),
        "missing_first": missing[:5],
        "seq_holes": (seqs[-1] - seqs[0] + 1 - len(seqs)) if seqs else 0,
        "extra": len(seen - set(want)),
    }
