"""Running the daemon: the Service and its API under uvicorn, with bounds on clients, clean signals, reload on SIGHUP.

SIGTERM and SIGINT stop it with status 0. SIGHUP reloads: the config file is read
again and the service restarts with it in the same process (a bad file keeps the
running config and says why).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from types import FrameType

import uvicorn

from ..config import ApplianceConfig
from ..errors import ConfigError
from . import logs
from .api import create_app
from .credentials import resolve_token
from .http import bounded_protocol, connection_cap, raise_fd_limit
from .loop import Service

log = logging.getLogger("appliance")


class Server(uvicorn.Server):
    """uvicorn's server: exits with status 0 after SIGTERM/SIGINT (uvicorn re-raises the signal); SIGHUP asks for a reload.

    ``on_listening`` is called once its sockets accept connections: uvicorn runs the app's startup before it
    binds them, so READY=1 said there could reach systemd before the port answers.
    """

    reload_requested = False

    def __init__(self, config: uvicorn.Config, on_listening: Callable[[], None] | None = None):
        super().__init__(config)
        self.on_listening = on_listening

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets)
        if self.started and self.on_listening is not None:
            self.on_listening()

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        signals = {signal.SIGINT: self.handle_exit, signal.SIGTERM: self.handle_exit, signal.SIGHUP: self._reload}
        previous = {sig: signal.signal(sig, handler) for sig, handler in signals.items()}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _reload(self, sig: int, frame: FrameType | None) -> None:
        self.reload_requested = True
        self.should_exit = True


def uvicorn_config(app, cfg: ApplianceConfig, log_level: str) -> uvicorn.Config:
    s = cfg.server
    cap = connection_cap(s.limit_concurrency, raise_fd_limit())
    logs.quiet_client_errors()
    return uvicorn.Config(
        app,
        host=s.host,
        port=s.port,
        log_level=log_level.lower(),
        http=bounded_protocol(s.max_header_bytes, s.header_timeout_s, cap, s.max_body_bytes, s.body_timeout_s),
        # the websockets library's sans-I/O protocol: a third of the cost per message of uvicorn's older websockets
        # implementation (50 clients at 30 updates/s left GET /tracks 190 requests/s, now 496); it validates text
        # frames itself (invalid UTF-8 is closed with 1007; logs.quiet_client_errors keeps that to one line)
        ws="websockets-sansio",
        # permessage-deflate compresses every update once per client (docs/benchmarks.md, "CPU per frame")
        ws_per_message_deflate=s.ws_compression,
        limit_concurrency=cap,
        timeout_keep_alive=int(max(1, round(s.keep_alive_s))),
        timeout_graceful_shutdown=2,
        access_log=False,
        lifespan="on",
    )


def serve(cfg: ApplianceConfig, log_level: str = "info", reload: Callable[[], ApplianceConfig] | None = None) -> None:
    """Capture, track in real time, serve REST and WebSocket until stopped (what `make run` starts).

    ``reload``: how SIGHUP gets the new config (the command line reads its config file again).
    """
    # The processing thread holds the GIL in short Python stretches; a 1 ms switch interval
    # (default 5 ms) keeps API requests from queueing behind them.
    sys.setswitchinterval(0.001)
    while True:
        token = resolve_token(cfg.server)
        service = Service(cfg)
        app = create_app(service, token, ready_at_startup=False)
        log.info(
            "serving on http://%s:%d (source: %s%s)",
            cfg.server.host,
            cfg.server.port,
            service.source_name,
            ", bearer token required" if token else "",
        )
        server = Server(uvicorn_config(app, cfg, log_level), on_listening=service.serving)
        logs.install()
        # The API's event loop, the processing loop and the detection worker share one GIL, and every numpy, cv2 or
        # onnxruntime call hands it back and forth: with Python's 5 ms switch interval the loop waited behind the
        # event loop's busy spells (with every outlet on, 0.57-0.68 of frames; at 1 ms 0.79-0.85, GET /tracks 203/s).
        sys.setswitchinterval(0.001)
        server.run()
        if not server.reload_requested or reload is None:
            return
        try:
            cfg = reload()
            log.info("SIGHUP: configuration reloaded")
        except ConfigError as exc:
            log.error("SIGHUP: the new configuration is refused, going on with the running one: %s", exc)
