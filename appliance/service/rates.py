"""Events per second over a sliding window (camera, processed and published rates), and the loop's cap on its rate."""

from __future__ import annotations

import collections
import math
import time


class RateMeter:
    """Events per second over the last ``window_s`` seconds."""

    def __init__(self, window_s: float = 3.0):
        self.window = window_s
        self._times: collections.deque[float] = collections.deque()

    def tick(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self._times.append(now)
        while self._times and now - self._times[0] > self.window:
            self._times.popleft()

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        while self._times and now - self._times[0] > self.window:
            self._times.popleft()
        if len(self._times) < 2:
            return 0.0
        span = max(now - self._times[0], 1e-6)
        return (len(self._times) - 1) / span if span < self.window else len(self._times) / self.window


class RateCap:
    """At most ``fps`` frames a second (0: every frame is due): a faster camera's extra frames are left out, so the CPU
    the loop does not need stays free for the API. A frame is due once per period (a quarter period early is fine:
    camera jitter); after a slow frame one is due at once."""

    def __init__(self, fps: float):
        self.fps = fps
        self._next_due = -math.inf

    def over(self, now: float) -> bool:
        """Whether a frame at monotonic ``now`` is over the rate (left out); a due one moves the next due time on."""
        if not self.fps:
            return False
        period = 1.0 / self.fps
        if now < self._next_due - 0.25 * period:
            return True
        self._next_due = max(self._next_due + period, now - period)
        return False
