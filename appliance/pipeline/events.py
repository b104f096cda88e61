"""Track events for clients: a track is new, crossed the seam, or is lost; each said once (``appliance.event_types``)."""

from __future__ import annotations

from collections.abc import Iterable

from .core import TrackReport


class TrackEvents:
    """Turns successive frames' published tracks into events."""

    def __init__(self) -> None:
        self._known: set[int] = set()
        self._max_id = 0
        self._seam_counts: dict[int, int] = {}

    def update(self, published: Iterable[TrackReport], alive: set[int]) -> list[dict]:
        """Events of one frame: ``published`` the tracks clients see, ``alive`` the ids the tracker still holds."""
        events: list[dict] = []
        for t in published:
            if t.id not in self._known and t.id > self._max_id:
                events.append({"type": "new", "id": t.id})
            if t.seam_crossings - self._seam_counts.get(t.id, 0) > 0:
                events.append({"type": "crossed_seam", "id": t.id, "yaw": t.yaw})
            self._seam_counts[t.id] = t.seam_crossings
            self._known.add(t.id)
            self._max_id = max(self._max_id, t.id)
        for gone in sorted(self._known - alive):
            events.append({"type": "lost", "id": gone})
            self._known.discard(gone)
            self._seam_counts.pop(gone, None)
        return events
