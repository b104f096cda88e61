"""Where the API token and the MQTT password come from: a file readable by the service only, a systemd credential, the environment, the config."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from ..config import MqttConfig, ServerConfig
from ..errors import ConfigError

#: the name of the systemd credential (LoadCredential=token:/etc/appliance/token)
CREDENTIAL_NAME = "token"


def _read(path: Path, what: str, secret: str = "the API token") -> str:
    try:
        token = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {secret} from {what} {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if not token:
        raise ConfigError(f"the file {path} with {secret} ({what}) is empty")
    return token


def resolve_token(server: ServerConfig, environ: Mapping[str, str] | None = None) -> str:
    """``server.token_file``, else ``$CREDENTIALS_DIRECTORY/token``, else ``$APPLIANCE_TOKEN``, else ``server.token``."""
    env = os.environ if environ is None else environ
    if server.token_file:
        return _read(Path(server.token_file), "server.token_file")
    creds = env.get("CREDENTIALS_DIRECTORY")
    if creds and (Path(creds) / CREDENTIAL_NAME).is_file():
        return _read(Path(creds) / CREDENTIAL_NAME, "the systemd credential")
    return env.get("APPLIANCE_TOKEN") or server.token


#: the systemd credential with the MQTT password (LoadCredential=mqtt_password:/etc/appliance/mqtt_password)
MQTT_CREDENTIAL_NAME = "mqtt_password"


def resolve_mqtt_password(mqtt: MqttConfig, environ: Mapping[str, str] | None = None) -> str:
    """``mqtt.password_file``, else ``$CREDENTIALS_DIRECTORY/mqtt_password``, else ``$APPLIANCE_MQTT_PASSWORD``, else ``mqtt.password``."""
    env = os.environ if environ is None else environ
    if mqtt.password_file:
        return _read(Path(mqtt.password_file), "mqtt.password_file", "the MQTT password")
    creds = env.get("CREDENTIALS_DIRECTORY")
    if creds and (Path(creds) / MQTT_CREDENTIAL_NAME).is_file():
        return _read(Path(creds) / MQTT_CREDENTIAL_NAME, "the systemd credential", "the MQTT password")
    return env.get("APPLIANCE_MQTT_PASSWORD") or mqtt.password


#: the systemd credential with the MAVLink signing key (LoadCredential=mavlink_key:/etc/appliance/mavlink_key)
MAVLINK_CREDENTIAL_NAME = "mavlink_key"


def mavlink_key_path(signing_key_file: str, environ: Mapping[str, str] | None = None) -> str:
    """``mavlink.signing_key_file``, else ``$CREDENTIALS_DIRECTORY/mavlink_key`` when there is one, else "" (no signing)."""
    env = os.environ if environ is None else environ
    if signing_key_file:
        return signing_key_file
    creds = env.get("CREDENTIALS_DIRECTORY")
    if creds and (Path(creds) / MAVLINK_CREDENTIAL_NAME).is_file():
        return str(Path(creds) / MAVLINK_CREDENTIAL_NAME)
    return ""
