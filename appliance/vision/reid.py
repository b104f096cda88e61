"""Person re-identification embeddings from ONNX models (OpenVINO person-reidentification-retail-028x).

Crops come from the input frame and are wrap-aware: a box across the seam is
stitched from the right and the left edge. A box centred beyond ``reid.perspective_beyond_deg`` of
pitch (below or above the band, where the panorama stretches people sideways) is cropped from a
perspective view fitted to it instead, so the model sees the person as a camera would. The models take one crop at a time
(batch fixed at 1 inside the graph), so crops run on several single-threaded
sessions in parallel threads.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from ..charts import SphereBoxes, direction_angles
from ..config import ApplianceConfig
from ..errors import ModelError
from ..perspective import MAX_FOV_DEG, View, ViewRenderer, fit_view_to_box
from ..resources import optional_model
from .sessions import active_provider, available_cores, load_onnx, make_session, tensor_shape

REID_EXPECTED = "a re-id ONNX model: input float32 [1, 256, 128, 3] (NHWC, BGR 0-255), output [1, D]"
CROP_SIZE = (128, 256)  # width, height


def crop_wrapped(frame: np.ndarray, box, width: int | None = None) -> np.ndarray:
    """The pixels of box (x, y, w, h); on a cylinder (``width``) columns past the seam come from x = 0."""
    h_img, w_img = frame.shape[:2]
    x, y, w, h = (float(v) for v in box)
    y0, y1 = max(0, int(np.floor(y))), min(h_img, int(np.ceil(y + h)))
    x0, x1 = int(np.floor(x)), int(np.ceil(x + w))
    if y1 <= y0 or x1 <= x0:
        return np.zeros((1, 1, 3), frame.dtype)
    rows = frame[y0:y1]
    if width:
        x0 %= w_img
        x1 = x0 + max(1, x1 - int(np.floor(x)))
        if x1 <= w_img:
            return rows[:, x0:x1]
        return np.concatenate([rows[:, x0:], rows[:, : min(w_img, x1 - w_img)]], axis=1)
    x0, x1 = max(0, x0), min(w_img, x1)
    if x1 <= x0:
        return np.zeros((1, 1, 3), frame.dtype)
    return rows[:, x0:x1]


def view_on_sphere_box(centre: np.ndarray, size_deg: np.ndarray, margin: float = 0.1) -> View:
    """A CROP_SIZE upright view (roll 0) looking at a box on the sphere (centre direction (3,), angular width and
    height (2,)) that holds it whole with ``margin`` (a fraction of its half size) on each side."""
    yaw, pitch = direction_angles(centre)
    tx = np.tan(np.radians(min(float(size_deg[0]), 170.0)) / 2.0)
    ty = np.tan(np.radians(min(float(size_deg[1]), 170.0)) / 2.0)
    need = (1.0 + margin) * max(tx, ty * CROP_SIZE[0] / CROP_SIZE[1])
    hfov = float(np.clip(2.0 * np.degrees(np.arctan(need)), 5.0, min(120.0, MAX_FOV_DEG - 1.0)))
    return View(yaw, float(np.clip(pitch, -90.0, 90.0)), 0.0, hfov, *CROP_SIZE)


def crop_for_embedding(
    frame: np.ndarray,
    box,
    width: int | None,
    beyond_deg: float = 90.0,
    renderer: ViewRenderer | None = None,
    on_sphere: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The picture of box (x, y, w, h) for the re-id model: the panorama's pixels (``crop_wrapped``), or, for a box
    centred more than ``beyond_deg`` of pitch from the horizon on a cylinder (``width``), a CROP_SIZE perspective
    view fitted to it (upright, as a camera looking at the person would show them). ``on_sphere``: the box's centre
    direction (3,) and angular size (2,) where a detector found it in a view; the crop's view is fitted to those
    (near a pole the panorama box is a hull around it that says little of where the person is)."""
    if width and beyond_deg < 90.0:
        h = frame.shape[0]
        pitch = 90.0 - (float(box[1]) + float(box[3]) / 2.0) / h * 180.0
        if on_sphere is not None:
            centre, size = on_sphere
            _, pitch = direction_angles(centre)
            if abs(pitch) > beyond_deg:
                return (renderer or ViewRenderer(cache_size=1)).render(frame, view_on_sphere_box(centre, size))
        elif abs(pitch) > beyond_deg:
            bx, by, bw, bh = (float(v) for v in box)
            view = fit_view_to_box((bx, by, bw, bh), width, h, margin=0.1, aspect=CROP_SIZE[0] / CROP_SIZE[1], view_width=CROP_SIZE[0])
            return (renderer or ViewRenderer(cache_size=1)).render(frame, view)
    return crop_wrapped(frame, box, width)


class ReidEmbedder:
    """Unit-length appearance features (N, D) for boxes (N, 4) of one frame."""

    def __init__(self, path: Path, sessions: int, provider: str = "cpu", precision: str = "auto", perspective_beyond_deg: float = 90.0):
        """``sessions`` single-threaded sessions of the model at ``path``, on ``provider`` where it is available;
        boxes centred beyond ``perspective_beyond_deg`` of pitch are cropped from a perspective view (90: never)."""
        self.path = path
        self.perspective_beyond_deg = perspective_beyond_deg
        model = load_onnx(path, REID_EXPECTED)
        inp = tensor_shape(model.graph.input[0])
        out = tensor_shape(model.graph.output[0])
        if inp[1:] != [256, 128, 3] or len(out) != 2 or not isinstance(out[1], int):
            raise ModelError(f"model {path} has input {inp} and output {out}; expected {REID_EXPECTED}")
        self.dim = out[1]
        self.sessions_count = max(1, sessions)
        data = model.SerializeToString()
        self._sessions = [make_session(data, 1, path, REID_EXPECTED, provider, precision) for _ in range(self.sessions_count)]
        self.provider = active_provider(self._sessions[0])
        self._input = self._sessions[0].get_inputs()[0].name
        self._local = threading.local()
        self._pool = ThreadPoolExecutor(self.sessions_count, thread_name_prefix="reid") if self.sessions_count > 1 else None
        self._slot = iter(range(10**12))
        self._slot_lock = threading.Lock()
        self._views = ViewRenderer(cache_size=1, tolerance_px=0.0)  # each box its own view: nothing to reuse

    def _session(self):
        sess = getattr(self._local, "session", None)
        if sess is None:
            with self._slot_lock:
                sess = self._sessions[next(self._slot) % self.sessions_count]
            self._local.session = sess
        return sess

    def _embed_one(self, crop: np.ndarray) -> np.ndarray:
        img = cv2.resize(crop, CROP_SIZE, interpolation=cv2.INTER_LINEAR)
        out = self._session().run(None, {self._input: img[None].astype(np.float32)})[0][0]
        n = np.linalg.norm(out)
        return out / n if n > 0 else out

    def embed(self, frame: np.ndarray, boxes: np.ndarray, cylinder: bool = True, sphere: SphereBoxes | None = None) -> np.ndarray:
        """Features (N, D) of boxes (N, 4); ``sphere``: the same boxes on the sphere, where a detector found them in views."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if len(boxes) == 0:
            return np.zeros((0, self.dim), np.float32)
        width = frame.shape[1] if cylinder else None
        places = [None] * len(boxes) if sphere is None else list(zip(sphere.centres, sphere.sizes_deg))
        crops = [self.crop(frame, b, width, p) for b, p in zip(boxes, places)]
        if self._pool is None or len(crops) == 1:
            feats = [self._embed_one(c) for c in crops]
        else:
            feats = list(self._pool.map(self._embed_one, crops))
        return np.stack(feats).astype(np.float32)

    def crop(self, frame: np.ndarray, box, width: int | None, on_sphere: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The picture of one box for the model (``crop_for_embedding``)."""
        return crop_for_embedding(frame, box, width, self.perspective_beyond_deg, self._views, on_sphere)

    def close(self) -> None:
        if self._pool:
            self._pool.shutdown(wait=False)


def build_embedder(cfg: ApplianceConfig) -> ReidEmbedder | None:
    """The configured embedder; None when re-id is disabled or its model file is missing (with a warning).

    A malformed model file is an error.
    """
    if not cfg.reid.enabled:
        return None
    path = optional_model(cfg.reid.model, cfg.models_dir, "re-id model", "TRACKING WITHOUT APPEARANCE (motion and IoU only)")
    if path is None:
        return None
    provider = cfg.detector.provider if cfg.reid.provider == "detector" else cfg.reid.provider
    return ReidEmbedder(path, cfg.reid.sessions or available_cores(), provider, cfg.detector.precision, cfg.reid.perspective_beyond_deg)
