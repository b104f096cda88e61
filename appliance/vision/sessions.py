"""ONNX models: parsing with a clear error, tensor shapes, onnxruntime sessions tuned for a small CPU."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import ModelError


def load_onnx(path: Path, expected: str):
    """Parse an ONNX file; a malformed one is a ModelError naming the path and the expected shapes."""
    import onnx

    try:
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
    except Exception as exc:  # onnx raises several unrelated types for bad files
        raise ModelError(f"model {path} is not a valid ONNX file ({type(exc).__name__}: {exc}); expected {expected}") from None
    if len(model.graph.input) < 1 or len(model.graph.output) < 1:
        raise ModelError(f"model {path} has no inputs or outputs; expected {expected}")
    return model


def tensor_shape(value_info) -> list[int | str | None]:
    """Shape of a graph input/output: ints for fixed dims, strings (or None) for free ones."""
    dims: list[int | str | None] = []
    for d in value_info.type.tensor_type.shape.dim:
        if d.HasField("dim_value"):
            dims.append(int(d.dim_value))
        else:
            dims.append(d.dim_param or None)
    return dims


def session_options(intra_threads: int):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = max(1, intra_threads)
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Idle intra-op threads spin-wait by default and steal the core that a parallel
    # section, the tracker or the API needs.
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return opts


def make_session(model_bytes: bytes, intra_threads: int, path: Path, expected: str):
    import onnxruntime as ort

    try:
        return ort.InferenceSession(model_bytes, sess_options=session_options(intra_threads), providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelError(f"model {path} cannot be loaded by onnxruntime ({exc}); expected {expected}") from None


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
