"""Publishing to an MQTT broker (paho-mqtt, MQTT 5 or 3.1.1) without ever making the loop wait.

Topics, under ``<prefix>/<device>/``:

* ``tracks``: every update, the /tracks JSON (QoS ``tracks_qos``, 0 by default), only
  while connected: a position that could not be sent is stale by the next frame.
* ``events``: every track event (``appliance.event_types``: new, lost, crossed_seam
  and the places' zone_enter, zone_leave, loiter, tripwire), each once, with an ``event_id`` unique across
  restarts (QoS ``events_qos``, 1 by default). Kept while the broker is away, at most
  ``max_pending_events`` (the oldest dropped and counted), and sent after reconnecting.
* ``stats``: the /stats figures every ``stats_s`` seconds.
* ``occupancy``: the number of people, retained, on change (what Home Assistant reads).
* ``zones/<name>``: the number of people in each configured zone, retained, on change;
  zone and tripwire events go to ``events`` with the rest.
* ``available``: ``online`` retained on connecting; ``offline`` retained on a clean stop
  and as the last will, which the broker sends when the daemon dies.

The loop calls ``offer`` (a lock and a deque append); a worker thread hands messages to
paho (its client set up by ``paho_client``), whose own network thread does the I/O and
reconnects with backoff. At most
``INFLIGHT`` events are handed over unacknowledged: the rest stay in the bounded deque,
so the bound and the drop count are ours, not a hidden queue's.
"""

from __future__ import annotations

import collections
import json
import logging
import socket
import ssl
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import paho.mqtt.client as paho
from paho.mqtt.enums import CallbackAPIVersion, MQTTErrorCode, MQTTProtocolVersion
from paho.mqtt.reasoncodes import ReasonCode

from .. import __version__
from ..config import MqttConfig
from ..errors import ConfigError

log = logging.getLogger(__name__)

#: events handed to paho and not yet acknowledged by the broker
INFLIGHT = 64
#: model name in Home Assistant's device registry
MODEL = "360-degree people tracker"


def device_name(cfg: MqttConfig) -> str:
    """``mqtt.device``, else this host's name reduced to the characters a topic level and an HA id allow."""
    if cfg.device:
        return cfg.device
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in socket.gethostname())
    return name or "appliance"


def discovery_messages(cfg: MqttConfig, device: str, base: str, zones: Sequence[str] = ()) -> list[tuple[str, dict]]:
    """Home Assistant MQTT discovery: (retained config topic, payload) for a people-count sensor, an occupancy sensor
    and a people-count sensor per zone."""
    dev = {"identifiers": [f"appliance_{device}"], "name": f"360 tracker {device}", "model": MODEL, "sw_version": __version__}
    common = {"availability_topic": f"{base}/available", "state_topic": f"{base}/occupancy", "device": dev}
    prefix = cfg.discovery_prefix
    return [
        (
            f"{prefix}/sensor/{device}/people/config",
            {
                **common,
                "name": "People",
                "unique_id": f"appliance_{device}_people",
                "unit_of_measurement": "people",
                "state_class": "measurement",
                "icon": "mdi:account-group",
            },
        ),
        (
            f"{prefix}/binary_sensor/{device}/occupancy/config",
            {
                **common,
                "name": "Occupancy",
                "unique_id": f"appliance_{device}_occupancy",
                "device_class": "occupancy",
                "value_template": "{{ 'ON' if value | int > 0 else 'OFF' }}",
            },
        ),
    ] + [
        (
            f"{prefix}/sensor/{device}/zone_{zone}/config",
            {
                **common,
                "state_topic": f"{base}/zones/{zone}",
                "name": f"People in {zone}",
                "unique_id": f"appliance_{device}_zone_{zone}",
                "unit_of_measurement": "people",
                "state_class": "measurement",
                "icon": "mdi:map-marker-account",
            },
        )
        for zone in zones
    ]


def paho_client(cfg: MqttConfig, device: str, base: str, password: str, factory: Callable[..., paho.Client]) -> paho.Client:
    """A paho client for the broker, not yet connected: the protocol, the credentials and TLS, the last will on
    ``<base>/available``, the reconnect backoff, and an in-flight window of ``INFLIGHT`` events with room for the
    other topics' messages beside them."""
    v5 = cfg.protocol == "5"
    client = factory(
        callback_api_version=CallbackAPIVersion.VERSION2,
        client_id=cfg.client_id or f"appliance-{device}",
        protocol=MQTTProtocolVersion.MQTTv5 if v5 else MQTTProtocolVersion.MQTTv311,
        # MQTT 3.1.1: keep the session so the broker holds QoS 1 state across a reconnect
        **({} if v5 else {"clean_session": False}),
    )
    if cfg.username:
        client.username_pw_set(cfg.username, password or None)
    if cfg.tls:
        try:
            client.tls_set(ca_certs=cfg.ca_file or None, certfile=cfg.cert_file or None, keyfile=cfg.key_file or None)
        except (OSError, ValueError, ssl.SSLError) as exc:  # a missing or unreadable CA, certificate or key
            raise ConfigError(f"mqtt: cannot set up TLS with ca_file / cert_file / key_file: {exc}") from None
    client.will_set(f"{base}/available", "offline", qos=1, retain=True)
    client.reconnect_delay_set(max(1, round(cfg.reconnect_min_s)), max(1, round(cfg.reconnect_max_s)))
    client.max_inflight_messages_set(INFLIGHT + 16)
    return client


class MqttPublisher:
    """Tracks, events, stats and availability to one broker; ``offer`` never blocks.

    ``stats_fn`` gives the figures for the stats topic (read on the worker thread).
    ``client_factory`` builds the paho client (tests pass their own).
    """

    def __init__(
        self,
        cfg: MqttConfig,
        password: str = "",
        stats_fn: Callable[[], Mapping[str, Any]] | None = None,
        client_factory: Callable[..., paho.Client] = paho.Client,
        zones: Sequence[str] = (),
    ):
        self.cfg = cfg
        self.zones = tuple(zones)
        self.device = device_name(cfg)
        self.base = f"{cfg.topic_prefix.rstrip('/')}/{self.device}"
        self.stats_fn = stats_fn
        # an id unique to this start: event ids never repeat across restarts
        self.boot = uuid.uuid4().hex[:12]
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._tracks: bytes | None = None
        self._people: int | None = None
        self._people_sent: int | None = None
        self._zone_counts: dict[str, int] = {}
        self._zones_sent: dict[str, int] = {}
        self._events: collections.deque[bytes] = collections.deque()
        self._inflight: list[paho.MQTTMessageInfo] = []  # events handed to paho, touched by the worker only
        self._event_seq = 0
        self._last_tracks_at = -1e9
        self.connected = False
        self.connects = 0
        self.sent = 0
        self.events_sent = 0
        self.events_dropped = 0
        self.tracks_skipped = 0
        self.last_error: str | None = None
        self._logged_error: str | None = None
        self._paho_errors: set[str] = set()
        self._thread = threading.Thread(target=self._run, name="mqtt", daemon=True)
        self.client = client = paho_client(cfg, self.device, self.base, password, client_factory)
        client.on_connect = self._on_connect
        client.on_disconnect = self._on_disconnect
        client.on_publish = self._on_publish
        client.on_log = self._on_log
        client.suppress_exceptions = True  # a bug in a callback is logged, and paho's network thread goes on

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        cfg = self.cfg
        log.info("mqtt: publishing to %s:%d under %s/", cfg.host, cfg.port, self.base)
        try:
            self.client.connect_async(cfg.host, cfg.port, keepalive=cfg.keepalive_s)
        except (OSError, ValueError) as exc:  # e.g. a host name that does not resolve: retried by the loop
            self._error(f"cannot connect to {cfg.host}:{cfg.port}: {exc}")
        self.client.loop_start()
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        """Flush what can be sent within ``timeout``, say offline (retained), disconnect."""
        deadline = time.monotonic() + timeout
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        while self.connected and (self._inflight or self._events) and time.monotonic() < deadline:
            self._send_events()  # the worker has stopped: this thread owns the in-flight list now
            time.sleep(0.02)
        self._inflight = [info for info in self._inflight if not self._acknowledged(info)]
        if self.connected:
            info = self.client.publish(f"{self.base}/available", "offline", qos=1, retain=True)
            try:
                info.wait_for_publish(max(0.1, deadline - time.monotonic()))
            except (RuntimeError, ValueError):
                pass
        self.client.disconnect()
        self.client.loop_stop()

    # -- what the loop calls ---------------------------------------------------------------------
    def offer(
        self,
        tracks_json: bytes,
        events: Sequence[Mapping[str, Any]],
        people: int,
        wall_time: float,
        zone_counts: Mapping[str, int] | None = None,
    ) -> None:
        """One published update: the tracks (only the newest is kept), its events (kept until sent), the head count
        and the head count of each zone."""
        with self._lock:
            self._tracks = tracks_json
            self._people = people
            if zone_counts is not None:
                self._zone_counts = dict(zone_counts)
            for ev in events:
                self._event_seq += 1
                body = {"event_id": f"{self.boot}-{self._event_seq}", "seq": self._event_seq, "time": wall_time, **ev}
                if len(self._events) >= self.cfg.max_pending_events:
                    self._events.popleft()
                    self.events_dropped += 1
                self._events.append(json.dumps(body).encode())
        self._wake.set()

    # -- the worker ------------------------------------------------------------------------------
    def _run(self) -> None:
        next_stats = time.monotonic() + self.cfg.stats_s
        while not self._stop.is_set():
            self._wake.wait(timeout=max(0.01, min(0.5, next_stats - time.monotonic())))
            self._wake.clear()
            if not self.connected:
                continue
            try:
                self._send_tracks()
                self._send_events()
                if time.monotonic() >= next_stats:
                    next_stats = time.monotonic() + self.cfg.stats_s
                    self._send_stats()
            except Exception as exc:  # a publishing error must not end the thread
                self._error(f"publishing failed: {exc}")

    def _send_tracks(self) -> None:
        cfg = self.cfg
        with self._lock:
            tracks, self._tracks = self._tracks, None
            people = self._people
            zone_counts = dict(self._zone_counts)
        now = time.monotonic()
        if tracks is not None:
            if cfg.tracks_max_hz and now - self._last_tracks_at < 1.0 / cfg.tracks_max_hz:
                self.tracks_skipped += 1
            else:
                self._last_tracks_at = now
                self._publish("tracks", tracks, cfg.tracks_qos)
        if people is not None and people != self._people_sent:
            if self._publish("occupancy", str(people).encode(), 1, retain=True):
                self._people_sent = people
        for zone, count in zone_counts.items():
            if self._zones_sent.get(zone) != count and self._publish(f"zones/{zone}", str(count).encode(), 1, retain=True):
                self._zones_sent[zone] = count

    def _send_events(self) -> None:
        # paho is never called under our lock: its network thread holds its own lock while calling back
        self._inflight = [info for info in self._inflight if not self._acknowledged(info)]
        while self.connected and len(self._inflight) < INFLIGHT:
            with self._lock:
                if not self._events:
                    return
                payload = self._events.popleft()
            info = self.client.publish(f"{self.base}/events", payload, qos=self.cfg.events_qos)
            if self.cfg.events_qos == 0:
                if info.rc != MQTTErrorCode.MQTT_ERR_SUCCESS:  # QoS 0 is not kept by paho: keep it ourselves
                    with self._lock:
                        self._events.appendleft(payload)
                    return
                self.events_sent += 1
            else:  # paho keeps a QoS>0 message until acknowledged, resending it after a reconnect
                self._inflight.append(info)

    def _acknowledged(self, info: paho.MQTTMessageInfo) -> bool:
        if info.is_published():
            self.events_sent += 1
            return True
        return False

    def _send_stats(self) -> None:
        if self.stats_fn is None:
            return
        body = dict(self.stats_fn())
        self._publish("stats", json.dumps(body, default=str).encode(), 0)

    def _publish(self, topic: str, payload: bytes, qos: int, retain: bool = False) -> bool:
        info = self.client.publish(f"{self.base}/{topic}", payload, qos=qos, retain=retain)
        return info.rc == MQTTErrorCode.MQTT_ERR_SUCCESS

    # -- paho's callbacks (its network thread) ------------------------------------------------------
    def _on_connect(self, client: paho.Client, userdata: Any, flags: Any, reason: ReasonCode, properties: Any) -> None:
        if reason.is_failure:
            hint = " (check mqtt.username and the password)" if reason.value in (0x86, 0x87, 4, 5) else ""
            self._error(f"the broker {self.cfg.host}:{self.cfg.port} refused the connection: {reason}{hint}")
            return
        self.connects += 1
        self.connected = True
        self.last_error = None
        self._logged_error = None
        log.info("mqtt: connected to %s:%d", self.cfg.host, self.cfg.port)
        client.publish(f"{self.base}/available", "online", qos=1, retain=True)
        if self.cfg.homeassistant:
            for topic, body in discovery_messages(self.cfg, self.device, self.base, self.zones):
                client.publish(topic, json.dumps(body), qos=1, retain=True)
        self._people_sent = None  # the retained head counts again, in case the broker lost them
        self._zones_sent = {}
        self._wake.set()

    def _on_disconnect(self, client: paho.Client, userdata: Any, flags: Any, reason: ReasonCode, properties: Any) -> None:
        was = self.connected
        self.connected = False
        if was and not self._stop.is_set():
            self._error(f"disconnected from {self.cfg.host}:{self.cfg.port}: {reason}; reconnecting")

    def _on_publish(self, client: paho.Client, userdata: Any, mid: int, reason: ReasonCode, properties: Any) -> None:
        self.sent += 1
        self._wake.set()

    def _on_log(self, client: paho.Client, userdata: Any, level: int, message: str) -> None:
        # paho says "not connected" on every retry while the broker is away: each distinct line once
        if level == paho.MQTT_LOG_ERR and message not in self._paho_errors:
            if len(self._paho_errors) < 100:
                self._paho_errors.add(message)
            log.warning("mqtt (paho): %s", message)
        else:
            log.debug("mqtt (paho): %s", message)

    def _error(self, message: str) -> None:
        """Each distinct failure is logged once (a broker away for an hour is one line, not thousands)."""
        self.last_error = message
        if message != self._logged_error:
            self._logged_error = message
            log.warning("mqtt: %s", message)

    # -- what /stats shows ----------------------------------------------------------------------------
    def stats(self) -> MqttStats:
        with self._lock:
            pending = len(self._events)
        inflight = sum(1 for info in list(self._inflight) if not info.is_published())
        return MqttStats(
            self.connected, self.connects, pending + inflight, self.sent, self.events_sent, self.events_dropped, self.last_error
        )


@dataclass(frozen=True)
class MqttStats:
    """The publisher's figures; /stats shows each as ``mqtt_<name>``."""

    connected: bool
    connects: int
    queue: int  # events waiting to be sent or acknowledged
    messages_sent: int
    events_sent: int
    events_dropped: int  # dropped while the broker was away, oldest first
    error: str | None

    def as_dict(self) -> dict:
        return {f"mqtt_{k}": v for k, v in asdict(self).items()}
