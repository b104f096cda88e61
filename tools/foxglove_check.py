"""The cost of [foxglove] and [record] on the processing loop: the daemon with each output off and on, taking turns.

    python tools/foxglove_check.py [--seconds 20] [--warmup 8] [--turns 1] [--modes off,foxglove,record,both]

Each run is `appliance serve` on the meeting clip paced at its 30 fps (the real detector when the
models are there). "foxglove" has a client of the protocol subscribed to every channel, receiving all
of it; "record" writes MCAP (record.image_hz 5, JPEG 90). Printed per run: processed fps, the
capture -> publish p95 the daemon measures, and what the output sent or wrote.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import threading
import time
from pathlib import Path

from websockets.sync.client import connect

from appliance.devkit import Daemon, free_port, stats_delta
from appliance.resources import shared_dir


class Client:
    """A Foxglove WebSocket client subscribed to every advertised channel, counting what it receives."""

    def __init__(self, port: int):
        self.messages = self.bytes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(port,), daemon=True)
        self._thread.start()

    def _run(self, port: int) -> None:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10, max_size=None) as ws:
            subscribed: set[int] = set()
            while not self._stop.is_set():
                try:
                    m = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(m, str):
                    new = [c["id"] for c in json.loads(m).get("channels", []) if c["id"] not in subscribed]
                    if new:
                        subs = [{"id": len(subscribed) + i, "channelId": c} for i, c in enumerate(new)]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        subscribed.update(new)
                else:
                    self.messages += 1
                    self.bytes += len(m)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def write_config(folder: Path, clip: str, mode: str, fox_port: int, turn: int) -> Path:
    text = f'[source]\nuri = "{clip}"\npaced = true\nloop = true\n[mount]\nheight_m = 1.2\n'
    if mode in ("foxglove", "both"):
        text += f"[foxglove]\nenabled = true\nport = {fox_port}\n"
    if mode in ("record", "both"):
        text += f'[record]\npath = "{folder / f"run{turn}.mcap"}"\n'
    path = folder / f"{mode}{turn}.toml"
    path.write_text(text)
    return path


def run_daemon(cfg: Path, seconds: float, warmup: float, fox_port: int | None) -> dict:
    client = None
    daemon = Daemon(config=cfg).start()
    try:
        if fox_port is not None:
            client = Client(fox_port)
        time.sleep(warmup)

        def listen() -> tuple[int, int]:
            """What the client had received when the first /stats was read; it goes on counting."""
            counted = (client.messages, client.bytes) if client else (0, 0)
            time.sleep(seconds)
            return counted

        d = stats_delta(daemon.port, during=listen)
        (m0, b0), (m1, b1) = d.result, ((client.messages, client.bytes) if client else (0, 0))
    finally:
        if client is not None:
            client.close()
        daemon.stop()
    s0, s1, dt = d.before, d.after, d.seconds
    return {
        "processed_fps": d.rate("frames_processed"),
        "detections_per_s": d.rate("frames_detected"),
        "p95_ms": s1["latency_ms_p95"],
        "client_msgs_per_s": (m1 - m0) / dt,
        "client_kB_per_s": (b1 - b0) / dt / 1e3,
        "record_MB_per_min": ((s1.get("record_bytes") or 0) - (s0.get("record_bytes") or 0)) / dt * 60 / 1e6,
        "dropped": (s1.get("foxglove_frames_dropped") or 0) + (s1.get("record_frames_dropped") or 0),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--warmup", type=float, default=8.0)
    p.add_argument("--turns", type=int, default=1)
    p.add_argument("--modes", default="off,foxglove,record,both")
    a = p.parse_args()
    clip = str(shared_dir() / "media" / "app360_meeting.mp4")
    modes = a.modes.split(",")
    results: dict[str, list[dict]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for turn in range(a.turns):
            for mode in modes:
                fox_port = free_port()
                cfg = write_config(folder, clip, mode, fox_port, turn)
                r = run_daemon(cfg, a.seconds, a.warmup, fox_port if mode in ("foxglove", "both") else None)
                results[mode].append(r)
                print(
                    f"turn {turn} {mode:8s}: " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()),
                    flush=True,
                )
    print(f"\n{a.turns} turn(s) of {a.seconds:.0f} s per output (after {a.warmup:.0f} s of warm-up), the meeting clip paced at 30 fps")
    base = statistics.mean(r["processed_fps"] for r in results[modes[0]])
    for mode in modes:
        fps = statistics.mean(r["processed_fps"] for r in results[mode])
        p95 = statistics.mean(r["p95_ms"] for r in results[mode])
        print(f"{mode:8s}: processed {fps:.2f} fps ({fps / base:.3f} of {modes[0]}), capture -> publish p95 {p95:.1f} ms")


if __name__ == "__main__":
    main()
