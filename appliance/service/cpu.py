"""Where the daemon's CPU goes: CPU seconds by part (the loop, detection, each outlet, the HTTP server), per frame.

Every part runs on threads of its own name (``processing``, ``detection``, ``mqtt``, ``render_0``, ...), so the
account needs no timer in any of them: the kernel already counts each thread's CPU time
(``/proc/self/task/<tid>/stat``, utime + stime). ``CpuAccount.sample`` reads them about once a second, groups them
by part (:func:`part_of`) and keeps a window of samples; ``per_frame_ms`` is each part's CPU milliseconds per
processed frame over that window, ``cores`` its share of one core. The process's own total less every Python
thread is ``native``: threads that libraries start themselves (onnxruntime's and OpenCV's pools, Cyclone DDS, the
Foxglove SDK). A thread that ends keeps its CPU in its part's total, so the totals only grow (Prometheus counters).
Where ``/proc`` cannot be read (not Linux) the account stays empty.

Beside its CPU, each Python thread's *wait for a core* is read too (``/proc/self/task/<tid>/schedstat``: the time
it was runnable with no core free): ``wait_ms_per_frame`` by part. ``loop_ms_per_frame`` splits the loop's wall
time in its steps per frame into its CPU, its wait for a core, and the rest. In a step the loop sleeps for nothing
but the interpreter lock, so the rest is its wait for the lock: whether the loop is short of cores or of the lock
(a lower bound: the wait for a core on waking for a frame is counted although the step's clock has not started).
Where the kernel keeps no scheduler statistics both are ``{}``.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TypedDict

#: parts by thread name: an exact name, or a prefix ending in "_" or "-" (pools name their threads prefix_N)
PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("loop", ("processing",)),
    ("capture", ("capture",)),
    ("detection", ("detection", "sections_", "reid_", "views_")),
    ("pictures", ("render_",)),  # the API's pictures: views, snapshots, stream frames, thumbnails
    ("http", ("MainThread", "AnyIO worker thread")),  # uvicorn's event loop (HTTP, WebSocket) and FastAPI's sync handlers
    ("mqtt", ("mqtt", "paho-mqtt-client-")),
    ("history", ("history",)),
    ("ros2", ("ros2",)),
    ("foxglove", ("foxglove-server", "foxglove-guard", "foxglove-stop")),
    ("record", ("foxglove-record",)),
    ("mavlink", ("mavlink",)),
    ("seams", ("seams",)),
)
#: the parts in the order /stats lists them, then the rest
ORDER = tuple(p for p, _ in PARTS) + ("other", "native", "total")
#: seconds between two samples at most once; the window the per-frame figures are taken over
SAMPLE_EVERY_S = 1.0
WINDOW_S = 10.0

_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def part_of(thread_name: str) -> str:
    """The part a thread's CPU counts for, from its name; "other" for any not listed."""
    for part, names in PARTS:
        for name in names:
            if thread_name == name or (name[-1] in "_-" and thread_name.startswith(name)):
                return part
    return "other"


def _stat_seconds(path: str) -> float | None:
    """utime + stime of a /proc stat file, seconds; None when it is gone (the thread ended) or unreadable."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError:
        return None
    # the name in parentheses may hold spaces: the fields after its closing bracket are fixed (utime 14, stime 15)
    fields = raw[raw.rfind(b")") + 2 :].split()
    try:
        return (int(fields[11]) + int(fields[12])) / _TICK
    except (IndexError, ValueError):
        return None


def _schedstat_wait_seconds(path: str) -> float | None:
    """The run-queue wait of a /proc schedstat file (its second field, ns), seconds; None when gone or unreadable."""
    try:
        with open(path, "rb") as f:
            fields = f.read().split()
        return int(fields[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return None


def process_seconds() -> float | None:
    """The whole process's CPU seconds (every thread, Python's or not)."""
    return _stat_seconds("/proc/self/stat")


def thread_seconds(threads: Iterable[threading.Thread]) -> dict[int, tuple[str, float, float | None]]:
    """Each live thread's native id -> (its name, its CPU seconds so far, its seconds waiting for a core so far or None)."""
    out: dict[int, tuple[str, float, float | None]] = {}
    for t in threads:
        tid = t.native_id
        if tid is None:
            continue
        seconds = _stat_seconds(f"/proc/self/task/{tid}/stat")
        if seconds is not None:
            out[tid] = (t.name, seconds, _schedstat_wait_seconds(f"/proc/self/task/{tid}/schedstat"))
    return out


@dataclass(frozen=True)
class CpuSample:
    time: float  # monotonic seconds
    frames: int  # frames processed so far
    seconds: dict[str, float]  # CPU seconds so far by part, with "native" and "total"
    waits: dict[str, float]  # seconds waiting for a core so far, by part of the Python threads ({} where not counted)
    loop_busy: float = 0.0  # the loop's wall seconds in its steps so far


class CpuFields(TypedDict):
    """The CPU account's fields of ``stats.ServiceStats`` (each a /stats key of the same name)."""

    cpu_ms_per_frame: dict[str, float]
    cpu_cores: dict[str, float]
    wait_ms_per_frame: dict[str, float]
    loop_ms_per_frame: dict[str, float]


class CpuAccount:
    """CPU seconds by part, sampled from the kernel's thread counters; ``sample`` is cheap when called too often."""

    def __init__(
        self,
        window_s: float = WINDOW_S,
        every_s: float = SAMPLE_EVERY_S,
        clock: Callable[[], float] = time.monotonic,
        threads: Callable[[], Iterable[threading.Thread]] = threading.enumerate,
        loop_busy: Callable[[], float] = lambda: 0.0,
    ):
        self.window_s = window_s
        self.every_s = every_s
        self._clock = clock
        self._threads = threads
        self._loop_busy = loop_busy  # the loop's wall seconds in its steps so far
        self._lock = threading.Lock()
        self._samples: deque[CpuSample] = deque()
        self._live: dict[int, tuple[str, float, float | None]] = {}  # the last reading of each thread still running
        self._ended: dict[str, float] = {}  # CPU seconds of the threads that have ended, by part
        self._ended_waits: dict[str, float] = {}  # their seconds waiting for a core, by part
        self.available = process_seconds() is not None

    def sample(self, frames: int, now: float | None = None) -> CpuSample | None:
        """Read the counters when the last sample is ``every_s`` old (None otherwise, or where /proc is missing)."""
        if not self.available:
            return None
        now = self._clock() if now is None else now
        with self._lock:
            if self._samples and now - self._samples[-1].time < self.every_s:
                return None
            total = process_seconds()
            live = thread_seconds(self._threads())
            if total is None:
                return None
            for tid, (name, seconds, wait) in self._live.items():
                if tid not in live:  # ended since the last reading: its time stays with its part
                    _add(self._ended, part_of(name), seconds)
                    _add(self._ended_waits, part_of(name), wait)
            self._live = live
            by_part, waits = dict(self._ended), dict(self._ended_waits)
            counted = all(wait is not None for _, _, wait in live.values())
            for name, seconds, wait in live.values():
                _add(by_part, part_of(name), seconds)
                _add(waits, part_of(name), wait)
            python = sum(by_part.values())
            by_part["native"] = max(0.0, total - python)
            by_part["total"] = max(total, python)
            s = CpuSample(now, frames, by_part, waits if counted else {}, self._loop_busy())
            self._samples.append(s)
            while len(self._samples) > 2 and now - self._samples[1].time >= self.window_s:
                self._samples.popleft()
            return s

    def _span(self) -> tuple[CpuSample, CpuSample] | None:
        with self._lock:
            if len(self._samples) < 2:
                return None
            return self._samples[0], self._samples[-1]

    def per_frame_ms(self) -> dict[str, float]:
        """Each part's CPU milliseconds per processed frame over the window ({} before two samples or frames)."""
        span = self._span()
        if span is None or span[1].frames <= span[0].frames:
            return {}
        first, last = span
        frames = last.frames - first.frames
        return _ordered({p: (last.seconds.get(p, 0.0) - first.seconds.get(p, 0.0)) * 1e3 / frames for p in last.seconds})

    def wait_ms_per_frame(self) -> dict[str, float]:
        """Each Python part's milliseconds waiting for a core per processed frame over the window ({} where not counted)."""
        span = self._span()
        if span is None or span[1].frames <= span[0].frames or not span[0].waits or not span[1].waits:
            return {}
        first, last = span
        frames = last.frames - first.frames
        return _ordered({p: (last.waits[p] - first.waits.get(p, 0.0)) * 1e3 / frames for p in last.waits})

    def loop_ms_per_frame(self) -> dict[str, float]:
        """The loop's wall ms in its steps per frame and where it went: on a core, waiting for a free core, and the
        rest, waiting for the interpreter lock ({} before two samples, or where the wait for a core is not counted)."""
        span = self._span()
        if span is None or span[1].frames <= span[0].frames or "loop" not in span[1].waits or not span[0].waits:
            return {}
        first, last = span
        frames = last.frames - first.frames
        wall = (last.loop_busy - first.loop_busy) * 1e3 / frames
        on_core = (last.seconds.get("loop", 0.0) - first.seconds.get("loop", 0.0)) * 1e3 / frames
        waiting = (last.waits["loop"] - first.waits.get("loop", 0.0)) * 1e3 / frames
        rest = max(0.0, wall - on_core - waiting)
        return {
            k: round(v, 3) for k, v in (("wall", wall), ("on_core", on_core), ("waiting_for_core", waiting), ("waiting_for_lock", rest))
        }

    def cores(self) -> dict[str, float]:
        """Each part's share of one core over the window (1.0 = a whole core)."""
        span = self._span()
        if span is None or span[1].time <= span[0].time:
            return {}
        first, last = span
        dt = last.time - first.time
        return _ordered({p: (last.seconds.get(p, 0.0) - first.seconds.get(p, 0.0)) / dt for p in last.seconds})

    def stats_fields(self) -> CpuFields:
        """Each part's CPU per frame, share of a core and wait for a core per frame over the window."""
        return CpuFields(
            cpu_ms_per_frame=self.per_frame_ms(),
            cpu_cores=self.cores(),
            wait_ms_per_frame=self.wait_ms_per_frame(),
            loop_ms_per_frame=self.loop_ms_per_frame(),
        )

    def totals(self) -> dict[str, float]:
        """CPU seconds so far by part, at the last sample (what /metrics exports as counters)."""
        with self._lock:
            return _ordered(dict(self._samples[-1].seconds)) if self._samples else {}

    def wait_totals(self) -> dict[str, float]:
        """Seconds waiting for a core so far by part of the Python threads, at the last sample ({} where not counted)."""
        with self._lock:
            return _ordered(dict(self._samples[-1].waits)) if self._samples else {}


def _add(into: dict[str, float], part: str, seconds: float | None) -> None:
    if seconds is not None:
        into[part] = into.get(part, 0.0) + seconds


def _ordered(values: dict[str, float]) -> dict[str, float]:
    rank = {p: i for i, p in enumerate(ORDER)}
    return {p: round(values[p], 3) for p in sorted(values, key=lambda p: rank.get(p, len(ORDER)))}
