"""camera.video_out: the command line's videos, written frame by frame at the first frame's size."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from appliance.camera.video_out import DEFAULT_FPS, VideoOut
from appliance.errors import SourceError


def frame(value: int, w: int = 64, h: int = 48) -> np.ndarray:
    return np.full((h, w, 3), value, np.uint8)


def test_frames_are_written_at_the_first_frames_size_into_a_new_folder(tmp_path):
    path = tmp_path / "deep" / "er" / "out.mp4"
    with VideoOut(path, 12.0) as video:
        assert not path.parent.exists()  # nothing before the first frame
        for v in (0, 128, 255):
            video.write(frame(v))
        assert video.frames == 3
    cap = cv2.VideoCapture(str(path))
    try:
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
        assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (64, 48)
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(12.0)
        ok, img = cap.read()
        assert ok and img.shape == (48, 64, 3)
    finally:
        cap.release()
    video.close()  # closing again is harmless


def test_without_a_path_nothing_is_written(tmp_path):
    video = VideoOut(None, 25.0)
    video.write(frame(10))
    video.close()
    assert video.frames == 0 and list(tmp_path.iterdir()) == []


def test_a_source_without_a_rate_is_written_at_the_default():
    assert VideoOut(None, 0.0).fps == VideoOut(None, None).fps == DEFAULT_FPS


def test_a_video_that_cannot_be_written_is_one_clear_error(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(SourceError, match="cannot write video"):
        VideoOut(blocker / "out.mp4").write(frame(1))
    with pytest.raises(SourceError, match="cannot write video"):
        VideoOut(tmp_path / "out.no-such-container").write(frame(1))
