import subprocess
import sys

import cv2
import numpy as np
import pytest

from appliance.camera.files import ImageFolderSource
from appliance.camera.sources import open_source
from appliance.errors import SourceError


def write_video(path, n=20, size=(320, 160), fourcc="MJPG", fps=10):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert vw.isOpened()
    for i in range(n):
        img = np.full((size[1], size[0], 3), (i * 10) % 255, np.uint8)
        cv2.putText(img, str(i), (10, 100), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
        vw.write(img)
    vw.release()
    return path


def test_video_frames_and_timestamps(tmp_path):
    src = open_source(write_video(tmp_path / "v.avi"))
    frames = list(src)
    assert [f.index for f in frames] == list(range(20))
    assert frames[5].timestamp == pytest.approx(0.5)
    assert src.size == (320, 160)


def test_missing_file(tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        open_source(tmp_path / "nope.mp4")


def test_empty_file(tmp_path):
    (tmp_path / "e.mp4").write_bytes(b"")
    with pytest.raises(SourceError, match="empty"):
        open_source(tmp_path / "e.mp4")


def test_unreadable_file(tmp_path):
    (tmp_path / "r.mp4").write_bytes(np.random.default_rng(0).bytes(50_000))
    with pytest.raises(SourceError, match="cannot be opened|no frame"):
        open_source(tmp_path / "r.mp4")


def test_truncated_mp4_is_a_clear_error(tmp_path):
    p = write_video(tmp_path / "t.mp4", fourcc="mp4v")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])  # the index at the end is gone
    with pytest.raises(SourceError):
        list(open_source(p))


def test_truncated_avi_keeps_what_is_there(tmp_path, caplog):
    p = write_video(tmp_path / "t.avi", n=40)
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.6)])
    src = open_source(p)
    frames = list(src)
    assert 5 <= len(frames) < 40


def test_image_folder_skips_and_counts_corrupt(tmp_path):
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), np.full((90, 180, 3), i * 40, np.uint8))
    (tmp_path / "002.png").write_bytes(b"not a png")
    src = ImageFolderSource(tmp_path)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 3]
    assert src.skipped == 1


def test_empty_image_folder(tmp_path):
    with pytest.raises(SourceError, match="no images"):
        ImageFolderSource(tmp_path)


@pytest.mark.parametrize("content", [b"", b"garbage" * 100])
def test_cli_detect_bad_video_is_one_line(tmp_path, content):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(content)
    r = subprocess.run(
        [sys.executable, "-m", "appliance.cli", "detect", "--source", str(bad), "--output", str(tmp_path / "d.txt")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("error: video")
    assert "Traceback" not in r.stderr
