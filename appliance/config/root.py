"""The whole configuration, one table per module of this package, loaded from TOML and validated at start-up."""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, model_validator

from ..resources import default_config_path
from .base import TOML_EXAMPLE, Table, load_toml_model, validate_model
from .detection import DetectionConfig
from .detector import DetectorConfig
from .ego import EgoConfig
from .foxglove import FoxgloveConfig
from .ground import GroundConfig
from .history import HistoryConfig
from .mavlink import MavlinkConfig
from .mount import MountConfig
from .mqtt import MqttConfig
from .pipeline import PipelineConfig
from .places import TripwireConfig, ZoneConfig
from .privacy import PrivacyConfig
from .record import RecordConfig
from .reid import ReidConfig
from .ros2 import Ros2Config
from .server import ServerConfig
from .source import SourceConfig
from .stitch import StitchConfig
from .tracker import TrackerConfig
from .views import ViewsConfig

_ZONES_EXAMPLE = """\
[[zones]]
name = "door"
yaw_deg = [170.0, -170.0]
inertia = 3            # frames inside (outside) before someone counts as entered (left)
loiter_s = 30.0        # a loiter event after 30 s inside (0: none)
[[zones]]
name = "desk"
polygon_m = [[1.0, -1.0], [3.0, -1.0], [3.0, 1.0], [1.0, 1.0]]
frame = "camera"
"""


_TRIPWIRES_EXAMPLE = """\
[[tripwires]]
name = "gate"
yaw_deg = 90.0
direction = "both"
"""


class ApplianceConfig(Table):
    """Every value the pipeline uses, table by table; unknown keys, wrong types and out-of-range values are rejected
    at start-up with the key's name."""

    models_dir: str | None = Field(
        None,
        description="Folder with the ONNX model files. Unset: $APPLIANCE_MODELS, then ../shared/models.",
        json_schema_extra={TOML_EXAMPLE: 'models_dir = "/var/lib/appliance/models"\n'},
    )
    source: SourceConfig = SourceConfig()
    stitch: StitchConfig = StitchConfig()
    mount: MountConfig = MountConfig()
    ego: EgoConfig = EgoConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    ros2: Ros2Config = Ros2Config()
    pipeline: PipelineConfig = PipelineConfig()
    server: ServerConfig = ServerConfig()
    views: ViewsConfig = ViewsConfig()
    privacy: PrivacyConfig = PrivacyConfig()
    mqtt: MqttConfig = MqttConfig()
    history: HistoryConfig = HistoryConfig()
    foxglove: FoxgloveConfig = FoxgloveConfig()
    record: RecordConfig = RecordConfig()
    detection: DetectionConfig = DetectionConfig()
    detector: DetectorConfig = DetectorConfig()
    tracker: TrackerConfig = TrackerConfig()
    reid: ReidConfig = ReidConfig()
    ground: GroundConfig = GroundConfig()
    zones: list[ZoneConfig] = Field(
        [],
        description='Zones (docs/deploy.md, "Places"): each [[zones]] table goes at the end of this file.',
        json_schema_extra={TOML_EXAMPLE: _ZONES_EXAMPLE},
    )
    tripwires: list[TripwireConfig] = Field(
        [],
        description='Tripwires (docs/deploy.md, "Places"): each [[tripwires]] table goes at the end of this file.',
        json_schema_extra={TOML_EXAMPLE: _TRIPWIRES_EXAMPLE},
    )

    @model_validator(mode="after")
    def _check_places(self):
        names = [z.name for z in self.zones] + [t.name for t in self.tripwires]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"zone and tripwire names must be unique: {', '.join(dup)}")
        needs_height = [z.name for z in self.zones if z.polygon_m is not None]
        needs_height += [t.name for t in self.tripwires if t.from_m is not None]
        if needs_height and not self.mount.height_m:
            raise ValueError(f"floor zones and tripwires ({', '.join(needs_height)}) need mount.height_m (the lens centre above the floor)")
        return self


def parse_config(data: dict, source: str = "<dict>") -> ApplianceConfig:
    return validate_model(ApplianceConfig, data, f"config {source}")


def load_config(path: str | os.PathLike | None = None) -> ApplianceConfig:
    """Load and validate a TOML file; ``None``: ``$APPLIANCE_CONFIG``, else the shipped default if present."""
    if path is None:
        path = os.environ.get("APPLIANCE_CONFIG") or None
    if path is None:
        default = default_config_path()
        if not default.is_file():
            return ApplianceConfig()
        path = default
    return load_toml_model(ApplianceConfig, Path(path), "config")


def _merged(base: dict, changes: dict) -> dict:
    """``base`` with ``changes`` laid over it, table by table: a table given in part keeps its other keys."""
    out = dict(base)
    for key, value in changes.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def with_overrides(cfg: ApplianceConfig, **tables: dict | str | None) -> ApplianceConfig:
    """A copy of ``cfg`` with some keys replaced, validated again: ``tables`` maps a top-level key to a value, or to
    the keys of its table to replace (nested tables in part too: ``detection={"band": {"sections": 8}}``)."""
    return parse_config(_merged(cfg.model_dump(), tables), "(overrides)")
