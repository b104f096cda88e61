"""ONNX models: parsing with a clear error, tensor shapes, onnxruntime sessions on the provider asked for.

Providers (``DetectorConfig.provider``): "cpu" is onnxruntime's CPU provider,
tuned for a small machine. "openvino" is Intel's OpenVINO execution provider,
either built into the onnxruntime wheel (onnxruntime-openvino) or the plugin
package onnxruntime-ep-openvino, whose library is registered with onnxruntime
once per process; the plugin offers devices on Intel hardware only. "cuda" and
"tensorrt" are onnxruntime-gpu's providers, built in or as plugins. "auto" takes
the first available of tensorrt, cuda, openvino, cpu.

A provider that is not installed, offers no device here, or fails to initialise
logs one warning per process (per provider) and the session runs on the CPU
provider instead; ``active_provider`` says what a session actually runs on.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ModelError

log = logging.getLogger(__name__)

PROVIDERS = ("cpu", "openvino", "cuda", "tensorrt")
#: What "auto" tries, fastest first.
AUTO_ORDER = ("tensorrt", "cuda", "openvino", "cpu")
#: OpenVINO's INFERENCE_PRECISION_HINT for the config's precision ("auto": left to the provider).
OPENVINO_PRECISION = {"fp32": "f32", "bf16": "bf16", "fp16": "f16"}

_CPU_EP = "CPUExecutionProvider"
_EP_NAMES: dict[str, tuple[str, ...]] = {
    "cpu": (_CPU_EP,),
    "openvino": ("OpenVINOExecutionProvider",),
    "cuda": ("CUDAExecutionProvider",),
    "tensorrt": ("TensorrtExecutionProvider", "NvTensorRTRTXExecutionProvider"),
}
_SHORT_NAMES = {ep: short for short, eps in _EP_NAMES.items() for ep in eps}
_OPENVINO_PLUGIN = "onnxruntime_ep_openvino"
_OPENVINO_DEVICE_ORDER = ("CPU", "GPU", "NPU")
# Lets a session say which provider runs its nodes (only asked for when it is not the CPU).
_RECORD_ASSIGNMENT = "session.record_ep_graph_assignment_info"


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


# -- providers ---------------------------------------------------------------------------------------


@dataclass
class _Plan:
    """How a session is put on a provider: by name (built in) or by plugin devices."""

    provider: str
    providers: list[Any] = field(default_factory=list)  # for InferenceSession(providers=...)
    devices: list[Any] = field(default_factory=list)  # OrtEpDevice, for SessionOptions.add_provider_for_devices
    options: dict[str, str] = field(default_factory=dict)  # the plugin's provider options
    detail: str = ""  # e.g. the OpenVINO device and precision, for the log


class ProviderState:
    """What one process has learnt about providers: plugin registrations, and which fell back.

    onnxruntime keeps one registry of plugin libraries per process and refuses a
    second registration, so ``register`` runs once per library. ``fallback``
    logs the first fallback of each provider and stays quiet after that; a
    provider that failed to initialise is not tried again. One instance, the
    default of ``make_session``, serves the process; tests pass their own.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._registered: dict[str, str | None] = {}  # plugin module -> None, or why it cannot be registered
        self._warned: set[str] = set()
        self._failed: dict[str, str] = {}  # provider -> why it failed to initialise

    def register(self, module_name: str) -> str | None:
        """Register a plugin's library with onnxruntime (once); None, or why not."""
        with self._lock:
            if module_name not in self._registered:
                self._registered[module_name] = _register_plugin(module_name)
            return self._registered[module_name]

    def failed(self, provider: str) -> str | None:
        with self._lock:
            return self._failed.get(provider)

    def fallback(self, provider: str, reason: str, *, failed: bool = False) -> None:
        """Log (once per provider, on one line) that sessions asked for on ``provider`` run on the CPU instead."""
        reason = " ".join(reason.split())  # onnxruntime's messages may span lines
        with self._lock:
            if failed:
                self._failed.setdefault(provider, reason)
            if provider in self._warned:
                return
            self._warned.add(provider)
        log.warning("inference provider %s: %s; using the CPU provider", provider, reason)


_DEFAULT_STATE = ProviderState()


def _register_plugin(module_name: str) -> str | None:
    import onnxruntime as ort

    if not hasattr(ort, "register_execution_provider_library"):
        return f"onnxruntime {ort.__version__} cannot load provider plugins (1.23 or later can)"
    try:
        plugin = importlib.import_module(module_name)
    except ImportError:
        return f"{module_name.replace('_', '-')} is not installed"
    try:
        ort.register_execution_provider_library(module_name, plugin.get_library_path())
    except Exception as exc:
        if "already registered" not in str(exc).lower():  # by another part of this process
            return f"its plugin library cannot be registered ({exc})"
    return None


def _plugin_devices(provider: str) -> list[Any]:
    import onnxruntime as ort

    if not hasattr(ort, "get_ep_devices"):
        return []
    return [d for d in ort.get_ep_devices() if d.ep_name in _EP_NAMES[provider]]


def _cpu_vendor() -> str:
    import onnxruntime as ort

    for d in ort.get_ep_devices() if hasattr(ort, "get_ep_devices") else []:
        if d.ep_name == _CPU_EP and d.device.vendor:
            return str(d.device.vendor)
    return "unknown"


def _openvino_options(device: str, precision: str, intra_threads: int) -> tuple[dict[str, str], str]:
    # OpenVINO runs its own threads: as many as the CPU provider would have had.
    options = {"num_of_threads": str(max(1, intra_threads))}
    detail = device
    hint = OPENVINO_PRECISION.get(precision)
    if hint:
        # The provider's "precision" option does not reach the CPU plugin; OpenVINO's own property does.
        options["load_config"] = json.dumps({device.split(".")[0]: {"INFERENCE_PRECISION_HINT": hint}})
        detail += f", {precision}"
    return options, detail


def _plan(provider: str, precision: str, intra_threads: int, state: ProviderState) -> _Plan | str:
    """How to run on ``provider`` (not "auto"), or why it cannot run here."""
    import onnxruntime as ort

    if provider == "cpu":
        return _Plan("cpu", providers=[_CPU_EP])
    if provider not in _EP_NAMES:
        return f"unknown provider (one of {', '.join(PROVIDERS)}, auto)"
    built_in = [ep for ep in _EP_NAMES[provider] if ep in ort.get_available_providers()]
    if provider == "openvino":
        if built_in:
            options, detail = _openvino_options("CPU", precision, intra_threads)
            return _Plan(provider, providers=[(built_in[0], {"device_type": "CPU", **options}), _CPU_EP], detail=detail)
        why = state.register(_OPENVINO_PLUGIN)
        if why:
            return why
        devices = _plugin_devices(provider)
        if not devices:
            return f"the OpenVINO plugin offers no device here (it serves Intel CPUs, GPUs and NPUs; this CPU is {_cpu_vendor()}'s)"
        rank = {name: i for i, name in enumerate(_OPENVINO_DEVICE_ORDER)}
        device = min(devices, key=lambda d: rank.get(str(d.ep_metadata.get("ov_device", "")).split(".")[0], len(rank)))
        options, detail = _openvino_options(str(device.ep_metadata.get("ov_device", "CPU")), precision, intra_threads)
        return _Plan(provider, devices=[device], options=options, detail=detail)
    if built_in:
        chain = [built_in[0], "CUDAExecutionProvider"] if provider == "tensorrt" else [built_in[0]]
        usable = [ep for ep in chain if ep in ort.get_available_providers()]
        return _Plan(provider, providers=[*usable, _CPU_EP])
    devices = _plugin_devices(provider)
    if devices:
        return _Plan(provider, devices=devices[:1])
    return f"onnxruntime here has no {_EP_NAMES[provider][0]} (onnxruntime-gpu brings cuda and tensorrt)"


def _usable(provider: str, precision: str, intra_threads: int, state: ProviderState) -> _Plan | str:
    """``_plan``, unless the provider already failed to initialise in this process."""
    return state.failed(provider) or _plan(provider, precision, intra_threads, state)


def provider_unavailable(provider: str, state: ProviderState | None = None) -> str | None:
    """None if ``provider`` can be asked for here, else why not (no session is made, nothing is logged)."""
    if provider == "auto":
        return None
    plan = _usable(provider, "auto", 1, state or _DEFAULT_STATE)
    return plan if isinstance(plan, str) else None


def available_providers(state: ProviderState | None = None) -> list[str]:
    """The providers that can be asked for here, in "auto"'s order (always ending with "cpu")."""
    return [p for p in AUTO_ORDER if provider_unavailable(p, state) is None]


def resolve_provider(provider: str, state: ProviderState | None = None) -> str:
    """Resolve "auto" to the first available of tensorrt, cuda, openvino, cpu; any other name stays as it is."""
    return available_providers(state)[0] if provider == "auto" else provider


def active_provider(session) -> str:
    """The provider that runs ``session``: "cpu", "openvino", "cuda", "tensorrt" (or an EP's own name).

    The first of the session's providers (in their order of precedence) that
    holds any of the model's nodes, where the session recorded that (those
    ``make_session`` puts on another provider do); else its first provider.
    """
    names = list(session.get_providers()) or [_CPU_EP]
    try:
        holding = {sub.ep_name for sub in session.get_provider_graph_assignment_info() if len(sub.get_nodes())}
    except Exception:  # not recorded, or an onnxruntime without it
        holding = set()
    if holding:
        ranked = [ep for ep in names if ep in holding] + sorted(holding - set(names) - {_CPU_EP})
        ep = ranked[0] if ranked else _CPU_EP
    else:
        ep = names[0]
    return _SHORT_NAMES.get(ep, ep)


def _create(model_bytes: bytes, intra_threads: int, plan: _Plan):
    import onnxruntime as ort

    opts = session_options(intra_threads)
    if plan.provider != "cpu":
        opts.add_session_config_entry(_RECORD_ASSIGNMENT, "1")
    if plan.devices:
        opts.add_provider_for_devices(plan.devices, plan.options)
        return ort.InferenceSession(model_bytes, sess_options=opts, enable_fallback=0)
    # No silent retry on the CPU inside onnxruntime: make_session decides, and says so once.
    return ort.InferenceSession(model_bytes, sess_options=opts, providers=plan.providers, enable_fallback=0)


def make_session(
    model_bytes: bytes,
    intra_threads: int,
    path: Path,
    expected: str,
    provider: str = "cpu",
    precision: str = "auto",
    state: ProviderState | None = None,
):
    """An onnxruntime session for the model on ``provider`` ("auto": the fastest here), else on the CPU.

    ``precision`` is OpenVINO's inference precision (ignored by the others).
    Which provider runs it: ``active_provider(session)``.
    """
    state = state or _DEFAULT_STATE
    wanted = resolve_provider(provider, state)
    plan = _usable(wanted, precision, intra_threads, state)
    if isinstance(plan, str):
        state.fallback(wanted, plan)
        plan = _Plan("cpu", providers=[_CPU_EP])
    if plan.provider != "cpu":
        try:
            sess = _create(model_bytes, intra_threads, plan)
        except Exception as exc:
            error = f"it failed to initialise ({type(exc).__name__}: {str(exc)[:300]})"
        else:
            runs = active_provider(sess)
            if runs == plan.provider:
                log.debug("session for %s on %s (%s)", path, plan.provider, plan.detail or "its default device")
                return sess
            error = f"it took none of the model's nodes (they run on {runs})"
        # The CPU must load the model too, or it is the model that is at fault, not the provider.
        sess = _create_cpu(model_bytes, intra_threads, path, expected)
        state.fallback(plan.provider, error, failed=True)
        return sess
    return _create_cpu(model_bytes, intra_threads, path, expected)


def _create_cpu(model_bytes: bytes, intra_threads: int, path: Path, expected: str):
    try:
        return _create(model_bytes, intra_threads, _Plan("cpu", providers=[_CPU_EP]))
    except Exception as exc:
        raise ModelError(f"model {path} cannot be loaded by onnxruntime ({exc}); expected {expected}") from None


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)
