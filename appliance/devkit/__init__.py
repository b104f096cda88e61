"""The harness of the repository's tools and tests: what they start, measure and fake, in one place.

Nothing in the product imports it (the layers contract in pyproject.toml keeps it beside ``cli``, on top); it
imports the product, never ``appliance.cli`` (the daemon runs as its own process, ``appliance serve``).

    from appliance.devkit import Broker, Daemon, free_port, stats_delta

``blobs`` (the red stand-in model) imports the pipeline and OpenCV, so it is imported on its own:
``from appliance.devkit.blobs import red_detector``.
"""

from __future__ import annotations

from .api import http_get_json
from .broker import Broker, Subscriber
from .daemon import Daemon, daemon_env, health_ready, serve_command, write_toml
from .history import compare_events, history_events, integrity
from .ports import free_port, free_udp_port
from .process import HarnessError, cpu_seconds, stop_process, wait_until
from .programs import CHROMIUM_FLAGS, chromium_binaries, chromium_driver, ffmpeg_binary, mosquitto_binary
from .stats import StatsDelta, frame_share, pct, pct_linear, percentiles, stats_delta
from .websocket import WsClients

__all__ = [
    "CHROMIUM_FLAGS",
    "Broker",
    "Daemon",
    "HarnessError",
    "StatsDelta",
    "Subscriber",
    "WsClients",
    "chromium_binaries",
    "chromium_driver",
    "compare_events",
    "cpu_seconds",
    "daemon_env",
    "ffmpeg_binary",
    "frame_share",
    "free_port",
    "free_udp_port",
    "health_ready",
    "history_events",
    "http_get_json",
    "integrity",
    "mosquitto_binary",
    "pct",
    "pct_linear",
    "percentiles",
    "serve_command",
    "stats_delta",
    "stop_process",
    "wait_until",
    "write_toml",
]
