"""A recording's tracker inputs (``/appliance/detections``) replay the live run's tracks exactly.

``appliance record`` keeps, per processed frame, what the tracker was given; ``appliance track --source
run.mcap`` makes those updates again instead of detecting on the decoded JPEGs, so the replay's tracks are
the live run's whatever the pictures' format and rate. A recording without the channel (or ``--redetect``)
is replayed by detecting on its pictures, as before.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from service_helpers import fast_config

from appliance.camera.mcap_source import DETECTIONS_TOPIC, McapSource
from appliance.camera.synthetic import SyntheticSource
from appliance.cli import main
from appliance.config import with_overrides
from appliance.evaluation.metrics import evaluate
from appliance.pipeline import Pipeline, TrackedFrame
from appliance.pipeline.recording import Replayer, decode_record, encode_picture, frame_record, open_recording, replay_pipeline
from appliance.rotation import ypr_to_matrix
from appliance.vision.motion import MotionDetector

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


def _config(tmp_path, extra: str = "") -> str:
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG + extra)
    return str(cfg)


def _cli(*argv: str) -> None:
    assert main(list(argv)) == 0


def _track(tmp_path, cfg: str, source: str, name: str, *extra: str) -> list[str]:
    out = tmp_path / name
    _cli("track", "--config", cfg, "--source", source, "--output", str(out), "--max-frames", "60", *extra)
    return out.read_text().splitlines()


def test_appliance_track_replays_a_recording_to_the_live_runs_tracks(tmp_path, capsys):
    """The defaults: 5 pictures a second, JPEG 90. The replay gives every live frame (not only those with a
    picture), the same ids and boxes (MOTA 100 against the live run) and the same messages (ground included)."""
    cfg = _config(tmp_path)
    rec = tmp_path / "run.mcap"
    _cli("record", "--config", cfg, "--source", "synthetic", "--output", str(rec), "--max-frames", "60")
    assert "60 records" in capsys.readouterr().out
    live = _track(tmp_path, cfg, "synthetic", "live.txt")
    replay = _track(tmp_path, cfg, str(rec), "replay.txt", "--jsonl", str(tmp_path / "replay.jsonl"))
    assert "detections replayed (60 frames" in capsys.readouterr().out
    assert len(live) > 60 and replay == live
    m = evaluate([("replay", tmp_path / "live.txt", tmp_path / "replay.txt")])["Total"]
    assert (m["MOTA"], m["IDF1"], m["IDSW"], m["FN"], m["FP"]) == (100.0, 100.0, 0, 0, 0)
    with open(rec, "rb") as f:
        recorded = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages(topics=["/tracks"])]
    replayed = [json.loads(line) for line in (tmp_path / "replay.jsonl").read_text().splitlines()]
    assert replayed == recorded  # tracks, world bearings, ground, events, the camera block


def test_an_old_recording_and_redetect_detect_on_the_pictures(tmp_path, capsys):
    """Without the channel (``record.detections = false``, as every recording before it) the replay detects on the
    pictures, one frame per picture; ``--redetect`` does the same with a recording that has the channel."""
    old, new = tmp_path / "old.mcap", tmp_path / "new.mcap"
    without = _config(tmp_path, "[record]\ndetections = false\n")
    _cli("record", "--config", without, "--source", "synthetic", "--output", str(old), "--max-frames", "60")
    cfg = _config(tmp_path)
    _cli("record", "--config", cfg, "--source", "synthetic", "--output", str(new), "--max-frames", "60")
    with open(old, "rb") as f:
        assert DETECTIONS_TOPIC not in {c.topic for c in make_reader(f).get_summary().channels.values()}
    src = McapSource(old, replay_inputs=True)
    assert not src.has_inputs and not src.replaying_inputs and src.frame_count == 20
    capsys.readouterr()
    from_old = _track(tmp_path, cfg, str(old), "old.txt")
    assert "replayed" not in capsys.readouterr().out
    redetected = _track(tmp_path, cfg, str(new), "redetect.txt", "--redetect")
    assert "replayed" not in capsys.readouterr().out
    assert from_old and redetected == from_old  # the same pictures, detected again
    assert {int(r.split(",")[0]) for r in from_old} <= set(range(1, 21))  # 20 pictures: frames 1..20


class PatchEmbedder:
    """Re-id features from the pixels: the mean colour of a 4 x 4 grid over each box (48 values), so JPEG's
    changes to the pixels change them."""

    dim = 48

    def embed(self, image, boxes, cylinder=True, sphere=None) -> np.ndarray:
        h, w = image.shape[:2]
        out = np.zeros((len(boxes), self.dim), np.float32)
        for k, (x, y, bw, bh) in enumerate(np.asarray(boxes, dtype=np.float64)):
            xs = np.mod(np.linspace(x, x + bw, 5).astype(int), w)
            ys = np.clip(np.linspace(y, y + bh, 5).astype(int), 0, h - 1)
            cells = [image[ys[i] : max(ys[i + 1], ys[i] + 1), xs[j] : max(xs[j + 1], xs[j] + 1)] for i in range(4) for j in range(4)]
            out[k] = np.concatenate([c.reshape(-1, 3).mean(axis=0) if c.size else np.zeros(3) for c in cells]) / 255.0
        return out

    def close(self) -> None:
        pass


def _turning(i: int) -> np.ndarray:
    return ypr_to_matrix(0.4 * i, 0.3 * np.sin(i / 7), 0.0)  # a robot turning at 12 degrees a second, rocking a little


def _views(frame: TrackedFrame) -> list[dict]:
    return [t.as_dict() for t in frame.tracks]


def _replay(path, cfg) -> list[TrackedFrame]:
    src = McapSource(path, replay_inputs=True)
    assert src.replaying_inputs and src.fps == 15.0
    replayer = Replayer(replay_pipeline(cfg, src.fps))
    out = [replayer.step(f.image, decode_record(f.record)) for f in src]  # type: ignore[attr-defined]
    assert replayer.unmatched == 0
    return out


def test_re_id_embeddings_and_the_pushed_rotation_replay_exactly(tmp_path):
    """A turning camera (pushed headings) and re-id features: both are in the records, float32 embeddings byte for
    byte, so the replayed tracks equal the live ones at every frame (pictures: JPEG 50 at 2 Hz)."""
    cfg = fast_config(mount={"height_m": 1.2})
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=PatchEmbedder(), fps=15.0)  # type: ignore[arg-type]
    live, path = [], tmp_path / "run.mcap"
    with open_recording(path, 1.2, detections=True, fps=pipe.fps) as ch:
        for frame in SyntheticSource(640, 320, frames=75):
            r = pipe.process(frame.image, frame.index, frame.timestamp, external=_turning(frame.index))
            picture = encode_picture(frame.image, 50) if frame.index % 7 == 0 else None
            ch.log({"size": list(r.size), "tracks": []}, frame.timestamp, picture, frame=r)
            live.append(r)
    records = [frame_record(r) for r in live]
    assert any(r["update"]["features"] and r["update"]["features"]["rows"] for r in records)
    assert any(r["ego"]["source"] == "external" and r["ego"]["rotation"] != np.eye(3).ravel().tolist() for r in records)
    replayed = _replay(path, cfg)
    assert [f.index for f in replayed] == list(range(75))
    assert sum(len(f.tracks) for f in live) > 75
    for a, b in zip(live, replayed):
        assert _views(a) == _views(b), a.index
        np.testing.assert_array_equal(a.ego.orientation, b.ego.orientation)


def test_the_decoded_record_is_what_the_tracker_was_given():
    """Boxes and scores float64 through JSON's shortest round trip, embeddings float32 with NaN rows kept, the
    footprint and the sphere boxes."""
    from appliance.charts import SphereBoxes
    from appliance.pipeline.core import TrackerInputs
    from appliance.pipeline.ego import EgoMotion
    from appliance.tracking import Footprint
    from appliance.vision.detections import Detections

    rng = np.random.default_rng(3)
    boxes = rng.uniform(0, 1000, (3, 4))
    features = rng.normal(size=(3, 8)).astype(np.float32)
    features[1] = np.nan
    sphere = SphereBoxes(rng.normal(size=(3, 3)), rng.uniform(1, 30, (3, 2)))
    footprint = Footprint(np.array([True, True, False]), np.array([True, False, False]))
    inputs = TrackerInputs(Detections(boxes, np.array([0.9, 0.31, 0.5]), np.array([0, 7, 12]), sphere), features, footprint)
    ego = EgoMotion(ypr_to_matrix(0.1, 0.2, 0.3), ypr_to_matrix(10.0, 1.0, -2.0), "image", True, "", 3.0, 1.5, 0.25)
    frame = TrackedFrame(12, 0.8 + 1e-12, (1280, 640), [], inputs.detections, ego=ego, inputs=inputs, inputs_frame=12, position=(1.5, -2.0))
    rec = decode_record(json.loads(json.dumps(frame_record(frame))))
    assert (rec.index, rec.timestamp, rec.size, rec.step, rec.position, rec.update_frame) == (
        12,
        0.8 + 1e-12,
        (1280, 640),
        "detect",
        (1.5, -2.0),
        12,
    )
    assert rec.update is not None and rec.update.features is not None and rec.update.footprint is not None
    d = rec.update.detections
    assert d.boxes.tobytes() == boxes.tobytes() and d.scores.tolist() == [0.9, 0.31, 0.5] and d.tiles.tolist() == [0, 7, 12]
    assert d.sphere is not None and d.sphere.centres.tobytes() == sphere.centres.tobytes()
    np.testing.assert_array_equal(rec.update.features, features)  # NaN row in the same place
    assert rec.update.features.dtype == np.float32
    assert rec.update.footprint.seen.tolist() == [True, True, False] and rec.update.footprint.expected.tolist() == [True, False, False]
    assert rec.ego.rotation.tobytes() == ego.rotation.tobytes() and rec.ego.orientation.tobytes() == ego.orientation.tobytes()
    assert (rec.ego.source, rec.ego.reliable, rec.ego.uncertainty_deg) == ("image", True, 0.25)


@pytest.mark.parametrize("seed", [1, 2])
def test_the_async_path_replays_each_result_at_the_frame_it_was_applied(tmp_path, seed):
    """The daemon's loop: a job's result comes back 1-4 frames late, some too late to apply (dropped). The records
    say at which frame each result was applied; the replay makes it on its job's copy of the tracks and applies it
    there, so every frame's tracks are the live ones."""
    rng = np.random.default_rng(seed)
    cfg = with_overrides(fast_config(mount={"height_m": 1.2}), ego={"estimate": False})
    pipe = Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None, fps=15.0)
    live, path = [], tmp_path / "run.mcap"
    pending = None  # (frame at which its result is taken, the result)
    with open_recording(path, 1.2, detections=True, fps=pipe.fps) as ch:
        for frame in SyntheticSource(640, 320, frames=90):
            i = frame.index
            if pending is not None and i >= pending[0]:
                lag = i - pending[1].index
                applied = pipe.apply_detection(pending[1]) if lag <= 3 else pipe.detection_unused(pending[1])
                assert lag > 3 or applied == lag - 1
                pending = None
            r, job = pipe.track(frame.image, i, frame.timestamp, external=_turning(i), start_detection=pending is None)
            r.detected = r.inputs is not None  # as the daemon's loop marks a frame with a result applied
            if job is not None:
                pending = (i + int(rng.integers(1, 5)), pipe.run_detection(job))
            ch.log({"size": list(r.size), "tracks": []}, frame.timestamp, encode_picture(frame.image, 90) if i == 0 else None, frame=r)
            live.append(r)
    steps = [frame_record(r)["step"] for r in live]
    late = [r for r in live if r.inputs is not None]
    assert "job" in steps and "coast" in steps and "detect" not in steps and late
    assert all(r.inputs_frame is not None and r.inputs_frame < r.index for r in late)
    replayed = _replay(path, cfg)
    assert sum(len(f.tracks) for f in live) > 90
    for a, b in zip(live, replayed, strict=True):
        assert _views(a) == _views(b), a.index
        assert (a.detected, a.job_started) == (b.detected, b.job_started)


def test_the_meeting_clip_replays_to_the_live_runs_tracks(tmp_path, meeting_clip, yolox_path):
    """The real detector and re-id on the meeting clip at the default JPEG 90: the replay's rows are the live run's."""
    live, replay, rec = tmp_path / "live.txt", tmp_path / "replay.txt", tmp_path / "run.mcap"
    _cli("track", "--source", str(meeting_clip), "--output", str(live), "--max-frames", "20")
    _cli("record", "--source", str(meeting_clip), "--output", str(rec), "--max-frames", "20")
    _cli("track", "--source", str(rec), "--output", str(replay))
    assert live.read_text() and replay.read_text() == live.read_text()


def test_the_daemons_recording_replays_to_what_it_published(tmp_path, capsys):
    """`appliance serve` with record.path (async detection, the camera paced at 30 fps): the replay of its file gives
    the very /tracks messages the daemon published, frame by frame."""
    import time

    from service_helpers import synthetic_factory, wait_for

    from appliance.config import load_config
    from appliance.service.loop import Service

    rec = tmp_path / "daemon.mcap"
    cfg_path = _config(tmp_path, f'[record]\npath = "{rec}"\n')
    cfg = load_config(cfg_path)
    assert cfg.pipeline.detection == "async"
    svc = Service(cfg, synthetic_factory(fps=30.0), Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None))
    svc.start()
    try:
        assert wait_for(lambda: svc.figures.frames_processed >= 60, timeout=60)
    finally:
        svc.stop()
    time.sleep(0.2)
    with open(rec, "rb") as f:
        recorded = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages(topics=["/tracks"])]
    assert len(recorded) >= 60
    capsys.readouterr()
    out = tmp_path / "replay.txt"
    _cli("track", "--config", cfg_path, "--source", str(rec), "--output", str(out), "--jsonl", str(tmp_path / "replay.jsonl"))
    assert "detections replayed" in capsys.readouterr().out
    replayed = [json.loads(line) for line in (tmp_path / "replay.jsonl").read_text().splitlines()]
    assert any(m["tracks"] for m in recorded)
    assert [m["tracks"] for m in replayed] == [m["tracks"] for m in recorded]
