"""What every table of the configuration shares: the frozen model that refuses unknown keys, and reading TOML into a
model with errors that name the key."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from ..errors import ConfigError

# The standard library reads TOML from 3.11; Ubuntu 22.04 (ROS 2 Humble, JetPack 6) has 3.10 and tomli, its origin.
if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib


ModelT = TypeVar("ModelT", bound=BaseModel)


class Table(BaseModel):
    """The base of every table: unknown keys are refused, and a loaded configuration never changes."""

    model_config = ConfigDict(extra="forbid", frozen=True)


#: The key of a field's ``json_schema_extra`` that holds its example as TOML text: config/appliance.toml shows the
#: example, commented out, in place of the key's default (an optional key, a list of tables).
TOML_EXAMPLE = "toml_example"


def check_name(name: str) -> str:
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"name {name!r}: letters, digits, '_' and '-' only (it is part of MQTT topics)")
    return name


def check_range(r: tuple[float, float] | None, lo: float, hi: float, what: str) -> None:
    if r is not None and not all(lo <= v <= hi for v in r):
        raise ValueError(f"{what} must lie within [{lo:g}, {hi:g}] degrees, got {list(r)}")
    if r is not None and what == "yaw_deg" and r[0] == r[1]:
        raise ValueError(f"yaw_deg [{r[0]:g}, {r[1]:g}] is empty: give [-180, 180] for all round")


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{key}: {msg}")
    return f"invalid {source}:\n  " + "\n  ".join(lines)


def validate_model(model: type[ModelT], data: dict, source: str) -> ModelT:
    """``model`` validated from ``data``; errors become one ConfigError that names each key."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_toml_model(model: type[ModelT], path: Path, what: str) -> ModelT:
    """Read a TOML file into ``model``: an unreadable, non-UTF-8, malformed or invalid file is one clear ConfigError."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path} is not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from None
    return validate_model(model, data, f"{what} {path}")
