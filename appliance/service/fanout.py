"""Each published update to everyone who takes it: WebSocket listeners, MQTT, ROS 2, the history, Foxglove and MCAP.

Every outlet only enqueues on the loop's thread; its own thread (or the API's event
loop, for WebSocket clients) does the I/O, so a slow client, an absent broker or a
busy disk never holds the loop up.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from typing import TypedDict

import numpy as np

from ..config import ApplianceConfig
from ..pipeline import TrackedFrame, TrackReport
from .credentials import resolve_mqtt_password
from .foxglove import FoxgloveOutlet, FoxgloveStats, foxglove_server, mcap_recorder
from .heading import ExternalHeading
from .history import HistoryStats, HistoryStore, HistoryWriter
from .mqtt import MqttPublisher, MqttStats
from .ros2 import Ros2Bridge, Ros2Stats


class OutletFields(TypedDict):
    """The outlets' fields of ``stats.ServiceStats``: each outlet's own figures, None where it is off."""

    ws_clients: int
    mqtt: MqttStats | None
    history: HistoryStats | None
    ros2: Ros2Stats | None
    foxglove: FoxgloveStats | None
    record: FoxgloveStats | None


class FanOut:
    """The outlets beside the API. ``stats_fn`` gives the figures MQTT publishes on its stats topic; ``heading`` takes
    the orientation ROS 2 subscribes to."""

    def __init__(
        self, cfg: ApplianceConfig, stats_fn: Callable[[], dict], heading: ExternalHeading | None = None, pipeline_fps: float = 30.0
    ):
        self.with_zones = bool(cfg.zones)
        zones = [z.name for z in cfg.zones]
        self.mqtt = MqttPublisher(cfg.mqtt, resolve_mqtt_password(cfg.mqtt), stats_fn, zones=zones) if cfg.mqtt.enabled else None
        self.history = _history_writer(cfg) if cfg.history.path else None
        self.ros2 = Ros2Bridge(cfg.ros2, cfg.privacy, heading, cfg.mount.height_m, cfg.ground.person_height_m) if cfg.ros2.enabled else None
        #: [foxglove]'s WebSocket server and [record]'s MCAP file (each None when off)
        self.foxglove: FoxgloveOutlet | None = foxglove_server(cfg, stats_fn) if cfg.foxglove.enabled else None
        self.recorder: FoxgloveOutlet | None = mcap_recorder(cfg, stats_fn, pipeline_fps) if cfg.record.path else None
        self._listeners: list[Callable[[bytes], None]] = []
        self._listener_clients: dict[Callable[[bytes], None], Callable[[], int]] = {}
        self._lock = threading.Lock()

    def start(self) -> None:
        if self.mqtt is not None:
            self.mqtt.start()
        if self.history is not None:
            self.history.start()
        if self.ros2 is not None:
            self.ros2.start()
        for outlet in (self.foxglove, self.recorder):
            if outlet is not None:
                outlet.start()

    def stop(self, timeout: float) -> None:
        if self.mqtt is not None:
            self.mqtt.stop(timeout)
        if self.history is not None:
            self.history.stop(timeout)
        if self.ros2 is not None:
            self.ros2.stop(timeout)
        for outlet in (self.foxglove, self.recorder):
            if outlet is not None:
                outlet.stop(timeout)

    # -- listeners (WebSocket) -----------------------------------------------------------------
    def add_listener(self, fn: Callable[[bytes], None], clients: Callable[[], int] | None = None) -> None:
        """``fn`` gets every update; ``clients``: how many clients it serves (a broadcast to many), else one."""
        with self._lock:
            self._listeners.append(fn)
            if clients is not None:
                self._listener_clients[fn] = clients

    def remove_listener(self, fn: Callable[[bytes], None]) -> None:
        with self._lock:
            if fn in self._listeners:
                self._listeners.remove(fn)
            self._listener_clients.pop(fn, None)

    @property
    def listener_count(self) -> int:
        """WebSocket clients (and other listeners) that get every update."""
        with self._lock:
            return sum(self._listener_clients[fn]() if fn in self._listener_clients else 1 for fn in self._listeners)

    # -- one update ------------------------------------------------------------------------------
    def publish(
        self,
        tracks_json: bytes,
        body: dict,
        events: list[dict],
        tracks: list[TrackReport],
        wall: float,
        frame: tuple[TrackedFrame, np.ndarray, float, float] | None = None,
    ) -> None:
        """Hand one update to every outlet: ``tracks_json`` is GET /tracks' body serialised, ``body`` the same as a dict;
        ``frame``: the tracked frame, its panorama, its capture time (wall) and the monotonic time now (ROS 2, Foxglove
        and MCAP)."""
        result, image, captured_at = (None, None, None) if frame is None else frame[:3]
        if self.ros2 is not None and frame is not None:
            result, image, captured_at, now = frame
            ego = result.ego
            self.ros2.offer(
                body["seq"], captured_at, result.size, tracks, ego.orientation, ego.uncertainty_deg, image, now, result.position
            )
        if self.mqtt is not None:
            self.mqtt.offer(tracks_json, events, len(tracks), wall, body["zones"] if self.with_zones else None)
        if self.history is not None:
            self.history.offer(tracks, events, wall)
        with self._lock:
            listeners = list(self._listeners)
        foxglove = [o for o in (self.foxglove, self.recorder) if o is not None]
        if listeners or foxglove:
            # the tracks are serialised once: the WebSocket message is /tracks' JSON plus the events
            message = tracks_json[:-1] + b', "events": ' + json.dumps(events).encode() + b"}"
            for fn in listeners:
                fn(message)  # each listener only enqueues: a slow client never blocks the loop
            for outlet in foxglove:  # as do these: the picture is masked and encoded on the outlet's thread
                outlet.offer(message, {**body, "events": events}, wall if captured_at is None else captured_at, image, result)

    # -- what /stats shows ----------------------------------------------------------------------
    def stats_fields(self) -> OutletFields:
        """The WebSocket clients, and each configured outlet's own figures."""
        return OutletFields(
            ws_clients=self.listener_count,
            mqtt=self.mqtt.stats() if self.mqtt is not None else None,
            history=self.history.stats() if self.history is not None else None,
            ros2=self.ros2.stats() if self.ros2 is not None else None,
            foxglove=self.foxglove.stats() if self.foxglove is not None else None,
            record=self.recorder.stats() if self.recorder is not None else None,
        )


def _history_writer(cfg: ApplianceConfig) -> HistoryWriter:
    h = cfg.history
    return HistoryWriter(lambda: HistoryStore(h.path, retention_days=h.retention_days, max_mb=h.max_mb), batch_s=h.batch_s)
