"""The detection worker: detection and re-id off the loop's critical path, one frame at a time.

The loop hands it a job (a frame and a copy of the tracks at that frame) only
when it is idle, so it always works on the newest frame it can take; the loop
picks the result up at a later frame and applies it as a delayed measurement
(``Pipeline.apply_detection``). One job at most is in flight: results come back
in order and none is applied twice.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from ..pipeline import DetectionJob, DetectionResult

log = logging.getLogger(__name__)


class DetectionWorker:
    """A thread running ``run(job)`` for one job at a time; ``submit`` and ``take`` never block."""

    def __init__(self, run: Callable[[DetectionJob], DetectionResult], on_start: Callable[[], None] | None = None):
        self._run_job = run
        self._on_start = on_start
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._job: DetectionJob | None = None
        self._result: DetectionResult | None = None
        self._busy = False
        self._stopping = False
        self.failed = 0
        self._thread = threading.Thread(target=self._loop, name="detection", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        with self._wake:
            self._stopping = True
            self._wake.notify()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def idle(self) -> bool:
        """No job queued or running and no result waiting: a new job would start at once."""
        with self._lock:
            return not self._busy and self._job is None and self._result is None

    def submit(self, job: DetectionJob) -> bool:
        with self._wake:
            if self._busy or self._job is not None or self._result is not None or self._stopping:
                return False
            self._job = job
            self._wake.notify()
            return True

    def take(self) -> DetectionResult | None:
        """The finished result, once; None while the job runs or when there is none."""
        with self._lock:
            result, self._result = self._result, None
            return result

    def _loop(self) -> None:
        if self._on_start is not None:
            self._on_start()
        while True:
            with self._wake:
                while self._job is None and not self._stopping:
                    self._wake.wait()
                job = self._job
                if self._stopping or job is None:
                    return
                self._job, self._busy = None, True
            result = None
            try:
                result = self._run_job(job)
            except Exception:  # one bad frame must not stop detection
                self.failed += 1
                log.exception("detection on frame %d failed", job.index)
            with self._lock:
                self._result, self._busy = result, False
