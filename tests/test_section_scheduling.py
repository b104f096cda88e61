"""Tiles scheduled where the people are: the pipeline detects some tiles per call and keeps every track."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from service_helpers import fast_config

from appliance import geometry
from appliance.config import with_overrides
from appliance.devkit.blobs import RedBlobBackend, frame_with_red
from appliance.errors import ConfigError
from appliance.pipeline import Pipeline
from appliance.vision.detect import SectionedDetector

FPS = 30.0
APPEARS = 60  # the frame the third person steps in


def people(i: int) -> dict[str, tuple[int, int, int, int]]:
    """A stands in section 1, B walks through sections 3, 4 and 5, C appears in the empty section 0 at frame 60."""
    out = {"A": (400, 320, 40, 120), "B": (780 + 3 * i, 300, 40, 130)}
    if i >= APPEARS:
        out["C"] = (180, 330, 40, 110)
    return out


def pipeline(per_call: int) -> tuple[Pipeline, RedBlobBackend]:
    cfg = with_overrides(fast_config(), ego={"estimate": False}, detection={"schedule": {"tiles_per_call": per_call}})
    backend = RedBlobBackend()
    return Pipeline(cfg, detector=SectionedDetector(backend, cfg.detection, cfg.detector, "sequential", 1), embedder=None, fps=FPS), backend


def ids_of(views, gt) -> dict[str, int]:
    out = {}
    for name, box in gt.items():
        boxes = np.array([v.box for v in views]).reshape(-1, 4)
        if len(boxes):
            iou = geometry.cylinder_iou(np.array([box]), boxes, 1280.0)[0]
            if iou.max() > 0.5:
                out[name] = views[int(iou.argmax())].id
    return out


def run(per_call: int, frames: int = 150, lag: int | None = None, loop_s: float | None = None):
    """Every frame through the pipeline: ``lag`` None detects on time (process); else a job every lag + 1 frames, applied lag frames late.

    ``loop_s``: frame timestamps start over every that many seconds (a file played in a loop)."""
    pipe, backend = pipeline(per_call)
    ids: dict[str, set[int]] = {}
    runs: dict[tuple[str, int], set[int]] = {}  # the ids of each person in each run
    first_c = None
    max_age = 0.0
    pending = None
    for i in range(frames):
        gt = people(i)
        img = frame_with_red(list(gt.values()))
        ts = i / FPS if loop_s is None else (i / FPS) % loop_s
        if lag is None:
            result = pipe.process(img, i, ts)
        else:
            if pending is not None and i - pending.index == lag:
                pipe.apply_detection(pending)
                pending = None
            result, job = pipe.track(img, i, ts, start_detection=pending is None)
            if job is not None:
                pending = pipe.run_detection(job)
        dets = result.detections.boxes if lag is None else (pipe.tracker.tracks and np.array([t.box(1280.0) for t in pipe.tracker.tracks]))
        if first_c is None and i >= APPEARS and dets is not None and len(dets):
            if geometry.cylinder_iou(np.array([gt["C"]]), np.asarray(dets).reshape(-1, 4), 1280.0).max() > 0.5:
                first_c = i
        for name, tid in ids_of(result.tracks, gt).items():
            ids.setdefault(name, set()).add(tid)
            runs.setdefault((name, result.run), set()).add(tid)
        if i >= 30:  # once the scan has gone round
            max_age = max(max_age, max(a for a in pipe.tile_ages() if a is not None))
    return pipe, backend, ids, first_c, max_age, runs


@pytest.mark.parametrize(("lag", "loop_s"), [(None, None), (1, None), (None, 1.5)])
def test_two_tiles_per_call_keep_every_id_and_find_a_newcomer_within_the_scan_period(lag, loop_s):
    pipe, backend, ids, first_c, max_age, runs = run(2, lag=lag, loop_s=loop_s)
    if loop_s is None:
        assert {k: len(v) for k, v in ids.items()} == {"A": 1, "B": 1, "C": 1}
    else:  # each start of the file is a new run: every track ends there, and each person has one id per run
        assert pipe.run == 1 + (150 - 1) // round(loop_s * FPS)
        per_run = {(name, r): tids for (name, r), tids in runs.items()}
        assert all(len(tids) == 1 for tids in per_run.values()), per_run
        assert {name for name, _ in per_run} == {"A", "B", "C"}
        assert all(len(ids[k]) == len([1 for name, _ in per_run if name == k]) for k in ids), "an id of one run is not another's"
    assert pipe.scheduler is not None and pipe.scheduler.per_call == 2
    scan_s = pipe.cfg.detection.schedule.scan_period_s
    call_frames = 1 if lag is None else lag + 1  # from a job's frame to the frame its result is applied at
    # a call on every frame, each on two sections, the model on those only (the last late one is never applied)
    assert backend.images == 2 * 150 and sum(pipe.scheduler.counts) == 2 * 150 - (0 if lag is None else 2)
    assert first_c is not None and (first_c - APPEARS) / FPS <= scan_s + call_frames / FPS + 1e-9
    assert 0.1 < max_age <= scan_s + call_frames / FPS + 1e-9
    counts = pipe.scheduler.counts
    # section 1 (A's, always occupied) is detected far more often than section 2 (nobody there, ever)
    assert counts[1] >= 2 * counts[2] > 0


def test_all_tiles_per_call_is_the_former_behaviour():
    pipe, backend, ids, first_c, max_age, _ = run(0)
    assert {k: len(v) for k, v in ids.items()} == {"A": 1, "B": 1, "C": 1}
    assert first_c == APPEARS and backend.images == 6 * 150
    assert pipe.scheduler is not None and pipe.scheduler.per_call == 6 and max_age == 0.0
    assert pipe.scheduler.counts == [150] * 6


def test_tiles_per_call_beyond_the_layout_is_refused():
    with pytest.raises(ConfigError, match="tiles_per_call"):
        with_overrides(fast_config(), detection={"schedule": {"tiles_per_call": 7}})


def test_the_old_name_sections_per_call_still_loads_with_a_warning(tmp_path, caplog):
    from appliance.config import load_config

    path = tmp_path / "old.toml"
    path.write_text("[detection]\nsections_per_call = 3\n")
    with caplog.at_level(logging.WARNING, logger="appliance.config"):
        cfg = load_config(path)
    assert cfg.detection.schedule.tiles_per_call == 3
    assert "detection.sections_per_call is deprecated, it is now detection.schedule.tiles_per_call" in caplog.text
    path.write_text("[detection]\nsections_per_call = 3\n[detection.schedule]\ntiles_per_call = 2\n")
    with pytest.raises(ConfigError, match="sections_per_call is the old name of schedule.tiles_per_call"):
        load_config(path)


def test_stats_show_each_sections_detection_age_and_count():
    from service_helpers import fast_service, synthetic_factory, wait_for

    cfg = fast_config(pipeline={"detection": "async"}, detection={"schedule": {"tiles_per_call": 3}})
    detector = SectionedDetector(RedBlobBackend(), cfg.detection, cfg.detector, "sequential", 1)
    svc = fast_service(cfg, detector=detector, factory=synthetic_factory(fps=30.0))
    svc.start()
    try:
        assert wait_for(lambda: svc.figures.frames_detected > 20, timeout=30)
        st = svc.stats().as_dict()
    finally:
        svc.stop()
    assert st["tiles_per_call"] == 3 and len(st["tile_age_s"]) == 6 == len(st["tile_detections"])
    assert all(a is not None and 0.0 <= a <= 1.0 for a in st["tile_age_s"]), st["tile_age_s"]
    # three sections per call: the counts add up to three per applied result, the empty sections take turns
    assert sum(st["tile_detections"]) % 3 == 0 and min(st["tile_detections"]) >= 1
    plain = fast_service(fast_config())  # the motion fallback has no sections
    assert plain.stats().as_dict()["tile_age_s"] == [] and plain.stats().as_dict()["tiles_per_call"] is None


def test_beyond_the_band_a_call_takes_eight_tiles_unless_told():
    from appliance.config import DetectionConfig

    assert DetectionConfig().tiles_per_call_for(6) == 6  # the band: every section, as the paper
    assert DetectionConfig(coverage="below").tiles_per_call_for(20) == 8
    assert DetectionConfig(coverage="sphere").tiles_per_call_for(34) == 8
    assert DetectionConfig(coverage="sphere", schedule={"tiles_per_call": 34}).tiles_per_call_for(34) == 34  # every tile, asked for
    assert DetectionConfig(coverage="below", schedule={"tiles_per_call": 3}).tiles_per_call_for(20) == 3
