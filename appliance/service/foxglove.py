"""The Foxglove outlets: the WebSocket server of ``[foxglove]`` and the MCAP recording of ``[record]``.

Each has a ``foxglove.Context`` of its own with the channels of ``appliance.pipeline.recording`` on it
and one sink: the SDK's WebSocket server (``foxglove.start_server``) or its MCAP writer. On the loop's
thread :meth:`FoxgloveOutlet.offer` only decides whether the frame's picture is due (frame time,
``image_hz``) and enqueues references; the outlet's thread masks the picture (privacy), encodes it and
logs the frame's messages. A full queue drops its oldest frame, counted, so a slow client or disk never
holds the loop up. The recording stops, its file closed and complete, at ``record.max_mb``.

The SDK's server shows its listener neither a client's handshake nor its address, and cannot refuse or
disconnect one; so it listens on a loopback port of the kernel's choosing and :class:`HandshakeGuard`, on
``foxglove.host:port``, checks each handshake as the API checks its WebSocket (the Origin, the Host, the
token) and the client cap, then relays the connection's bytes untouched.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from foxglove.websocket import ServerListener

from ..config import ApplianceConfig
from ..pipeline import TrackedFrame
from ..pipeline.recording import FoxgloveChannels, ImageRate, encode_picture, open_mcap
from ..places.privacy import PrivacyMask, uncertainty_of
from .access import allowed_host_names
from .credentials import resolve_token
from .foxglove_guard import STOP_GRACE_S, HandshakeGuard

log = logging.getLogger(__name__)

#: frames waiting for the outlet's thread at most; more drop the oldest
QUEUE_FRAMES = 32
#: the stats channel is logged this often (seconds)
STATS_PERIOD_S = 1.0


@dataclass
class FoxgloveStats:
    """An outlet's figures; /stats shows each as ``<prefix>_<name>`` (``foxglove_`` or ``record_``)."""

    frames_sent: int  # frames whose messages were logged
    pictures_sent: int
    frames_dropped: int  # dropped from a full queue, oldest first
    queue: int
    clients: int | None  # the WebSocket server's (None for the recording)
    bytes: int | None  # the recording's file size (None for the server)
    error: str | None
    connections: int | None = None  # the server's clients connected through the guard, subscribed or not
    refused: dict[str, int] | None = None  # the server's clients refused at the handshake, by reason (REFUSALS)

    def as_dict(self, prefix: str) -> dict:
        out = {f"{prefix}_{k}": v for k, v in asdict(self).items() if k != "refused"}
        # flat, as the API's http_refused_<reason>: foxglove_refused_origin, ... (none for the recording)
        out.update({f"{prefix}_refused_{reason}": n for reason, n in (self.refused or {}).items()})
        return out


@dataclass
class _Item:
    message: bytes
    body: dict
    captured_at: float
    image: np.ndarray | None  # the frame's panorama when its picture is due
    result: TrackedFrame | None


class FoxgloveOutlet:
    """One sink of the Foxglove channels, fed from the loop by :meth:`offer`."""

    def __init__(
        self,
        name: str,
        open_sink: Callable[[object], object],
        cfg: ApplianceConfig,
        image_hz: float,
        quality: int,
        image_format: str = "jpeg",
        stats_fn: Callable[[], dict] | None = None,
        max_bytes: int | None = None,
        path: str | None = None,
        roll: bool = False,
        detections: bool = False,
        fps: float = 30.0,
    ):
        self.name = name
        #: the tracker's inputs of every frame too (record.detections), so that `appliance track` replays the run
        self.detections, self.fps = detections, fps
        self._open_sink = open_sink
        self.rate = ImageRate(image_hz)
        self.quality, self.format = quality, image_format
        self.height_m = cfg.mount.height_m
        self.privacy = PrivacyMask(cfg.privacy)
        self.stats_fn = stats_fn
        self.max_bytes, self.path = max_bytes, path
        #: at max_bytes a new file starts (``open_sink`` again) rather than the recording stopping
        self.roll = roll
        self.files = 0  # files started (the recording's)
        self._sent_before = (0, 0)  # frames and pictures in the files already closed
        self.sink: object | None = None
        #: the WebSocket clients subscribed to a channel (the server's; None for the recording)
        self.subscribers: Subscribers | None = None
        #: the handshake check in front of the server (the server's; None for the recording)
        self.guard: HandshakeGuard | None = None
        self.channels: FoxgloveChannels | None = None
        self.dropped = 0
        self.error: str | None = None
        self._queue: deque[_Item] = deque()
        self._cond = threading.Condition()
        self._stop = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"foxglove-{name}", daemon=True)

    # -- the loop's side -----------------------------------------------------------------------------
    def offer(self, message: bytes, body: dict, captured_at: float, image: np.ndarray | None, result: TrackedFrame | None) -> None:
        if self._closed:
            return
        due = image is not None and self.rate.due(captured_at)
        keep = due or self.detections  # with the tracker's inputs, every frame's result goes to the file
        item = _Item(message, body, captured_at, image if due else None, result if keep else None)
        with self._cond:
            if len(self._queue) >= QUEUE_FRAMES:
                self._make_room()
            self._queue.append(item)
            self._cond.notify()

    def _make_room(self) -> None:
        """The queue is full: the oldest frame goes, or, with the tracker's inputs, the oldest picture first (a frame
        left out of the file would make its replay differ from there on); whole frames only past 4 times the bound."""
        if self.detections and len(self._queue) < 4 * QUEUE_FRAMES:
            for queued in self._queue:
                if queued.image is not None:
                    queued.image = None
                    self.dropped += 1
                    return
            return
        self._queue.popleft()
        self.dropped += 1

    # -- the outlet's thread ----------------------------------------------------------------------------
    def start(self) -> None:
        if self._open():
            self._thread.start()

    def _open(self) -> bool:
        import foxglove

        context = foxglove.Context()
        try:
            self.sink = self._open_sink(context)
        except Exception as exc:  # a port in use, a folder not writable: one warning, the daemon serves on without it
            self.error = str(exc)
            self._closed = True
            log.warning("foxglove %s: cannot start: %s", self.name, exc)
            return False
        self.channels = FoxgloveChannels(context, self.height_m, stats=self.stats_fn is not None, detections=self.detections, fps=self.fps)
        self.files += 1
        return True

    def stop(self, timeout: float) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._close_sink()

    def _close_sink(self, final: bool = True) -> None:
        sink, self.sink = self.sink, None
        if sink is not None:
            try:
                sink.close() if hasattr(sink, "close") else sink.stop()  # type: ignore[attr-defined]
            except Exception as exc:  # the SDK's own errors: logged, the daemon goes on
                log.warning("foxglove %s: closing failed: %s", self.name, exc)
        self._closed = self._closed or final

    def _run(self) -> None:
        next_stats = 0.0
        while True:
            with self._cond:
                while not self._queue and not self._stop:
                    self._cond.wait(0.5)
                if self._stop and not self._queue:
                    return
                item = self._queue.popleft()
            try:
                self._log(item)
                if self.stats_fn is not None and time.monotonic() >= next_stats and self.channels is not None:
                    next_stats = time.monotonic() + STATS_PERIOD_S
                    self.channels.log_stats(self.stats_fn(), item.captured_at)
            except Exception as exc:  # one bad frame is logged and the outlet goes on
                self.error = str(exc)
                log.warning("foxglove %s: a frame could not be logged: %s", self.name, exc)
            if self.max_bytes is None or not self.path or self._size() < self.max_bytes:
                continue
            mb = self.max_bytes // 1_000_000
            if self.roll:
                log.info("record: %s reached %d MB: it is kept, a new file starts (record.keep)", self.path, mb)
                with self._cond:  # stats() reads both under it
                    ch, self.channels = self.channels, None
                    if ch is not None:
                        self._sent_before = (self._sent_before[0] + ch.messages, self._sent_before[1] + ch.images)
                self._close_sink(final=False)
                if not self._open():
                    with self._cond:
                        self._queue.clear()
                    return
            else:
                log.warning("record: %s reached %d MB: the recording stops (record.max_mb)", self.path, mb)
                self.error = "record.max_mb reached: stopped"
                with self._cond:
                    self._queue.clear()
                self._close_sink()
                return

    def _log(self, item: _Item) -> None:
        assert self.channels is not None
        picture = None
        if item.image is not None and item.result is not None:
            r = item.result
            img = self.privacy.apply(item.image, r.ego.orientation, uncertainty_of(r.ego), [t.box for t in r.tracks])
            picture = encode_picture(img, self.quality, self.format)
        frame = item.result if self.detections else None
        self.channels.log(item.body, item.captured_at, picture, message_json=item.message, fmt=self.format, frame=frame)

    def _size(self) -> int:
        try:
            return os.path.getsize(self.path) if self.path else 0
        except OSError:
            return 0

    def stats(self) -> FoxgloveStats:
        clients = self.subscribers.count() if self.subscribers is not None else None
        with self._cond:
            queue = len(self._queue)
            ch, before = self.channels, self._sent_before
        return FoxgloveStats(
            frames_sent=before[0] + (ch.messages if ch else 0),
            pictures_sent=before[1] + (ch.images if ch else 0),
            frames_dropped=self.dropped,
            queue=queue,
            clients=clients,
            bytes=self._size() if self.name == "record" else None,
            error=self.error,
            connections=self.guard.active if self.guard is not None else None,
            refused=dict(self.guard.refused) if self.guard is not None else None,
        )


class Subscribers(ServerListener):
    """Which WebSocket clients are subscribed to at least one channel (the SDK's ``ServerListener`` calls)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._channels: dict[int, int] = {}

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._channels[client.id] = self._channels.get(client.id, 0) + 1

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            n = self._channels.get(client.id, 0) - 1
            if n > 0:
                self._channels[client.id] = n
            else:
                self._channels.pop(client.id, None)

    def count(self) -> int:
        with self._lock:
            return len(self._channels)


def foxglove_server(cfg: ApplianceConfig, stats_fn: Callable[[], dict], token: str | None = None) -> FoxgloveOutlet:
    """[foxglove]: the SDK's WebSocket server behind :class:`HandshakeGuard` on ``host:port``, with the channels and
    /stats. ``token``: the API's (None: resolved from ``server`` as the API resolves it)."""
    f, server = cfg.foxglove, cfg.server
    token = resolve_token(server) if token is None else token
    subscribers = Subscribers()
    outlet: FoxgloveOutlet

    def open_sink(context):
        import foxglove

        guard = HandshakeGuard(
            f.host,
            f.port,
            token=token,
            allowed_origins=server.allowed_origins,
            allowed_hosts=allowed_host_names(f.host, server.allowed_hosts),
            max_clients=f.max_clients,
        )  # binds the port first: one in use fails here, before the SDK starts
        try:
            sdk = foxglove.start_server(
                name="appliance",
                host="127.0.0.1",
                port=0,
                context=context,
                server_listener=subscribers,
                message_backlog_size=f.message_backlog,
            )
        except Exception:
            guard.close()
            raise
        try:
            guard.start(sdk.port)
        except Exception:
            sdk.stop()
            raise
        outlet.guard = guard
        return _GuardedServer(sdk, guard)

    outlet = FoxgloveOutlet("server", open_sink, cfg, f.image_hz, f.jpeg_quality, stats_fn=stats_fn)
    outlet.subscribers = subscribers
    return outlet


class _GuardedServer:
    """The SDK's server and its guard, stopped together (the outlet's sink)."""

    def __init__(self, sdk, guard: HandshakeGuard):
        self.sdk, self.guard = sdk, guard

    @property
    def port(self) -> int:
        return self.guard.port

    def stop(self) -> None:
        # the SDK first: it closes its clients' connections and the relays end with them. A client that reads
        # nothing holds the SDK's close handshake up (about 30 s): after STOP_GRACE_S the guard cuts the relays.
        stopping = threading.Thread(target=self.sdk.stop, name="foxglove-stop", daemon=True)
        stopping.start()
        stopping.join(STOP_GRACE_S)
        self.guard.close()
        stopping.join(5.0)


def rotate_recordings(path: Path, keep: int) -> list[Path]:
    """Move an existing ``path`` aside as NAME.1.SUFFIX (NAME.1 to NAME.2, and so on; the one beyond ``keep`` is
    deleted), so that a new file there never overwrites a recording; ``keep`` 0 leaves it to be replaced.
    Returns the earlier recordings kept, newest first."""

    def nth(n: int) -> Path:
        return path.with_name(f"{path.stem}.{n}{path.suffix}")

    if keep > 0 and path.exists():
        nth(keep).unlink(missing_ok=True)
        for n in range(keep - 1, 0, -1):
            if nth(n).exists():
                nth(n).replace(nth(n + 1))
        path.replace(nth(1))
    return [nth(n) for n in range(1, keep + 1) if nth(n).exists()]


def mcap_recorder(cfg: ApplianceConfig, stats_fn: Callable[[], dict], fps: float = 30.0) -> FoxgloveOutlet:
    """[record]: the channels and /stats written to ``record.path``; an earlier file there, and each file that
    reaches ``record.max_mb``, is moved aside (``rotate_recordings``, ``record.keep``). With ``record.detections``
    the tracker's inputs of every frame too, and ``fps`` the pipeline's (what a replay's pipeline is built with)."""
    r = cfg.record

    def open_sink(context):
        path = Path(r.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rotate_recordings(path, r.keep)
        return open_mcap(path, context)

    return FoxgloveOutlet(
        "record",
        open_sink,
        cfg,
        r.image_hz,
        r.jpeg_quality,
        r.image_format,
        stats_fn,
        max_bytes=int(r.max_mb * 1e6),
        path=r.path,
        roll=r.keep > 0,
        detections=r.detections,
        fps=fps,
    )
