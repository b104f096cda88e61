"""Figures over a stretch of time: /stats read, a wait, /stats read again, and the differences; percentiles."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .api import http_get_json
from .process import cpu_seconds


def pct(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile as one of the values (the nearest rank: no interpolation); NaN without values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def pct_linear(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile interpolated between the values around it (numpy's default); NaN without values."""
    return float(np.percentile(values, q)) if len(values) else float("nan")


def percentiles(values: Sequence[float], qs: Iterable[float] = (50, 95, 99), *, linear: bool = False) -> dict[float, float]:
    """{q: the q-th percentile} of ``values`` (``linear``: interpolated, else the nearest rank)."""
    of = pct_linear if linear else pct
    return {q: of(values, q) for q in qs}


def frame_share(a: dict, b: dict) -> tuple[float, float, int]:
    """Processed fps, the share of captured frames processed, and frames skipped, between two /stats."""
    dt = b["uptime_s"] - a["uptime_s"]
    processed = b["frames_processed"] - a["frames_processed"]
    captured = b["frames_captured"] - a["frames_captured"]
    return processed / dt, processed / max(captured, 1), b["frames_skipped"] - a["frames_skipped"]


@dataclass
class StatsDelta:
    """Two /stats of one daemon and what lies between them: ``seconds`` (this machine's monotonic clock between the
    two reads), the daemon's CPU seconds (``cpu_s``, when its pid was given) and what ``during`` returned."""

    before: dict
    after: dict
    seconds: float
    cpu_s: float | None = None
    result: Any = None
    diff: dict[str, float] = field(init=False)

    def __post_init__(self) -> None:
        self.diff = {
            k: v - self.before[k]
            for k, v in self.after.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and isinstance(self.before.get(k), (int, float))
        }

    def __getitem__(self, key: str) -> float:
        """The difference of one numeric figure (after - before)."""
        return self.diff[key]

    def rate(self, key: str) -> float:
        """The difference of ``key`` per second of ``seconds``."""
        return self.diff[key] / self.seconds

    @property
    def cores(self) -> float:
        """The daemon's CPU between the reads in cores (NaN without its pid)."""
        return float("nan") if self.cpu_s is None else self.cpu_s / self.seconds


def stats_delta(port: int, seconds: float = 0.0, *, during: Callable[[], Any] | None = None, pid: int | None = None) -> StatsDelta:
    """/stats of the daemon on ``port``, then ``seconds`` of sleep (or ``during()``, its result kept), then /stats again.
    ``pid``: the daemon's CPU seconds over the same time too."""
    before = http_get_json(port, "/stats")
    cpu0 = cpu_seconds(pid) if pid is not None else None
    t0 = time.monotonic()
    result = None
    if during is not None:
        result = during()
    else:
        time.sleep(seconds)
    after = http_get_json(port, "/stats")
    cpu1 = cpu_seconds(pid) if pid is not None else None
    t1 = time.monotonic()
    cpu = None if cpu0 is None or cpu1 is None else cpu1 - cpu0
    return StatsDelta(before, after, t1 - t0, cpu, result)
