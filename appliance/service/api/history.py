"""The track history: GET /events and /history/tracks, read from the SQLite file the service writes.

Each request opens the file read-only (a fraction of a millisecond) on the thread
pool, so a slow query never holds up the event loop and never takes the writer's lock.
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import APIRouter, Depends, HTTPException, Query

from ...event_types import EventType
from ..history import HistoryError, HistoryStore, Page, parse_when
from ..loop import Service
from .deps import get_service
from .schemas import EventsPage, TracksHistoryPage

router = APIRouter(tags=["history"])

SINCE = Query(None, description="unix seconds, an ISO 8601 time (UTC unless it says) or an age: 90s, 15m, 2h, 7d")
UNTIL = Query(None, description="as since")
#: SQLite's integers are 64-bit: a larger `after` would overflow the query (500); it is a 422 instead
MAX_ROW_ID = 2**63 - 1
LIMIT = Query(100, ge=1, le=1000, description="rows per page")
AFTER = Query(None, ge=0, le=MAX_ROW_ID, description="the `next` of the previous page")


def _read(service: Service, query: Callable[[HistoryStore], Page]) -> Page:
    path = service.cfg.history.path
    if not path:
        raise HTTPException(404, "the track history is off: set history.path in the configuration")
    try:
        with HistoryStore(path, readonly=True) as store:
            return query(store)
    except HistoryError as exc:  # not written yet, or unreadable
        raise HTTPException(503, f"the track history cannot be read: {exc}") from None


def _when(value: str | None, name: str) -> float | None:
    if value is None:
        return None
    try:
        return parse_when(value)
    except ValueError as exc:
        raise HTTPException(422, f"{name}: {exc}") from None


@router.get(
    "/events",
    summary="Track events (new, lost, crossed_seam, zone_enter, zone_leave, loiter, tripwire) from the history, oldest first",
    response_model=EventsPage,
)
def get_events(
    since: str | None = SINCE,
    until: str | None = UNTIL,
    type: EventType | None = None,
    limit: int = LIMIT,
    after: int | None = AFTER,
    service: Service = Depends(get_service),
) -> dict:
    lo, hi = _when(since, "since"), _when(until, "until")
    page = _read(service, lambda s: s.events(since=lo, until=hi, type=type, limit=limit, after=after))
    return {"events": page.items, "next": page.next}


@router.get(
    "/history/tracks", summary="Tracks from the history: first and last seen, seam crossings, bearings", response_model=TracksHistoryPage
)
def get_history_tracks(
    since: str | None = SINCE,
    until: str | None = UNTIL,
    limit: int = LIMIT,
    after: int | None = AFTER,
    service: Service = Depends(get_service),
) -> dict:
    lo, hi = _when(since, "since"), _when(until, "until")
    page = _read(service, lambda s: s.tracks(since=lo, until=hi, limit=limit, after=after))
    return {"tracks": page.items, "next": page.next}
