import numpy as np
import pytest

from appliance.camera.synthetic import SyntheticSource
from appliance.config import ApplianceConfig
from appliance.devkit.blobs import RedBlobBackend, frame_with_red
from appliance.vision.detect import BandDetector, SectionedDetector
from appliance.vision.detections import TileSelecting
from appliance.vision.factory import build_detector
from appliance.vision.motion import MotionDetector


@pytest.fixture
def cfg():
    return ApplianceConfig()


@pytest.mark.parametrize("strategy", ["batch", "threads", "sequential"])
def test_seam_straddling_person_is_one_box(cfg, strategy):
    det = SectionedDetector(RedBlobBackend(), cfg.detection, cfg.detector, strategy, 2)
    # a person from x = 1250 across the seam to x = 1300 (i.e. 20 px after it), and one in the middle
    dets = det.detect(frame_with_red([(1250, 300, 50, 150), (600, 320, 40, 120)]))
    assert len(dets) == 2
    order = np.argsort(dets.boxes[:, 0])
    middle, seam = dets.boxes[order]
    np.testing.assert_allclose(middle, [600, 320, 40, 120], atol=4)
    np.testing.assert_allclose(seam, [1250, 300, 50, 150], atol=4)
    assert seam[0] + seam[2] > 1280  # written across the seam
    det.close()


def test_only_middle_parts_are_kept(cfg):
    """Every section sees the box at 600 px only where it lies inside it; one section keeps it."""
    det = SectionedDetector(RedBlobBackend(), cfg.detection, cfg.detector, "sequential", 1)
    dets = det.detect(frame_with_red([(600, 320, 40, 120)]))
    # center x = 620 lies in the middle part of section 2 (keep 533..746 in input px)
    assert dets.tiles.tolist() == [2]


@pytest.mark.parametrize("strategy", ["batch", "threads", "sequential"])
def test_a_call_on_some_sections_runs_the_model_on_those_only(cfg, strategy):
    """Keep middles at 1280 px: section k keeps 213.3k + 106.7 .. 213.3k + 320 (section 5 wraps the seam)."""
    backend = RedBlobBackend()
    det = SectionedDetector(backend, cfg.detection, cfg.detector, strategy, 2)
    people = [(600, 320, 40, 120), (1000, 320, 40, 120), (530, 300, 40, 120), (1250, 300, 50, 150)]
    frame = frame_with_red(people)
    everyone = det.detect(frame)
    assert len(everyone) == 4 and backend.images == 6
    backend.images = 0
    dets = det.detect(frame, tiles=[4, 2])
    assert backend.images == 2
    # 620 (section 2's), 1020 (4's), 550 (2's; section 1 is skipped but 2 has it); the seam person is 5's and 0's
    np.testing.assert_allclose(np.sort(dets.boxes[:, 0]), [530, 600, 1000], atol=4)
    assert sorted(dets.tiles.tolist()) == [2, 2, 4]
    # section 1 alone looks after 266.7..586.7 (its own middle and the near parts of 0 and 2): 550, not 620
    dets = det.detect(frame, tiles=[1])
    np.testing.assert_allclose(dets.boxes[:, 0], [530], atol=4)
    assert dets.tiles.tolist() == [1]
    with pytest.raises(ValueError, match="among the 6 sections"):
        det.detect(frame, tiles=[6])
    with pytest.raises(ValueError, match="among the 6 sections"):
        det.detect(frame, tiles=[])
    assert isinstance(det, TileSelecting) and not isinstance(BandDetector(backend, cfg.detection, cfg.detector, 1), TileSelecting)
    det.close()


def test_person_on_section_border_not_duplicated(cfg):
    # center exactly at a middle-part border (x = 1280 * 5 / 12 = 533.3)
    det = SectionedDetector(RedBlobBackend(), cfg.detection, cfg.detector, "threads", 2)
    dets = det.detect(frame_with_red([(513, 300, 41, 120)]))
    assert len(dets) == 1


@pytest.mark.parametrize("w,h", [(1280, 720), (1920, 960), (3840, 1920)])
def test_any_frame_size(cfg, w, h):
    det = SectionedDetector(RedBlobBackend(), cfg.detection, cfg.detector, "batch", 1)
    s = w / 1280
    dets = det.detect(frame_with_red([(int(1250 * s), int(300 * s), int(50 * s), int(150 * s))], w, h))
    assert len(dets) == 1
    np.testing.assert_allclose(dets.boxes[0], [1250 * s, 300 * s, 50 * s, 150 * s], atol=4 * s)


def test_baseline_maps_back(cfg):
    det = BandDetector(RedBlobBackend(), cfg.detection, cfg.detector, 1)
    dets = det.detect(frame_with_red([(600, 320, 40, 120)]))
    assert len(dets) == 1
    np.testing.assert_allclose(dets.boxes[0], [600, 320, 40, 120], atol=5)


def test_proposed_finds_more_people_than_baseline(cfg, yolox_path, meeting_frames):
    """The paper's finding on the meeting clip: the whole band misses most people."""
    proposed = build_detector(cfg, "proposed")
    baseline = build_detector(cfg, "baseline")
    p = [len(proposed.detect(f)) for f in meeting_frames]
    b = [len(baseline.detect(f)) for f in meeting_frames]
    proposed.close()
    assert np.mean(p) >= 3.0  # four people are in the room
    assert np.mean(b) <= np.mean(p) / 2
    assert all(pp >= bb for pp, bb in zip(p, b))


def test_strategies_agree_on_real_model(cfg, yolox_path, meeting_frames):
    base = build_detector(cfg)
    results = {}
    for strategy in ("batch", "threads", "sequential"):
        d = SectionedDetector(base.backend, cfg.detection, cfg.detector, strategy, 2)
        results[strategy] = d.detect(meeting_frames[3])
        d.close()
    for other in ("threads", "sequential"):
        assert len(results[other]) == len(results["batch"])
        np.testing.assert_allclose(np.sort(results[other].boxes, axis=0), np.sort(results["batch"].boxes, axis=0), atol=0.5)


def test_motion_fallback_sees_the_synthetic_walkers(cfg):
    det = MotionDetector(cfg.detection)
    src = SyntheticSource(frames=40)
    counts = [len(det.detect(f.image)) for f in src]
    # after the background model settles, all four walkers are seen
    assert np.median(counts[20:]) == 4


def test_motion_fallback_joins_a_blob_on_the_seam(cfg):
    det = MotionDetector(cfg.detection)
    bg = np.full((720, 1280, 3), 120, np.uint8)
    for _ in range(30):
        det.detect(bg)
    fg = bg.copy()
    fg[300:450, 1250:] = 20
    fg[300:450, :30] = 20
    dets = det.detect(fg)
    assert len(dets) == 1
    x, y, w, h = dets.boxes[0]
    assert 1240 <= x <= 1256 and 55 <= w <= 75 and x + w > 1280
