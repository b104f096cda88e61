"""pipeline.message_log: the daemon's WebSocket message per frame as JSON lines (``appliance track --jsonl``)."""

from __future__ import annotations

import json
from types import SimpleNamespace

from appliance.camera.synthetic import SyntheticSource
from appliance.config import ApplianceConfig, with_overrides
from appliance.pipeline import Pipeline
from appliance.pipeline.message_log import alive_ids, frame_message, message_log
from appliance.pipeline.messages import FrameMessages
from appliance.service.api.schemas import TracksOut


def motion_config() -> ApplianceConfig:
    return with_overrides(ApplianceConfig(), detector={"backend": "motion"}, reid={"enabled": False})


def test_each_frame_is_one_line_the_same_as_the_message_built_apart(tmp_path):
    cfg = motion_config()
    path = tmp_path / "sub" / "m.jsonl"
    pipe, twin = Pipeline(cfg, fps=15.0), FrameMessages(cfg)
    expected = []
    try:
        with message_log(cfg, path) as write:
            for frame in SyntheticSource(frames=40):
                result = pipe.process(frame.image, frame.index, frame.timestamp)
                write(result, pipe)
                expected.append(frame_message(twin, result, alive_ids(pipe)))
    finally:
        pipe.close()
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(lines) == 40 and [m["frame"] for m in lines] == list(range(40)) and [m["seq"] for m in lines] == list(range(1, 41))
    assert lines == json.loads(json.dumps(expected))
    for m in lines:
        TracksOut.model_validate(m)
        assert all(e["frame"] == m["frame"] for e in m["events"])
    assert any(e["type"] == "new" for m in lines for e in m["events"])  # the walkers are found


def test_the_alive_ids_are_the_trackers_or_none():
    assert alive_ids(SimpleNamespace(tracker=None)) == set()  # type: ignore[arg-type]
    tracker = SimpleNamespace(tracks=[SimpleNamespace(track_id=3), SimpleNamespace(track_id=8)])
    assert alive_ids(SimpleNamespace(tracker=tracker)) == {3, 8}  # type: ignore[arg-type]


def test_without_a_path_the_log_does_nothing(tmp_path):
    with message_log(motion_config(), None) as write:
        write(None, None)  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []
