"""Where the API token comes from: a file readable by the service only, a systemd credential, the environment, the config."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from ..config import ServerConfig
from ..errors import ConfigError

#: the name of the systemd credential (LoadCredential=token:/etc/appliance/token)
CREDENTIAL_NAME = "token"


def _read(path: Path, what: str) -> str:
    try:
        token = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read the API token from {what} {path}: {getattr(exc, 'strerror', None) or exc}") from None
    if not token:
        raise ConfigError(f"the API token file {path} ({what}) is empty")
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
