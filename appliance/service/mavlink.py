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

Only the vehicle's attitude is taken: from ``system_id`` (and ``component_id``), and with
``signing_key_file`` only in MAVLink 2 messages signed with that key (pymavlink's signing,
which refuses the others while parsing). An attitude that is not a finite rotation is
dropped too. Each refusal is counted by reason (``mavlink_refused``); none closes the link.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import re
import stat
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import MavlinkConfig
from ..errors import ConfigError
from ..pipeline.attitude import AttitudeTimeline, ClockOffset, attitude_from_euler, attitude_from_quaternion, ned_to_camera
from .credentials import _read, mavlink_key_path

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
#: why a message was refused (/stats: mavlink_refused); the signing ones count messages of any type, the others attitudes
REFUSALS = ("wrong_system", "wrong_component", "unsigned", "bad_signature", "not_finite", "not_unit")
#: a quaternion whose norm is off 1 by up to this is normalised (float32 on the wire); further off it is refused
QUATERNION_NORM_TOLERANCE = 0.01
#: a signing key file of this form is the key itself; any other text is a passphrase
HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")
#: a url on these hosts is reached from this computer only: no warning without a key
LOOPBACK_HOSTS = ("127.", "localhost", "::1", "[::1]")


def _connect(url: str, source_system: int, source_component: int) -> Any:
    from pymavlink import mavutil  # imported on first use: the dialect is a large module

    return mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component, autoreconnect=False)


def read_signing_key(path: str) -> bytes:
    """The 32-byte signing key in ``path``: 64 hex digits as they are, any other text a passphrase whose SHA-256 is the
    key (what MAVProxy's ``signing setup PASSPHRASE`` gives the vehicle). A file that others may read is refused."""
    file = Path(path)
    text = _read(file, "mavlink.signing_key_file", "the MAVLink signing key")
    if file.stat().st_mode & (stat.S_IROTH | stat.S_IWOTH):
        raise ConfigError(f"mavlink.signing_key_file {file} is open to every user: anyone could sign an attitude (chmod o-rw)")
    if HEX_KEY.fullmatch(text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def _refuse_unsigned(mav: Any, msg_id: int) -> bool:
    """pymavlink's allow_unsigned_callback, asked for every message unsigned or badly signed: none is let through."""
    return False


def _signature_first(mav: Any) -> None:
    """pymavlink records a stream's timestamp before it checks the signature, so one forged message with a timestamp
    far ahead would shut the vehicle's own stream out (its timestamps then look old): the signature is checked first."""
    check = mav.check_signature

    def checked(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        digest = hashlib.sha256(mav.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        return hmac.compare_digest(digest, bytes(msgbuf[-6:])) and check(msgbuf, src_system, src_component)

    mav.check_signature = checked


def _on_network(url: str) -> bool:
    """A network url whose host is not this computer's loopback."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme.startswith("/") or scheme.upper().startswith("COM"):
        return False
    host = rest.rpartition(":")[0]
    return not host.startswith(LOOPBACK_HOSTS)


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
    refused: dict[str, int]  # messages refused so far, by reason (REFUSALS)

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
        self.refused = dict.fromkeys(REFUSALS, 0)
        self._said: set[str] = set()  # the reasons already logged: one line each, not one per message
        #: read here, so that a missing or open key file stops the start with a config error
        key_file = mavlink_key_path(cfg.signing_key_file)
        self._key = read_signing_key(key_file) if key_file else None
        self._signed: Any = None  # the parser that has the key
        self._signing_seen = (0, 0)  # its (badsig_count, reject_count) already counted
        if self._key is None and _on_network(cfg.url):
            log.warning(
                "mavlink: %s is open to the network without signing: whoever reaches it can turn the camera (set mavlink.signing_key_file)",
                cfg.url,
            )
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
            try:
                if self._key is not None:
                    self._sign(conn)
                self.opens += 1
                self.connected = True
                self.error = None
                if logged is not None or self.opens == 1:
                    log.info("mavlink: listening on %s for the attitude%s", self.cfg.url, " (signed)" if self._key else "")
                logged = None
                wait = self.cfg.reconnect_initial_s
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

    def _sign(self, conn: Any) -> None:
        """MAVLink 2 signing on ``conn``: pymavlink then refuses every message without this key's signature."""
        if conn.WIRE_PROTOCOL_VERSION != "2.0":
            # pymavlink switches a MAVLink 1 link at its first MAVLink 2 byte with a new parser, which has no key:
            # switched now, the way it would be
            conn.auto_mavlink_version(b"\xfd")
        conn.setup_signing(self._key, sign_outgoing=True, allow_unsigned_callback=_refuse_unsigned)
        _signature_first(conn.mav)
        self._signed = conn.mav
        self._signing_seen = (0, 0)

    def _count_signing(self, conn: Any) -> None:
        """What pymavlink refused while parsing, since the last look: a bad signature, else no signature."""
        if conn.mav is not self._signed:  # a new parser would have no key: never read with it
            raise RuntimeError("the link's MAVLink parser was replaced, without the signing key")
        signing = conn.mav.signing
        bad = signing.badsig_count - self._signing_seen[0]
        rejected = signing.reject_count - self._signing_seen[1]  # every refusal; the badly signed among them
        self._signing_seen = (signing.badsig_count, signing.reject_count)
        if bad:
            self._refuse("bad_signature", f"{bad} badly signed message(s)", bad)
        if rejected > bad:
            self._refuse("unsigned", f"{rejected - bad} unsigned message(s)", rejected - bad)

    def _read(self, conn: Any) -> None:
        next_heartbeat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_heartbeat:  # a router or a controller on udpout/tcp sends to those it hears from
                conn.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_heartbeat = time.monotonic() + HEARTBEAT_S
            msg = conn.recv_match(type=ATTITUDE_TYPES, blocking=True, timeout=READ_TIMEOUT_S)
            if self._key is not None:
                self._count_signing(conn)
            if msg is not None:
                self.take(msg, self._clock())

    def take(self, msg: Any, arrival: float) -> str | None:
        """Feeds an ATTITUDE or ATTITUDE_QUATERNION from the vehicle; the reason it is refused otherwise (counted)."""
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        reason = None
        if system != self.cfg.system_id:
            reason = "wrong_system"
        elif self.cfg.component_id and component != self.cfg.component_id:
            reason = "wrong_component"
        elif msg.get_type() == "ATTITUDE":
            angles = (msg.roll, msg.pitch, msg.yaw)
            if all(math.isfinite(a) for a in angles):
                rot = attitude_from_euler(*angles)
            else:
                reason = "not_finite"
        else:
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=np.float64)
            norm = float(np.linalg.norm(q)) if np.isfinite(q).all() else math.nan
            if not math.isfinite(norm):
                reason = "not_finite"
            elif abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
                reason = "not_unit"
            else:
                rot = attitude_from_quaternion(*(q / norm))
        if reason is not None:
            self._refuse(reason, f"{msg.get_type()} from system {system} component {component}")
            return reason
        self.feed(msg.time_boot_ms / 1e3, ned_to_camera(rot), arrival)
        return None

    def _refuse(self, reason: str, what: str, n: int = 1) -> None:
        with self._lock:
            self.refused[reason] += n
        if reason not in self._said:  # the first of each kind; /stats counts them all
            self._said.add(reason)
            log.warning("mavlink: refused %s (%s); /stats counts them in mavlink_refused", what, reason.replace("_", " "))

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
            refused = dict(self.refused)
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
            refused,
        )


def off_stats() -> dict:
    """/stats with the listener off."""
    return {"mavlink_state": "off"}


def _describe(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
