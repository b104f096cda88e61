"""The seams of a dual-fisheye camera at run time: moved away from the people tracked, and their agreement watched.

Placing a seam is cheap (a few ms) and follows the tracks; measuring how well the
lenses agree costs about 0.3 s, so it runs on its own low-priority thread every
``stitch.seam_check_s`` seconds. A knock that misaligns a lens shows in /stats
and /health; a near object spoils one seam's figure, so the alarm needs both.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from ..camera.seam import place_seams, seam_agreement
from ..camera.stitch import SeamSteerable
from ..config import StitchConfig
from ..pipeline import TrackedFrame
from .capture import CaptureThread

log = logging.getLogger(__name__)

#: the seams follow the tracks at most this often (seconds)
PLACE_EVERY_S = 0.5


class SeamKeeper:
    """Steers the current stitched source's seams from the tracks and measures their agreement now and then."""

    def __init__(self, cfg: StitchConfig, capture: CaptureThread, stop: threading.Event):
        self.cfg = cfg
        self.capture = capture
        self.stop_event = stop
        self.agreement_deg: list[float] | None = None
        self.measured_at: float | None = None
        self._placed_at = -math.inf
        self._thread = threading.Thread(target=self._watch, name="seams", daemon=True)

    def start(self) -> None:
        if self.cfg.seam_check_s > 0:
            self._thread.start()

    def join(self, timeout: float) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _source(self) -> SeamSteerable | None:
        src = self.capture.source
        return src if isinstance(src, SeamSteerable) and src.profile.layout == "dual_fisheye" else None

    def follow(self, result: TrackedFrame, now: float) -> None:
        """After each published frame: move the seams away from the people (at most every PLACE_EVERY_S)."""
        if not self.cfg.place_seams or now - self._placed_at < PLACE_EVERY_S:
            return
        src = self._source()
        if src is None:
            return
        self._placed_at = now
        boxes = np.array([t.box for t in result.tracks], dtype=np.float64).reshape(-1, 4)
        width, height = result.size
        src.set_seam_offsets(place_seams(boxes, width, height, src.profile, previous=src.seam_offsets_deg))

    def misaligned(self) -> bool | None:
        """True when both seams are off by more than the alarm; None before any measurement."""
        a = self.agreement_deg
        if a is None or any(math.isnan(v) for v in a):
            return None
        return min(a) > self.cfg.seam_alarm_deg

    def _watch(self) -> None:
        while not self.stop_event.wait(self.cfg.seam_check_s):
            src = self._source()
            raw = src.last_raw if src is not None else None
            if src is None or raw is None:
                continue
            try:
                self.agreement_deg = [float(v) for v in seam_agreement(raw, src.profile)]
                self.measured_at = time.monotonic()
            except Exception:  # a measurement must never take the service down
                log.exception("measuring the seams failed")
            if self.misaligned() and self.agreement_deg is not None:
                east, west = self.agreement_deg
                log.warning("the lenses disagree by %.1f and %.1f degrees at the seams: recalibrate (appliance calibrate)", east, west)

    def stats(self) -> dict:
        src = self._source()
        age = None if self.measured_at is None else time.monotonic() - self.measured_at
        return {
            "seam_agreement_deg": self.agreement_deg,
            "seam_agreement_age_s": age,
            "seam_offsets_deg": list(src.seam_offsets_deg) if src is not None else None,
        }
