"""A second look at a view's small boxes: each is rendered again, zoomed in, and kept only where the detector
finds a person there (a cascade).

Beyond the band, what passes the plausibility rules and is not a person is mostly the backs of chairs seen
from above: boxes about 6 x 5 degrees, scored like distant seated people, which no size rule tells apart.
In a 416-pixel view of 70 degrees they are some 30 pixels high. Rendered again in a narrow view centred
on the box, so that it fills ``fill`` of the view's side, a person is found again and a chair back is not
(``tools/coverage_check.py``, docs/benchmarks.md, "Beyond the band").

* ``needs_zoom``: which boxes get the second look (less than ``below_deg`` high);
* ``zoom_view``: the narrow view centred on a box, turned as the view that found it (so a person upright
  there is upright here: around a pole people lie radially);
* ``found_in_zoom``: whether the zoomed view's detections hold a person where the box is;
* ``verify``: all of it for a frame's boxes, with the renderer and the detector passed in.

Pure functions of their arguments (the renderer and detector are callables); degrees; no state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..perspective import MAX_FOV_DEG, MIN_FOV_DEG, View
from ..rotation import matrix_to_ypr

#: a zoomed view is at least this wide (degrees): a tiny box is not magnified beyond it
ZOOM_MIN_FOV_DEG = 5.0
#: and at most this wide
ZOOM_MAX_FOV_DEG = 120.0
#: a detection in the zoomed view is the box's person only if its height is within these factors of the box's
HEIGHT_RATIO = (0.4, 2.5)
#: the look at a box a person within reach could fill (``plausibility.near_look``): the share of the view's side
#: its larger side fills, and the view's side (pixels): the whole person with room around them
NEAR_FILL = 0.5
NEAR_SIZE = 320


@dataclass(frozen=True)
class ZoomCheck:
    """The second look's parameters (module docstring)."""

    #: a view's box less than this many degrees high is looked at again (0: none is)
    below_deg: float = 12.0
    #: the share of the zoomed view's side that the box's larger side fills
    fill: float = 0.4
    #: the zoomed view's side, pixels (square; a multiple of 32, as the detector needs)
    size: int = 256
    #: the least score of the person the zoomed view must find there
    min_score: float = 0.4

    def __post_init__(self):
        if not (math.isfinite(self.below_deg) and 0.0 <= self.below_deg <= 90.0):
            raise ValueError(f"zoom check: below_deg must be within [0, 90] degrees (0: off), got {self.below_deg!r}")
        if not (math.isfinite(self.fill) and 0.05 <= self.fill <= 0.9):
            raise ValueError(f"zoom check: fill must be a share of the view within [0.05, 0.9], got {self.fill!r}")
        if isinstance(self.size, bool) or not isinstance(self.size, int) or not 64 <= self.size <= 1280 or self.size % 32:
            raise ValueError(f"zoom check: size must be a multiple of 32 pixels within [64, 1280], got {self.size!r}")
        if not (math.isfinite(self.min_score) and 0.0 <= self.min_score <= 1.0):
            raise ValueError(f"zoom check: min_score must be within [0, 1], got {self.min_score!r}")


def near_check(zoom: ZoomCheck) -> ZoomCheck:
    """The look at the boxes a person within reach could fill: every box it is given, in a view where the box fills
    ``NEAR_FILL`` of the side (at most ``ZOOM_MAX_FOV_DEG`` wide), ``NEAR_SIZE`` pixels, the person found at ``zoom``'s score."""
    return ZoomCheck(below_deg=90.0, fill=NEAR_FILL, size=NEAR_SIZE, min_score=zoom.min_score)


def needs_zoom(sizes_deg: np.ndarray, check: ZoomCheck) -> np.ndarray:
    """(N,) bool: the boxes of angular width and height ``sizes_deg`` (N, 2) that get the second look."""
    sizes = np.asarray(sizes_deg, dtype=np.float64).reshape(-1, 2)
    return sizes[:, 1] < check.below_deg


def zoom_fov_deg(width_deg: float, height_deg: float, fill: float) -> float:
    """The field of view (degrees) in which a box ``width_deg`` x ``height_deg`` centred on the axis fills ``fill``
    of the side with its larger side (gnomonic: ``tan(extent / 2) = fill * tan(fov / 2)``), clamped."""
    extent = math.radians(min(max(width_deg, height_deg, 0.0), 179.0))
    fov = 2.0 * math.degrees(math.atan(math.tan(extent / 2.0) / fill))
    return min(max(fov, ZOOM_MIN_FOV_DEG, MIN_FOV_DEG + 1e-6), ZOOM_MAX_FOV_DEG, MAX_FOV_DEG - 1e-6)


def zoom_view(direction: np.ndarray, up: np.ndarray, width_deg: float, height_deg: float, check: ZoomCheck) -> View:
    """The view centred on ``direction`` (3,), a box's centre, whose "up" is ``up`` (3,) (the image's up of the
    view that found the box) turned square to it, and wide enough for the box to fill ``check.fill`` of it."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    d = d / np.linalg.norm(d)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u - (u @ d) * d
    if np.linalg.norm(u) < 1e-6:  # up along the axis: any square up will do
        u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 0.0, 1.0])
    u = u / np.linalg.norm(u)
    right = np.cross(u, d)  # the view's columns: right, up, forward (perspective's convention)
    yaw, pitch, roll = matrix_to_ypr(np.stack([right, u, d], axis=1))
    return View(yaw, pitch, roll, zoom_fov_deg(width_deg, height_deg, check.fill), check.size, check.size)


def found_in_zoom(dets: np.ndarray, view: View, width_deg: float, height_deg: float, min_score: float) -> bool:
    """Whether detections ``dets`` (K, 5: x, y, w, h, score in ``view``'s pixels) hold a person scored ``min_score`` or
    more where the box of ``width_deg`` x ``height_deg``, centred in the view, is: their centre within half the larger
    of its and their extent of the view's centre, each way, and their height within ``HEIGHT_RATIO`` of its."""
    dets = np.asarray(dets, dtype=np.float64).reshape(-1, 5)
    t = math.tan(math.radians(view.hfov_deg) / 2.0)
    bw = view.width * math.tan(math.radians(width_deg) / 2.0) / t
    bh = view.height * math.tan(math.radians(height_deg) / 2.0) / t
    if bh <= 0.0 or not len(dets):
        return False
    x, y, w, h, s = dets.T
    dx = np.abs(x + w / 2.0 - view.width / 2.0)
    dy = np.abs(y + h / 2.0 - view.height / 2.0)
    ratio = h / bh
    hit = (s >= min_score) & (dx < 0.5 * np.maximum(bw, w)) & (dy < 0.5 * np.maximum(bh, h))
    return bool((hit & (ratio > HEIGHT_RATIO[0]) & (ratio < HEIGHT_RATIO[1])).any())


def verify(
    frame: np.ndarray,
    directions: np.ndarray,
    sizes_deg: np.ndarray,
    ups: np.ndarray,
    check: ZoomCheck,
    render: Callable[[np.ndarray, View], np.ndarray],
    infer: Callable[[Sequence[np.ndarray]], Sequence[np.ndarray]],
) -> tuple[np.ndarray, int]:
    """(keep (N,) bool, how many zoomed views were looked at) for boxes centred at ``directions`` (N, 3), of angular
    size ``sizes_deg`` (N, 2), found in views whose image's up is ``ups`` (N, 3): a box ``needs_zoom`` picks is
    kept only where ``found_in_zoom``; the others are kept. Copies of one box from overlapping views (a centre
    within half the larger height of a box looked at already) share its look and its verdict.
    ``render(frame, view)`` gives a view's picture, ``infer(pictures)`` the detections (K, 5) of each of a
    list of pictures (size, size, 3)."""
    sizes = np.asarray(sizes_deg, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    keep = np.ones(len(sizes), dtype=bool)
    picked = np.flatnonzero(needs_zoom(sizes, check))
    if not len(picked):
        return keep, 0
    leaders: list[int] = []
    leader_of = {}
    for i in picked:
        for j in leaders:
            apart = math.degrees(math.acos(min(1.0, max(-1.0, float(d[i] @ d[j])))))
            if apart < 0.5 * max(sizes[i, 1], sizes[j, 1]):
                leader_of[i] = j
                break
        else:
            leaders.append(int(i))
            leader_of[i] = int(i)
    views = [zoom_view(d[i], ups[i], sizes[i, 0], sizes[i, 1], check) for i in leaders]
    found = infer([render(frame, v) for v in views])
    verdict = {i: found_in_zoom(dets, v, sizes[i, 0], sizes[i, 1], check.min_score) for i, v, dets in zip(leaders, views, found)}
    for i in picked:
        keep[i] = verdict[leader_of[i]]
    return keep, len(leaders)
