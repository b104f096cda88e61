"""``[mavlink]``: the flight controller's attitude over MAVLink."""

from __future__ import annotations

import logging

from pydantic import Field, field_validator, model_validator

from .base import Table

log = logging.getLogger(__name__)


class MavlinkConfig(Table):
    """A flight controller's attitude over MAVLink (off by default): ATTITUDE and ATTITUDE_QUATERNION are read, their
    time_boot_ms mapped to the frame clock (the offset estimated from arrival times), and the attitude slerped at each
    frame's capture time is the camera's orientation (yaw 0 = north), ahead of a heading pushed to POST /ego and of the
    image estimate. The frames are turned upright by [mount] first, so the vehicle's attitude is the panorama's. When
    the stream goes stale the image estimate takes over; /stats (mavlink_*) and /health (attitude) say so. Only the
    vehicle's attitude is taken (system_id, component_id; with signing_key_file, only signed messages); one refused, or
    not a finite rotation, is counted in /stats (mavlink_refused)."""

    enabled: bool = Field(False, description="Listen for the flight controller's attitude.")
    url: str = Field(
        "udpin:127.0.0.1:14550",
        description=(
            "A pymavlink connection string. The default listens on loopback only, where a router on this computer "
            "(mavlink-router, MAVProxy's \"--out udp:127.0.0.1:14550\") forwards the vehicle's messages; "
            '"udpin:0.0.0.0:14550" listens on every interface (a LAN: set signing_key_file too), "udpout:HOST:PORT", '
            '"tcp:HOST:PORT", or a serial port with its baud rate, "/dev/ttyACM0,57600".'
        ),
    )
    source_system: int = Field(
        1,
        ge=1,
        le=255,
        description="The MAVLink system id of the appliance's heartbeat (once a second; the vehicle's, for a companion computer).",
    )
    source_component: int = Field(
        191, ge=0, le=255, description="The MAVLink component id of the appliance's heartbeat (191: an onboard computer)."
    )
    system_id: int = Field(
        1,
        ge=1,
        le=255,
        description=(
            "Take the attitude of this MAVLink system only, the vehicle's (1 unless its autopilot's SYSID_THISMAV or "
            "MAV_SYS_ID says otherwise); another's is refused and counted (mavlink_refused). Formerly target_system, which "
            "still loads, with a warning; its 0 (any system) loads as 1."
        ),
    )
    component_id: int = Field(
        1,
        ge=0,
        le=255,
        description="And of this component of it only (1: the autopilot, MAV_COMP_ID_AUTOPILOT1; 0: any of its components).",
    )
    signing_key_file: str = Field(
        "",
        description=(
            "MAVLink 2 signing: a file, readable by the service only, with the key the vehicle signs with: 64 hex digits "
            '(the 32 bytes), or else a passphrase whose SHA-256 is the key (as MAVProxy\'s "signing setup PASSPHRASE" '
            "makes it). With a key, a message unsigned or badly signed is refused and counted, and the heartbeat is signed. "
            "Empty: the systemd credential mavlink_key ($CREDENTIALS_DIRECTORY/mavlink_key) when there is one, else no "
            "signing, and whoever reaches url can send an attitude."
        ),
    )
    max_age_s: float = Field(
        0.5,
        gt=0.0,
        le=10.0,
        description="The stream is stale when its last attitude arrived longer ago than this, seconds: the image estimate takes over.",
    )
    max_extrapolation_s: float = Field(
        0.1,
        ge=0.0,
        le=2.0,
        description=(
            "A frame captured after the newest attitude (or before the oldest kept) gets one extrapolated at the last rate up to "
            "this many seconds; further out none (the next source is used)."
        ),
    )
    clock_window_s: float = Field(
        10.0,
        ge=1.0,
        le=600.0,
        description="The clock offset is the lower envelope of (arrival - time_boot_ms) over this many seconds (it follows drift).",
    )
    reconnect_initial_s: float = Field(
        1.0, gt=0.0, le=60.0, description="After a failed open or a lost port, the first wait before trying again, seconds."
    )
    reconnect_max_s: float = Field(30.0, gt=0.0, le=600.0, description="The longest wait between tries (it doubles up to this).")

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        """target_system is now system_id: the old name still works, with a warning; its 0 (any system) is not offered
        any more, since any sender on the link could then turn the camera, and loads as the autopilot's 1."""
        if isinstance(data, dict) and "target_system" in data:
            if "system_id" in data:
                raise ValueError("target_system is the old name of system_id: give only system_id")
            old = data["target_system"]
            data = {k: v for k, v in data.items() if k != "target_system"}
            if old == 0:
                log.warning(
                    "config: mavlink.target_system is deprecated, it is now mavlink.system_id; its 0 (any system) is no "
                    "longer taken: mavlink.system_id = 1 (the autopilot) is used, give another if the vehicle has one"
                )
            else:
                log.warning("config: mavlink.target_system is deprecated, it is now mavlink.system_id")
                data["system_id"] = old
        return data

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str) -> str:
        return check_mavlink_url(url)


_MAVLINK_NETWORK = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")


def check_mavlink_url(url: str) -> str:
    """``url`` if it is a pymavlink connection string the listener opens; a ValueError that says why otherwise."""
    url = url.strip()
    for prefix in _MAVLINK_NETWORK:
        if url.startswith(prefix):
            host, sep, port = url[len(prefix) :].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"url {url!r}: expected {prefix}HOST:PORT with a port 1-65535")
            return url
    device, sep, baud = url.partition(",")
    if device.startswith("/dev/") or device.upper().startswith("COM"):
        if sep and not baud.isdigit():
            raise ValueError(f"url {url!r}: expected DEVICE,BAUD with a number, e.g. /dev/ttyACM0,57600")
        return url
    raise ValueError(
        f"url {url!r}: not a MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device (/dev/ttyACM0,57600)"
    )
