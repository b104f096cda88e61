"""Running the daemon: the Service and its API under uvicorn, with a clean exit on SIGTERM/SIGINT."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator

import uvicorn

from ..config import ApplianceConfig
from .api import create_app
from .loop import Service

log = logging.getLogger("appliance")


class Server(uvicorn.Server):
    """uvicorn's server, exiting with status 0 after SIGTERM/SIGINT (uvicorn re-raises the signal)."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {sig: signal.signal(sig, self.handle_exit) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def serve(cfg: ApplianceConfig, log_level: str = "info") -> None:
    """Capture, track in real time, serve REST and WebSocket until stopped (what `make run` starts)."""
    token = os.environ.get("APPLIANCE_TOKEN") or cfg.server.token
    # The processing thread holds the GIL in short Python stretches; a 1 ms switch interval
    # (default 5 ms) keeps API requests from queueing behind them.
    sys.setswitchinterval(0.001)
    service = Service(cfg)
    app = create_app(service, token)
    log.info(
        "serving on http://%s:%d (source: %s%s)",
        cfg.server.host,
        cfg.server.port,
        service.source_name,
        ", bearer token required" if token else "",
    )
    config = uvicorn.Config(
        app,
        host=cfg.server.host,
        port=cfg.server.port,
        log_level=log_level.lower(),
        timeout_graceful_shutdown=2,
        access_log=False,
        lifespan="on",
    )
    Server(config).run()
