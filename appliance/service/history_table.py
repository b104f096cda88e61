"""The track history as ``appliance history`` prints it: rows read across pages, laid out as a plain-text table."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime, timezone
from typing import Literal

from .history import HistoryStore

HistoryKind = Literal["events", "tracks"]

#: rows asked for per page while collecting (the store's pages are cheap; this only bounds one query)
PAGE_ROWS = 1000
#: the width of one bearing bin of a track's row, degrees
BEARING_BIN_DEG = 10


def collect_rows(
    store: HistoryStore,
    what: HistoryKind,
    *,
    since: float | None = None,
    until: float | None = None,
    type: str | None = None,
    limit: int = 100,
) -> list[dict]:
    """Up to ``limit`` events or tracks, in the order written, read page by page (``type``: events of one type)."""
    rows: list[dict] = []
    after = None
    while len(rows) < limit:
        want = min(PAGE_ROWS, limit - len(rows))
        if what == "events":
            page = store.events(since=since, until=until, type=type, limit=want, after=after)
        else:
            page = store.tracks(since=since, until=until, limit=want, after=after)
        rows += page.items
        if page.next is None:
            break
        after = page.next
    return rows


def utc_time(t: float) -> str:
    """Unix seconds as ``YYYY-MM-DD HH:MM:SS`` in UTC."""
    return datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%d %H:%M:%S")


def bearing_span(bins: Sequence[int]) -> str:
    """How much of the circle a track was seen across (its bearing bins), e.g. ``30 deg``; ``-`` for none."""
    return f"{len(bins) * BEARING_BIN_DEG} deg" if bins else "-"


def format_history(what: HistoryKind, rows: Sequence[dict]) -> str:
    """Events or tracks (as :class:`HistoryStore` returns them) as aligned columns, then a count line ``(N events)``."""
    head: list[object]
    body: list[list[object]]
    if what == "events":
        head = ["seq", "invocation", "time (UTC)", "type", "id", "yaw"]
        body = [
            [r["seq"], r["invocation"], utc_time(r["time"]), r["type"], r["id"], "" if r["yaw"] is None else f"{r['yaw']:.1f}"]
            for r in rows
        ]
    else:
        head = ["seq", "invocation", "id", "first seen (UTC)", "last seen (UTC)", "s", "seam", "bearings"]
        body = [
            [
                r["seq"],
                r["invocation"],
                r["id"],
                utc_time(r["first_seen"]),
                utc_time(r["last_seen"]),
                f"{r['duration_s']:.1f}",
                r["seam_crossings"],
                bearing_span(r["bearings"]),
            ]
            for r in rows
        ]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)).rstrip() for line in [head, *body]]
    return "\n".join(lines + [f"({len(rows)} {what})"])
