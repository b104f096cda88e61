"""Real footage with nobody beyond the band: the meeting clip as filmed (a static camera at head height, every person
within the band) gives no track beyond the band with "below" as configured by default (the person rules, the second
look, n_init_views 5, 8 tiles per call). Without the rules and with one hit enough, the same frames do give one:
the legs of the man who comes close to the camera at the end of the clip (tools/beyond_band_check.py measures the
whole clip)."""

from __future__ import annotations

import cv2
import pytest

from appliance.config import ApplianceConfig, with_overrides
from appliance.pipeline import Pipeline

FIRST, LAST = 380, 449  # the clip's end, where the man stands close to the camera


def beyond_band(cfg: ApplianceConfig, clip) -> tuple[list[tuple[int, int, float]], int]:
    """(frame, track id, pitch) of every published track centred beyond the band's edge, and the tracks within it."""
    pipe = Pipeline(cfg, fps=29.97)
    cap = cv2.VideoCapture(str(clip))
    cap.set(cv2.CAP_PROP_POS_FRAMES, FIRST)
    edge = cfg.detection.band.pitch_top
    out, within = [], 0
    try:
        for k in range(LAST - FIRST):
            ok, image = cap.read()
            assert ok, f"the clip ended at frame {FIRST + k}"
            for t in pipe.process(image, k, k / 29.97).tracks:
                if abs(t.pitch) > edge:
                    out.append((FIRST + k, t.id, round(t.pitch, 1)))
                else:
                    within += 1
    finally:
        cap.release()
        pipe.close()
    return out, within


@pytest.fixture
def below(yolox_path) -> ApplianceConfig:
    return with_overrides(ApplianceConfig(), models_dir=str(yolox_path.parent), detection={"coverage": "below"})


def test_no_track_beyond_the_band_where_nobody_is(below, meeting_clip):
    false, within = beyond_band(below, meeting_clip)
    assert false == []
    assert within > 3 * (LAST - FIRST)  # the people within the band are tracked meanwhile


def test_without_the_rules_the_same_frames_give_a_ghost(below, meeting_clip):
    loose = with_overrides(below, detection={"rules": {"enabled": False}}, tracker={"n_init_views": 1})
    false, _ = beyond_band(loose, meeting_clip)
    assert false, "the scene no longer holds what the rules are there to drop: this test cannot fail any more"
