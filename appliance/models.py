"""Finding and loading model files.

A model name is looked up, in order, as: an absolute or existing path; in the
config's ``models_dir``; in ``$APPLIANCE_MODELS``; in ``../shared/models`` next to
the project (development and CI). A missing or malformed file is a ModelError
that names the path and what the model was expected to look like.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import ModelError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
SHARED_DIR_ENV = "APPLIANCE_SHARED"


def shared_dir() -> Path:
    """``$APPLIANCE_SHARED`` or ``../shared`` beside the project root."""
    env = os.environ.get(SHARED_DIR_ENV)
    return Path(env) if env else PROJECT_ROOT.parent / "shared"


def model_search_dirs(models_dir: str | None = None) -> list[Path]:
    dirs = []
    if models_dir:
        dirs.append(Path(models_dir))
    env = os.environ.get("APPLIANCE_MODELS")
    if env:
        dirs.append(Path(env))
    dirs.append(shared_dir() / "models")
    return dirs


def find_model(name: str, models_dir: str | None = None) -> Path | None:
    """Path of model ``name``, or None when it is in none of the search places."""
    direct = Path(name)
    if direct.is_absolute() or direct.parent != Path("."):
        return direct if direct.is_file() else None
    for d in model_search_dirs(models_dir):
        p = d / name
        if p.is_file():
            return p
    return None


def require_model(name: str, models_dir: str | None, expected: str) -> Path:
    """Like find_model, but a missing file is a ModelError naming where it was looked for."""
    path = find_model(name, models_dir)
    if path is None:
        places = ", ".join(str(d / name) for d in model_search_dirs(models_dir)) if Path(name).parent == Path(".") else name
        raise ModelError(f"model {name!r} not found (looked in: {places}); expected {expected}")
    return path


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


def tensor_shape(value_info) -> list:
    """Shape of a graph input/output: ints for fixed dims, strings (or None) for free ones."""
    dims = []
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
