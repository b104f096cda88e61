"""Run the tracker on simulated detections and tell which track IDs each person got."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from appliance import geometry
from appliance.config import ApplianceConfig, with_overrides
from appliance.evaluation.simulate import FrameDetections
from appliance.pipeline import build_tracker


def params(**overrides):
    cfg = ApplianceConfig()
    return with_overrides(cfg, tracker=overrides).tracker if overrides else cfg.tracker


def run_tracker(dets: list[FrameDetections], width: float | None, shift: float = 0.0, use_features=True, **overrides):
    """Per frame: list of (track id, box, gt id of the detection it follows or 0)."""
    tracker = build_tracker(params(**overrides), width)
    out = []
    for fd in dets:
        boxes = fd.boxes.copy()
        if shift:
            boxes[:, 0] = np.mod(boxes[:, 0] + shift, width)
        tracker.step(boxes, fd.scores, fd.features if use_features else None)
        out.append([(t.track_id, t.box(width)) for t in tracker.output_tracks()])
    return out


def ids_per_person(outputs, gt: np.ndarray, width: float, shift: float = 0.0, min_iou: float = 0.3):
    """{gt id: [track ids in order of first appearance]} and the count of frames with duplicate tracks."""
    ids: dict[int, list[int]] = {}
    duplicates = 0
    for f, tracks in enumerate(outputs, start=1):
        rows = gt[gt[:, 0] == f]
        if not len(rows) or not tracks:
            continue
        g = rows[:, 2:6].copy()
        g[:, 0] = np.mod(g[:, 0] + shift, width)
        tb = np.array([b for _, b in tracks])
        iou = geometry.cylinder_iou(g, tb, width)
        r, c = linear_sum_assignment(-iou)
        matched_tracks = set()
        for i, j in zip(r, c):
            if iou[i, j] >= min_iou:
                pid, tid = int(rows[i, 1]), tracks[j][0]
                matched_tracks.add(j)
                lst = ids.setdefault(pid, [])
                if not lst or lst[-1] != tid:
                    lst.append(tid)
        # a track left over that sits on a person already followed is a duplicate
        for j in range(len(tracks)):
            if j not in matched_tracks and iou[:, j].max() >= min_iou:
                duplicates += 1
    return ids, duplicates
