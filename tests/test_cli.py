import cv2
import numpy as np

from appliance.cli import main


def read_rows(path):
    return [line.strip().split(",") for line in path.read_text().splitlines() if line.strip()]


def test_detect_writes_mot_rows_and_draws(tmp_path, meeting_clip, yolox_path, capsys):
    out = tmp_path / "dets.txt"
    png = tmp_path / "f.png"
    rc = main(["detect", "--source", str(meeting_clip), "--output", str(out), "--max-frames", "12", "--draw", "12", "--draw-out", str(png)])
    assert rc == 0
    rows = read_rows(out)
    assert rows, "no detections written"
    frames = sorted({int(r[0]) for r in rows})
    assert frames[0] >= 1 and frames[-1] <= 12
    for r in rows:
        assert len(r) == 10 and r[1] == "-1" and r[7:] == ["-1", "-1", "-1"]
        x, y, w, h, score = map(float, r[2:7])
        assert 0 <= x < 1280 and 0 <= y and y + h <= 720 and w > 0 and h > 0 and 0 < score <= 1
    img = cv2.imread(str(png))
    assert img.shape == (720, 1280, 3)
    assert "12 frames" in capsys.readouterr().out


def test_detect_baseline_mode(tmp_path, meeting_clip, yolox_path):
    out = tmp_path / "b.txt"
    assert main(["detect", "--source", str(meeting_clip), "--output", str(out), "--max-frames", "5", "--mode", "baseline"]) == 0
    assert out.exists()


def test_draw_beyond_the_end_is_an_error(tmp_path, capsys):
    rc = main(
        [
            "detect",
            "--source",
            "synthetic",
            "--output",
            str(tmp_path / "d.txt"),
            "--max-frames",
            "3",
            "--draw",
            "9",
            "--draw-out",
            str(tmp_path / "x.png"),
        ]
    )
    assert rc == 2
    assert "only 3 frames" in capsys.readouterr().err


def test_seam_box_written_across_the_seam(tmp_path, monkeypatch):
    """The synthetic walker that starts at yaw 120 deg reaches the seam after 3 s; its rows have x + w > W."""
    monkeypatch.setenv("APPLIANCE_MODELS", str(tmp_path))  # no model: the motion fallback
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'models_dir = "{tmp_path}"\n[detector]\nmodel = "none.onnx"\n')
    out = tmp_path / "d.txt"
    assert main(["detect", "--config", str(cfg), "--source", "synthetic", "--output", str(out), "--max-frames", "60"]) == 0
    rows = np.array([[float(v) for v in r] for r in read_rows(out)])
    assert (rows[:, 2] < 1280).all()
    assert ((rows[:, 2] + rows[:, 4]) > 1280).any()
