"""Benchmarks that print figures and ratios against a baseline measured in the same run.

``appliance bench detect``: ms per frame of the proposed sectioned detector,
split into preprocessing, inference and postprocessing, for each way of running
the sections (batched, threaded, a plain sequential loop), and the whole-band
baseline. The variants take turns frame by frame, so machine noise hits all alike.
"""

from __future__ import annotations

import json
import statistics

import numpy as np


def add_parser(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks (figures and ratios against a baseline in the same run)")
    bsub = b.add_subparsers(dest="bench", required=True)
    d = bsub.add_parser("detect", help="sectioned detection: stage times and parallel speed-up")
    d.add_argument("--source", default=None, help="video or image folder (default: the shared meeting clip, else synthetic)")
    d.add_argument("--frames", type=int, default=60, help="frames measured per variant")
    d.add_argument("--config")
    d.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    d.set_defaults(func=bench_detect)


def _load_frames(source, n: int) -> list[np.ndarray]:
    from .cli import _open

    frames = []
    for f in _open(source, n):
        frames.append(f.image)
        if len(frames) >= n:
            break
    return frames


def bench_detect(args) -> int:
    from . import models
    from .backends import load_backend
    from .config import load_config
    from .detect import BandDetector, SectionedDetector
    from .errors import ModelError

    cfg = load_config(args.config)
    dc = cfg.detector
    path = models.require_model(dc.model, cfg.models_dir, "a detector ONNX model (bench needs the real one)")
    backend = load_backend(dc.backend, path, dc.person_class, dc.score_threshold, dc.nms_iou)
    threads = dc.threads or models.available_cores()
    frames = _load_frames(args.source, args.frames)
    if not frames:
        raise ModelError("no frames to benchmark")
    variants = {
        "sequential": SectionedDetector(backend, cfg.detection, dc, "sequential", threads),
        "batch": SectionedDetector(backend, cfg.detection, dc, "batch", threads),
        "threads": SectionedDetector(backend, cfg.detection, dc, "threads", threads),
        "baseline (whole band)": BandDetector(backend, cfg.detection, dc, threads),
    }
    for det in variants.values():  # warm-up: session creation, first-run allocations
        for f in frames[:3]:
            det.detect(f)
    times = {name: [] for name in variants}
    boxes = {name: 0 for name in variants}
    for f in frames:
        for name, det in variants.items():
            boxes[name] += len(det.detect(f))
            t = det.timing
            times[name].append((t.preprocess_ms, t.inference_ms, t.postprocess_ms, t.total_ms))
    for det in variants.values():
        det.close()

    h, w = frames[0].shape[:2]
    result = {"frame_size": f"{w}x{h}", "frames": len(frames), "threads": threads, "sections": cfg.detection.sections,
              "input": f"{dc.input_width}x{dc.input_height}", "variants": {}}
    for name, rows in times.items():
        arr = np.array(rows)
        result["variants"][name] = {
            "preprocess_ms": float(np.median(arr[:, 0])),
            "inference_ms": float(np.median(arr[:, 1])),
            "postprocess_ms": float(np.median(arr[:, 2])),
            "total_ms": float(np.median(arr[:, 3])),
            "p95_total_ms": float(np.percentile(arr[:, 3], 95)),
            "boxes_per_frame": boxes[name] / len(frames),
        }
    seq = result["variants"]["sequential"]["total_ms"]
    for name, v in result["variants"].items():
        v["speedup_vs_sequential"] = seq / v["total_ms"] if v["total_ms"] else float("nan")
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"detection benchmark: {len(frames)} frames of {w}x{h}, {cfg.detection.sections} sections at {dc.input_width}x{dc.input_height}, {threads} threads (medians, ms)")
    print(f"{'variant':<24}{'pre':>8}{'infer':>8}{'post':>8}{'total':>8}{'p95':>8}{'boxes':>8}{'vs seq':>9}")
    for name, v in result["variants"].items():
        print(f"{name:<24}{v['preprocess_ms']:8.2f}{v['inference_ms']:8.2f}{v['postprocess_ms']:8.2f}{v['total_ms']:8.2f}"
              f"{v['p95_total_ms']:8.2f}{v['boxes_per_frame']:8.2f}{v['speedup_vs_sequential']:8.2f}x")
    best = min(("batch", "threads"), key=lambda n: result["variants"][n]["total_ms"])
    print(f"fastest parallel variant: {best} ({statistics.fmean([result['variants'][best]['total_ms']]):.1f} ms per frame)")
    return 0
