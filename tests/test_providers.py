"""Inference providers: the CPU as before, one warning and the CPU where one is missing, OpenVINO where it runs."""

from __future__ import annotations

import importlib.util
import json
import logging
import math

import numpy as np
import onnxruntime as ort
import pytest
from tiny_models import yolox_model

from appliance.cli import main
from appliance.config import load_config
from appliance.errors import ConfigError, ModelError
from appliance.evaluation import bench
from appliance.vision import backends as backends_mod
from appliance.vision import sessions
from appliance.vision.backends import YoloxBackend
from appliance.vision.sessions import (
    ProviderState,
    active_provider,
    available_providers,
    make_session,
    provider_unavailable,
    resolve_provider,
)

SIZE = 64
ROW = {19: [0.5, 0.5, math.log(2), math.log(3), 0.9, 0.8]}  # one person box (test_backends' decoder case)
HAS_OPENVINO_PLUGIN = importlib.util.find_spec("onnxruntime_ep_openvino") is not None


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "yolox_tiny.onnx"
    yolox_model(path, ROW, size=SIZE)
    return path


def expected_output(path) -> np.ndarray:
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    return next(numpy_helper.to_array(t) for t in model.graph.initializer if t.name == "const")


def run(sess, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).uniform(0, 255, (1, 3, SIZE, SIZE)).astype(np.float32)
    return sess.run(None, {sess.get_inputs()[0].name: x})[0]


def provider_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == sessions.__name__ and r.levelno == logging.WARNING]


def missing_provider() -> str:
    for name in ("tensorrt", "cuda"):
        if provider_unavailable(name, ProviderState()):
            return name
    pytest.skip("tensorrt and cuda are both installed here: no provider is missing")


def test_cpu_is_unchanged(tiny, caplog):
    with caplog.at_level(logging.WARNING):
        sess = make_session(tiny.read_bytes(), 2, tiny, "x", state=ProviderState())
    assert sess.get_providers() == ["CPUExecutionProvider"] and active_provider(sess) == "cpu"
    opts = sess.get_session_options()
    assert opts.intra_op_num_threads == 2 and opts.inter_op_num_threads == 1
    np.testing.assert_array_equal(run(sess), expected_output(tiny))
    assert provider_warnings(caplog) == []


def test_missing_provider_falls_back_to_cpu_with_one_warning(tiny, caplog):
    name = missing_provider()
    state = ProviderState()
    with caplog.at_level(logging.WARNING):
        first = make_session(tiny.read_bytes(), 1, tiny, "x", provider=name, state=state)
        second = make_session(tiny.read_bytes(), 2, tiny, "x", provider=name, precision="fp16", state=state)
    assert active_provider(first) == active_provider(second) == "cpu"
    np.testing.assert_array_equal(run(second), expected_output(tiny))
    warnings = provider_warnings(caplog)
    assert len(warnings) == 1, warnings
    assert name in warnings[0] and "using the CPU provider" in warnings[0] and "\n" not in warnings[0]


def test_each_missing_provider_warns_once(tiny, caplog):
    missing = [p for p in ("tensorrt", "cuda", "openvino") if provider_unavailable(p, ProviderState())]
    if len(missing) < 2:
        pytest.skip(f"fewer than two providers are missing here ({missing})")
    state = ProviderState()
    with caplog.at_level(logging.WARNING):
        for name in missing * 2:
            make_session(tiny.read_bytes(), 1, tiny, "x", provider=name, state=state)
    warnings = provider_warnings(caplog)
    assert len(warnings) == len(missing) and all(any(p in w for w in warnings) for p in missing)


def test_provider_that_fails_to_initialise_falls_back_once_and_is_not_retried(tiny, caplog, monkeypatch):
    tries: list[str] = []
    real_create = sessions._create

    def create(model_bytes, intra_threads, plan):
        tries.append(plan.provider)
        if plan.provider != "cpu":
            raise RuntimeError("device\n  lost")
        return real_create(model_bytes, intra_threads, plan)

    monkeypatch.setattr(sessions, "_create", create)
    monkeypatch.setattr(sessions, "_plan", lambda p, *a: sessions._Plan(p, providers=["CPUExecutionProvider"]) if p == "cuda" else "absent")
    state = ProviderState()
    with caplog.at_level(logging.WARNING):
        a = make_session(tiny.read_bytes(), 1, tiny, "x", provider="cuda", state=state)
        b = make_session(tiny.read_bytes(), 1, tiny, "x", provider="cuda", state=state)
    assert active_provider(a) == active_provider(b) == "cpu"
    assert tries == ["cuda", "cpu", "cpu"]  # tried once; the second session goes straight to the CPU
    warnings = provider_warnings(caplog)
    assert len(warnings) == 1 and "cuda" in warnings[0] and "device lost" in warnings[0] and "\n" not in warnings[0]


def test_provider_that_takes_no_nodes_counts_as_a_fallback(tiny, caplog, monkeypatch):
    """A session made through plugin devices (here the CPU's own), whose nodes all land on the CPU."""
    cpu_devices = [d for d in ort.get_ep_devices() if d.ep_name == "CPUExecutionProvider"]
    monkeypatch.setattr(sessions, "_plan", lambda p, *a: sessions._Plan(p, devices=cpu_devices))
    with caplog.at_level(logging.WARNING):
        sess = make_session(tiny.read_bytes(), 1, tiny, "x", provider="openvino", state=ProviderState())
    assert active_provider(sess) == "cpu"
    np.testing.assert_array_equal(run(sess), expected_output(tiny))
    warnings = provider_warnings(caplog)
    assert len(warnings) == 1 and "none of the model's nodes" in warnings[0]


def test_a_broken_model_is_a_model_error_on_any_provider(tmp_path):
    bad = tmp_path / "bad.onnx"
    with pytest.raises(ModelError, match="cannot be loaded"):
        make_session(b"not a model", 1, bad, "x", provider=missing_provider(), state=ProviderState())


def test_auto_resolves_to_an_available_provider(tiny, caplog):
    state = ProviderState()
    found = available_providers(state)
    assert found[-1] == "cpu" and found == [p for p in sessions.AUTO_ORDER if p in found]
    assert resolve_provider("auto", state) == found[0]
    with caplog.at_level(logging.WARNING):
        sess = make_session(tiny.read_bytes(), 1, tiny, "x", provider="auto", state=state)
    assert active_provider(sess) == found[0]
    assert provider_warnings(caplog) == []
    np.testing.assert_allclose(run(sess), expected_output(tiny), rtol=1e-2, atol=1e-3)


def test_backend_passes_the_provider_and_says_what_runs(tiny):
    name = missing_provider()
    be = YoloxBackend(tiny, 0, 0.3, 0.45, provider=name, precision="bf16")
    assert be.provider == "cpu"  # known before the first session: the one asked for is missing
    out = be.infer(np.zeros((1, SIZE, SIZE, 3), np.uint8), 1)[0]
    np.testing.assert_allclose(out, [[20, 8, 16, 24, 0.72]], rtol=1e-5)
    assert be.provider == "cpu"
    assert YoloxBackend(tiny, 0, 0.3, 0.45).provider == "cpu"


@pytest.mark.skipif(not HAS_OPENVINO_PLUGIN, reason="onnxruntime-ep-openvino is not installed (pip install onnxruntime-ep-openvino)")
def test_openvino_plugin_is_registered_once_per_process():
    assert ProviderState().register(sessions._OPENVINO_PLUGIN) is None
    state = ProviderState()  # onnxruntime already holds the library: registering again is not an error
    assert state.register(sessions._OPENVINO_PLUGIN) is None and state.register(sessions._OPENVINO_PLUGIN) is None
    assert sum(d.ep_name == "CPUExecutionProvider" for d in ort.get_ep_devices()) == 1


def openvino_or_skip() -> None:
    if not HAS_OPENVINO_PLUGIN and "OpenVINOExecutionProvider" not in ort.get_available_providers():
        pytest.skip("the OpenVINO provider is not installed (pip install onnxruntime-ep-openvino)")
    why = provider_unavailable("openvino", ProviderState())
    if why:
        pytest.skip(f"OpenVINO cannot run here: {why}")


@pytest.mark.parametrize("precision, tol", [("auto", 1e-5), ("fp32", 1e-5), ("bf16", 1e-2)])
def test_openvino_runs_the_model_like_the_cpu(tiny, caplog, precision, tol):
    openvino_or_skip()
    with caplog.at_level(logging.WARNING):
        ov = make_session(tiny.read_bytes(), 1, tiny, "x", provider="openvino", precision=precision, state=ProviderState())
    assert active_provider(ov) == "openvino", provider_warnings(caplog)
    cpu = make_session(tiny.read_bytes(), 1, tiny, "x")
    np.testing.assert_allclose(run(ov, 1), run(cpu, 1), rtol=tol, atol=tol)
    assert provider_warnings(caplog) == []


def test_openvino_detects_like_the_cpu_on_the_real_model(yolox_path, request):
    openvino_or_skip()
    meeting_frames = request.getfixturevalue("meeting_frames")  # read only where OpenVINO runs
    cpu = YoloxBackend(yolox_path, 0, 0.3, 0.45)
    ov = YoloxBackend(yolox_path, 0, 0.3, 0.45, provider="openvino", precision="fp32")
    import cv2

    img = cv2.resize(meeting_frames[0], (416, 224))[None]
    a, b = cpu.infer(img, 1)[0], ov.infer(img, 1)[0]
    assert ov.provider == "openvino" and len(a) == len(b) > 0
    np.testing.assert_allclose(b, a, rtol=1e-3, atol=0.05)


def test_bench_provider_list_is_parsed():
    assert bench.parse_providers(None) == []
    assert bench.parse_providers("openvino, cuda") == [("cpu", "auto"), ("openvino", "fp32"), ("openvino", "bf16"), ("cuda", "auto")]
    assert bench.parse_providers("tensorrt,cpu,openvino:fp16") == [("cpu", "auto"), ("tensorrt", "auto"), ("openvino", "fp16")]
    for bad in ("gpu", "cuda:fp16", "openvino:int8"):
        with pytest.raises(ConfigError, match="--backend"):
            bench.parse_providers(bad)


def bench_providers(spec: str) -> dict:
    result = bench.bench_detect(load_config(), frames=3, providers=bench.parse_providers(spec))
    assert result.kind == "providers"
    return result.figures


def test_bench_without_backends_prints_the_strategy_table(capsys, yolox_path, meeting_clip):
    assert main(["bench", "detect", "--frames", "3", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["variants"]) == {"sequential", "batch", "threads", "baseline (whole band)"} and "provider" not in r


class SaysItRunsOn:
    """A backend that runs on the CPU and says it runs on ``provider``."""

    def __init__(self, inner, provider: str):
        self.inner, self.provider = inner, provider
        self.name, self.fixed_input_size = inner.name, inner.fixed_input_size

    def infer(self, images, intra_threads):
        return self.inner.infer(images, intra_threads)


def test_bench_compares_providers_on_the_same_frames(yolox_path, meeting_clip, monkeypatch):
    """cuda here is the CPU under another name: what is tested is the comparison, turns, ratios and box counts."""
    monkeypatch.setattr(sessions, "provider_unavailable", lambda p, state=None: None if p in ("cpu", "cuda") else "absent here")
    real_load = backends_mod.load_backend
    monkeypatch.setattr(backends_mod, "load_backend", lambda *a: SaysItRunsOn(real_load(*a[:5]), a[5]) if a[5] == "cuda" else real_load(*a))
    r = bench_providers("cuda,tensorrt")
    assert list(r["variants"]) == ["batch cpu", "batch cuda", "threads cpu", "threads cuda"]
    assert r["skipped"] == {"tensorrt": "absent here"}
    for name, v in r["variants"].items():
        assert v["total_ms"] > 0 and v["speedup_vs_cpu"] > 0 and v["strategy"] == name.split()[0]
        assert v["frames_with_other_box_count"] == 0  # the same computation on the same frames
    assert r["variants"]["batch cpu"]["speedup_vs_cpu"] == 1.0 and r["variants"]["batch cuda"]["provider"] == "cuda"


def test_bench_skips_a_provider_that_falls_back(yolox_path, meeting_clip, monkeypatch):
    monkeypatch.setattr(sessions, "provider_unavailable", lambda p, state=None: None)  # claims everything, gets the CPU
    r = bench_providers("tensorrt")
    assert list(r["variants"]) == ["batch cpu", "threads cpu"] and r["skipped"] == {"tensorrt": "its sessions run on cpu"}


def test_the_embedder_runs_where_the_detector_does_or_where_it_is_told(meeting_frames):
    """reid.provider "detector" follows detector.provider; a missing one is the CPU, with the CPU's features."""
    from conftest import need_shared

    from appliance.config import ApplianceConfig, with_overrides
    from appliance.vision.reid import build_embedder

    models = need_shared("models/person-reidentification-retail-0288.onnx").parent
    name = missing_provider()
    boxes = np.array([[600.0, 250.0, 60.0, 160.0], [1250.0, 260.0, 60.0, 150.0]])  # the second across the seam
    plain = build_embedder(with_overrides(ApplianceConfig(), models_dir=str(models), reid={"sessions": 1}))
    follows = build_embedder(with_overrides(ApplianceConfig(), models_dir=str(models), detector={"provider": name}, reid={"sessions": 1}))
    own = build_embedder(with_overrides(ApplianceConfig(), models_dir=str(models), detector={"provider": name}, reid={"provider": "cpu"}))
    assert plain.provider == follows.provider == own.provider == "cpu"
    np.testing.assert_allclose(follows.embed(meeting_frames[0], boxes), plain.embed(meeting_frames[0], boxes), atol=1e-5)
    for e in (plain, follows, own):
        e.close()
