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


def write_empty_recording(path):
    """An MCAP file with a /panorama channel and no message in it (a recording stopped before its first frame)."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema(name="foxglove.CompressedImage", encoding="protobuf", data=b"")
        w.register_channel(topic="/panorama", message_encoding="protobuf", schema_id=schema)
        w.finish()
    return path


def test_an_empty_recording_is_a_source_error(tmp_path):
    src = open_source(str(write_empty_recording(tmp_path / "empty.mcap")))
    with pytest.raises(SourceError, match="holds no picture"):
        list(src)


class _Empty:
    """A source that opens and ends at once: an empty file, folder or recording as the capture thread sees it."""

    fps, skipped, opened = 30.0, 0, 0

    def __init__(self):
        _Empty.opened += 1

    def __iter__(self):
        return iter(())

    def close(self):
        pass


def test_a_looping_source_that_gives_no_frame_backs_off_instead_of_spinning():
    import threading
    import time

    from appliance.service.capture import CaptureThread, LatestFrame

    _Empty.opened = 0
    stop = threading.Event()
    cap = CaptureThread(_Empty, LatestFrame(), loop_files=True, backoff=(0.05, 0.4), stop=stop)
    t0 = time.monotonic()
    cap.start()
    time.sleep(1.5)
    stop.set()
    cap.join(5)
    assert "gave no frame" in cap.last_error and not cap.connected
    assert _Empty.opened <= 8, f"reopened {_Empty.opened} times in 1.5 s: the wait doubles (0.05, 0.1, 0.2, 0.4, ...)"
    assert cap.reconnects == _Empty.opened or cap.reconnects == _Empty.opened - 1
    assert time.monotonic() - t0 < 5


def test_an_empty_recording_in_the_service_costs_no_core(tmp_path):
    """The capture thread spun at 100% of a core on it: now under 5%, with the reason in /health."""
    import time

    from service_helpers import fast_config, fast_service

    from appliance.service.capture import SourceOpener

    path = write_empty_recording(tmp_path / "empty.mcap")
    cfg = fast_config(source={"uri": str(path), "loop": True, "reconnect_initial_s": 0.1, "reconnect_max_s": 1.0})
    svc = fast_service(cfg, factory=SourceOpener.from_config(cfg))
    svc.start()
    try:
        time.sleep(0.3)
        cpu0, t0 = time.process_time(), time.monotonic()
        time.sleep(2.0)
        share = (time.process_time() - cpu0) / (time.monotonic() - t0)
        assert share < 0.05, f"the service took {share:.0%} of a core on an empty recording"
        health = svc.health()
        assert not health["camera_connected"] and "holds no picture" in health["source_error"]
    finally:
        svc.stop()
