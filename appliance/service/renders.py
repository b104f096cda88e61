"""Bounded picture work for the API: views, thumbnails, snapshots and stream frames.

Rendering a view and encoding a JPEG cost milliseconds of CPU each; forty
clients asking for 1920x1080 views at once must not take the processing loop's
CPU. So every picture is made on a small pool of threads of its own, at a lower
priority than the loop (``views.render_nice``), with a bounded number waiting
(``views.render_queue``): past that a request is refused (503 with
``Retry-After``) instead of queued without end. The same picture of the same
frame (same key) is made once: a request for one that is being made waits for
it, and the last few made are kept.
"""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Callable, Hashable
from concurrent.futures import Future, ThreadPoolExecutor

from .priority import lower_thread_priority

log = logging.getLogger(__name__)


class RenderPool:
    """``workers`` threads at ``nice``; at most ``workers + queue`` pictures in the making; the last ``keep`` kept by key."""

    def __init__(self, workers: int = 2, queue: int = 8, nice: int = 10, keep: int = 32):
        if workers < 1 or queue < 0 or keep < 0:
            raise ValueError(f"render pool: workers >= 1, queue >= 0, keep >= 0; got {workers}, {queue}, {keep}")
        self.workers, self.capacity, self.keep = workers, workers + queue, keep
        self._executor = ThreadPoolExecutor(workers, thread_name_prefix="render", initializer=lower_thread_priority, initargs=(nice,))
        self._lock = threading.Lock()
        self._making: dict[Hashable, Future[bytes]] = {}
        self._made: collections.OrderedDict[Hashable, bytes] = collections.OrderedDict()
        self.rendered = 0  # pictures made
        self.shared = 0  # requests answered with a picture made for another one
        self.refused = 0  # requests turned away: the pool was full

    def submit(self, key: Hashable, make: Callable[[], bytes], keep: bool = True) -> Future[bytes] | None:
        """The picture for ``key`` (made by ``make`` on the pool unless made or in the making); None when the pool is full.
        ``keep=False``: a picture nobody else will ask for (a follow stream's), not kept once made."""
        with self._lock:
            if key in self._made:
                self._made.move_to_end(key)
                self.shared += 1
                done: Future[bytes] = Future()
                done.set_result(self._made[key])
                return done
            if key in self._making:
                self.shared += 1
                return self._making[key]
            if len(self._making) >= self.capacity:
                self.refused += 1
                return None
            future = self._executor.submit(make)
            self._making[key] = future
        future.add_done_callback(lambda f: self._finished(key, f, keep))
        return future

    def _finished(self, key: Hashable, future: Future[bytes], keep: bool) -> None:
        with self._lock:
            self._making.pop(key, None)
            if future.cancelled() or future.exception() is not None:
                return
            self.rendered += 1
            if keep and self.keep:
                self._made[key] = future.result()
                while len(self._made) > self.keep:
                    self._made.popitem(last=False)

    @property
    def busy(self) -> int:
        """Pictures in the making now (running or waiting for a thread)."""
        return len(self._making)

    def stats(self) -> dict:
        return {"renders": self.rendered, "renders_shared": self.shared, "renders_refused": self.refused, "renders_busy": self.busy}

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
