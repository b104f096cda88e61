"""WebSocket clients of the daemon's /ws/tracks on an event loop of their own: updates counted, gaps in ``seq`` found,
capture->client latencies kept."""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
from typing import Any

from .process import HarnessError, wait_until

_SEQ_TS = re.compile(r'"seq": (\d+), "run": (\d+), "timestamp": ([0-9.e+-]+)')


class WsClients:
    """``n`` WebSocket clients on an event loop of their own (a thread). Each counts its updates and the gaps in their
    ``seq``; client 0 also keeps every message's run, track ids and events (``recorded``). Capture->client latencies
    of all of them are kept in ``latencies`` (``take_latencies`` empties it)."""

    def __init__(self, port: int, n: int):
        self.port, self.n = port, n
        self.clients: list[dict[str, Any]] = [
            {"received": 0, "gaps": 0, "backwards": 0, "first": None, "last": None, "error": None} for _ in range(n)
        ]
        self.recorded: list[tuple[int, int, list[int], list[dict], float]] = []  # seq, run, track ids, events, arrival
        self.latencies: list[float] = []
        self.all_latencies: list[float] = []
        self._sockets: list = []
        self._connected = self._failed = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._done: asyncio.Event | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), name="ws-clients", daemon=True)

    def start(self, timeout: float = 30.0) -> None:
        self._thread.start()
        if not wait_until(lambda: self._connected + self._failed >= self.n, timeout) or self._failed:
            errors = [c["error"] for c in self.clients if c["error"]]
            raise HarnessError(f"only {self._connected} of {self.n} WebSocket clients connected within {timeout:.0f} s: {errors[:3]}")

    def take_latencies(self) -> list[float]:
        taken, self.latencies = self.latencies, []
        self.all_latencies += taken
        return taken

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._done = asyncio.Event()
        await asyncio.gather(*(self._client(k) for k in range(self.n)))

    async def _client(self, k: int) -> None:
        import websockets

        c = self.clients[k]
        assert self._done is not None  # set by _main before the clients run
        try:
            async with websockets.connect(f"ws://127.0.0.1:{self.port}/ws/tracks", max_queue=256, open_timeout=20) as ws:
                self._sockets.append(ws)
                self._connected += 1
                async for msg in ws:
                    now = time.time()
                    if k == 0:
                        body = json.loads(msg)
                        seq, ts = body["seq"], body["timestamp"]
                        self.recorded.append((seq, body["run"], [t["id"] for t in body["tracks"]], body.get("events", []), now))
                    else:
                        m = _SEQ_TS.search(msg if isinstance(msg, str) else msg.decode(errors="replace"), 0, 200)
                        if m is None:
                            continue
                        seq, ts = int(m.group(1)), float(m.group(3))
                    self.latencies.append((now - ts) * 1e3)
                    c["received"] += 1
                    if c["first"] is None:
                        c["first"] = seq
                    elif seq > c["last"] + 1:
                        c["gaps"] += seq - c["last"] - 1
                    elif seq <= c["last"]:
                        c["backwards"] += 1
                    c["last"] = seq if c["last"] is None else max(seq, c["last"])
                    if self._done.is_set():
                        break
        except Exception as exc:  # a client that fails is reported, not hidden
            c["error"] = f"{type(exc).__name__}: {exc}"
            self._failed += 1

    def stop(self) -> None:
        if self._loop is not None and self._done is not None:
            done = self._done

            async def close_all() -> None:
                done.set()
                await asyncio.gather(*(ws.close() for ws in list(self._sockets)), return_exceptions=True)

            try:
                asyncio.run_coroutine_threadsafe(close_all(), self._loop).result(15)
            except Exception:
                pass
        self._thread.join(15)
        self.take_latencies()

    def summary(self) -> dict:
        cs = self.clients
        got = [c["received"] for c in cs]
        return {
            "clients": self.n,
            "received_min": min(got),
            "received_max": max(got),
            "gaps_total": sum(c["gaps"] for c in cs),
            "clients_with_gaps": sum(1 for c in cs if c["gaps"]),
            "backwards": sum(c["backwards"] for c in cs),
            "errors": [c["error"] for c in cs if c["error"]],
            "span_min": min((c["last"] - c["first"] + 1) for c in cs if c["first"] is not None) if any(c["first"] for c in cs) else 0,
        }
