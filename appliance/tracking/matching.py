"""Assignment: Hungarian matching under a cost ceiling, and DeepSORT's matching cascade."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

INFTY_COST = 1e5

CostFn = Callable[[Sequence[int], Sequence[int]], np.ndarray]


def min_cost_matching(cost_fn: CostFn, max_distance: float, track_idx: Sequence[int], det_idx: Sequence[int]):
    """Hungarian assignment of ``track_idx`` to ``det_idx``; pairs costing more than max_distance are refused.

    Returns (matches as (track, detection) pairs, unmatched tracks, unmatched detections).
    """
    if len(track_idx) == 0 or len(det_idx) == 0:
        return [], list(track_idx), list(det_idx)
    cost = cost_fn(track_idx, det_idx)
    if cost.shape == (1, 1):  # one pair: the assignment is that pair (no solver call)
        if cost[0, 0] <= max_distance:
            return [(track_idx[0], det_idx[0])], [], []
        return [], list(track_idx), list(det_idx)
    cost = np.where(cost > max_distance, max_distance + 1e-5, cost)
    rows, cols = linear_sum_assignment(cost)
    kept = (cost[rows, cols] <= max_distance).tolist()
    matched_t = {r for r, k in zip(rows.tolist(), kept) if k}
    matched_d = {c for c, k in zip(cols.tolist(), kept) if k}
    matches = [(track_idx[r], det_idx[c]) for r, c, k in zip(rows.tolist(), cols.tolist(), kept) if k]
    unmatched_t = [t for i, t in enumerate(track_idx) if i not in matched_t]
    unmatched_d = [d for i, d in enumerate(det_idx) if i not in matched_d]
    return matches, unmatched_t, unmatched_d


def matching_cascade(cost_fn: CostFn, max_distance: float, ages: Sequence[int], track_idx: Sequence[int], det_idx: Sequence[int]):
    """DeepSORT's cascade: tracks seen most recently choose first.

    ``ages[i]`` is frames since track ``track_idx[i]`` was last updated. Levels
    with no track are skipped: they would match nothing and change nothing.
    """
    unmatched_d = list(det_idx)
    matches = []
    by_age: dict[int, list[int]] = {}
    for t, a in zip(track_idx, ages):
        by_age.setdefault(a, []).append(t)
    for age in sorted(by_age):
        if not unmatched_d:
            break
        m, _, unmatched_d = min_cost_matching(cost_fn, max_distance, by_age[age], unmatched_d)
        matches += m
    matched = {t for t, _ in matches}
    return matches, [t for t in track_idx if t not in matched], unmatched_d
