"""Zones and tripwires: who is where, for how long, and who crossed which line, as events.

A person is in a sector zone by the direction of their feet (the box's bottom centre, as Frigate
counts a zone by the bottom centre of the box) and in a floor zone by where they stand
(``ground``). A zone in the world frame is tested on world bearings and positions, so it stays on
the same piece of the world while the camera turns. A person counts as entered once they have been
inside ``inertia`` frames in a row (and as left once outside as long): a box jittering on a zone's
edge is not an event. Their dwell is counted from the first of those frames. A tripwire counts a
crossing once the person has stayed ``inertia`` frames on the other side, and, for a floor segment,
only where their path between the last frame on one side and the first on the other crosses the
segment itself (not the line it lies on).

Events (dicts, as the other track events): ``zone_enter`` / ``zone_leave`` (with ``dwell_s``; a
lost track leaves every zone it was in) / ``loiter`` (once per stay, when the dwell passes
``loiter_s``) with ``zone``; ``tripwire`` with ``tripwire`` and ``direction``.

A zone counts the people shown: a track the tracker still holds but does not show (coasting unseen)
keeps its stay, so that, seen again, it enters no second time and its dwell goes on from its entry,
but it is neither counted nor listed in the zone's occupancy until it is shown again.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import shapely

from ..config import TripwireConfig, ZoneConfig
from .sectors import in_sector, wrap_deg


class Placed(Protocol):
    """What zones read of a track (``pipeline.TrackReport`` is one)."""

    id: int
    yaw: float
    pitch: float
    world_yaw: float
    world_pitch: float
    height_deg: float
    zones: dict[str, float]

    @property
    def ground(self): ...


def foot_direction(t: Placed, world: bool) -> tuple[float, float]:
    """(yaw, pitch) in degrees of a track's feet: its box's bottom centre, in the world or the camera frame."""
    drop = t.height_deg / 2.0
    if world:
        return t.world_yaw, max(t.world_pitch - drop, -90.0)
    return t.yaw, max(t.pitch - drop, -90.0)


def floor_position(t: Placed, world: bool) -> np.ndarray | None:
    """(2,) where a track stands, x forward and y left, in the world or the camera frame; None without a position."""
    g = t.ground
    if g is None:
        return None
    return np.array([g.world_x_m, g.world_y_m]) if world else np.array([g.x_m, g.y_m])


@dataclass
class _Stay:
    """One track's state in one zone."""

    inside: bool = False
    streak: int = 0  # frames in a row on the other side of ``inside``
    streak_start: float = 0.0  # time of the streak's first frame
    entered_at: float = 0.0
    loitered: bool = False


@dataclass
class _Side:
    """One track's side of one tripwire (+1 left, -1 right, 0 not near it yet)."""

    side: int = 0
    streak: int = 0
    last_point: np.ndarray | None = None  # where it was on its side, last
    first_point: np.ndarray | None = None  # where the streak on the other side began


class Zone:
    def __init__(self, cfg: ZoneConfig):
        self.cfg = cfg
        self.name = cfg.name
        self.world = cfg.frame == "world"
        self.polygon = shapely.Polygon(cfg.polygon_m) if cfg.polygon_m is not None else None
        if self.polygon is not None:
            shapely.prepare(self.polygon)

    def contains(self, t: Placed) -> bool:
        if self.polygon is not None:
            p = floor_position(t, self.world)
            return p is not None and bool(shapely.contains_xy(self.polygon, p[0], p[1]))
        assert self.cfg.yaw_deg is not None
        yaw, pitch = foot_direction(t, self.world)
        return bool(in_sector(yaw, pitch, self.cfg.yaw_deg, self.cfg.pitch_deg))


class Tripwire:
    def __init__(self, cfg: TripwireConfig):
        self.cfg = cfg
        self.name = cfg.name
        self.world = cfg.frame == "world"
        self.segment = shapely.LineString([cfg.from_m, cfg.to_m]) if cfg.from_m is not None and cfg.to_m is not None else None

    def point(self, t: Placed) -> np.ndarray | None:
        """Where the track is for this wire: its floor position (a segment) or its feet's yaw (a bearing)."""
        if self.segment is not None:
            return floor_position(t, self.world)
        return np.array([foot_direction(t, self.world)[0]])

    def side(self, p: np.ndarray) -> int:
        """+1 left of the wire (looking along it), -1 right, 0 where a bearing's ray is not near (behind the camera)."""
        if self.segment is not None:
            assert self.cfg.from_m is not None and self.cfg.to_m is not None
            a, b = np.asarray(self.cfg.from_m), np.asarray(self.cfg.to_m)
            cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
            return 1 if cross > 0 else -1
        assert self.cfg.yaw_deg is not None
        off = float(wrap_deg(p[0] - self.cfg.yaw_deg))
        if abs(off) > 90.0:
            return 0  # nearer the opposite ray: crossing there is not crossing this one
        return -1 if off > 0 else 1  # yaw grows to the right

    def crossed(self, before: np.ndarray, after: np.ndarray) -> bool:
        """Whether the path from ``before`` to ``after`` crosses the wire itself (a bearing: any side change near it)."""
        if self.segment is None:
            return True
        return bool(self.segment.intersects(shapely.LineString([before, after])))


class ZoneMonitor:
    """Zones' and tripwires' state over successive frames; ``update`` gives one frame's events."""

    def __init__(self, zones: Sequence[ZoneConfig], tripwires: Sequence[TripwireConfig]):
        self.zones = [Zone(z) for z in zones]
        self.tripwires = [Tripwire(t) for t in tripwires]
        self._stays: dict[tuple[str, int], _Stay] = {}
        self._sides: dict[tuple[str, int], _Side] = {}
        #: the ids shown in the last update: the only ones a zone counts
        self._shown: set[int] = set()
        self.events_total = 0
        #: crossings counted per tripwire and direction since the start
        self.crossings = {w.name: {"left_to_right": 0, "right_to_left": 0} for w in self.tripwires}

    @property
    def enabled(self) -> bool:
        return bool(self.zones or self.tripwires)

    def reset(self) -> None:
        self._stays.clear()
        self._sides.clear()
        self._shown.clear()

    def update(self, tracks: Sequence[Placed], now: float, alive: set[int]) -> list[dict]:
        """One frame at time ``now`` (seconds): sets each track's ``zones`` (name -> dwell seconds) and returns the
        events. ``tracks``: the tracks shown this frame, the only ones ``occupancy`` counts; ``alive``: the ids the
        tracker still holds (a track gone leaves its zones; one held but not shown keeps its stays)."""
        events: list[dict] = []
        self._shown = {t.id for t in tracks}
        for t in tracks:
            t.zones = {}
            for zone in self.zones:
                events.extend(self._zone_step(zone, t, now))
            for wire in self.tripwires:
                events.extend(self._wire_step(wire, t))
        for (name, tid), stay in list(self._stays.items()):
            if tid not in alive:
                if stay.inside:
                    events.append({"type": "zone_leave", "id": tid, "zone": name, "dwell_s": round(now - stay.entered_at, 2)})
                del self._stays[(name, tid)]
        for key in [k for k in self._sides if k[1] not in alive]:
            del self._sides[key]
        self.events_total += len(events)
        return events

    def _zone_step(self, zone: Zone, t: Placed, now: float) -> list[dict]:
        stay = self._stays.setdefault((zone.name, t.id), _Stay())
        inside = zone.contains(t)
        events: list[dict] = []
        if inside == stay.inside:
            stay.streak = 0
        else:
            if stay.streak == 0:
                stay.streak_start = now
            stay.streak += 1
            if stay.streak >= zone.cfg.inertia:
                stay.inside, stay.streak = inside, 0
                if inside:
                    stay.entered_at, stay.loitered = stay.streak_start, False
                    events.append({"type": "zone_enter", "id": t.id, "zone": zone.name})
                else:
                    events.append({"type": "zone_leave", "id": t.id, "zone": zone.name, "dwell_s": round(now - stay.entered_at, 2)})
        if stay.inside:
            dwell = now - stay.entered_at
            t.zones[zone.name] = dwell
            if zone.cfg.loiter_s and not stay.loitered and dwell >= zone.cfg.loiter_s:
                stay.loitered = True
                events.append({"type": "loiter", "id": t.id, "zone": zone.name, "dwell_s": round(dwell, 2)})
        return events

    def _wire_step(self, wire: Tripwire, t: Placed) -> list[dict]:
        p = wire.point(t)
        if p is None:
            return []
        state = self._sides.setdefault((wire.name, t.id), _Side())
        side = wire.side(p)
        if state.side == 0 or side == 0:  # first seen, or away from a bearing's ray: no crossing, start afresh
            state.side, state.streak, state.last_point = side, 0, p
            return []
        if side == state.side:
            state.streak, state.last_point = 0, p
            return []
        if state.streak == 0:
            state.first_point = p
        state.streak += 1
        if state.streak < wire.cfg.inertia:
            return []
        before, after = state.last_point, state.first_point
        old = state.side
        state.side, state.streak, state.last_point = side, 0, p
        if before is None or after is None or not wire.crossed(before, after):
            return []
        direction = "left_to_right" if old > 0 else "right_to_left"
        if wire.cfg.direction not in ("both", direction):
            return []
        self.crossings[wire.name][direction] += 1
        return [{"type": "tripwire", "id": t.id, "tripwire": wire.name, "direction": direction}]

    def occupancy(self, now: float) -> list[dict]:
        """Each zone: how many are inside and who, with their dwell seconds (``GET /zones``).

        Only the tracks shown in the last ``update`` are counted, and ``people`` lists exactly those counted: a track
        coasting unseen is in neither until it is shown again (its dwell then still runs from its entry)."""
        out = []
        for zone in self.zones:
            people = sorted(
                (
                    {"id": tid, "dwell_s": round(now - s.entered_at, 2)}
                    for (name, tid), s in self._stays.items()
                    if name == zone.name and s.inside and tid in self._shown
                ),
                key=lambda p: p["id"],
            )
            c = zone.cfg
            out.append(
                {
                    "name": zone.name,
                    "kind": "floor" if zone.polygon is not None else "sector",
                    "frame": c.frame,
                    "yaw_deg": c.yaw_deg,
                    "pitch_deg": c.pitch_deg,
                    "polygon_m": c.polygon_m,
                    "count": len(people),
                    "people": people,
                }
            )
        return out

    def wires(self) -> list[dict]:
        """Each tripwire: where it is and how many crossed it each way (``GET /zones``)."""
        return [
            {
                "name": w.name,
                "frame": w.cfg.frame,
                "from_m": w.cfg.from_m,
                "to_m": w.cfg.to_m,
                "yaw_deg": w.cfg.yaw_deg,
                "direction": w.cfg.direction,
                "crossings": dict(self.crossings[w.name]),
            }
            for w in self.tripwires
        ]
