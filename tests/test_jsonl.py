"""``appliance track --jsonl``: per frame the daemon's WebSocket message, so places can be checked on recorded footage."""

from __future__ import annotations

import json

from appliance.cli import main
from appliance.service.api.schemas import TracksOut

CONFIG = """
[source]
uri = "synthetic"
[detector]
backend = "motion"
[reid]
enabled = false
[mount]
height_m = 1.2
[[zones]]
name = "all"
yaw_deg = [-180, 180]
inertia = 1
[[tripwires]]
name = "back"
yaw_deg = 180
"""


def test_track_jsonl_writes_the_websocket_message_of_every_frame(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "m.jsonl"
    rc = main(
        [
            "track",
            "--config",
            str(cfg),
            "--source",
            "synthetic",
            "--max-frames",
            "90",
            "--output",
            str(tmp_path / "t.txt"),
            "--jsonl",
            str(out),
        ]
    )
    assert rc == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [m["frame"] for m in lines] == list(range(90))
    for m in lines:
        TracksOut.model_validate(m)  # the schema GET /tracks and the WebSocket document
        assert all(e["frame"] == m["frame"] for e in m["events"])
    placed = [t for m in lines for t in m["tracks"] if t["ground"] is not None]
    assert placed and all(t["ground"]["distance_m"] > 0 for t in placed)
    events = [e for m in lines for e in m["events"]]
    assert any(e["type"] == "zone_enter" and e["zone"] == "all" for e in events)
    # the synthetic scene's walkers cross the seam: the bearing tripwire at 180 counts them, each with a direction
    crossings = [e for e in events if e["type"] == "tripwire"]
    assert crossings and {e["direction"] for e in crossings} <= {"left_to_right", "right_to_left"}
    # a track in a zone carries its dwell, growing frame by frame
    dwell = [t["zones"]["all"] for m in lines for t in m["tracks"] if t["id"] == placed[-1]["id"] and "all" in t["zones"]]
    assert dwell == sorted(dwell) and dwell[-1] > 0
