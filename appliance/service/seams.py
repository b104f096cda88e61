"""The seams of a dual-fisheye camera at run time: moved away from the people tracked, and their agreement watched.

Placing a seam is cheap (a few ms) and follows the tracks; measuring how well the
lenses agree costs about 0.3 s, so it runs on its own low-priority thread every
``stitch.seam_check_s`` seconds. A knock that misaligns a lens shows in /stats
and /health; a near object spoils one seam's figure, so the alarm needs both.
With ``stitch.recalibrate`` the same thread then fits the profile again on a few
live frames (``camera.calibrate``) and hands the result to the stitcher when it
agrees within the alarm.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..camera.calibrate import calibrate, profile_toml
from ..camera.profiles import Profile
from ..camera.seam import place_seams, seam_agreement
from ..camera.stitch import SeamSteerable
from ..config import StitchConfig
from ..errors import SourceError
from ..pipeline import TrackedFrame
from .capture import CaptureThread

log = logging.getLogger(__name__)

#: the seams follow the tracks at most this often (seconds)
PLACE_EVERY_S = 0.5
#: seconds between the live frames a recalibration gathers (the scene moves on between them)
RECALIBRATE_SPACING_S = 1.0
#: after a recalibration that did not help, this many checks pass before the next one
RECALIBRATE_BACKOFF_CHECKS = 10


class SeamKeeper:
    """Steers the current stitched source's seams from the tracks and measures their agreement now and then."""

    def __init__(self, cfg: StitchConfig, capture: CaptureThread, stop: threading.Event):
        self.cfg = cfg
        self.capture = capture
        self.stop_event = stop
        self.agreement_deg: list[float] | None = None
        self.measured_at: float | None = None
        self._placed_at = -math.inf
        self.recalibrations = 0  # fits that the stitcher took
        self.recalibration_attempts = 0
        self.recalibration_error: str | None = None
        self.fitted: Profile | None = None  # the latest recalibration the stitcher took
        self._skip_checks = 0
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
        """After each published frame: move the seams away from the people (at most every PLACE_EVERY_S), and keep
        a recalibrated profile in use when the source was opened again (a reconnect, a file that starts over)."""
        src = self._source()
        if src is None:
            return
        if self.fitted is not None and src.profile is not self.fitted:
            src.set_profile(self.fitted)
        if not self.cfg.place_seams or now - self._placed_at < PLACE_EVERY_S:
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

    def health_note(self) -> str | None:
        """/health's ``seams``: ok, misaligned and what is done about it, or None before any measurement."""
        off = self.misaligned()
        if off is None:
            return None
        if not off:
            return "ok"
        if not self.cfg.recalibrate:
            return "misaligned: recalibrate"
        err = self.recalibration_error
        return "misaligned: recalibrating" if err is None else f"misaligned: {err}"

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
                if not self.cfg.recalibrate:
                    log.warning("the lenses disagree by %.1f and %.1f degrees at the seams: recalibrate (appliance calibrate)", east, west)
                elif self._skip_checks > 0:
                    self._skip_checks -= 1
                else:
                    log.warning("the lenses disagree by %.1f and %.1f degrees at the seams: recalibrating", east, west)
                    self._recalibrate(src)

    def _gather(self, src: SeamSteerable) -> list[np.ndarray]:
        """``recalibrate_frames`` raw frames, RECALIBRATE_SPACING_S apart (fewer if the service stops); copies, as a
        source may reuse its buffer."""
        frames: list[np.ndarray] = []
        while len(frames) < self.cfg.recalibrate_frames:
            raw = src.last_raw
            if raw is not None:
                frames.append(raw.copy())
            if len(frames) < self.cfg.recalibrate_frames and self.stop_event.wait(RECALIBRATE_SPACING_S):
                break
        return frames

    def _recalibrate(self, src: SeamSteerable) -> None:
        """Fit the profile in use again on live frames; the stitcher takes the fit when its seams agree within the alarm."""
        self.recalibration_attempts += 1
        frames = self._gather(src)
        if not frames or self.stop_event.is_set():
            return
        t0 = time.monotonic()
        try:
            result = calibrate(src.profile, frames)
        except SourceError as exc:  # featureless or blank frames: a later check tries again
            self._failed(f"recalibration refused: {exc}")
            return
        except Exception as exc:  # a fit must never take the service down
            log.exception("recalibration failed")
            self._failed(f"recalibration failed: {exc}")
            return
        east, west = result.after_deg
        if not result.improved or not max(east, west) < self.cfg.seam_alarm_deg:
            self._failed(f"recalibration reached {east:.2f} and {west:.2f} degrees only: kept the profile in use")
            return
        src.set_profile(result.profile)
        self.fitted = result.profile
        self.recalibrations += 1
        self.recalibration_error = None
        self.agreement_deg = [float(east), float(west)]
        self.measured_at = time.monotonic()
        log.warning(
            "recalibrated on %d live frames in %.1f s: the seams now agree within %.2f and %.2f degrees (were %.2f and %.2f)",
            len(frames),
            time.monotonic() - t0,
            east,
            west,
            *result.before_deg,
        )
        if self.cfg.calibrated_profile:
            self._write(result.profile)

    def _failed(self, message: str) -> None:
        self.recalibration_error = message
        self._skip_checks = RECALIBRATE_BACKOFF_CHECKS
        log.warning("%s (next try after %d checks)", message, RECALIBRATE_BACKOFF_CHECKS)

    def _write(self, profile: Profile) -> None:
        """The fit as a profile file, replaced atomically (a crash never leaves half a file)."""
        path = Path(self.cfg.calibrated_profile)
        tmp = path.with_suffix(".toml.tmp")
        try:
            tmp.write_text(profile_toml(profile))
            tmp.replace(path)
        except OSError as exc:
            self.recalibration_error = f"could not write {path}: {exc}"
            log.warning("the recalibrated profile could not be written to %s: %s", path, exc)

    def stats(self) -> SeamStats:
        src = self._source()
        age = None if self.measured_at is None else time.monotonic() - self.measured_at
        offsets = list(src.seam_offsets_deg) if src is not None else None
        return SeamStats(self.agreement_deg, age, offsets, self.recalibrations, self.recalibration_attempts, self.recalibration_error)


@dataclass(frozen=True)
class SeamStats:
    """What /stats shows of the seams (a dual-fisheye camera's): ``as_dict`` gives its keys."""

    seam_agreement_deg: list[float] | None  # east and west seams
    seam_agreement_age_s: float | None
    seam_offsets_deg: list[float] | None
    recalibrations: int
    recalibration_attempts: int
    recalibration_error: str | None

    def as_dict(self) -> dict:
        return asdict(self)
