"""Zones and tripwires: sectors that wrap the seam, floor polygons, inertia, dwell and loiter, crossings and their direction."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from appliance.config import TripwireConfig, ZoneConfig, parse_config
from appliance.errors import ConfigError
from appliance.places.ground import Ground
from appliance.places.zones import ZoneMonitor


@dataclass
class T:
    """A track as zones read it: feet at (yaw, pitch - height/2); world bearings offset by the camera's heading."""

    id: int
    yaw: float
    pitch: float = -10.0
    heading: float = 0.0
    height_deg: float = 20.0
    x: float | None = None
    y: float | None = None
    zones: dict[str, float] = field(default_factory=dict)

    @property
    def world_yaw(self) -> float:
        return (self.yaw + self.heading + 180.0) % 360.0 - 180.0

    @property
    def world_pitch(self) -> float:
        return self.pitch

    @property
    def ground(self) -> Ground | None:
        if self.x is None or self.y is None:
            return None
        return Ground(self.x, self.y, self.x, self.y, 1.0, 0.0, 0.0, 0.1, True, "feet")


def _run(monitor: ZoneMonitor, frames: list[list[T]], dt: float = 0.1) -> list[tuple[int, dict]]:
    out = []
    for k, tracks in enumerate(frames):
        for e in monitor.update(tracks, k * dt, {t.id for t in tracks}):
            out.append((k, e))
    return out


def test_a_sector_across_the_seam_counts_entry_after_inertia_and_leaving():
    m = ZoneMonitor([ZoneConfig(name="door", yaw_deg=(170.0, -170.0), inertia=3)], [])
    yaws = [150, 160, 175, -175, 179, -179, -160, -150, -150, -150]
    events = _run(m, [[T(1, y)] for y in yaws])
    assert [(k, e["type"]) for k, e in events] == [(4, "zone_enter"), (8, "zone_leave")]
    # dwell from the first frame inside (frame 2) to the frame it left (8)
    assert events[1][1]["dwell_s"] == pytest.approx(0.6)


def test_a_jittering_box_on_the_edge_is_not_an_event():
    m = ZoneMonitor([ZoneConfig(name="door", yaw_deg=(0.0, 20.0), inertia=3)], [])
    events = _run(m, [[T(1, y)] for y in [-1, 1, -1, 1, -1, 1, 1, -1, 1, -1]])
    assert events == []


def test_dwell_is_carried_on_each_track_and_loiter_fires_once():
    m = ZoneMonitor([ZoneConfig(name="desk", yaw_deg=(-10.0, 10.0), inertia=1, loiter_s=0.5)], [])
    frames = [[T(1, 0.0)] for _ in range(20)]
    events = _run(m, frames)
    assert [e["type"] for _, e in events] == ["zone_enter", "loiter"]
    assert events[1][0] == 5
    assert frames[-1][0].zones == {"desk": pytest.approx(1.9)}
    assert m.occupancy(1.9)[0]["count"] == 1


def test_a_lost_track_leaves_its_zones():
    m = ZoneMonitor([ZoneConfig(name="desk", yaw_deg=(-10.0, 10.0), inertia=1)], [])
    m.update([T(4, 0.0)], 0.0, {4})
    events = m.update([], 1.0, set())
    assert events == [{"type": "zone_leave", "id": 4, "zone": "desk", "dwell_s": 1.0}]
    assert m.occupancy(1.0)[0]["count"] == 0


def test_a_world_zone_holds_still_while_the_camera_turns_and_a_camera_zone_turns_with_it():
    zones = [ZoneConfig(name="w", yaw_deg=(80.0, 100.0), inertia=1), ZoneConfig(name="c", yaw_deg=(80.0, 100.0), frame="camera", inertia=1)]
    m = ZoneMonitor(zones, [])
    # a person standing at world yaw 90 while the camera turns by 90: their camera yaw goes from 90 to 0
    frames = [[T(1, 90.0 - h, heading=h)] for h in range(0, 91, 10)]
    events = _run(m, frames)
    assert [(e["type"], e["zone"]) for _, e in events] == [("zone_enter", "w"), ("zone_enter", "c"), ("zone_leave", "c")]


def test_pitch_limits_a_sector_by_the_feet():
    m = ZoneMonitor([ZoneConfig(name="floor", yaw_deg=(-180.0, 180.0), pitch_deg=(-90.0, -30.0), inertia=1)], [])
    assert _run(m, [[T(1, 0.0, pitch=-10.0)]]) == []  # feet at -20
    assert [e["type"] for _, e in _run(m, [[T(1, 0.0, pitch=-25.0)]])] == ["zone_enter"]  # feet at -35


def test_a_floor_polygon_uses_where_people_stand_and_ignores_those_without_a_position():
    m = ZoneMonitor([ZoneConfig(name="mat", polygon_m=[(1.0, -1.0), (3.0, -1.0), (3.0, 1.0), (1.0, 1.0)], inertia=1)], [])
    events = _run(m, [[T(1, 0.0, x=0.5, y=0.0), T(2, 0.0)], [T(1, 0.0, x=1.5, y=0.2), T(2, 0.0)]])
    assert [(k, e["type"], e["id"]) for k, e in events] == [(1, "zone_enter", 1)]


def _wire(**kw) -> TripwireConfig:
    return TripwireConfig(name="line", inertia=2, **kw)


def test_a_floor_tripwire_counts_a_crossing_with_its_direction_and_only_within_the_segment():
    # a wire from (2, -1) to (2, 1): looking along it (toward +y, the left), left is -x, i.e. nearer the camera
    m = ZoneMonitor([], [_wire(from_m=(2.0, -1.0), to_m=(2.0, 1.0))])
    walk_out = [[T(1, 0.0, x=x, y=0.0)] for x in (1.0, 1.5, 1.9, 2.1, 2.5, 3.0)]
    events = _run(m, walk_out)
    assert [(k, e["direction"]) for k, e in events] == [(4, "left_to_right")]
    back = [[T(1, 0.0, x=x, y=0.0)] for x in (3.0, 2.5, 1.5, 1.0, 1.0)]
    assert [e["direction"] for _, e in _run(m, back)] == ["right_to_left"]
    # the same line, two metres beyond the segment's end: no crossing
    m2 = ZoneMonitor([], [_wire(from_m=(2.0, -1.0), to_m=(2.0, 1.0))])
    assert _run(m2, [[T(1, 0.0, x=x, y=3.0)] for x in (1.0, 1.5, 2.5, 3.0, 3.0)]) == []


def test_a_direction_filter_keeps_one_way():
    m = ZoneMonitor([], [_wire(from_m=(2.0, -1.0), to_m=(2.0, 1.0), direction="right_to_left")])
    there_and_back = [[T(1, 0.0, x=x, y=0.0)] for x in (1.0, 1.0, 3.0, 3.0, 3.0, 1.0, 1.0, 1.0)]
    assert [e["direction"] for _, e in _run(m, there_and_back)] == ["right_to_left"]
    assert m.wires()[0]["crossings"] == {"left_to_right": 0, "right_to_left": 1}


def test_a_bearing_tripwire_counts_yaw_crossing_it_but_not_its_opposite():
    m = ZoneMonitor([], [_wire(yaw_deg=180.0)])
    across_seam = [[T(1, y)] for y in (170, 175, -178, -175, -170)]
    assert [e["direction"] for _, e in _run(m, across_seam)] == ["left_to_right"]
    m2 = ZoneMonitor([], [_wire(yaw_deg=180.0)])
    across_front = [[T(1, y)] for y in (-10, -5, 5, 10, 15)]
    assert _run(m2, across_front) == []


@pytest.mark.parametrize(
    "data, message",
    [
        ({"zones": [{"name": "a"}]}, "either yaw_deg"),
        ({"zones": [{"name": "a", "yaw_deg": [0, 10], "polygon_m": [[0, 0], [1, 0], [0, 1]]}]}, "either yaw_deg"),
        ({"zones": [{"name": "a b", "yaw_deg": [0, 10]}]}, "letters, digits"),
        ({"zones": [{"name": "a", "yaw_deg": [0, 10]}, {"name": "a", "yaw_deg": [20, 30]}]}, "unique"),
        ({"zones": [{"name": "a", "yaw_deg": [0, 10], "pitch_deg": [10, -10]}]}, "low, high"),
        ({"zones": [{"name": "a", "yaw_deg": [0, 400]}]}, "within"),
        ({"zones": [{"name": "a", "yaw_deg": [10, 10]}]}, "empty"),
        ({"privacy": {"color": [300, 0, 0]}}, "privacy.color"),
        ({"privacy": {"sectors": [{"yaw_deg": [5, 5]}]}}, "empty"),
        ({"mount": {"height_m": 1}, "zones": [{"name": "a", "polygon_m": [[0, 0], [1, 0]]}]}, "3 corners"),
        ({"tripwires": [{"name": "t", "yaw_deg": 10, "from_m": [0, 0], "to_m": [1, 1]}]}, "either from_m"),
        ({"mount": {"height_m": 1}, "tripwires": [{"name": "t", "from_m": [0, 0], "to_m": [0, 0]}]}, "two different"),
        ({"tripwires": [{"name": "t", "from_m": [0, 0], "to_m": [1, 0]}]}, "mount.height_m"),
        ({"tripwires": [{"name": "t", "yaw_deg": 10, "direction": "up"}]}, "direction"),
    ],
)
def test_bad_zone_and_tripwire_config_is_a_clear_error(data, message):
    with pytest.raises(ConfigError, match=message):
        parse_config(data)


def test_a_track_coasting_unseen_is_not_counted_but_keeps_its_stay():
    m = ZoneMonitor([ZoneConfig(name="desk", yaw_deg=(-10.0, 10.0), inertia=1)], [])
    assert [e["type"] for e in m.update([T(7, 0.0)], 0.0, {7})] == ["zone_enter"]
    (zone,) = m.occupancy(0.0)
    assert zone["count"] == 1 and zone["people"] == [{"id": 7, "dwell_s": 0.0}]
    # frame 2: the tracker still holds track 7 but does not show it
    assert m.update([], 1.0, {7}) == []
    (zone,) = m.occupancy(1.0)
    assert zone["count"] == 0 and zone["people"] == []
    # frame 3: shown again: counted, no second entry, the dwell runs from the first entry
    back = T(7, 0.0)
    assert m.update([back], 2.0, {7}) == []
    (zone,) = m.occupancy(2.0)
    assert zone["count"] == 1 and zone["people"] == [{"id": 7, "dwell_s": 2.0}]
    assert back.zones == {"desk": pytest.approx(2.0)}
