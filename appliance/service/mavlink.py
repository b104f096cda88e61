"""A flight controller's attitude over MAVLink (pymavlink): a listener thread feeding a timeline on the frame clock.

The thread opens ``[mavlink] url`` and reads ``ATTITUDE`` and ``ATTITUDE_QUATERNION``; each
message's ``time_boot_ms`` and its arrival time (the wall clock, as frames' capture times
are) update the clock offset (``pipeline.attitude.ClockOffset``), and its attitude, turned
into the appliance's frame, goes into a timeline kept in the sender's time. The loop asks
``orientation_at(captured_at, now)``: the capture time is mapped to the sender's clock with
the latest offset and the attitude slerped there; None when the stream is stale (nothing
for ``max_age_s``), before the first message, or too far from the samples. The thread sends
a HEARTBEAT (an onboard controller) once a second, so that a peer reached by ``udpout:`` or
``tcp:`` knows where to send. A port that is missing or unplugged, or an address that cannot
be bound, is one warning line; the thread tries again with a doubling wait and never stops
the service.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..config import MavlinkConfig
from ..pipeline.attitude import AttitudeTimeline, ClockOffset, attitude_from_euler, attitude_from_quaternion, ned_to_camera

log = logging.getLogger(__name__)

ATTITUDE_TYPES = ["ATTITUDE", "ATTITUDE_QUATERNION"]
#: how long one read waits for a message, seconds: the thread checks for a stop this often
READ_TIMEOUT_S = 0.2
#: a HEARTBEAT this often, seconds (MAVLink's 1 Hz), as an onboard controller with no autopilot of its own
HEARTBEAT_S = 1.0
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
#: samples kept: 10 s at 50 Hz of both messages
TIMELINE_SAMPLES = 1024


def _connect(url: str, source_system: int, source_component: int) -> Any:
    from pymavlink import mavutil  # imported on first use: the dialect is a large module

    return mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component, autoreconnect=False)


@dataclass(frozen=True)
class MavlinkStats:
    """The listener's figures; /stats shows each as ``mavlink_<name>``."""

    state: str  # ok, stale, off (never opened or no message yet counts as stale)
    connected: bool
    messages: int  # attitude messages taken
    rate_hz: float  # of the last few seconds
    clock_offset_s: float | None  # the receiver's wall clock minus the sender's time_boot_ms
    clock_drift_ppm: float
    clock_resets: int  # the sender's clock went back (a reboot)
    age_s: float | None  # since the last attitude arrived
    frames: int  # frames whose orientation came from it
    opens: int
    error: str | None

    def as_dict(self) -> dict:
        return {f"mavlink_{k}": v for k, v in asdict(self).items()}


class MavlinkListener:
    """The thread and what it has heard; ``feed`` is the whole of the message handling (tests call it directly)."""

    def __init__(
        self,
        cfg: MavlinkConfig,
        stop: threading.Event,
        connect: Callable[[str, int, int], Any] = _connect,
        clock: Callable[[], float] = time.time,
    ):
        self.cfg = cfg
        self._stop = stop
        self._connect = connect
        self._clock = clock
        self._lock = threading.Lock()
        self.offset = ClockOffset(window_s=cfg.clock_window_s)
        self.timeline = AttitudeTimeline(TIMELINE_SAMPLES, cfg.max_extrapolation_s, extrapolate=True)
        self._arrivals: deque[float] = deque(maxlen=256)
        self.last_arrival: float | None = None
        self.messages = 0
        self.frames = 0
        self.opens = 0
        self.connected = False
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="mavlink", daemon=True)

    # -- the thread -----------------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def join(self, timeout: float | None = None) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        wait = self.cfg.reconnect_initial_s
        logged: str | None = None
        while not self._stop.is_set():
            try:
                conn = self._connect(self.cfg.url, self.cfg.source_system, self.cfg.source_component)
            except Exception as exc:  # a missing port, a bad address: said once, tried again
                self.error = f"cannot open {self.cfg.url}: {_describe(exc)}"
                if self.error != logged:
                    log.warning("mavlink: %s; trying again every %g s at most", self.error, self.cfg.reconnect_max_s)
                    logged = self.error
                self._stop.wait(wait)
                wait = min(2.0 * wait, self.cfg.reconnect_max_s)
                continue
            self.opens += 1
            self.connected = True
            self.error = None
            if logged is not None or self.opens == 1:
                log.info("mavlink: listening on %s for the attitude", self.cfg.url)
            logged = None
            wait = self.cfg.reconnect_initial_s
            try:
                self._read(conn)
            except Exception as exc:  # an unplugged port
                self.error = f"lost {self.cfg.url}: {_describe(exc)}"
                log.warning("mavlink: %s; opening it again", self.error)
                logged = self.error
                self._stop.wait(wait)
            finally:
                self.connected = False
                try:
                    conn.close()
                except Exception:  # closing a port that is gone
                    pass

    def _read(self, conn: Any) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_heartbeat:  # a router or a controller on udpout/tcp sends to those it hears from
                conn.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_heartbeat = time.monotonic() + HEARTBEAT_S
            msg = conn.recv_match(type=ATTITUDE_TYPES, blocking=True, timeout=READ_TIMEOUT_S)
            if msg is None:
                continue
            arrival = self._clock()
            if self.cfg.target_system and msg.get_srcSystem() != self.cfg.target_system:
                continue
            if msg.get_type() == "ATTITUDE":
                rot = attitude_from_euler(msg.roll, msg.pitch, msg.yaw)
            else:
                rot = attitude_from_quaternion(msg.q1, msg.q2, msg.q3, msg.q4)
            self.feed(msg.time_boot_ms / 1e3, ned_to_camera(rot), arrival)

    # -- what it has heard --------------------------------------------------------------------------------
    def feed(self, sent_s: float, orientation: np.ndarray, arrival: float) -> None:
        """One attitude: the sender's time (s since its boot), the orientation (3, 3, appliance frame), the arrival time."""
        with self._lock:
            if self.offset.update(sent_s, arrival):
                self.timeline.clear()  # a new boot: the old samples' times mean nothing on the new clock
                log.info("mavlink: the flight controller's clock went back (a reboot): the clock offset starts again")
            self.timeline.add(sent_s, orientation)
            self.last_arrival = arrival
            self._arrivals.append(arrival)
            self.messages += 1

    def age(self, now: float) -> float | None:
        return None if self.last_arrival is None else now - self.last_arrival

    def stale(self, now: float) -> bool:
        age = self.age(now)
        return age is None or age > self.cfg.max_age_s

    def orientation_at(self, t: float, now: float) -> np.ndarray | None:
        """The camera's orientation (3, 3) at wall-clock time ``t`` (a frame's capture), None when stale or too far."""
        with self._lock:
            if self.stale(now) or not self.offset.known:
                return None
            found = self.timeline.at(self.offset.to_sender(t))
        if found is None:
            return None
        self.frames += 1
        return found.matrix

    def rate(self, now: float, span_s: float = 5.0) -> float:
        with self._lock:  # the thread appends meanwhile
            arrivals = list(self._arrivals)
        recent = [a for a in arrivals if now - a <= span_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-6)

    def state(self, now: float) -> str:
        return "stale" if self.stale(now) else "ok"

    def stats(self, now: float) -> MavlinkStats:
        with self._lock:
            known = self.offset.known
            offset = self.offset.offset() if known else None
            drift = self.offset.drift * 1e6
            resets = self.offset.resets
        return MavlinkStats(
            self.state(now),
            self.connected,
            self.messages,
            self.rate(now),
            offset,
            drift,
            resets,
            self.age(now),
            self.frames,
            self.opens,
            self.error,
        )


def off_stats() -> dict:
    """/stats with the listener off."""
    return {"mavlink_state": "off"}


def _describe(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
