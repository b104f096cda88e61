"""Person detector backends behind one interface.

A backend takes a batch of letterboxed BGR images, shape (B, h, w, 3) uint8,
and returns for each image an array (K, 5) of ``x, y, w, h, score`` person boxes
in that image's pixels, after score threshold and per-image NMS.

* YoloxBackend: Megvii YOLOX ONNX exports, output [1, rows, 5 + classes] with raw
  grid-relative boxes (strides 8/16/32), objectness, sigmoid class scores. The
  graph is fully convolutional, so its input is reshaped at load time to the
  batch and size asked for.
* UltralyticsBackend: YOLOv8 / YOLO11 exports, output [1, 4 + classes, N] with
  boxes as center x, y, w, h in input pixels and sigmoid class scores.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import ModelError
from ..geometry import nms_cylinder
from .sessions import active_provider, load_onnx, make_session, provider_unavailable, resolve_provider, tensor_shape

YOLOX_EXPECTED = "a YOLOX ONNX model: input float32 [1, 3, H, W] (BGR 0-255), output [1, rows, 5 + classes]"
ULTRALYTICS_EXPECTED = "an Ultralytics YOLOv8/YOLO11 ONNX model: input float32 [1, 3, H, W] (RGB 0-1), output [1, 4 + classes, N]"


class DetectorBackend(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def fixed_input_size(self) -> tuple[int, int] | None:
        """(width, height) the model must be fed, or None if any multiple of 32 works."""

    @property
    def provider(self) -> str:
        """The inference provider it runs on: "cpu", "openvino", ... (vision.sessions)."""

    def infer(self, images: np.ndarray, intra_threads: int) -> list[np.ndarray]: ...


def _postprocess(boxes_cxcywh: np.ndarray, scores: np.ndarray, score_threshold: float, nms_iou: float) -> np.ndarray:
    """(R, 4) center boxes and (R,) scores -> (K, 5) x, y, w, h, score after threshold and NMS."""
    mask = scores >= score_threshold
    if not mask.any():
        return np.zeros((0, 5), dtype=np.float64)
    b = boxes_cxcywh[mask].astype(np.float64)
    s = scores[mask].astype(np.float64)
    xywh = np.column_stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 2], b[:, 3]])
    keep = nms_cylinder(xywh, s, nms_iou, width=None)
    return np.column_stack([xywh[keep], s[keep]])


class _SessionCache:
    """onnxruntime sessions keyed by (batch, width, height, intra threads), built on first use.

    ``provider``: what the sessions run on ("cpu", "openvino", ...): the one the
    latest session got; before the first one, the one asked for ("auto" resolved)
    if it is available here, else "cpu".
    """

    def __init__(self, build, provider: str = "cpu"):
        self._build = build
        self._sessions: dict[tuple, object] = {}
        self._lock = threading.Lock()
        wanted = resolve_provider(provider)
        self.provider = wanted if provider_unavailable(wanted) is None else "cpu"

    def get(self, key: tuple):
        with self._lock:
            sess = self._sessions.get(key)
            if sess is None:
                sess = self._sessions[key] = self._build(*key)
                self.provider = active_provider(sess)
            return sess


def yolox_grids(width: int, height: int, strides=(8, 16, 32)) -> tuple[np.ndarray, np.ndarray]:
    """Grid offsets (R, 2) and strides (R, 1) in YOLOX's output row order (row-major per stride)."""
    grids, expanded = [], []
    for s in strides:
        hs, ws = height // s, width // s
        yv, xv = np.meshgrid(np.arange(hs), np.arange(ws), indexing="ij")
        grids.append(np.stack([xv, yv], axis=-1).reshape(-1, 2))
        expanded.append(np.full((hs * ws, 1), s))
    return np.concatenate(grids).astype(np.float32), np.concatenate(expanded).astype(np.float32)


def _free_batch_in_head_reshapes(model, values: int) -> None:
    """Let YOLOX's head keep the batch apart.

    The export flattens each level with Reshape to [1, 85, -1], which folds a
    batch into the rows and interleaves the images. Shape [0, 85, -1] (0 = copy
    the input's dim) keeps batch-major output [B, rows, 85].
    """
    from onnx import numpy_helper

    producers = {n.output[0]: n for n in model.graph.node if n.op_type == "Constant"}
    initializers = {t.name: t for t in model.graph.initializer}
    for node in model.graph.node:
        if node.op_type != "Reshape":
            continue
        name = node.input[1]
        tensor = producers[name].attribute[0].t if name in producers else initializers.get(name)
        if tensor is None:
            continue
        shape = numpy_helper.to_array(tensor)
        if shape.tolist() == [1, values, -1]:
            tensor.CopyFrom(numpy_helper.from_array(np.array([0, values, -1], dtype=shape.dtype), tensor.name))


class _OnnxBackend:
    """What the backends share: the model loaded and its layout checked, the class count, the session cache.

    A subclass names its layout: ``expected`` (said in errors), ``values_axis`` (the output axis that holds each
    box's values) and ``box_values`` (the values before the class scores); ``_loaded`` keeps what it needs of the
    model and ``_build_session`` makes a session for a ``_SessionCache`` key.
    """

    expected: str
    values_axis: int
    box_values: int

    def __init__(
        self, path: Path, person_class: int, score_threshold: float, nms_iou: float, provider: str = "cpu", precision: str = "auto"
    ):
        self.path = path
        self.person_class = person_class
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou
        self.precision = precision
        model = load_onnx(path, self.expected)
        inp = tensor_shape(model.graph.input[0])
        out = tensor_shape(model.graph.output[0])
        values = out[self.values_axis] if len(out) == 3 else None
        if len(inp) != 4 or inp[1] != 3 or not isinstance(values, int) or values < self.box_values + 1:
            raise ModelError(f"model {path} has input {inp} and output {out}; expected {self.expected}")
        self.num_classes = values - self.box_values
        if person_class >= self.num_classes:
            raise ModelError(f"model {path} has {self.num_classes} classes; person_class {person_class} is out of range")
        self._requested = provider
        self._loaded(model, inp)
        self._sessions = _SessionCache(self._build_session, provider)

    def _loaded(self, model, inp: list) -> None:
        raise NotImplementedError

    def _build_session(self, *key):
        raise NotImplementedError

    @property
    def provider(self) -> str:
        """The inference provider the sessions run on ("cpu" where the one asked for is not available)."""
        return self._sessions.provider


class YoloxBackend(_OnnxBackend):
    name = "yolox"
    fixed_input_size = None
    expected = YOLOX_EXPECTED
    values_axis = 2
    box_values = 5

    def _loaded(self, model, inp: list) -> None:
        self._model = model
        self._grids: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def _build_session(self, batch: int, width: int, height: int, intra_threads: int):
        import onnx

        model = onnx.ModelProto()
        model.CopyFrom(self._model)
        dims = model.graph.input[0].type.tensor_type.shape.dim
        for d, v in zip(dims, (batch, 3, height, width)):
            d.Clear()
            d.dim_value = v
        for d, name in zip(model.graph.output[0].type.tensor_type.shape.dim, ("batch", "rows", "values")):
            if name != "values":
                d.Clear()
                d.dim_param = name
        # Inferred intermediate shapes are for the original size: let onnxruntime infer them anew.
        del model.graph.value_info[:]
        if batch > 1:
            _free_batch_in_head_reshapes(model, 5 + self.num_classes)
        return make_session(model.SerializeToString(), intra_threads, self.path, YOLOX_EXPECTED, self._requested, self.precision)

    def infer(self, images: np.ndarray, intra_threads: int) -> list[np.ndarray]:
        b, h, w, _ = images.shape
        if h % 32 or w % 32:
            raise ValueError(f"YOLOX input size must be a multiple of 32, got {w}x{h}")
        sess = self._sessions.get((b, w, h, intra_threads))
        tensor = np.ascontiguousarray(images.transpose(0, 3, 1, 2), dtype=np.float32)
        out = sess.run(None, {sess.get_inputs()[0].name: tensor})[0]
        if (w, h) not in self._grids:
            self._grids[(w, h)] = yolox_grids(w, h)
        grid, stride = self._grids[(w, h)]
        out = out.reshape(b, len(grid), -1)
        results = []
        for raw in out:
            scores = raw[:, 4] * raw[:, 5 + self.person_class]
            mask = scores >= self.score_threshold
            sel = raw[mask]
            xy = (sel[:, 0:2] + grid[mask]) * stride[mask]
            wh = np.exp(sel[:, 2:4]) * stride[mask]
            results.append(_postprocess(np.concatenate([xy, wh], axis=1), scores[mask], self.score_threshold, self.nms_iou))
        return results


class UltralyticsBackend(_OnnxBackend):
    name = "ultralytics"
    expected = ULTRALYTICS_EXPECTED
    values_axis = 1
    box_values = 4

    def _loaded(self, model, inp: list) -> None:
        in_h, in_w = inp[2], inp[3]
        self.fixed_input_size: tuple[int, int] | None = (in_w, in_h) if isinstance(in_w, int) and isinstance(in_h, int) else None
        self._fixed_batch = inp[0] if isinstance(inp[0], int) else None
        self._bytes = model.SerializeToString()

    def _build_session(self, intra_threads: int):
        return make_session(self._bytes, intra_threads, self.path, ULTRALYTICS_EXPECTED, self._requested, self.precision)

    def infer(self, images: np.ndarray, intra_threads: int) -> list[np.ndarray]:
        sess = self._sessions.get((intra_threads,))
        name = sess.get_inputs()[0].name
        # RGB, 0-1, NCHW: the Ultralytics export convention.
        tensor = np.ascontiguousarray(images[..., ::-1].transpose(0, 3, 1, 2), dtype=np.float32) / 255.0
        if self._fixed_batch == 1 and len(tensor) > 1:
            outs = [sess.run(None, {name: t[None]})[0][0] for t in tensor]
        else:
            outs = list(sess.run(None, {name: tensor})[0])
        results = []
        for raw in outs:  # raw: (4 + classes, N)
            scores = raw[4 + self.person_class]
            results.append(_postprocess(raw[:4].T, scores, self.score_threshold, self.nms_iou))
        return results


def sniff_backend(path: Path) -> str:
    """'yolox' or 'ultralytics' from the output layout of an ONNX file."""
    model = load_onnx(path, f"{YOLOX_EXPECTED}, or {ULTRALYTICS_EXPECTED}")
    out = tensor_shape(model.graph.output[0])
    if len(out) == 3 and isinstance(out[2], int) and out[2] >= 6 and (not isinstance(out[1], int) or out[1] > out[2]):
        return "yolox"
    if len(out) == 3 and isinstance(out[1], int) and out[1] >= 5:
        return "ultralytics"
    raise ModelError(f"model {path} has output {out}; expected {YOLOX_EXPECTED}, or {ULTRALYTICS_EXPECTED}")


def load_backend(
    kind: str, path: Path, person_class: int, score_threshold: float, nms_iou: float, provider: str = "cpu", precision: str = "auto"
) -> DetectorBackend:
    """``provider``, ``precision``: where inference runs (``DetectorConfig``; see vision.sessions)."""
    if kind == "auto":
        kind = sniff_backend(path)
    if kind == "yolox":
        return YoloxBackend(path, person_class, score_threshold, nms_iou, provider, precision)
    return UltralyticsBackend(path, person_class, score_threshold, nms_iou, provider, precision)
