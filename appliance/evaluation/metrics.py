"""MOTChallenge evaluation, plain or on the cylinder.

The metrics are TrackEval's (HOTA, CLEAR, Identity: the MOTChallenge devkit's
own implementation); this module loads MOTChallenge text files, checks them
line by line, and computes the IoU similarity that TrackEval matches on —
plain boxes, or, with ``width``, boxes on a cylinder of that circumference, so
that a box written as x = 1275, w = 40 matches one written as x = -5, w = 40.

Values are reported as the devkit does: IoU threshold 0.5, percentages, MOTP
as the mean IoU of matches in percent, FAR as false positives per frame.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import geometry
from ..errors import ApplianceError
from .mot import EvalInputError, load_mot

COLUMNS = ["IDF1", "IDP", "IDR", "Rcll", "Prcn", "FAR", "GT", "MT", "PT", "ML", "FP", "FN", "IDSW", "FM", "MOTA", "MOTP", "MOTAL", "HOTA"]
INTEGER_COLUMNS = {"GT", "MT", "PT", "ML", "FP", "FN", "IDSW", "FM"}


def _trackeval_metrics():
    try:
        # trackeval prints a notice about optional datasets it cannot import: not ours to show.
        with contextlib.redirect_stdout(io.StringIO()):
            from trackeval.metrics import CLEAR, HOTA, Identity
    except ImportError as exc:
        raise ApplianceError(
            f"the evaluation needs TrackEval ({exc}); `make install` installs it "
            "(pip install --no-deps 'trackeval>=1.3,<1.4': it declares opencv-python, which clashes with opencv-python-headless)"
        ) from None
    quiet = {"PRINT_CONFIG": False}
    return [HOTA(quiet), CLEAR({**quiet, "THRESHOLD": 0.5}), Identity({**quiet, "THRESHOLD": 0.5})]


def build_sequence(gt: np.ndarray, res: np.ndarray, width: float | None, num_frames: int | None = None) -> dict:
    """TrackEval's per-sequence input: ids made contiguous, IoU similarity per frame."""
    n = int(max(gt[:, 0].max(initial=0), res[:, 0].max(initial=0), num_frames or 0))
    gt_map = {v: i for i, v in enumerate(np.unique(gt[:, 1]).astype(int))}
    tr_map = {v: i for i, v in enumerate(np.unique(res[:, 1]).astype(int))}
    data: dict[str, Any] = {
        "num_timesteps": n,
        "num_gt_ids": len(gt_map),
        "num_tracker_ids": len(tr_map),
        "num_gt_dets": len(gt),
        "num_tracker_dets": len(res),
        "gt_ids": [],
        "tracker_ids": [],
        "similarity_scores": [],
    }
    gt_by_frame = _split_by_frame(gt, n)
    res_by_frame = _split_by_frame(res, n)
    for g, r in zip(gt_by_frame, res_by_frame):
        data["gt_ids"].append(np.array([gt_map[int(v)] for v in g[:, 1]], dtype=int))
        data["tracker_ids"].append(np.array([tr_map[int(v)] for v in r[:, 1]], dtype=int))
        if width:
            sim = geometry.cylinder_iou(g[:, 2:6], r[:, 2:6], width)
        else:
            sim = geometry.box_iou(g[:, 2:6], r[:, 2:6])
        data["similarity_scores"].append(sim)
    return data


def _split_by_frame(rows: np.ndarray, n: int) -> list[np.ndarray]:
    order = np.argsort(rows[:, 0], kind="stable")
    rows = rows[order]
    bounds = np.searchsorted(rows[:, 0], np.arange(1, n + 2))
    return [rows[bounds[k] : bounds[k + 1]] for k in range(n)]


@dataclass
class SequenceResult:
    name: str
    raw: dict  # TrackEval's results by metric name
    num_frames: int


def evaluate_sequence(
    name: str, gt: np.ndarray, res: np.ndarray, width: float | None = None, num_frames: int | None = None
) -> SequenceResult:
    data = build_sequence(gt, res, width, num_frames)
    raw = {}
    for metric in _trackeval_metrics():
        raw[metric.get_name()] = metric.eval_sequence(data)
    return SequenceResult(name, raw, data["num_timesteps"])


def combine(results: list[SequenceResult]) -> SequenceResult:
    metrics = _trackeval_metrics()
    raw = {}
    for metric in metrics:
        name = metric.get_name()
        raw[name] = metric.combine_sequences({r.name: r.raw[name] for r in results})
    return SequenceResult("Total", raw, sum(r.num_frames for r in results))


def table_row(r: SequenceResult) -> dict:
    """The paper's columns, as the MOTChallenge devkit reports them."""
    clear, ident, hota = r.raw["CLEAR"], r.raw["Identity"], r.raw["HOTA"]

    def pct(v):
        return 100.0 * float(v)

    # The devkit's MOTAL, log10(IDSW + 1); TrackEval's own uses log10(IDSW).
    gt_dets = max(1.0, float(clear["CLR_TP"] + clear["CLR_FN"]))
    motal = 1.0 - (clear["CLR_FN"] + clear["CLR_FP"] + math.log10(clear["IDSW"] + 1)) / gt_dets
    return {
        "IDF1": pct(ident["IDF1"]),
        "IDP": pct(ident["IDP"]),
        "IDR": pct(ident["IDR"]),
        "Rcll": pct(clear["CLR_Re"]),
        "Prcn": pct(clear["CLR_Pr"]),
        "FAR": float(clear["CLR_FP"]) / max(1, r.num_frames),
        "GT": int(clear["MT"] + clear["PT"] + clear["ML"]),
        "MT": int(clear["MT"]),
        "PT": int(clear["PT"]),
        "ML": int(clear["ML"]),
        "FP": int(clear["CLR_FP"]),
        "FN": int(clear["CLR_FN"]),
        "IDSW": int(clear["IDSW"]),
        "FM": int(clear["Frag"]),
        "MOTA": pct(clear["MOTA"]),
        "MOTP": pct(clear["MOTP"]),
        "MOTAL": pct(motal),
        "HOTA": pct(np.mean(hota["HOTA"])),
    }


def table_with_total(results: list[SequenceResult]) -> dict[str, dict]:
    """{sequence name: row, ..., "Total": row} of evaluated sequences."""
    rows = {r.name: table_row(r) for r in results}
    rows["Total"] = table_row(combine(results))
    return rows


def evaluate(pairs: list[tuple[str, Path, Path]], width: float | None = None) -> dict[str, dict]:
    """{sequence name: row, ..., "Total": row} for (name, gt file, result file) pairs."""
    return table_with_total([evaluate_sequence(name, load_mot(gt, True), load_mot(res, False), width) for name, gt, res in pairs])


def read_seqmap(path: Path) -> list[tuple[str, Path, Path]]:
    """Lines ``name,gt_path,res_path`` (paths relative to the map's folder); '#' starts a comment."""
    pairs = []
    base = path.parent
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise EvalInputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    for lineno, line in enumerate(lines, start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) != 3:
            raise EvalInputError(f"{path}:{lineno}: expected name,gt_path,res_path")
        pairs.append((parts[0], base / parts[1], base / parts[2]))
    if not pairs:
        raise EvalInputError(f"{path}: no sequences")
    return pairs


def format_value(col: str, v) -> str:
    if col in INTEGER_COLUMNS:
        return str(int(v))
    if col == "FAR":
        return f"{v:.2f}"
    return f"{v:.1f}"


def format_table(rows: dict[str, dict], title: str | None = None) -> str:
    width = max(8, max(len(n) for n in rows) + 2)
    out = [title] if title else []
    out.append(f"{'Name':<{width}}" + "".join(f"{c:>7}" for c in COLUMNS))
    for name, row in rows.items():
        out.append(f"{name:<{width}}" + "".join(f"{format_value(c, row[c]):>7}" for c in COLUMNS))
    return "\n".join(out)


def format_csv(rows: dict[str, dict]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["sequence"] + COLUMNS)
    for name, row in rows.items():
        w.writerow([name] + [row[c] for c in COLUMNS])
    return buf.getvalue()


def format_json(rows: dict[str, dict]) -> str:
    return json.dumps(rows, indent=2)
