"""Which tiles one detector call takes.

A tile is one picture the detector is given: one of the ``n`` overlapping sections
the sectioned detector cuts the band into (detect.py), or one of the perspective
views that ``detection.coverage`` adds (coverage.py). When one call cannot take
all of them in a frame's time, ``TileScheduler`` picks ``k`` of them per call, so
that detector time goes where the people are while every tile is still looked at
regularly. Pure: no threads, no I/O, no clock of its own (the caller passes ``now``,
in seconds on any monotonic clock, and what each call cost).

How many (``k``, ``tiles_now``): ``per_call`` on every call, or, given a frame budget
(``budget_s``), as many as the measured cost per tile fits into it:
``clamp(floor(budget_s / cost), per_call, n)``, ``per_call`` then being the floor share.
The cost per tile is the largest of the last few calls' (a call's seconds over its
tiles), so one slow call lowers the count at the next plan and a faster machine
raises it within a few calls. The first call, before any cost is known, and every call
of an unbounded budget (``math.inf``) take every tile: the first frame is looked at
everywhere.

Policy, in order, until ``k`` tiles are taken (ties by tile index):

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

``k == n`` takes every tile that call (reason "all").

The bound (``worst_case_gap_s``, ``worst_case_scan_s``): with calls started every
``q`` seconds (``q = call_s`` when they run back to back) and each taking
``call_s``, the time between two detections of any tile is at most

    max(scan_period_s, ceil(n / k) * q)          (q when k == n)

for a fixed ``k``. The first term holds when the scan fits (``ceil(n / k) * q <= scan_period_s``):
a tile then becomes due a fixed number of calls after its last detection, so
at most ``k`` tiles (those one call finished) become due at once, and each
is taken the call it becomes due. When the scan does not fit, due tiles queue and
are taken oldest first, which is a round robin of ``ceil(n / k)`` calls.

With a budget, ``k`` changes from call to call, but never below ``per_call``: while it
holds, the bound above holds for it, and the floor share's is the largest of them. When
it falls, the tiles that one larger call finished become due together and queue: a
due tile waits only behind tiles at least as old (each of them, once taken, is younger),
at most ``n - 1``, ``per_call`` or more a call, so that the bound is

    max(scan_period_s, q) + (ceil(n / per_call) - 1) * q          (q when per_call == n)

in every case; ``worst_case_gap_s`` gives it for a scheduler with a budget.

A person who appears in an empty tile is detected at most that gap + ``call_s``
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

# The recent calls the due test and the count look back on: the longest (the costliest per tile) of them is taken,
# so a slower call than usual makes tiles due early rather than late, and lowers the count at the next plan.
_RECENT_CALLS = 4


@dataclass(frozen=True)
class TilePlan:
    """The tiles one detector call takes."""

    tiles: tuple[int, ...]  # sorted
    reasons: dict[int, str]  # per chosen tile: "all", "scan", "tracked" or "uncertain"


class TileScheduler:
    """Chooses ``per_call`` of ``n_tiles`` tiles per detector call, or with ``budget_s`` as many as fit into it, at least
    ``per_call`` (module docstring)."""

    def __init__(
        self,
        n_tiles: int,
        *,
        per_call: int,
        budget_s: float | None = None,
        scan_period_s: float = 0.5,
        track_period_s: float = 0.2,
    ):
        if n_tiles < 1:
            raise ValueError(f"n_tiles must be at least 1, got {n_tiles}")
        if not 1 <= per_call <= n_tiles:
            raise ValueError(f"per_call must be between 1 and n_tiles ({n_tiles}), got {per_call}")
        for name, value in (("scan_period_s", scan_period_s), ("track_period_s", track_period_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        self.n_tiles = n_tiles
        self.per_call = per_call  # the fixed count, or with a budget the floor share
        self.budget_s = budget_s
        self.scan_period_s = float(scan_period_s)
        self.track_period_s = float(track_period_s)
        self._last: list[float | None] = [None] * n_tiles
        self._last_plan: float | None = None
        self._pending_since: float | None = None  # the plan whose call has not reported done yet
        self._intervals: deque[float] = deque(maxlen=_RECENT_CALLS)
        self._durations: deque[float] = deque(maxlen=_RECENT_CALLS)
        self._costs: deque[float] = deque(maxlen=_RECENT_CALLS)  # seconds per tile of the recent calls
        #: detector calls that took each tile so far
        self.counts = [0] * n_tiles

    @property
    def budget_s(self) -> float | None:
        """The seconds one call may take (a frame's time; ``math.inf``: unbounded); None: ``per_call`` tiles, fixed."""
        return self._budget_s

    @budget_s.setter
    def budget_s(self, value: float | None) -> None:
        if value is not None and not value > 0:  # inf is allowed, nan is not
            raise ValueError(f"budget_s must be a positive number of seconds (or inf), got {value}")
        self._budget_s = None if value is None else float(value)

    def tile_cost_s(self) -> float | None:
        """The seconds one tile costs: the largest of the recent calls' (a call's cost over its tiles); None before any."""
        return max(self._costs) if self._costs else None

    def tiles_now(self) -> int:
        """How many tiles a plan now takes: ``per_call``; with a budget, as many as the cost per tile fits into it,
        never fewer than ``per_call``, every tile while no cost is known or the budget is unbounded."""
        n, budget = self.n_tiles, self._budget_s
        if budget is None:
            return self.per_call
        cost = self.tile_cost_s()
        if cost is None or cost <= 0.0 or math.isinf(budget):
            return n
        fits = math.floor(budget / cost + 1e-9)  # 1e-9: 0.1 s at 0.1 / 12 s a tile is 12 tiles, whatever the rounding
        return max(self.per_call, min(n, fits))

    def horizon_s(self) -> float:
        """How much older a tile skipped now will be when the next call finishes: recent interval + duration."""
        return (max(self._intervals) if self._intervals else 0.0) + (max(self._durations) if self._durations else 0.0)

    def plan(self, now: float, occupied: Mapping[int, float]) -> TilePlan:
        """The tiles to detect in the call starting at ``now`` (``tiles_now`` of them).

        ``occupied``: tile index -> priority weight (>= 0) of the live tracks whose
        predicted centre lies in that tile's kept middle; absent means empty.
        """
        self._check_occupied(occupied)
        if self._last_plan is not None and now > self._last_plan:
            self._intervals.append(now - self._last_plan)
        self._last_plan = now
        self._pending_since = now
        n, k = self.n_tiles, self.tiles_now()
        if k == n:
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
        chosen = {r[0][3]: r[1] for r in ranked[:k]}
        order = tuple(sorted(chosen))
        return TilePlan(order, {i: chosen[i] for i in order})

    def done(self, tiles: Iterable[int], now: float, cost_s: float | None = None) -> None:
        """The detector finished ``tiles`` at ``now`` (the call planned last, normally).

        ``cost_s``: the seconds the call cost, where the caller's clock is not the detector's (a frame clock);
        None: the time since its plan, on this clock."""
        picked = [self._check_index(i) for i in tiles]
        duration = None
        if self._pending_since is not None:
            duration = max(0.0, now - self._pending_since)
            self._durations.append(duration)
            self._pending_since = None
        spent = duration if cost_s is None else cost_s
        if spent is not None and picked:
            self.measured(len(picked), spent)
        for i in picked:
            self.counts[i] += 1
            last = self._last[i]
            self._last[i] = now if last is None else max(last, now)  # a late report never makes a tile look older

    def measured(self, tiles: int, seconds: float) -> None:
        """A call on ``tiles`` tiles cost ``seconds`` (``done`` records its own; this one, a call whose result was
        not used): the cost per tile the count follows."""
        if tiles < 1:
            raise ValueError(f"a call takes at least one tile, got {tiles}")
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"a call's cost must be a finite number of seconds >= 0, got {seconds}")
        self._costs.append(seconds / tiles)

    def ages(self, now: float) -> list[float | None]:
        """Seconds since each tile was last detected; None: never."""
        return [None if last is None else max(0.0, now - last) for last in self._last]

    def worst_case_gap_s(self, call_s: float, interval_s: float | None = None) -> float:
        """The longest time between two detections of any tile (module docstring), calls starting
        every ``interval_s`` (default ``call_s``: back to back) and each taking ``call_s``; with a budget, for any
        count the calls take (at least ``per_call``)."""
        q = self._interval(call_s, interval_s)
        if self.per_call == self.n_tiles:
            return q
        rounds = math.ceil(self.n_tiles / self.per_call)
        if self._budget_s is not None:  # the count changes from call to call, never below per_call
            return max(self.scan_period_s, q) + (rounds - 1) * q
        return max(self.scan_period_s, rounds * q)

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
