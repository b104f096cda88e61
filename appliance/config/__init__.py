"""The appliance's one configuration model, loaded from TOML and validated at start-up.

Every value the pipeline uses lives here, one module per table of the file (``[detection]`` in ``detection.py``);
``root.ApplianceConfig`` holds them all. Unknown keys, wrong types and out-of-range values are errors that name the
key (``detection.band.sections: ...``).
"""

from .base import TOML_EXAMPLE, format_validation_error, load_toml_model, tomllib, validate_model
from .detection import (
    DEFAULT_TILES_PER_CALL,
    RENAMED_DETECTION_KEYS,
    DetectionConfig,
    ViewAim,
)
from .detector import DetectorConfig
from .ego import EgoConfig
from .foxglove import FoxgloveConfig
from .ground import GroundConfig
from .history import HistoryConfig
from .mavlink import MavlinkConfig, check_mavlink_url
from .mount import MountConfig
from .mqtt import MqttConfig
from .pipeline import PipelineConfig
from .places import TripwireConfig, ZoneConfig
from .privacy import PrivacyConfig, PrivacySector
from .record import RecordConfig
from .reid import ReidConfig
from .root import ApplianceConfig, load_config, parse_config, with_overrides
from .ros2 import Ros2Config, check_ros2_name
from .server import ServerConfig
from .source import SourceConfig
from .stitch import StitchConfig
from .tracker import TrackerConfig
from .views import ViewsConfig

__all__ = [
    "DEFAULT_TILES_PER_CALL",
    "RENAMED_DETECTION_KEYS",
    "TOML_EXAMPLE",
    "ApplianceConfig",
    "DetectionConfig",
    "DetectorConfig",
    "EgoConfig",
    "FoxgloveConfig",
    "GroundConfig",
    "HistoryConfig",
    "MavlinkConfig",
    "MountConfig",
    "MqttConfig",
    "PipelineConfig",
    "PrivacyConfig",
    "PrivacySector",
    "RecordConfig",
    "ReidConfig",
    "Ros2Config",
    "ServerConfig",
    "SourceConfig",
    "StitchConfig",
    "TrackerConfig",
    "TripwireConfig",
    "ViewAim",
    "ViewsConfig",
    "ZoneConfig",
    "check_mavlink_url",
    "check_ros2_name",
    "format_validation_error",
    "load_config",
    "load_toml_model",
    "parse_config",
    "tomllib",
    "validate_model",
    "with_overrides",
]
