import cv2
import numpy as np
import pytest
from track_helpers import params

from appliance.config import ApplianceConfig
from appliance.evaluation.simulate import Scenario, SimulatedDetector, person
from appliance.pipeline import Pipeline, build_tracker, config_for_mode


def test_unambiguous_matches_are_not_embedded():
    t = np.arange(60) / 30.0
    sc = Scenario("one", [person(20 * t, frames=60), person(-120 + 0 * t, frames=60)], 60)
    dets = SimulatedDetector(miss_rate=0.0, jitter=0.01, false_positives=0.0).run(sc)
    tr = build_tracker(params(reid_refresh_frames=10), 1280.0)
    embedded = []
    for fd in dets:
        tr.predict()
        need = tr.needs_embedding(fd.boxes)
        embedded.append(int(need.sum()))
        feats = fd.features.copy()
        feats[~need] = np.nan
        tr.update(fd.boxes, fd.scores, feats)
    assert embedded[:3] == [2, 2, 2]  # tentative tracks: everything is embedded
    assert sum(embedded[10:]) <= 2 * (50 // 10 + 1)  # then only the refresh every 10 frames
    assert [t.track_id for t in tr.output_tracks()] == [1, 2]


def test_crop_cap_takes_the_most_ambiguous():
    tr = build_tracker(params(), 1280.0)
    boxes = np.array([[100, 300, 30, 90], [112, 300, 30, 90], [600, 300, 30, 90], [900, 300, 30, 90]], float)
    for _ in range(4):
        tr.predict()
        tr.update(boxes, np.full(4, 0.9), np.eye(4, 8, dtype=np.float32))
    tr.predict()
    need = tr.needs_embedding(boxes, limit=2)
    assert need.tolist() == [True, True, False, False]  # the two overlapping people


def read_frames(path, start, stop):
    cap = cv2.VideoCapture(str(path))
    frames = []
    i = 0
    while i < stop:
        ok, f = cap.read()
        if not ok:
            break
        if i >= start:
            frames.append((i, f))
        i += 1
    return frames


@pytest.fixture(scope="module")
def crossing_frames():
    from conftest import need_shared

    need_shared("models/yolox_nano_416.onnx")
    need_shared("models/person-reidentification-retail-0288.onnx")
    return read_frames(need_shared("media/app360_meeting.mp4"), 330, 430)


def seam_person_ids(results, width=1280):
    """IDs of tracks of standing people (taller than 70 px) within 40 px of the seam, per frame."""
    ids = []
    for r in results:
        for t in r.tracks:
            x, _, w, h = t.box
            if h > 70 and (x + w > width - 40 or x < 40):
                ids.append(t.id)
    return ids


def test_real_seam_crossing_keeps_one_id(crossing_frames):
    """The woman who walks across the seam near frame 378 of the meeting clip keeps her ID."""
    pipe = Pipeline(config_for_mode(ApplianceConfig(), "proposed"))
    results = [pipe.process(f, i, i / 30.0) for i, f in crossing_frames]
    pipe.close()
    ids = seam_person_ids(results)
    assert len(ids) > 40, "nobody was tracked at the seam"
    values, counts = np.unique(ids, return_counts=True)
    assert counts.max() >= 0.95 * len(ids), f"IDs at the seam: {dict(zip(values, counts))}"
    # she is on both sides of the seam under that one ID
    main = values[np.argmax(counts)]
    xs = [t.box[0] + t.box[2] / 2 for r in results for t in r.tracks if t.id == main]
    xs = np.mod(xs, 1280)
    assert xs.min() < 100 and xs.max() > 1180
    # and the pipeline reports what it did
    assert all(r.times.detect_ms > 0 for r in results)
    assert sum(r.times.crops for r in results) < sum(len(r.detections) for r in results)


def test_baseline_loses_her_at_the_seam(crossing_frames):
    pipe = Pipeline(config_for_mode(ApplianceConfig(), "baseline"))
    results = [pipe.process(f, i, i / 30.0) for i, f in crossing_frames]
    pipe.close()
    ids = seam_person_ids(results)
    assert len(set(ids)) != 1 or len(ids) < 40


def test_last_seen_is_the_source_index_of_the_last_detection():
    """One record of when a track was last seen (the track's), in source frame indices across skipped and coasted frames."""
    from appliance.config import ApplianceConfig, with_overrides
    from appliance.vision.detections import Detections, StageTimes

    box = np.array([[600.0, 300.0, 40.0, 110.0]])

    class OneBox:
        mode, is_fallback, description, tiles_per_frame, timing = "proposed", False, "one box", 1, StageTimes()

        def detect(self, frame):
            return Detections(box.copy(), np.array([0.9]), np.array([0]))

        def close(self):
            pass

    cfg = with_overrides(ApplianceConfig(), reid={"enabled": False})
    pipe = Pipeline(cfg, detector=OneBox(), embedder=None)
    image = np.zeros((720, 1280, 3), np.uint8)
    for index in (0, 2, 4, 6):  # the loop skipped every other camera frame
        result = pipe.process(image, index, index / 30)
    assert [t.last_seen for t in result.tracks] == [6]
    result = pipe.process(image, 8, 8 / 30, detect=False)  # coasted: not seen again
    (track,) = pipe.tracker.tracks
    assert [t.last_seen for t in result.tracks] == [6] and track.last_seen == 6
