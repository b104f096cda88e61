"""The footage suite: every real clip with person boxes, tracked as the appliance would, scored by region and distance.

A clip is a folder of ``../shared/media`` (or any folder given) in MOTChallenge's layout: ``gt.txt``
(``frame,id,x,y,w,h,...``, frames from 1), ``seqinfo.ini`` (its ``frameRate``) and the video
(``video.mp4``, or the ``imDir`` of images that ``seqinfo.ini`` names). Each clip is tracked with the
given configuration by the same ``Pipeline`` the daemon runs, and scored with TrackEval on the
cylinder (the panorama's width), as ``appliance eval --width`` does:

* **all**: the whole clip;
* **per region**, by where a box's centre is: *below* the band (pitch under
  ``detection.band.pitch_bottom``), *level* (in the band) or *above* it;
* **per distance**, with the box's angular height as its proxy: *near* (at least
  ``NEAR_DEG``), *mid*, *far* (under ``FAR_DEG``).

A subset is scored as MOTChallenge scores a sequence with regions to ignore: its ground-truth
boxes are kept; a result box counts for the subset when it matches (IoU 0.5, one to one per frame)
a ground-truth box of the subset, or, matching none, when it lies in the subset itself. So a false
box below the band counts against "below" and nowhere else, and a person near the camera whose box
is found counts for "near".

**A person across the seam** is one box here, wrapping the left/right edge; a flat picture's annotation boxes
only the part on one side (the published sets do: ``panoramic_meeting_a`` and ``_b`` each have one seated
person there, boxed from the left edge only). ``cut_at_seam`` scores such a result box by its part on the side
whose edge a ground-truth box of that frame touches, as the annotation did; elsewhere a box stays whole.

Beside the metrics: **ghost track-frames beyond the band** (result boxes centred outside the band
that match no person) and **the time to a track**: for each person, the seconds from their first
ground-truth box to the first frame a result box matches them (confirmation included).
"""

from __future__ import annotations

import configparser
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from .. import geometry
from ..config import ApplianceConfig
from ..errors import ApplianceError
from . import metrics as ev
from .mot import load_mot

#: a box at least this many degrees high is "near" (a seated person's visible part within about 1.5 m, a standing
#: person's whole height within about 3 m of a lens at table height)
NEAR_DEG = 30.0
#: a box under this many degrees high is "far" (a seated person beyond about 3 m)
FAR_DEG = 15.0
#: a ground-truth box this close (pixels) to the panorama's left or right edge was cut there by the annotation
SEAM_EDGE_PX = 2.0
#: the IoU at which a result box is the person's (MOTChallenge's threshold)
MATCH_IOU = 0.5

REGIONS = ("below", "level", "above")
DISTANCES = ("near", "mid", "far")
SUBSETS = ("all",) + REGIONS + DISTANCES
#: the columns the suite prints, of ``metrics.COLUMNS``
SHOWN = ("MOTA", "IDF1", "HOTA", "Rcll", "Prcn", "IDSW", "FM")


class FootageError(ApplianceError):
    """A clip folder that cannot be read: the message names the folder and what is wrong."""


@dataclass(frozen=True)
class Clip:
    """One annotated clip: its name (the folder's), the video or image folder, the ground truth and its rate."""

    name: str
    video: Path
    gt: Path
    fps: float


def find_clips(media: Path) -> list[Clip]:
    """Every annotated clip folder directly under ``media`` (sorted by name): those with a ``gt.txt``."""
    if not media.is_dir():
        raise FootageError(f"{media}: no such folder of footage")
    return [read_clip(d) for d in sorted(media.iterdir()) if (d / "gt.txt").is_file()]


def read_clip(folder: Path) -> Clip:
    info = configparser.ConfigParser()
    ini = folder / "seqinfo.ini"
    fps, im_dir = 30.0, None
    if ini.is_file():
        try:
            info.read(ini)
            seq = info["Sequence"]
            fps = float(seq.get("frameRate", "30"))
            im_dir = seq.get("imDir")
        except (configparser.Error, KeyError, ValueError) as exc:
            raise FootageError(f"{ini}: not a MOTChallenge seqinfo.ini ({exc})") from None
        if not (math.isfinite(fps) and fps > 0):
            raise FootageError(f"{ini}: frameRate must be a positive number, got {fps}")
    for candidate in [folder / "video.mp4", *(sorted(folder.glob("*.mp4"))), *([folder / im_dir] if im_dir else [])]:
        if candidate.exists():
            return Clip(folder.name, candidate, folder / "gt.txt", fps)
    raise FootageError(f"{folder}: has gt.txt but no video.mp4 and no image folder")


# -- where a box is ----------------------------------------------------------------------------------


def box_regions(boxes: np.ndarray, height: int, band_top: float, band_bottom: float) -> np.ndarray:
    """(K,) region name of each box (K, 4) of a panorama ``height`` high, by its centre's pitch."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    pitch = 90.0 - (boxes[:, 1] + boxes[:, 3] / 2.0) / height * 180.0
    return np.where(pitch < band_bottom, "below", np.where(pitch > band_top, "above", "level"))


def box_distances(boxes: np.ndarray, height: int) -> np.ndarray:
    """(K,) distance class of each box (K, 4), by its angular height (degrees of a panorama ``height`` high)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    deg = boxes[:, 3] / height * 180.0
    return np.where(deg >= NEAR_DEG, "near", np.where(deg < FAR_DEG, "far", "mid"))


def match_frame(gt: np.ndarray, res: np.ndarray, width: float) -> np.ndarray:
    """(K_res,) the index of the ground-truth box each result box matches in one frame (IoU >= 0.5, one to one), -1
    for none. ``gt``, ``res``: (N, 4), (K, 4) boxes on the cylinder of circumference ``width``."""
    out = np.full(len(res), -1, dtype=np.int64)
    if not len(gt) or not len(res):
        return out
    iou = geometry.cylinder_iou(gt, res, width)
    rows, cols = linear_sum_assignment(-iou)
    good = iou[rows, cols] >= MATCH_IOU
    out[cols[good]] = rows[good]
    return out


def cut_at_seam(gt: np.ndarray, res: np.ndarray, width: float) -> np.ndarray:
    """Result rows (K, 7+: frame, id, x, y, w, h, ...) with each box that crosses the seam cut to its part on one side,
    where a ground-truth box of the same frame (rows (N, 6+)) touches that side's edge (within ``SEAM_EDGE_PX``) and
    overlaps the part: of the two sides, the one whose part overlaps such a box more (IoU). A copy; other rows as given."""
    out = np.array(res, dtype=np.float64, copy=True)
    if not len(out) or not len(gt):
        return out
    x = np.mod(out[:, 2], width)
    crossing = x + out[:, 4] > width
    for i in np.flatnonzero(crossing):
        g = gt[gt[:, 0] == out[i, 0], 2:6]
        left_edge = g[g[:, 0] <= SEAM_EDGE_PX]
        right_edge = g[g[:, 0] + g[:, 2] >= width - SEAM_EDGE_PX]
        y, w, h = out[i, 3], out[i, 4], out[i, 5]
        parts = [
            (np.array([[0.0, y, x[i] + w - width, h]]), left_edge),  # the part past the seam, at the left edge
            (np.array([[x[i], y, width - x[i], h]]), right_edge),  # the part before it, at the right edge
        ]
        best, best_iou = None, 0.0
        for part, edge in parts:
            if len(edge):
                iou = float(geometry.cylinder_iou(part, edge, width).max())
                if iou > best_iou:
                    best, best_iou = part[0], iou
        if best is not None:
            out[i, 2:6] = best
    return out


@dataclass
class Labelled:
    """A clip's ground truth and result rows (frame, id, x, y, w, h, conf), each row's subset labels and matches."""

    gt: np.ndarray
    res: np.ndarray
    gt_labels: dict[str, np.ndarray]  # "region" / "distance" -> (len(gt),) names
    res_labels: dict[str, np.ndarray]  # the result boxes' own
    res_match: np.ndarray  # (len(res),) the gt row each result row matches, -1 for none


def label(gt: np.ndarray, res: np.ndarray, width: int, height: int, band_top: float, band_bottom: float) -> Labelled:
    """Each row's region and distance, and the one-to-one matches of result rows to ground truth, frame by frame.

    A person (a ground-truth id) has one region and one distance over the clip: those of their median box (median
    centre row, median height), so that a person whose box hovers at a boundary is not cut into fragments. A result
    box that matches a person takes that person's; one that matches nobody is judged by its own box."""
    res_match = np.full(len(res), -1, dtype=np.int64)
    frames = np.union1d(gt[:, 0], res[:, 0])
    for f in frames:
        gi = np.flatnonzero(gt[:, 0] == f)
        ri = np.flatnonzero(res[:, 0] == f)
        m = match_frame(gt[gi, 2:6], res[ri, 2:6], width)
        res_match[ri[m >= 0]] = gi[m[m >= 0]]

    def labels(boxes: np.ndarray) -> dict[str, np.ndarray]:
        return {"region": box_regions(boxes, height, band_top, band_bottom), "distance": box_distances(boxes, height)}

    typical = gt[:, 2:6].copy()
    for pid in np.unique(gt[:, 1]):
        rows = gt[:, 1] == pid
        centre, h = np.median(gt[rows, 3] + gt[rows, 5] / 2.0), np.median(gt[rows, 5])
        typical[rows] = (0.0, centre - h / 2.0, 1.0, h)
    return Labelled(gt, res, labels(typical), labels(res[:, 2:6]), res_match)


def subset_rows(lab: Labelled, subset: str) -> tuple[np.ndarray, np.ndarray]:
    """The ground-truth and result rows that count for ``subset`` (module docstring)."""
    if subset == "all":
        return lab.gt, lab.res
    kind = "region" if subset in REGIONS else "distance"
    gt_in = lab.gt_labels[kind] == subset
    matched = lab.res_match >= 0
    res_in = np.where(matched, gt_in[np.maximum(lab.res_match, 0)], lab.res_labels[kind] == subset)
    return lab.gt[gt_in], lab.res[res_in]


def ghost_frames(lab: Labelled) -> int:
    """Result boxes centred beyond the band that match no person."""
    return int(((lab.res_labels["region"] != "level") & (lab.res_match < 0)).sum())


def time_to_track(lab: Labelled, fps: float) -> list[float | None]:
    """Per person (ground-truth id, sorted): seconds from their first box to the first frame a result box matches
    one of their boxes; None when none ever does."""
    out: list[float | None] = []
    matched_gt_frames: dict[int, float] = {}
    for g in lab.res_match[lab.res_match >= 0]:
        pid, f = int(lab.gt[g, 1]), float(lab.gt[g, 0])
        matched_gt_frames[pid] = min(f, matched_gt_frames.get(pid, math.inf))
    for pid in np.unique(lab.gt[:, 1]).astype(int):
        first = float(lab.gt[lab.gt[:, 1] == pid, 0].min())
        hit = matched_gt_frames.get(int(pid))
        out.append(None if hit is None else (hit - first) / fps)
    return out


# -- one clip, tracked --------------------------------------------------------------------------------


@dataclass
class ClipResult:
    """One clip scored: per subset the TrackEval result (None where the subset has no box at all)."""

    clip: Clip
    frames: int
    size: tuple[int, int]
    by_subset: dict[str, ev.SequenceResult | None]
    gt_boxes: dict[str, int]
    ghosts: int
    time_to_track: list[float | None]
    ms_per_frame: float
    detect_ms_per_frame: float
    res: np.ndarray = field(repr=False)


def track_clip(cfg: ApplianceConfig, clip: Clip, max_frames: int | None = None) -> tuple[np.ndarray, tuple[int, int], int, float, float]:
    """Track ``clip`` with ``cfg`` as ``appliance track`` does: (result rows, frame size, frames, ms per frame, detector
    ms per frame)."""
    from ..camera.sources import open_source
    from ..pipeline import Pipeline

    src = open_source(clip.video)
    pipe = Pipeline(cfg, fps=src.fps or clip.fps)
    rows: list[tuple[float, ...]] = []
    size = (0, 0)
    n = 0
    detect_ms = 0.0
    start = time.perf_counter()
    try:
        for frame in src:
            if max_frames and n >= max_frames:
                break
            result = pipe.process(frame.image, frame.index, frame.timestamp)
            size = result.size
            detect_ms += result.times.detect_ms
            for t in result.tracks:
                rows.append((frame.index + 1, t.id, *(float(v) for v in t.box), t.confidence))
            n += 1
    finally:
        pipe.close()
    elapsed_ms = (time.perf_counter() - start) * 1000.0
    if not n:
        raise FootageError(f"{clip.video}: no frame could be read")
    return np.array(rows, dtype=np.float64).reshape(-1, 7), size, n, elapsed_ms / n, detect_ms / n


def score_clip(
    clip: Clip, gt: np.ndarray, res: np.ndarray, size: tuple[int, int], frames: int, band: tuple[float, float]
) -> tuple[dict[str, ev.SequenceResult | None], dict[str, int], int, list[float | None]]:
    """Per-subset TrackEval results, ground-truth boxes per subset, ghost track-frames, time to track per person."""
    gt = gt[gt[:, 0] <= frames]
    width, height = size
    res = cut_at_seam(gt, res, float(width))
    lab = label(gt, res, width, height, *band)
    by_subset: dict[str, ev.SequenceResult | None] = {}
    counts: dict[str, int] = {}
    for s in SUBSETS:
        g, r = subset_rows(lab, s)
        counts[s] = len(g)
        by_subset[s] = ev.evaluate_sequence(clip.name, g, r, float(width), frames) if len(g) or len(r) else None
    return by_subset, counts, ghost_frames(lab), time_to_track(lab, clip.fps)


def evaluate_clip(cfg: ApplianceConfig, clip: Clip, max_frames: int | None = None) -> ClipResult:
    gt = load_mot(clip.gt, True)
    res, size, frames, ms, detect_ms = track_clip(cfg, clip, max_frames)
    band = (cfg.detection.band.pitch_top, cfg.detection.band.pitch_bottom)
    by_subset, counts, ghosts, ttt = score_clip(clip, gt, res, size, frames, band)
    return ClipResult(clip, frames, size, by_subset, counts, ghosts, ttt, ms, detect_ms, res)


def run_footage(
    cfg: ApplianceConfig, clips: Sequence[Clip], max_frames: int | None = None, progress: Callable[[str], None] | None = None
) -> list[ClipResult]:
    out = []
    for clip in clips:
        if progress:
            progress(f"tracking {clip.name} ...")
        out.append(evaluate_clip(cfg, clip, max_frames))
    return out


# -- the table ---------------------------------------------------------------------------------------


def _row(r: ev.SequenceResult | None) -> dict | None:
    return None if r is None else ev.table_row(r)


def summary(results: Sequence[ClipResult]) -> dict:
    """Per clip and in total: per subset the shown metrics and its ground-truth boxes; ghosts; time to track."""
    out: dict = {"clips": {}, "near_deg": NEAR_DEG, "far_deg": FAR_DEG}
    for cr in results:
        out["clips"][cr.clip.name] = _clip_summary(
            {s: _row(cr.by_subset[s]) for s in SUBSETS}, cr.gt_boxes, cr.ghosts, cr.time_to_track, cr.frames
        )
        out["clips"][cr.clip.name].update(
            {"ms_per_frame": round(cr.ms_per_frame, 1), "detect_ms_per_frame": round(cr.detect_ms_per_frame, 1)}
        )
    if len(results) > 1:
        total_rows = {}
        for s in SUBSETS:
            parts = [r for r in (cr.by_subset[s] for cr in results) if r is not None]
            total_rows[s] = ev.table_row(ev.combine(parts)) if parts else None
        out["clips"]["Total"] = _clip_summary(
            total_rows,
            {s: sum(cr.gt_boxes[s] for cr in results) for s in SUBSETS},
            sum(cr.ghosts for cr in results),
            [t for cr in results for t in cr.time_to_track],
            sum(cr.frames for cr in results),
        )
    return out


def _clip_summary(rows: dict[str, dict | None], counts: dict[str, int], ghosts: int, ttt: list[float | None], frames: int) -> dict:
    found = sorted(t for t in ttt if t is not None)
    return {
        "frames": frames,
        "subsets": {s: _shown(rows[s], counts[s]) for s in SUBSETS},
        "ghost_track_frames": ghosts,
        "people": len(ttt),
        "never_tracked": len(ttt) - len(found),
        "time_to_track_s": {
            "median": float(np.median(found)) if found else None,
            "max": found[-1] if found else None,
        },
    }


def _shown(row: dict | None, boxes: int) -> dict | None:
    return None if row is None else {**{c: row[c] for c in SHOWN}, "boxes": boxes}


def format_summary(s: dict) -> str:
    lines = []
    header = f"{'':<22}{'boxes':>7}" + "".join(f"{c:>7}" for c in SHOWN)
    for name, c in s["clips"].items():
        ttt = c["time_to_track_s"]
        med = "-" if ttt["median"] is None else f"{ttt['median']:.2f}"
        mx = "-" if ttt["max"] is None else f"{ttt['max']:.2f}"
        timing = f", {c['ms_per_frame']:.1f} ms a frame ({c['detect_ms_per_frame']:.1f} detecting)" if "ms_per_frame" in c else ""
        lines.append(
            f"{name}: {c['frames']} frames, {c['people']} people; ghost track-frames beyond the band {c['ghost_track_frames']}; "
            f"time to a track median {med} s, max {mx} s, never {c['never_tracked']}{timing}"
        )
        lines.append(header)
        for sub in SUBSETS:
            row = c["subsets"][sub]
            label_ = sub if sub in ("all",) else (f"  region {sub}" if sub in REGIONS else f"  distance {sub}")
            if row is None:
                lines.append(f"{label_:<22}{0:>7}" + "".join(f"{'-':>7}" for _ in SHOWN))
                continue
            lines.append(f"{label_:<22}{row['boxes']:>7}" + "".join(f"{ev.format_value(col, row[col]):>7}" for col in SHOWN))
        lines.append("")
    lines.append(f"distance by box height: near >= {s['near_deg']:.0f} deg, far < {s['far_deg']:.0f} deg; IoU {MATCH_IOU} on the cylinder")
    return "\n".join(lines)


def format_json(s: dict) -> str:
    return json.dumps(s, indent=2)
