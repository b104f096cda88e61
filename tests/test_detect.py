import cv2
import numpy as np
import pytest

from appliance.camera.synthetic import SyntheticSource
from appliance.config import ApplianceConfig
from appliance.vision.detect import BandDetector, SectionedDetector, build_detector
from appliance.vision.motion import MotionDetector


class RedBlobBackend:
    """A stand-in detector that finds pure red rectangles in each section image."""

    name = "red"
    fixed_input_size = None

    def __init__(self):
        self.calls = 0

    def infer(self, images, intra_threads):
        self.calls += 1
        out = []
        for img in images:
            mask = ((img[..., 2] > 200) & (img[..., 1] < 50) & (img[..., 0] < 50)).astype(np.uint8)
            n, _, stats, _ = cv2.connectedComponentsWithStats(mask)
            out.append(np.array([[*stats[i, :4], 0.9] for i in range(1, n)], float).reshape(-1, 5))
        return out


def frame_with_red(boxes, w=1280, h=720):
    img = np.full((h, w, 3), 90, np.uint8)
    for x, y, bw, bh in boxes:
        for shift in (-w, 0):  # the part beyond the seam continues at x = 0
            x0, x1 = max(0, int(x + shift)), min(w, int(x + shift + bw))
            if x1 > x0:
                img[y : y + bh, x0:x1] = (0, 0, 255)
    return img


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
    assert dets.sections.tolist() == [2]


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
