"""The message each tracked frame becomes: what GET /tracks serves, the WebSocket sends and ``track --jsonl`` writes.

One builder for the daemon and the command line, so that zones, tripwires and positions checked on
recorded footage are the ones the daemon would have published.
"""

from __future__ import annotations

import numpy as np

from ..config import ApplianceConfig
from ..places.privacy import PrivacyMask, uncertainty_of
from ..places.zones import ZoneMonitor
from ..rotation import rotation_angle_deg
from .core import TrackedFrame
from .events import TrackEvents

#: the masked sectors sent are those of an orientation at most this far from the frame's (the masks' own cache tolerance)
SECTORS_TOLERANCE_DEG = 0.25


class FrameMessages:
    """Successive frames -> messages: the frame's tracks (with their zones) and its events (track and zone events)."""

    def __init__(self, cfg: ApplianceConfig):
        self.track_events = TrackEvents()
        self.zones = ZoneMonitor(cfg.zones, cfg.tripwires)
        self.privacy = PrivacyMask(cfg.privacy) if cfg.privacy.sectors else None
        # the masked sectors of the last orientation: a camera that holds still (or nearly) reuses them
        self._sectors: tuple[np.ndarray, float, list[dict]] | None = None
        #: each zone's occupancy as of the last frame (GET /zones): a new list per frame, never changed after
        self.occupancy: list[dict] = self.zones.occupancy(0.0)
        self.wires: list[dict] = self.zones.wires()
        self.occupancy_frame = -1

    def build(self, result: TrackedFrame, alive: set[int], seq: int, timestamp: float) -> tuple[dict, list[dict]]:
        """The body of ``result``'s message (``seq`` its update number, ``timestamp`` its capture time) and its events;
        ``alive``: the ids the tracker still holds. Zones are judged on the frame's own time."""
        zone_events: list[dict] = []
        if self.zones.enabled:
            zone_events = self.zones.update(result.tracks, result.timestamp, alive)
            self.occupancy, self.occupancy_frame = self.zones.occupancy(result.timestamp), result.index
            self.wires = self.zones.wires()
        events = self.track_events.update(result.tracks, alive) + zone_events
        body = {
            "frame": result.index,
            "seq": seq,
            "run": result.run,
            "timestamp": timestamp,
            "size": list(result.size),
            "detected": result.detected,
            "camera": result.ego.report(result.position).as_dict(),
            "tracks": [t.as_dict() for t in result.tracks],
            # each zone's head count (GET /zones has who and since when)
            "zones": self.zone_counts() if self.zones.enabled else {},
            # the sectors every picture of this frame has masked, in its camera frame (the dashboard draws them)
            "privacy": None if self.privacy is None else self._masked_sectors(result),
        }
        return body, events

    def _masked_sectors(self, result: TrackedFrame) -> list[dict]:
        """``PrivacyMask.sectors_now`` of the frame's orientation (about 0.6 ms), made again only when the camera turned
        by more than the masks' own tolerance or the heading's uncertainty changed."""
        assert self.privacy is not None
        C, u = result.ego.orientation, uncertainty_of(result.ego)
        last = self._sectors
        if last is None or last[1] != u or rotation_angle_deg(last[0].T @ C) > SECTORS_TOLERANCE_DEG:
            last = self._sectors = (np.array(C, dtype=np.float64), u, self.privacy.sectors_now(C, u))
        return last[2]

    def zone_counts(self) -> dict[str, int]:
        return {z["name"]: z["count"] for z in self.occupancy}
