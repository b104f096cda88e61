"""Tiny ONNX models built by the tests: a real graph whose output is a known constant.

output = constant + 0 * mean(images), so onnxruntime runs a real graph on a real
input, and the decoder's result can be computed by hand.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def constant_output_model(input_shape, output: np.ndarray, path, input_name="images") -> None:
    output = output.astype(np.float32)
    nodes = [
        helper.make_node("ReduceMean", [input_name], ["m"], keepdims=1),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Reshape", ["z", "one_shape"], ["z1"]),
        helper.make_node("Add", ["z1", "const"], ["output"]),
    ]
    inits = [
        numpy_helper.from_array(np.zeros((), np.float32), "zero"),
        numpy_helper.from_array(np.ones(output.ndim, np.int64), "one_shape"),
        numpy_helper.from_array(output, "const"),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, list(input_shape))],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, list(output.shape))],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def ultralytics_model(path, boxes_cxcywh, class_scores, size=64):
    """[1, 4 + classes, N] with the given columns."""
    raw = np.concatenate([np.asarray(boxes_cxcywh, np.float32).T, np.asarray(class_scores, np.float32).T], axis=0)[None]
    constant_output_model([1, 3, size, size], raw, path)


def yolox_model(path, rows: dict[int, list[float]], num_classes=1, size=64):
    """[1, rows, 5 + classes]: all zeros except the given row indices."""
    n = sum((size // s) ** 2 for s in (8, 16, 32))
    raw = np.zeros((1, n, 5 + num_classes), np.float32)
    raw[..., 2:4] = 0.0
    for i, values in rows.items():
        raw[0, i] = values
    constant_output_model([1, 3, size, size], raw, path)
