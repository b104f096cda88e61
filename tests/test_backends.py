import math

import numpy as np
import pytest
from tiny_models import ultralytics_model, yolox_model

from appliance.config import ApplianceConfig, parse_config
from appliance.errors import ModelError
from appliance.resources import require_model
from appliance.vision.backends import UltralyticsBackend, YoloxBackend, load_backend, sniff_backend, yolox_grids
from appliance.vision.factory import build_detector
from appliance.vision.motion import MotionDetector


def test_ultralytics_decoder(tmp_path):
    path = tmp_path / "yolo11_tiny.onnx"
    # three candidates: a person, a weak person, a confident non-person (class 1)
    ultralytics_model(path, [[20, 30, 10, 20], [40, 40, 8, 8], [10, 10, 4, 4]], [[0.9, 0.1], [0.2, 0.1], [0.05, 0.95]])
    assert sniff_backend(path) == "ultralytics"
    be = load_backend("auto", path, person_class=0, score_threshold=0.3, nms_iou=0.45)
    assert isinstance(be, UltralyticsBackend) and be.fixed_input_size == (64, 64)
    out = be.infer(np.zeros((2, 64, 64, 3), np.uint8), 1)
    assert len(out) == 2
    np.testing.assert_allclose(out[0], [[15, 20, 10, 20, 0.9]], rtol=1e-6)
    # class 1 as "person" picks the other box
    be1 = load_backend("ultralytics", path, person_class=1, score_threshold=0.3, nms_iou=0.45)
    np.testing.assert_allclose(be1.infer(np.zeros((1, 64, 64, 3), np.uint8), 1)[0], [[8, 8, 4, 4, 0.95]], rtol=1e-6)


def test_yolox_decoder(tmp_path):
    path = tmp_path / "yolox_tiny.onnx"
    # row index of stride-8 cell (x=3, y=2) on a 64x64 input is 2 * 8 + 3 = 19
    grid, stride = yolox_grids(64, 64)
    assert grid[19].tolist() == [3, 2] and stride[19, 0] == 8
    # a stride-16 cell: rows 64.. ; cell (x=1, y=1) is 64 + 1 * 4 + 1 = 69
    assert grid[69].tolist() == [1, 1] and stride[69, 0] == 16
    yolox_model(path, {19: [0.5, 0.5, math.log(2), math.log(3), 0.9, 0.8], 69: [0, 0, 0, 0, 0.5, 0.4]})
    assert sniff_backend(path) == "yolox"
    be = YoloxBackend(path, person_class=0, score_threshold=0.3, nms_iou=0.45)
    out = be.infer(np.zeros((1, 64, 64, 3), np.uint8), 1)[0]
    # center (3.5 * 8, 2.5 * 8) = (28, 20), size (2 * 8, 3 * 8); score 0.9 * 0.8; the other row scores 0.2
    np.testing.assert_allclose(out, [[20, 8, 16, 24, 0.72]], rtol=1e-5)


def test_missing_model_names_path_and_shapes(tmp_path):
    with pytest.raises(ModelError) as exc:
        require_model("nope.onnx", str(tmp_path), "a YOLOX model [1, 3, H, W] -> [1, rows, 85]")
    msg = str(exc.value)
    assert str(tmp_path / "nope.onnx") in msg and "[1, 3, H, W]" in msg


def test_malformed_model_names_path_and_shapes(tmp_path):
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"\x08\x07this is not a protobuf" * 10)
    with pytest.raises(ModelError) as exc:
        YoloxBackend(bad, 0, 0.3, 0.45)
    assert str(bad) in str(exc.value) and "[1, 3, H, W]" in str(exc.value)


def test_wrong_layout_is_rejected(tmp_path):
    path = tmp_path / "odd.onnx"
    ultralytics_model(path, [[1, 1, 1, 1]], [[0.5]])  # [1, 5, 1]: not YOLOX
    with pytest.raises(ModelError, match=r"expected a YOLOX"):
        YoloxBackend(path, 0, 0.3, 0.45)


def test_missing_model_falls_back_to_motion_with_warning(tmp_path, caplog, monkeypatch):
    monkeypatch.delenv("APPLIANCE_MODELS", raising=False)
    cfg = parse_config({"models_dir": str(tmp_path), "detector": {"model": "absent.onnx"}})
    with caplog.at_level("WARNING"):
        det = build_detector(cfg)
    assert isinstance(det, MotionDetector)
    assert "FALLING BACK" in caplog.text and "absent.onnx" in caplog.text


def test_malformed_model_is_an_error_not_a_fallback(tmp_path):
    (tmp_path / "yolox_nano_416.onnx").write_bytes(b"garbage")
    cfg = parse_config({"models_dir": str(tmp_path)})
    with pytest.raises(ModelError, match="not a valid ONNX"):
        build_detector(cfg)


def test_real_yolox_batched_equals_single(yolox_path, meeting_frames):
    cfg = ApplianceConfig()
    det = build_detector(cfg)
    batch = det.preprocess(meeting_frames[0])
    be = det.backend
    batched = be.infer(batch, 2)
    singles = [be.infer(batch[k : k + 1], 1)[0] for k in range(len(batch))]
    assert sum(len(b) for b in batched) >= 3
    for a, b in zip(batched, singles):
        np.testing.assert_allclose(a, b, atol=1e-2)


def test_a_model_of_one_fixed_input_size_takes_the_views_fitted_to_it(tmp_path):
    """An export with a static input (64 x 64 here, 640 x 640 for a typical Ultralytics one) and coverage "below": the
    views (416 px, the poles' 320) and the second look's (256) are letterboxed into it, their boxes scaled back."""
    from appliance.vision.coverage import CoverageDetector, fit_to_input

    path = tmp_path / "fixed.onnx"
    ultralytics_model(path, [[20, 30, 10, 20]], [[0.9, 0.1]])  # a person box at (15, 20, 10, 20) in every input
    cfg = parse_config({"detector": {"backend": "ultralytics", "model": str(path)}, "detection": {"coverage": "below"}})
    det = build_detector(cfg)
    assert isinstance(det, CoverageDetector)
    out = det.detect(np.zeros((720, 1280, 3), np.uint8))  # before: the model refused a 416-pixel view
    assert len(out.boxes) > 0
    per_view = det._infer([np.zeros((320, 320, 3), np.uint8), np.zeros((64, 64, 3), np.uint8), np.zeros((128, 96, 3), np.uint8)])
    np.testing.assert_allclose(per_view[0][:, :4], [[75, 100, 50, 100]], rtol=1e-5)  # 320 / 64 = 5 times the model's box
    np.testing.assert_allclose(per_view[1][:, :4], [[15, 20, 10, 20]], rtol=1e-5)  # its own size: as it is
    np.testing.assert_allclose(per_view[2][:, :4], [[30, 40, 20, 40]], rtol=1e-5)  # 96 x 128 fitted at 0.5, top-left
    fitted, scale = fit_to_input(np.full((128, 96, 3), 200, np.uint8), (64, 64))
    assert scale == 0.5 and fitted.shape == (64, 64, 3) and (fitted[:, 48:] == 114).all() and (fitted[:, :48] == 200).all()
