"""Which tiles one detector call takes.

A tile is one picture the detector is given: one of the ``n`` overlapping sections
the sectioned detector cuts the band into (detect.py), or one of the perspective
views that ``detection.coverage`` adds (coverage.py). When one call cannot take
all of them in a frame's time, ``TileScheduler``
picks ``per_call`` of them per call, so that detector time goes where the people
are while every tile is still looked at regularly. Pure: no threads, no I/O,
no clock of its own (the caller passes ``now``, in seconds on any monotonic clock).

Policy, in order, until ``per_call`` tiles are taken (ties by tile index):

1. "scan", due: a tile that would be older than ``scan_period_s`` by the time
   the next call could take it (its age + the recent interval between calls + the
   recent call duration exceeds the period), or that was never detected; oldest
   first, whatever the tracks say.
2. "tracked": an occupied tile that would likewise be older than
   ``track_period_s``; highest age x weight first.
3. "uncertain": the other occupied tiles, highest age x weight first: a
   tile's claim grows with how long its tracks have gone unchecked and with
   how much they need checking (the weight the caller passes).
4. "scan", round robin: the empty tiles, oldest first, so none waits on
   its deadline alone.

``per_call == n`` takes every tile every call (reason "all").

The bound (``worst_case_gap_s``, ``worst_case_scan_s``): with calls started every
``q`` seconds (``q = call_s`` when they run back to back) and each taking
``call_s``, the time between two detections of any tile is at most

    max(scan_period_s, ceil(n / per_call) * q)          (q when per_call == n)

The first term holds when the scan fits (``ceil(n / per_call) * q <= scan_period_s``):
a tile then becomes due a fixed number of calls after its last detection, so
at most ``per_call`` tiles (those one call finished) become due at once, and each
is taken the call it becomes due. When the scan does not fit, due tiles queue and
are taken oldest first, which is a round robin of ``ceil(n / per_call)`` calls. A
person who appears in an empty tile is detected at most that gap + ``call_s``
later: a call already under way when they appear works on an earlier frame.
The interval and duration come from the times passed to ``plan`` and ``done`` (the
longest of the last few calls), so for calls of fixed length the bound holds from
the second call on; a call slower than the recent ones can overrun it by the difference.

Neighbouring band sections overlap by half: a person in the overlap is seen by either,
but only the section whose kept middle holds their centre keeps the box, so a plan
needs that one only (``section_of``, ``section_in_layout``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..geometry import Section

# The recent calls the due test looks back on: the longest of them is taken, so a
# slower call than usual makes tiles due early rather than late.
_RECENT_CALLS = 4


@dataclass(frozen=True)
class TilePlan:
    """The tiles one detector call takes."""

    tiles: tuple[int, ...]  # sorted
    reasons: dict[int, str]  # per chosen tile: "all", "scan", "tracked" or "uncertain"


class TileScheduler:
    """Chooses ``per_call`` of ``n_tiles`` tiles per detector call (module docstring)."""

    def __init__(self, n_tiles: int, *, per_call: int, scan_period_s: float = 0.5, track_period_s: float = 0.2):
        if n_tiles < 1:
            raise ValueError(f"n_tiles must be at least 1, got {n_tiles}")
        if not 1 <= per_call <= n_tiles:
            raise ValueError(f"per_call must be between 1 and n_tiles ({n_tiles}), got {per_call}")
        for name, value in (("scan_period_s", scan_period_s), ("track_period_s", track_period_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        self.n_tiles = n_tiles
        self.per_call = per_call
        self.scan_period_s = float(scan_period_s)
        self.track_period_s = float(track_period_s)
        self._last: list[float | None] = [None] * n_tiles
        self._last_plan: float | None = None
        self._pending_since: float | None = None  # the plan whose call has not reported done yet
        self._intervals: deque[float] = deque(maxlen=_RECENT_CALLS)
        self._durations: deque[float] = deque(maxlen=_RECENT_CALLS)
        #: detector calls that took each tile so far
        self.counts = [0] * n_tiles

    def horizon_s(self) -> float:
        """How much older a tile skipped now will be when the next call finishes: recent interval + duration."""
        return (max(self._intervals) if self._intervals else 0.0) + (max(self._durations) if self._durations else 0.0)

    def plan(self, now: float, occupied: Mapping[int, float]) -> TilePlan:
        """The tiles to detect in the call starting at ``now``.

        ``occupied``: tile index -> priority weight (>= 0) of the live tracks whose
        predicted centre lies in that tile's kept middle; absent means empty.
        """
        self._check_occupied(occupied)
        if self._last_plan is not None and now > self._last_plan:
            self._intervals.append(now - self._last_plan)
        self._last_plan = now
        self._pending_since = now
        n = self.n_tiles
        if self.per_call == n:
            return TilePlan(tuple(range(n)), dict.fromkeys(range(n), "all"))

        horizon = self.horizon_s()
        ranked: list[tuple[tuple[float, float, float, int], str]] = []
        for i, last in enumerate(self._last):
            if last is None:
                ranked.append(((0, -math.inf, 0.0, i), "scan"))
                continue
            age = max(0.0, now - last)
            if age + horizon > self.scan_period_s:
                ranked.append(((0, -age, 0.0, i), "scan"))
            elif i in occupied:
                claim = age * float(occupied[i])
                tier = 1 if age + horizon > self.track_period_s else 2
                ranked.append(((tier, -claim, -age, i), "tracked" if tier == 1 else "uncertain"))
            else:
                ranked.append(((3, -age, 0.0, i), "scan"))
        ranked.sort(key=lambda r: r[0])
        chosen = {r[0][3]: r[1] for r in ranked[: self.per_call]}
        order = tuple(sorted(chosen))
        return TilePlan(order, {i: chosen[i] for i in order})

    def done(self, tiles: Iterable[int], now: float) -> None:
        """The detector finished ``tiles`` at ``now`` (the call planned last, normally)."""
        picked = [self._check_index(i) for i in tiles]
        if self._pending_since is not None:
            self._durations.append(max(0.0, now - self._pending_since))
            self._pending_since = None
        for i in picked:
            self.counts[i] += 1
            last = self._last[i]
            self._last[i] = now if last is None else max(last, now)  # a late report never makes a tile look older

    def ages(self, now: float) -> list[float | None]:
        """Seconds since each tile was last detected; None: never."""
        return [None if last is None else max(0.0, now - last) for last in self._last]

    def worst_case_gap_s(self, call_s: float, interval_s: float | None = None) -> float:
        """The longest time between two detections of any tile (module docstring), calls starting
        every ``interval_s`` (default ``call_s``: back to back) and each taking ``call_s``."""
        q = self._interval(call_s, interval_s)
        if self.per_call == self.n_tiles:
            return q
        return max(self.scan_period_s, math.ceil(self.n_tiles / self.per_call) * q)

    def worst_case_scan_s(self, call_s: float, interval_s: float | None = None) -> float:
        """The longest time from a person appearing in an empty tile to the end of the call that first detects them."""
        return self.worst_case_gap_s(call_s, interval_s) + call_s

    def _interval(self, call_s: float, interval_s: float | None) -> float:
        if not (math.isfinite(call_s) and call_s > 0):
            raise ValueError(f"call_s must be a positive number of seconds, got {call_s}")
        q = call_s if interval_s is None else interval_s
        if not (math.isfinite(q) and q >= call_s):
            raise ValueError(f"interval_s must be at least call_s ({call_s}): one call at a time, got {interval_s}")
        return q

    def _check_index(self, i: int) -> int:
        if not 0 <= i < self.n_tiles:
            raise ValueError(f"tile index must be in [0, {self.n_tiles}), got {i}")
        return i

    def _check_occupied(self, occupied: Mapping[int, float]) -> None:
        for i, weight in occupied.items():
            self._check_index(i)
            if not (math.isfinite(weight) and weight >= 0):
                raise ValueError(f"the weight of tile {i} must be a finite number >= 0, got {weight}")


def section_in_layout(x: float, sections: Sequence[Section], width: float) -> int:
    """The index of the section whose kept middle contains panorama ``x``.

    ``sections`` and ``x`` in the same pixels, ``width`` the panorama's width in them:
    input-frame pixels with the detector's ``layout_for(w, h).sections`` (or
    ``geometry.section_layout``) and ``width = w``. ``x`` is wrapped into [0, width).
    The test is ``geometry.in_keep_zone``'s, the one that decides which boxes a section
    keeps. Where kept middles overlap (keep_fraction * section_width > stride), the
    section whose middle's centre is nearest wins, then the lower index.
    """
    if not (math.isfinite(x) and math.isfinite(width) and width > 0):
        raise ValueError(f"x and width must be finite and width positive, got x={x}, width={width}")
    if not sections:
        raise ValueError("no sections")
    xw = x % width  # float % rounds like np.mod, which in_keep_zone uses
    best: tuple[float, int] | None = None
    for s in sections:
        keep = s.keep_x1 - s.keep_x0
        rel = (xw - s.keep_x0) % width
        if rel < keep:
            cand = (abs(rel - keep / 2), s.index)
            if best is None or cand < best:
                best = cand
    if best is None:
        raise ValueError(f"x = {x} lies in no section's kept middle: the layout leaves a gap there")
    return best[1]


def section_of(x: float, width: float, n: int, stride: float, *, section_width: float | None = None, keep_fraction: float = 0.5) -> int:
    """The index of the section whose kept middle contains panorama ``x``, for the layout of geometry.section_layout.

    All lengths in one unit: resized-band pixels (``width`` = DetectionConfig.resize_width,
    ``stride`` = section_stride, ``section_width`` = section_width), or all of them scaled to
    input-frame pixels. Section k covers [k * stride, k * stride + section_width) mod width and
    keeps the middle ``keep_fraction`` of it. ``section_width`` defaults to ``2 * stride``
    (neighbours overlap by half); with the default keep_fraction the middles then tile the circle.
    """
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    sw = 2.0 * stride if section_width is None else section_width
    if not (math.isfinite(stride) and stride > 0 and math.isfinite(sw) and sw > 0):
        raise ValueError(f"stride and section_width must be positive, got stride={stride}, section_width={sw}")
    if not 0 < keep_fraction <= 1:
        raise ValueError(f"keep_fraction must be in (0, 1], got {keep_fraction}")
    margin = (1.0 - keep_fraction) / 2.0 * sw  # as geometry.section_layout computes it
    layout = [Section(k, k * stride, sw, 0, 0, k * stride + margin, k * stride + sw - margin) for k in range(n)]
    return section_in_layout(x, layout, width)


# -- what a call on some of the sections covers ---------------------------------------------------------
#
# A call on a subset keeps, from each section it takes, the boxes centred in that
# section's kept middle (as a full call does) and also those centred a little
# beyond it, in the kept middle of a neighbour the call skips: a person standing
# on the line between an occupied section and an empty one is then found by the
# occupied one. "A little": half of the section's margin, so that such boxes
# still lie well inside the section's picture.


def _extended_keep(s: Section) -> tuple[float, float]:
    margin = s.keep_x0 - s.x0
    return s.x0 + margin / 2.0, s.x0 + s.width - margin / 2.0


def _in_span(x: np.ndarray, start: float, end: float, width: float) -> np.ndarray:
    return np.mod(x - start, width) < (end - start)


def kept_by_subset(
    center_x: np.ndarray, from_section: np.ndarray, sections: Sequence[Section], subset: Iterable[int], width: float
) -> np.ndarray:
    """(N,) bool: which boxes a call on ``subset`` keeps, given each box's centre x (N,) and the section it came from (N,).

    A box is kept where its section's kept middle holds its centre, or where its
    centre lies in the section's extended middle and in the kept middle of no
    section of the subset (the part of a skipped neighbour this section looks after).
    """
    x = np.mod(np.asarray(center_x, dtype=np.float64), width)
    src = np.asarray(from_section, dtype=np.int64)
    chosen = sorted(set(subset))
    owned = np.zeros(len(x), dtype=bool)  # centre in the kept middle of a section the call takes
    for k in chosen:
        owned |= geometry.in_keep_zone(x, sections[k], width)
    keep = np.zeros(len(x), dtype=bool)
    for k in chosen:
        mine = src == k
        if not mine.any():
            continue
        s = sections[k]
        own = geometry.in_keep_zone(x, s, width)
        extended = _in_span(x, *_extended_keep(s), width) & ~owned
        keep |= mine & (own | extended)
    return keep


def covered_by_subset(
    center_x: np.ndarray, sections: Sequence[Section], subset: Iterable[int], width: float
) -> tuple[np.ndarray, np.ndarray]:
    """For points (N,) of the panorama: (seen, kept), each (N,) bool, for a call on ``subset``.

    ``kept``: a box centred there would be kept (``kept_by_subset``): a track there that
    finds no detection has been missed. ``seen``: the point lies in the picture of a
    section the call takes: a track there may match a kept box (its person may have
    moved into the kept part), and is otherwise left alone.
    """
    x = np.mod(np.asarray(center_x, dtype=np.float64), width)
    seen = np.zeros(len(x), dtype=bool)
    kept = np.zeros(len(x), dtype=bool)
    for k in set(subset):
        s = sections[k]
        seen |= _in_span(x, s.x0, s.x0 + s.width, width)
        kept |= _in_span(x, *_extended_keep(s), width)
    return seen, kept
