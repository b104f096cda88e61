"""The flight controller's attitude as the appliance's listener gives it, measured against the truth: a simulated
controller (``evaluation.autopilot``, pymavlink) on loopback, the listener (``service.mavlink``) reading it. The
measurements of tools/mavlink_check.py and tools/mavlink_tracking_check.py, and of the tests that check them."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from appliance.config import MavlinkConfig
from appliance.evaluation.autopilot import SimulatedAutopilot, camera_motion
from appliance.evaluation.motion_profiles import camera_matrix
from appliance.pipeline.attitude import ned_to_camera
from appliance.rotation import rotation_angle_deg
from appliance.service.mavlink import MavlinkListener

from .ports import free_udp_port

#: the frame rate of the moving-platform footage the attitude is asked for
CLIP_FPS = 29.97


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two rotations (3x3), degrees."""
    return rotation_angle_deg(a.T @ b)


def summary(errors: list[float]) -> dict:
    """Errors in degrees as their median, p95 and count."""
    e = np.asarray(errors)
    return {"median_deg": round(float(np.median(e)), 3), "p95_deg": round(float(np.percentile(e, 95)), 3), "n": len(e)}


def measure(seconds: float, fps: float, rate_hz: float, jitter_s: float, max_age_s: float = 0.5, seed: int = 0) -> dict:
    """ATTITUDE at ``rate_hz`` with ``jitter_s`` of delay, asked for at ``fps`` frame times for ``seconds``: the clock
    offset's error, the attitude's error slerped and nearest (frames passed), extrapolated and held (frames asked at
    once), and how long after the last message the listener says stale (tools/mavlink_check.py prints it)."""
    port = free_udp_port()
    stop = threading.Event()
    listener = MavlinkListener(MavlinkConfig(enabled=True, url=f"udpin:127.0.0.1:{port}", max_age_s=max_age_s), stop)
    listener.start()
    deadline = time.time() + 5.0
    while not listener.connected and time.time() < deadline:
        time.sleep(0.01)
    pilot = SimulatedAutopilot(f"udpout:127.0.0.1:{port}", rate_hz=rate_hz, jitter_s=jitter_s, seed=seed).start()
    try:
        while listener.messages < 10 and time.time() < deadline:
            time.sleep(0.01)
        frames: list[float] = []
        live_extra: list[float] = []
        live_held: list[float] = []
        end = time.time() + seconds
        while time.time() < end:
            t = time.time()
            frames.append(t)
            truth = ned_to_camera(pilot.truth(t - pilot.boot_at))
            with listener._lock:
                ts = listener.offset.to_sender(t)
                extra = listener.timeline.at(ts)
                listener.timeline.extrapolate = False
                held = listener.timeline.at(ts)
                listener.timeline.extrapolate = True
            if extra is not None and held is not None:
                live_extra.append(angle(extra.matrix, truth))
                live_held.append(angle(held.matrix, truth))
            time.sleep(max(0.0, 1.0 / fps - (time.time() - t)))
        offset_error_ms = (listener.offset.offset() - pilot.boot_at) * 1e3
        slerped: list[float] = []
        nearest: list[float] = []
        with listener._lock:
            for t in frames[int(fps) :]:  # the first second: the offset is still settling
                ts = listener.offset.to_sender(t)
                found, near = listener.timeline.at(ts), listener.timeline.nearest(ts)
                if found is None or near is None or found.how != "interpolated":
                    continue
                truth = ned_to_camera(pilot.truth(t - pilot.boot_at))
                slerped.append(angle(found.matrix, truth))
                nearest.append(angle(near.matrix, truth))
        stats = listener.stats(time.time())
    finally:
        pilot.stop()
    last = listener.last_arrival or time.time()
    while listener.state(time.time()) == "ok" and time.time() < last + 10.0:
        time.sleep(0.005)
    fallback_s = time.time() - last
    stop.set()
    listener.join(2.0)
    return {
        "messages": stats.messages,
        "rate_hz": round(stats.rate_hz, 1),
        "offset_error_ms": round(offset_error_ms, 3),
        "drift_ppm": round(stats.clock_drift_ppm, 1),
        "slerp": summary(slerped),
        "nearest": summary(nearest),
        "live_extrapolated": summary(live_extra),
        "live_held": summary(live_held),
        "fallback_s": round(fallback_s, 3),
        "max_age_s": max_age_s,
    }


@dataclass
class AttitudeRecord:
    """What the listener answered for each frame of the clip (source index): None where it had nothing fresh."""

    slerped: list[np.ndarray | None] = field(default_factory=list)
    nearest: list[np.ndarray | None] = field(default_factory=list)
    newest: list[np.ndarray | None] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    messages: int = 0
    offset_error_ms: float = 0.0
    fallback_s: float | None = None  # no attitude for a frame this long after the last message before the gap


def stream(profile: str, frames: int, rate_hz: float, jitter_s: float, gap: tuple[float, float], delay_s: float) -> AttitudeRecord:
    """The profile's attitude over MAVLink on loopback, asked for at each frame's capture time, in real time."""
    port = free_udp_port()
    stop = threading.Event()
    listener = MavlinkListener(MavlinkConfig(enabled=True, url=f"udpin:127.0.0.1:{port}", max_age_s=0.5), stop)
    listener.start()
    boot_at = time.time() - 123.456
    clip_start = time.time() + 3.0  # the clock offset settles before the clip starts
    clip_boot = clip_start - boot_at
    pilot = SimulatedAutopilot(
        f"udpout:127.0.0.1:{port}",
        rate_hz=rate_hz,
        boot_at=boot_at,
        jitter_s=jitter_s,
        motion=camera_motion(profile, clip_boot),
        silent=lambda tb: gap[0] <= tb - clip_boot < gap[1],
    ).start()
    record = AttitudeRecord()
    try:
        for i in range(frames):
            captured = clip_start + i / CLIP_FPS
            time.sleep(max(0.0, captured + delay_s - time.time()))
            now = time.time()
            record.truth.append(camera_matrix(profile, i / CLIP_FPS))
            found = listener.orientation_at(captured, now)
            record.slerped.append(found)
            with listener._lock:  # the comparisons, from the same timeline
                ts = listener.offset.to_sender(captured)
                near = listener.timeline.nearest(ts) if found is not None else None
                newest = listener.timeline.nearest(float("inf")) if found is not None else None
            record.nearest.append(None if near is None else near.matrix)
            record.newest.append(None if newest is None else newest.matrix)
            if i / CLIP_FPS >= gap[0] and found is None and record.fallback_s is None and listener.last_arrival is not None:
                record.fallback_s = now - listener.last_arrival  # nothing arrives in the gap: the last one is before it
        record.messages = listener.messages
        record.offset_error_ms = (listener.offset.offset() - boot_at) * 1e3
    finally:
        pilot.stop()
        stop.set()
        listener.join(2.0)
    return record


def errors(found: list[np.ndarray | None], truth: list[np.ndarray], step: int) -> list[float]:
    """The angles between what was found and the truth at every ``step``-th frame, degrees, where something was found."""
    return [angle(f, t) for f, t in zip(found[::step], truth[::step]) if f is not None]
