"""A simulated flight controller: ATTITUDE over MAVLink (pymavlink) at a fixed rate, with a clock of its own.

Its clock (``time_boot_ms``) is the wall clock minus ``boot_at``, so the true offset
receiver - sender is ``boot_at``. Each attitude is sampled at its own time and sent after a
random delay (``jitter_s``, exponential), as a flight controller's scheduler and a link
delay them. ``truth(t_boot)`` is the attitude (body-to-NED) at any time of its clock: a yaw
turn with a pitch and roll wobble, what the listener's interpolation is measured against.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..pipeline.attitude import FRD_TO_CAMERA
from .motion_profiles import camera_matrix


def default_motion(t: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) radians at ``t`` seconds: 90 deg/s of yaw, a 10 deg pitch and a 6 deg roll wobble."""
    return 0.1 * math.sin(2.3 * t), 0.17 * math.sin(1.7 * t + 0.5), (math.radians(90.0) * t + math.pi) % (2 * math.pi) - math.pi


def camera_motion(profile: str, clip_start_boot: float):
    """A ``motion`` for ``SimulatedAutopilot``: the attitude of a camera moving as ``profile``
    (``motion_profiles``), whose clip starts at ``clip_start_boot`` on the controller's clock (held before it).

    The attitude is the one whose ``ned_to_camera`` is the profile's orientation C: body-to-NED = F^T C F.
    """

    def motion(t_boot: float) -> tuple[float, float, float]:
        C = camera_matrix(profile, max(0.0, t_boot - clip_start_boot))
        yaw, pitch, roll = Rotation.from_matrix(FRD_TO_CAMERA.T @ C @ FRD_TO_CAMERA).as_euler("ZYX")
        return float(roll), float(pitch), float(yaw)

    return motion


class SimulatedAutopilot:
    """Sends ATTITUDE to ``url`` (e.g. ``udpout:127.0.0.1:14550``) from a thread until ``stop``."""

    def __init__(
        self,
        url: str,
        rate_hz: float = 50.0,
        boot_at: float | None = None,
        jitter_s: float = 0.004,
        seed: int = 0,
        motion=default_motion,
        quaternion: bool = False,
        silent=None,
    ):
        from pymavlink import mavutil

        self.conn: Any = mavutil.mavlink_connection(url, source_system=1, source_component=1)
        self.rate_hz = rate_hz
        self.boot_at = time.time() - 123.456 if boot_at is None else boot_at
        self.jitter_s = jitter_s
        self.motion = motion
        self.quaternion = quaternion
        #: ``silent(t_boot)`` True: nothing is sent then (a link that drops out); None: always sending
        self.silent = silent
        self.sent = 0
        self._rng = np.random.default_rng(seed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="autopilot", daemon=True)

    def truth(self, t_boot: float) -> Rotation:
        roll, pitch, yaw = self.motion(t_boot)
        return Rotation.from_euler("ZYX", [yaw, pitch, roll])

    def send_at(self, t_boot: float) -> None:
        ms = int(t_boot * 1e3)
        roll, pitch, yaw = self.motion(ms / 1e3)
        if self.quaternion:
            x, y, z, w = self.truth(ms / 1e3).as_quat()
            self.conn.mav.attitude_quaternion_send(ms, w, x, y, z, 0.0, 0.0, 0.0)
        else:
            self.conn.mav.attitude_send(ms, roll, pitch, yaw, 0.0, 0.0, 0.0)
        self.sent += 1

    def start(self) -> SimulatedAutopilot:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.conn.close()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_at = time.time()
        while not self._stop.is_set():
            sampled = time.time() - self.boot_at
            delay = float(self._rng.exponential(self.jitter_s)) if self.jitter_s > 0 else 0.0
            if delay > 0:
                time.sleep(delay)
            if self.silent is None or not self.silent(sampled):
                self.send_at(sampled)
            next_at += period
            wait = next_at - time.time()
            if wait > 0:
                self._stop.wait(wait)
            else:
                next_at = time.time()
