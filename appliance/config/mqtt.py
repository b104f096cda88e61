"""``[mqtt]``: publishing to an MQTT broker, with Home Assistant discovery."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import Table


class MqttConfig(Table):
    """Publishing to an MQTT broker (off by default). Topics: <topic_prefix>/<device>/tracks (every update, the /tracks
    JSON, tracks_qos), events (every track event: new, lost, crossed_seam, zone_enter, zone_leave, loiter, tripwire, each once, with an event_id; events_qos), stats (every stats_s
    seconds), occupancy (the number of people, retained, on change) and available ("online"; "offline" retained, also as
    the last will); and Home Assistant discovery. Publishing never waits on the broker: while it is away the loop goes on,
    events are kept (at most max_pending_events, the oldest dropped and counted) and sent after reconnecting."""

    enabled: bool = Field(False, description="Publish to the broker.")
    host: str = Field("127.0.0.1", min_length=1, description="The broker's host name or address.")
    port: int = Field(1883, ge=1, le=65535, description="The broker's port.")
    protocol: Literal["5", "3.1.1"] = Field("5", description='The MQTT version: "5" or "3.1.1".')
    client_id: str = Field("", description='The client id at the broker; "" = "appliance-<device>".')
    topic_prefix: str = Field(
        "appliance", pattern=r"^[^#+]+$", description="The first level of every topic, <topic_prefix>/<device>/... (no # or +)."
    )
    device: str = Field(
        "",
        pattern=r"^[A-Za-z0-9_-]*$",
        description="The second level of every topic (letters, digits, '_' and '-'); \"\" = this host's name.",
    )
    username: str = Field("", description='The user name at the broker; "" = none.')
    password: str = Field(
        "", description="The password, better in password_file (readable by the service only) or $APPLIANCE_MQTT_PASSWORD than here."
    )
    password_file: str = Field("", description="A file with the password in it, readable by the service only.")
    tls: bool = Field(False, description="Connect with TLS, with the broker's CA (ca_file) and an optional client certificate.")
    ca_file: str = Field("", description="TLS: the broker's CA; \"\" = the system's.")
    cert_file: str = Field("", description="TLS: an optional client certificate, with its key in key_file.")
    key_file: str = Field("", description="TLS: the client certificate's key (with cert_file).")
    tracks_qos: int = Field(0, ge=0, le=2, description="The QoS of the tracks messages.")
    events_qos: int = Field(1, ge=0, le=2, description="The QoS of the events messages.")
    tracks_max_hz: float = Field(0.0, ge=0.0, le=240.0, description="Tracks at most this many times per second (0: every update).")
    stats_s: float = Field(5.0, gt=0.0, le=3600.0, description="Stats every this many seconds.")
    keepalive_s: int = Field(30, ge=5, le=3600, description="The MQTT keep-alive interval, seconds.")
    reconnect_min_s: float = Field(1.0, gt=0.0, le=600.0, description="Reconnect after this many seconds, doubling up to reconnect_max_s.")
    reconnect_max_s: float = Field(60.0, gt=0.0, le=3600.0, description="The longest wait between two reconnection attempts, seconds.")
    max_pending_events: int = Field(
        10000,
        ge=1,
        le=1_000_000,
        description="Events kept while the broker is away; beyond this the oldest are dropped and counted.",
    )
    homeassistant: bool = Field(
        True,
        description=(
            "Home Assistant MQTT discovery (retained): a sensor with the number of people, an occupancy binary sensor, both "
            "unavailable while the appliance is offline."
        ),
    )
    discovery_prefix: str = Field(
        "homeassistant", pattern=r"^[^#+]+$", description="The topic root of Home Assistant's discovery (no # or +)."
    )

    @model_validator(mode="after")
    def _check(self):
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        if (self.cert_file == "") != (self.key_file == ""):
            raise ValueError("cert_file and key_file go together (a client certificate and its key)")
        if (self.ca_file or self.cert_file) and not self.tls:
            raise ValueError("ca_file / cert_file are for TLS: set tls = true")
        return self
