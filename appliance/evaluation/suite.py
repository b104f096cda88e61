"""The scenario suite: the paper's Basic360 comparison rebuilt on scripted scenes.

Each scenario's ground truth goes through a simulated detector twice:

* proposed: the sectioned detector (boxes seen at the section scale, whole on
  the cylinder) and DeepSORT on the cylinder;
* baseline: the whole-band detector (boxes seen at the band's smaller scale, a
  person across the seam cut in two at the image edges) and plain DeepSORT.

The two scales are the real ones of the default config on a 1280x720 frame
(416 px for a 426.7 px section: 0.975; for the 1280 px band: 0.325). Both
results are evaluated against the same ground truth on the cylinder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ApplianceConfig, TrackerConfig
from ..pipeline import build_tracker
from . import metrics as ev
from .simulate import FrameDetections, Scenario, SimulatedDetector, basic360, ground_truth

SECTION_SCALE = 416 / (960 * 1280 / 2880)
BAND_SCALE = 416 / 1280


@dataclass(frozen=True)
class SuiteParams:
    frames: int = 240
    width: int = 1280
    height: int = 720
    speed: float = 1.0
    people: int = 2
    seed: int = 0
    miss_rate: float = 0.03
    jitter: float = 0.03
    false_positives: float = 0.1
    embedding_noise: float = 0.3
    # detection probability by the height a person has in the model's input (pixels)
    min_pixels: float = 12.0
    full_pixels: float = 48.0


def track_rows(dets: list[FrameDetections], params: TrackerConfig, width: float | None) -> np.ndarray:
    """MOT rows (frame, id, x, y, w, h, conf) of DeepSORT's output for simulated detections."""
    tracker = build_tracker(params, width)
    rows = []
    for f, fd in enumerate(dets, start=1):
        tracker.step(fd.boxes, fd.scores, fd.features)
        for t in tracker.output_tracks():
            x, y, w, h = t.box(width)
            rows.append((f, t.track_id, x, y, w, h, t.score))
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def run_scenario(sc: Scenario, p: SuiteParams, cfg: ApplianceConfig) -> dict[str, ev.SequenceResult]:
    gt = ground_truth(sc)
    gt7 = np.concatenate([gt, np.ones((len(gt), 1))], axis=1)
    common: dict[str, Any] = dict(
        miss_rate=p.miss_rate,
        jitter=p.jitter,
        false_positives=p.false_positives,
        embedding_noise=p.embedding_noise,
        min_pixels=p.min_pixels,
        full_pixels=p.full_pixels,
        seed=p.seed,
    )
    out: dict[str, ev.SequenceResult] = {}
    for method, scale, plain in (("baseline", BAND_SCALE * sc.width / 1280, True), ("proposed", SECTION_SCALE * sc.width / 1280, False)):
        dets = SimulatedDetector(input_scale=scale, plain=plain, **common).run(sc, gt)
        res = track_rows(dets, cfg.tracker, None if plain else float(sc.width))
        out[method] = ev.evaluate_sequence(sc.name, gt7, res, width=float(sc.width), num_frames=sc.frames)
    return out


def run_suite(p: SuiteParams, cfg: ApplianceConfig | None = None) -> tuple[dict[str, dict], dict[str, dict], list[Scenario]]:
    """(baseline rows, proposed rows, scenarios): the devkit columns per scenario and a Total row."""
    cfg = cfg or ApplianceConfig()
    scenarios = basic360(p.frames, p.width, p.height, p.speed, p.people, p.seed)
    results: dict[str, list[ev.SequenceResult]] = {"baseline": [], "proposed": []}
    for sc in scenarios:
        r = run_scenario(sc, p, cfg)
        for m in results:
            results[m].append(r[m])
    tables = {m: ev.table_with_total(rs) for m, rs in results.items()}
    return tables["baseline"], tables["proposed"], scenarios


def format_comparison(baseline: dict, proposed: dict, scenarios: list[Scenario]) -> str:
    lines = [
        ev.format_table(baseline, "The baseline method (whole band, plain DeepSORT)"),
        "",
        ev.format_table(proposed, "The proposed method (sections, DeepSORT on the cylinder)"),
        "",
        f"{'Name':<10}{'seam':>6}{'MOTA base':>11}{'MOTA prop':>11}{'dMOTA':>8}{'IDSW base':>11}{'IDSW prop':>11}{'dIDSW':>7}",
    ]
    crossing = {s.name: s.crosses_seam for s in scenarios}
    for name in baseline:
        b, q = baseline[name], proposed[name]
        seam = "" if name == "Total" else ("yes" if crossing[name] else "no")
        lines.append(
            f"{name:<10}{seam:>6}{b['MOTA']:11.1f}{q['MOTA']:11.1f}{q['MOTA'] - b['MOTA']:+8.1f}"
            f"{b['IDSW']:11d}{q['IDSW']:11d}{q['IDSW'] - b['IDSW']:+7d}"
        )
    return "\n".join(lines)


def write_chart(baseline: dict, proposed: dict, path: Path) -> None:
    """MOTA and IDF1 per scenario, baseline against proposed, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(baseline)
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    for ax, col in zip(axes, ("MOTA", "IDF1")):
        ax.bar(x - 0.2, [baseline[n][col] for n in names], 0.4, label="baseline", color="#9aa5b1")
        ax.bar(x + 0.2, [proposed[n][col] for n in names], 0.4, label="proposed", color="#1f77b4")
        ax.set_xticks(x, names, rotation=30)
        ax.set_ylabel(f"{col} (%)")
        ax.set_title(f"{col} per scenario")
        ax.axhline(0, color="black", linewidth=0.6)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(loc="lower left", framealpha=0.9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
