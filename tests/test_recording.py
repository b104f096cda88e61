"""``appliance record`` writes MCAP with Foxglove's schemas; ``--source run.mcap`` replays it through the pipeline."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from appliance.camera.mcap_source import IMAGE_TOPIC, McapSource, compressed_image_data
from appliance.camera.sources import open_source
from appliance.cli import main
from appliance.errors import SourceError
from appliance.pipeline.recording import ImageRate, box_outlines, direction, person_position

CONFIG = """
[source]
uri = "synthetic"
[detector]
backend = "motion"
[reid]
enabled = false
[mount]
height_m = 1.2
"""

TOPICS = {
    "/panorama": ("protobuf", "foxglove.CompressedImage"),
    "/panorama/annotations": ("protobuf", "foxglove.ImageAnnotations"),
    "/people": ("protobuf", "foxglove.SceneUpdate"),
    "/tf": ("protobuf", "foxglove.FrameTransforms"),
    "/tracks": ("json", "appliance.Tracks"),
    "/appliance/detections": ("json", "appliance.TrackerInputs"),
}


def _config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    return cfg


def _record(tmp_path, frames: int, *extra: str) -> tuple:
    out = tmp_path / "run.mcap"
    rc = main(
        ["record", "--config", str(_config(tmp_path)), "--source", "synthetic", "--output", str(out), "--max-frames", str(frames), *extra]
    )
    assert rc == 0
    return out


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(c.topic, s.name if s else None, m) for s, c, m in reader.iter_messages(log_time_order=True)]
    return summary, msgs


def test_record_writes_the_channels_with_foxglove_schemas(tmp_path, capsys):
    out = _record(tmp_path, 30, "--image-hz", "5")
    assert "30 frames, 10 pictures" in capsys.readouterr().out
    summary, msgs = _messages(out)
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(TOPICS)
    for topic, (encoding, schema) in TOPICS.items():
        c = channels[topic]
        assert c.message_encoding == encoding
        assert summary.schemas[c.schema_id].name == schema
    counts = {t: summary.statistics.channel_message_counts[channels[t].id] for t in TOPICS}
    assert counts == {"/panorama": 10, "/panorama/annotations": 30, "/people": 30, "/tf": 30, "/tracks": 30, "/appliance/detections": 30}
    # every message is stamped with its frame's capture time (the synthetic scene: 15 fps from 0)
    tracks = [(m.log_time, json.loads(m.data)) for t, _, m in msgs if t == "/tracks"]
    for log_time, body in tracks:
        assert abs(log_time / 1e9 - body["timestamp"]) < 1e-6
        assert body["frame"] + 1 == body["seq"] and isinstance(body["events"], list)
    assert [b["frame"] for _, b in tracks] == list(range(30))
    assert any(b["tracks"] for _, b in tracks) and any(e["type"] == "new" for _, b in tracks for e in b["events"])
    assert any(t["ground"] is not None for _, b in tracks for t in b["tracks"])
    # the pictures at 5 Hz of frame time: every third frame
    times = [m.log_time for t, _, m in msgs if t == IMAGE_TOPIC]
    assert np.allclose(np.diff(times) / 1e9, 0.2, atol=1e-3)


def test_the_pictures_decode_with_the_schemas_own_field_numbers(tmp_path):
    """The replay's protobuf reading agrees with foxglove.CompressedImage's descriptor in the file."""
    from google.protobuf import descriptor_pb2

    out = _record(tmp_path, 3, "--image-hz", "0")
    summary, msgs = _messages(out)
    schema = next(summary.schemas[c.schema_id] for c in summary.channels.values() if c.topic == IMAGE_TOPIC)
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    msg = next(m for f in fds.file for m in f.message_type if m.name == "CompressedImage")
    numbers = {f.name: f.number for f in msg.field}
    assert (numbers["data"], numbers["format"]) == (2, 3)
    data, fmt = compressed_image_data(next(m for t, _, m in msgs if t == IMAGE_TOPIC).data)
    assert fmt == "jpeg"
    assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).shape == (720, 1280, 3)


def _decoder(summary, topic: str, name: str):
    """A protobuf class for ``topic``'s messages built from the schema in the file (no generated code)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = next(summary.schemas[c.schema_id] for c in summary.channels.values() if c.topic == topic)
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_the_camera_frame_sits_in_the_world_at_the_mount_height(tmp_path):
    out = _record(tmp_path, 3, "--image-hz", "0")
    summary, msgs = _messages(out)
    FrameTransforms = _decoder(summary, "/tf", "foxglove.FrameTransforms")
    first = FrameTransforms.FromString(next(m for t, _, m in msgs if t == "/tf").data).transforms
    assert len(first) == 1
    tf = first[0]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "camera")
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == pytest.approx((0.0, 0.0, 1.2))
    assert (tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w) == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-9)


def test_a_camera_turned_right_is_a_negative_yaw_in_the_world_frame():
    """REP-103: z up, yaw counter-clockwise; the appliance's yaw +90 (to the right) is -90 about z."""
    from scipy.spatial.transform import Rotation

    from appliance.pipeline.recording import camera_pose

    at, q = camera_pose({"yaw": 90.0, "pitch": 0.0, "roll": 0.0, "x_m": 2.0, "y_m": -1.0}, None)
    assert Rotation.from_quat(q).as_euler("ZYX", degrees=True) == pytest.approx((-90.0, 0.0, 0.0), abs=1e-6)
    assert at == pytest.approx((2.0, -1.0, 0.0))
    _, q = camera_pose({"yaw": 0.0, "pitch": 20.0, "roll": 0.0}, 1.5)  # looking up: nose up is a negative pitch about y
    assert Rotation.from_quat(q).as_euler("ZYX", degrees=True) == pytest.approx((0.0, -20.0, 0.0), abs=1e-6)


def _track_rows(tmp_path, source: str, name: str, *extra: str) -> list[str]:
    out = tmp_path / name
    assert main(["track", "--config", str(_config(tmp_path)), "--source", source, "--output", str(out), "--max-frames", "40", *extra]) == 0
    return out.read_text().splitlines()


def test_a_lossless_recording_replays_to_the_same_tracks(tmp_path):
    """PNG pictures: the replay's frames are the live run's pixels at its times, so detecting on them again gives
    the tracks byte for byte (the recorded detections replay to them whatever the pictures: test_replay.py)."""
    rec = _record(tmp_path, 40, "--image-hz", "0", "--image-format", "png")
    src = open_source(str(rec))
    assert isinstance(src, McapSource) and src.frame_count == 40 and abs(src.fps - 15.0) < 0.01
    frames = list(src)
    assert [f.index for f in frames] == list(range(40))
    assert np.allclose([f.timestamp for f in frames], np.arange(40) / 15.0, atol=1e-6)
    live = _track_rows(tmp_path, "synthetic", "live.txt")
    replay = _track_rows(tmp_path, str(rec), "replay.txt", "--redetect")
    assert live and replay == live


def test_paced_replay_keeps_the_recorded_times(tmp_path):
    import time

    rec = _record(tmp_path, 6, "--image-hz", "0")
    start = time.monotonic()
    frames = list(McapSource(rec, paced=True))
    assert len(frames) == 6 and time.monotonic() - start >= 5 / 15.0 - 0.01


def test_a_file_that_is_not_a_recording_is_a_source_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(SourceError, match="bad.mcap"):
        McapSource(bad)
    with pytest.raises(SourceError, match="no such file"):
        McapSource(tmp_path / "none.mcap")


def test_image_rate_follows_frame_time_and_starts_again_when_it_goes_back():
    rate = ImageRate(5.0)
    due = [t for t in np.arange(60) / 30.0 if rate.due(float(t))]
    assert len(due) == 10 and np.allclose(np.diff(due), 0.2, atol=1e-6)
    assert rate.due(0.0)  # a file that starts over
    every = ImageRate(0.0)
    assert all(every.due(t / 30.0) for t in range(5))


def test_scene_positions_and_seam_boxes():
    assert np.allclose(direction(0, 0), (1, 0, 0)) and np.allclose(direction(90, 0), (0, -1, 0))
    on_floor = person_position({"ground": {"x_m": 2.0, "y_m": -1.0}, "yaw": 0, "pitch": 0}, 1.2)
    assert np.allclose(on_floor, (2.0, -1.0, -1.2 + 0.85))
    assert np.allclose(person_position({"ground": None, "yaw": -90.0, "pitch": 0.0}, None), (0, 3.0, 0), atol=1e-9)
    parts = box_outlines([1270.0, 10.0, 20.0, 30.0], 1280)
    assert [(p[0][0], p[1][0]) for p in parts] == [(1270.0, 1280), (0.0, 10.0)]


def test_the_daemon_replays_a_recording_as_its_source(tmp_path):
    from service_helpers import fast_config, wait_for

    from appliance.pipeline import Pipeline
    from appliance.service.loop import Service
    from appliance.vision.motion import MotionDetector

    rec = _record(tmp_path, 20, "--image-hz", "0")
    cfg = fast_config(source={"uri": str(rec), "paced": True, "loop": True})
    svc = Service(cfg, pipeline=Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None))
    svc.start()
    try:
        assert svc.source_name == str(rec)
        assert wait_for(lambda: svc.stats().frames_processed >= 25, timeout=20)  # past the end: it starts over
        assert svc.stats().runs >= 2 and svc.stats().source_nominal_fps == pytest.approx(15.0, abs=0.01)
    finally:
        svc.stop()
