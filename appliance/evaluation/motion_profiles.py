"""Camera motion profiles of the moving-platform test footage: the camera's orientation over time.

A profile gives yaw, pitch and roll in degrees at time t seconds; ``camera_matrix`` turns them into the
camera-to-world orientation C of ``appliance.rotation`` (a world direction w appears at ``C.T @ w``).

Profiles (``camera_orientation(profile, t)``, t in seconds, angles in degrees):

* ``static``: yaw = pitch = roll = 0.
* ``robot``: yaw only, a repeating 5.225 s cycle of six segments; in each turn the yaw rate is a
  trapezoid (linear ramps of the given length at both ends, 0 = abrupt start and stop):
  rest 1.0 s; turn +90 deg at 180 deg/s, no ramp (0.5 s); rest 0.8 s; turn -135 deg at 120 deg/s peak
  with 0.25 s ramps (1.375 s); rest 0.7 s; turn +45 deg at 60 deg/s peak with 0.1 s ramps (0.85 s).
  The cycle's net turn is 0.
* ``drone``: yaw = 60 sin(2 pi 0.3 t), pitch = 10 sin(2 pi 0.7 t + 0.5), roll = 10 sin(2 pi 0.9 t + 1.0).
* ``inverted``: an upside-down mount: roll = 180 constant, pitch = 0, yaw = 20 t (20 deg/s).
"""

from __future__ import annotations

import math

import numpy as np

from ..rotation import ypr_to_matrix

MOTION_PROFILES = ("static", "robot", "drone", "inverted")

#: robot profile: (duration s, peak yaw rate deg/s, ramp s) per segment of the repeating cycle
ROBOT_SEGMENTS: tuple[tuple[float, float, float], ...] = (
    (1.0, 0.0, 0.0),
    (0.5, 180.0, 0.0),
    (0.8, 0.0, 0.0),
    (1.375, -120.0, 0.25),
    (0.7, 0.0, 0.0),
    (0.85, 60.0, 0.1),
)
DRONE_YAW = (60.0, 0.3, 0.0)  # amplitude deg, frequency Hz, phase rad
DRONE_PITCH = (10.0, 0.7, 0.5)
DRONE_ROLL = (10.0, 0.9, 1.0)
INVERTED_YAW_RATE = 20.0  # deg/s


def _trapezoid_turned(tau: float, duration: float, peak: float, ramp: float) -> float:
    """Degrees turned after tau seconds of a segment whose rate is a trapezoid (ramps of ``ramp`` s)."""
    tau = min(max(tau, 0.0), duration)
    if peak == 0.0:
        return 0.0
    ramp = min(ramp, duration / 2.0)
    if ramp <= 0.0:
        return peak * tau
    if tau <= ramp:
        return peak * tau * tau / (2.0 * ramp)
    full = peak * (duration - ramp)  # the whole segment's turn
    if tau <= duration - ramp:
        return peak * ramp / 2.0 + peak * (tau - ramp)
    rest = duration - tau
    return full - peak * rest * rest / (2.0 * ramp)


def _robot_yaw(t: float) -> float:
    cycle = sum(s[0] for s in ROBOT_SEGMENTS)
    per_cycle = sum(_trapezoid_turned(s[0], *s) for s in ROBOT_SEGMENTS)
    k, tau = divmod(float(t), cycle)
    yaw = k * per_cycle
    for duration, peak, ramp in ROBOT_SEGMENTS:
        if tau < duration:
            return yaw + _trapezoid_turned(tau, duration, peak, ramp)
        yaw += _trapezoid_turned(duration, duration, peak, ramp)
        tau -= duration
    return yaw


def camera_orientation(profile: str, t: float) -> tuple[float, float, float]:
    """The camera's (yaw, pitch, roll) in degrees at time t seconds for a footage profile (module docstring).

    ``ypr_to_matrix`` of the result is the camera-to-world orientation C.
    """

    def sine(params: tuple[float, float, float]) -> float:
        amp, freq, phase = params
        return amp * math.sin(2.0 * math.pi * freq * t + phase)

    if profile == "static":
        return 0.0, 0.0, 0.0
    if profile == "robot":
        return _robot_yaw(t), 0.0, 0.0
    if profile == "drone":
        return sine(DRONE_YAW), sine(DRONE_PITCH), sine(DRONE_ROLL)
    if profile == "inverted":
        return INVERTED_YAW_RATE * t, 0.0, 180.0
    raise ValueError(f"unknown motion profile {profile!r}; known: {', '.join(MOTION_PROFILES)}")


def camera_matrix(profile: str, t: float) -> np.ndarray:
    """(3, 3) camera-to-world orientation C at time t for a footage profile."""
    return ypr_to_matrix(*camera_orientation(profile, t))
