"""An attitude stream (a flight controller's, pushed headings) on the frame clock: clock offset, interpolation, frames.

Pure: no threads, no I/O. Three pieces:

* ``ClockOffset``: a sender's clock (a flight controller's ``time_boot_ms``) against the
  receiver's, from arrival times alone. Each message arrives after a delay that is never
  negative, so ``arrival - sent`` is the offset plus a delay; its minimum over a window is
  the usual estimate, robust to one-way delay and jitter. The window's minima, taken per
  bin, are fitted with a line, which follows a drifting clock. A sender whose clock goes
  back (a reboot) starts the estimate again.
* ``AttitudeTimeline``: a bounded buffer of (time, orientation); ``at(t)`` slerps between
  the two samples around ``t``; beyond the samples it extrapolates at the last rate (or
  holds the last sample) up to ``max_extrapolation_s`` and refuses further out.
* The frames: MAVLink's attitude turns the vehicle's body frame (x forward, y right, z down)
  into north-east-down; ``appliance.rotation``'s frame is x right, y up, z forward (yaw
  positive to the right, pitch positive up). ``ned_to_camera`` re-expresses the rotation,
  with north as world yaw 0, so that yaw and pitch keep their sense and MAVLink's roll
  (right wing down) is the appliance's roll negated: ``ypr_to_matrix(yaw, pitch, -roll)``.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

#: body / NED axes -> appliance axes: (right, up, forward) = (y, -z, x) of (forward, right, down), and
#: (east, up, north) = (y, -z, x) of (north, east, down)
FRD_TO_CAMERA = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
FRD_TO_CAMERA.setflags(write=False)


def ned_to_camera(body_to_ned: Rotation) -> np.ndarray:
    """(3, 3) a MAVLink attitude (body-to-NED) as an appliance orientation (camera-to-world, world yaw 0 = north)."""
    return FRD_TO_CAMERA @ body_to_ned.as_matrix() @ FRD_TO_CAMERA.T


def attitude_from_euler(roll: float, pitch: float, yaw: float) -> Rotation:
    """MAVLink ``ATTITUDE`` (radians): body-to-NED, yaw about z, then pitch about y, then roll about x (intrinsic)."""
    return Rotation.from_euler("ZYX", [yaw, pitch, roll])


def attitude_from_quaternion(w: float, x: float, y: float, z: float) -> Rotation:
    """MAVLink ``ATTITUDE_QUATERNION`` (q1..q4 = w, x, y, z; body-to-NED)."""
    return Rotation.from_quat([x, y, z, w])


def camera_orientation(body_to_world: np.ndarray, mount: np.ndarray | None, frames_upright: bool = True) -> np.ndarray:
    """(3, 3) the orientation (camera-to-world) of the panorama the pipeline sees, from the vehicle's.

    ``mount`` is the camera's orientation on the vehicle (``camera.mount.mount_matrix``: camera-to-vehicle, None when
    upright). Frames that were turned upright by it (``frames_upright``: what the service's sources do) show the
    vehicle's own frame: their orientation is the vehicle's. Raw camera frames are turned by the mount as well.
    """
    C = np.asarray(body_to_world, dtype=np.float64)
    return C if frames_upright or mount is None else C @ np.asarray(mount, dtype=np.float64)


class ClockOffset:
    """The offset ``receiver - sender`` of two clocks, from (sent, arrival) pairs; seconds on both sides.

    ``window_s`` of the sender's time are kept; their minima per ``bin_s`` are fitted with a line (the drift)
    once they span ``min_fit_s``; before that the window's minimum is the offset. A sent time more than
    ``reset_back_s`` before the last one is a new boot: the estimate starts again (``resets`` counts them).
    """

    def __init__(self, window_s: float = 10.0, bin_s: float = 1.0, min_fit_s: float = 3.0, reset_back_s: float = 0.5):
        self.window_s, self.bin_s, self.min_fit_s, self.reset_back_s = window_s, bin_s, min_fit_s, reset_back_s
        self._samples: deque[tuple[float, float]] = deque()  # (sent, arrival - sent)
        self._last_sent: float | None = None
        self._fit: tuple[float, float, float] | None = None  # (reference sent time, offset there, drift)
        self.resets = 0
        self.samples = 0

    def reset(self) -> None:
        self._samples.clear()
        self._last_sent = None
        self._fit = None

    def update(self, sent: float, arrival: float) -> bool:
        """Add one message; True when it began a new boot (the sender's clock went back)."""
        rebooted = self._last_sent is not None and sent < self._last_sent - self.reset_back_s
        if rebooted:
            self.reset()
            self.resets += 1
        self._last_sent = sent if self._last_sent is None else max(sent, self._last_sent)
        self._samples.append((sent, arrival - sent))
        while self._samples and self._samples[0][0] < self._last_sent - self.window_s:
            self._samples.popleft()
        self.samples += 1
        self._fit = self._estimate()
        return rebooted

    def _estimate(self) -> tuple[float, float, float] | None:
        if not self._samples:
            return None
        sent = np.fromiter((s for s, _ in self._samples), np.float64, len(self._samples))
        delta = np.fromiter((d for _, d in self._samples), np.float64, len(self._samples))
        last = float(sent.max())
        span = last - float(sent.min())
        if span < self.min_fit_s:
            return last, float(delta.min()), 0.0
        bins = np.floor((sent - float(sent.min())) / self.bin_s).astype(np.int64)
        keys, counts = np.unique(bins, return_counts=True)
        if counts[-1] < 0.5 * np.median(counts):  # the newest bin, still filling: its minimum would sit high
            keys = keys[:-1]
        t = np.empty(len(keys))
        m = np.empty(len(keys))
        for i, k in enumerate(keys):
            j = int(np.argmin(np.where(bins == k, delta, np.inf)))
            t[i], m[i] = sent[j] - last, delta[j]
        if len(keys) < 3:
            return last, float(m.min()), 0.0
        drift, at_last = np.polyfit(t, m, 1)
        # every minimum is the offset plus a delay: the line is lowered onto the lowest of them (a lower envelope)
        below = float(np.min(m - (at_last + drift * t)))
        return last, float(at_last + below), float(drift)

    @property
    def known(self) -> bool:
        return self._fit is not None

    @property
    def drift(self) -> float:
        """The receiver's clock against the sender's: seconds per second (1e-6 = 1 ppm)."""
        return 0.0 if self._fit is None else self._fit[2]

    def offset(self, sent: float | None = None) -> float:
        """``receiver - sender`` at the sender's time ``sent`` (None: the latest)."""
        if self._fit is None:
            raise ValueError("no clock offset yet: no message has arrived")
        ref, off, drift = self._fit
        return off if sent is None else off + drift * (sent - ref)

    def to_receiver(self, sent: float) -> float:
        return sent + self.offset(sent)

    def to_sender(self, received: float) -> float:
        first = received - self.offset()
        return received - self.offset(first)


@dataclass(frozen=True)
class Attitude:
    """An orientation at one time: ``matrix`` (3, 3, camera-to-world); ``how``: interpolated, extrapolated, held, exact."""

    matrix: np.ndarray
    how: str
    gap_s: float  # the distance to the nearest sample (0 between two)


class AttitudeTimeline:
    """A bounded, time-ordered buffer of orientations; ``at(t)`` slerps between the samples around ``t``.

    Beyond the first or last sample, up to ``max_extrapolation_s``, it extrapolates at the rate of the last two
    samples (``extrapolate``) or holds the nearest; further out it returns None. A sample older than the newest
    (arriving late) is put in its place; one with the same time replaces it.
    """

    def __init__(self, max_samples: int = 256, max_extrapolation_s: float = 0.1, extrapolate: bool = True):
        self.max_samples = max_samples
        self.max_extrapolation_s = max_extrapolation_s
        self.extrapolate = extrapolate
        self._t: list[float] = []
        self._q: list[np.ndarray] = []  # (4,) scipy's x, y, z, w, in the appliance's frame

    def __len__(self) -> int:
        return len(self._t)

    def clear(self) -> None:
        self._t.clear()
        self._q.clear()

    @property
    def newest(self) -> float | None:
        return self._t[-1] if self._t else None

    def add(self, t: float, orientation: np.ndarray | Rotation) -> None:
        rot = orientation if isinstance(orientation, Rotation) else Rotation.from_matrix(np.asarray(orientation, dtype=np.float64))
        q = rot.as_quat()
        i = bisect.bisect_left(self._t, t)
        if i < len(self._t) and self._t[i] == t:
            self._q[i] = q
            return
        if len(self._t) >= self.max_samples and i == 0:
            return  # older than everything kept in a full buffer
        self._t.insert(i, t)
        self._q.insert(i, q)
        if len(self._t) > self.max_samples:
            del self._t[0], self._q[0]

    def nearest(self, t: float) -> Attitude | None:
        """The sample nearest ``t`` as it is (no interpolation; what a stream used without one gives)."""
        if not self._t:
            return None
        i = bisect.bisect_left(self._t, t)
        j = min((k for k in (i - 1, i) if 0 <= k < len(self._t)), key=lambda k: abs(self._t[k] - t))
        return Attitude(Rotation.from_quat(self._q[j]).as_matrix(), "nearest", abs(self._t[j] - t))

    def age(self, t: float) -> float | None:
        """How far ``t`` lies after the newest sample, seconds (None without samples)."""
        return None if not self._t else t - self._t[-1]

    def at(self, t: float) -> Attitude | None:
        """The orientation at ``t``, or None without samples or beyond the extrapolation limit."""
        n = len(self._t)
        if n == 0:
            return None
        i = bisect.bisect_right(self._t, t)
        if 0 < i < n:
            t0, t1 = self._t[i - 1], self._t[i]
            # times relative to the earlier sample: wall-clock seconds (1.7e9) would cost the fraction its precision
            slerp = Slerp([0.0, t1 - t0], Rotation.from_quat(np.stack([self._q[i - 1], self._q[i]])))
            return Attitude(slerp([t - t0]).as_matrix()[0], "interpolated", 0.0)
        if i == n and t == self._t[-1]:
            return Attitude(Rotation.from_quat(self._q[-1]).as_matrix(), "exact", 0.0)
        gap = t - self._t[-1] if i == n else self._t[0] - t
        if gap > self.max_extrapolation_s:
            return None
        edge, other = (n - 1, n - 2) if i == n else (0, 1)
        last = Rotation.from_quat(self._q[edge])
        if not self.extrapolate or n < 2 or self._t[edge] == self._t[other]:
            return Attitude(last.as_matrix(), "held", gap)
        # constant rate: the body-frame increment from the neighbour to the edge, continued for gap / dt of itself
        step = Rotation.from_quat(self._q[other]).inv() * last
        dt = abs(self._t[edge] - self._t[other])
        if math.degrees(step.magnitude()) > 90.0:  # a jump, not a turn: hold
            return Attitude(last.as_matrix(), "held", gap)
        return Attitude((last * Rotation.from_rotvec(step.as_rotvec() * (gap / dt))).as_matrix(), "extrapolated", gap)
