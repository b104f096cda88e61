#!/usr/bin/env python3
"""Measure the running daemon on loopback: latency and memory over time (soak), or behaviour under load.

    python tools/service_check.py soak --duration 600      # the clip looped, paced at its 30 fps
    python tools/service_check.py load --rps 500 --ws 50    # GET /tracks load + WebSocket clients
    python tools/service_check.py views --clients 40 --rounds 5   # big /view.jpg requests at once

Both start `appliance serve` on 127.0.0.1 with the given source (default: the
shared meeting clip), talk to it only over loopback, and stop it at the end.
Every loop here is bounded in count and time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(source: str | None, port: int, extra_env: dict | None = None, config: Path | None = None) -> subprocess.Popen:
    """`appliance serve` of this checkout (PYTHONPATH: whichever venv runs it) on ``port``, once /health says ready."""
    exe = ROOT / ".venv" / "bin" / "appliance"
    cmd = [
        str(exe) if exe.exists() else sys.executable,
        *([] if exe.exists() else ["-m", "appliance.cli"]),
        "--log-level",
        "WARNING",
        "serve",
        *(["--source", source] if source else []),
        *(["--config", str(config)] if config else []),
        "--port",
        str(port),
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT), **(extra_env or {})}
    proc = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            body = http_get_json(port, "/health")
            if body.get("ready"):
                return proc
        except OSError:
            pass
        if proc.poll() is not None:
            raise SystemExit(f"server exited: {proc.stderr.read()}")
        time.sleep(0.5)
    proc.kill()
    raise SystemExit("server did not become ready in 120 s")


def stop_server(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def http_get_json(port: int, path: str) -> dict:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return json.loads(body)


def pct(values, q):
    if not values:
        return float("nan")
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))]


# -- soak --------------------------------------------------------------------------------------------


async def ws_latency(port: int, seconds: float) -> tuple[list[float], int]:
    import websockets

    lat, n = [], 0
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks") as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            lat.append((time.time() - msg["timestamp"]) * 1e3)
            n += 1
    return lat, n


def soak(args) -> None:
    port = free_port()
    proc = start_server(args.source, port)
    samples = []
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.duration:
            lat, n = asyncio.run(ws_latency(port, min(args.interval, args.duration)))
            st = http_get_json(port, "/stats")
            samples.append(
                {
                    "t": time.monotonic() - t0,
                    "rss_mb": st["rss_mb"],
                    "processed_fps": st["processed_fps"],
                    "published_fps": st["published_fps"],
                    "ws_p50": pct(lat, 50),
                    "ws_p95": pct(lat, 95),
                    "updates": n,
                    "svc_p50": st["latency_ms_p50"],
                    "svc_p95": st["latency_ms_p95"],
                }
            )
            s = samples[-1]
            print(
                f"t={s['t']:6.0f}s rss={s['rss_mb']:.0f} MB processed={s['processed_fps']:.1f} fps published={s['published_fps']:.1f}/s "
                f"latency capture->client p50={s['ws_p50']:.0f} p95={s['ws_p95']:.0f} ms",
                flush=True,
            )
        final = http_get_json(port, "/stats")
    finally:
        stop_server(proc)
    print("\n/stats at the end:")
    print(json.dumps(final, indent=2))
    rss = [s["rss_mb"] for s in samples]
    half = len(rss) // 2
    print(
        f"\nsummary over {args.duration:.0f} s: latency capture->WebSocket client p50 {statistics.median([s['ws_p50'] for s in samples]):.0f} ms, "
        f"p95 {statistics.median([s['ws_p95'] for s in samples]):.0f} ms (median of {len(samples)} windows); "
        f"updates published {statistics.fmean([s['published_fps'] for s in samples]):.1f}/s; "
        f"RSS first {rss[0]:.0f} MB, max {max(rss):.0f} MB, last {rss[-1]:.0f} MB, "
        f"mean of 2nd half - 1st half {statistics.fmean(rss[half:]) - statistics.fmean(rss[:half] or rss):+.1f} MB"
    )


# -- load --------------------------------------------------------------------------------------------


async def http_worker(port: int, interval: float, end: float, latencies: list[float], errors: list[str]) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    request = b"GET /tracks HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
    next_at = time.monotonic()
    try:
        while time.monotonic() < end:
            next_at += interval
            t0 = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":")[1])
            await reader.readexactly(length)
            if not head.startswith(b"HTTP/1.1 200"):
                errors.append(head.split(b"\r\n")[0].decode())
            latencies.append((time.perf_counter() - t0) * 1e3)
            delay = next_at - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
    finally:
        writer.close()


async def ws_client(port: int, end: float, counts: list[int], frames: list[set]) -> None:
    """Counts the updates received; ``seq`` numbers every published update, so gaps show."""
    import websockets

    seen = set()
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks", max_queue=64) as ws:
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.1, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            seen.add(json.loads(msg)["seq"])
    counts.append(len(seen))
    frames.append(seen)


async def load_phase(port: int, seconds: float, rps: float, connections: int, ws: int):
    latencies, errors, counts, frames = [], [], [], []
    end = time.monotonic() + seconds
    tasks = [ws_client(port, end + 0.5, counts, frames) for _ in range(ws)]
    tasks += [http_worker(port, connections / rps, end, latencies, errors) for _ in range(connections)] if rps else []
    await asyncio.gather(*tasks)
    return latencies, errors, counts, frames


def processed_fps_over(port: int, seconds: float) -> tuple[float, int, int]:
    a = http_get_json(port, "/stats")
    time.sleep(seconds)
    b = http_get_json(port, "/stats")
    dt = b["uptime_s"] - a["uptime_s"]
    return (b["frames_processed"] - a["frames_processed"]) / dt, a["frames_processed"], b["frames_processed"]


def load(args) -> None:
    port = free_port()
    proc = start_server(args.source, port)
    try:
        time.sleep(5)  # settle: sessions warm, the detect interval found
        quiet_fps, _, _ = processed_fps_over(port, args.duration)
        a = http_get_json(port, "/stats")
        latencies, errors, counts, frames = asyncio.run(load_phase(port, args.duration, args.rps, args.connections, args.ws))
        b = http_get_json(port, "/stats")
    finally:
        stop_server(proc)
    dt = b["uptime_s"] - a["uptime_s"]
    loaded_fps = (b["frames_processed"] - a["frames_processed"]) / dt
    print(
        f"GET /tracks: {len(latencies)} requests in {args.duration:.0f} s = {len(latencies) / args.duration:.0f} req/s over {args.connections} "
        f"connections; latency p50 {pct(latencies, 50):.2f} ms, p99 {pct(latencies, 99):.2f} ms, max {max(latencies):.1f} ms; errors {len(errors)}"
    )
    if counts:
        missing = [max(f) - min(f) + 1 - len(f) for f in frames if f]
        print(
            f"WebSocket: {args.ws} clients, updates received per client min {min(counts)}, median {statistics.median(counts):.0f}; "
            f"updates missed between a client's first and last: max {max(missing)} "
            f"(server dropped {b['ws_dropped'] - a['ws_dropped']} for slow clients)"
        )
    print(f"processed fps: {quiet_fps:.2f} without load, {loaded_fps:.2f} under load ({100 * (loaded_fps / quiet_fps - 1):+.1f}%)")


# -- views ---------------------------------------------------------------------------------------------


async def view_rounds(port: int, clients: int, rounds: int, size: str) -> tuple[list[int], list[float]]:
    """``rounds`` times, ``clients`` /view.jpg requests at once (each in another direction), each round once all came back."""
    import httpx

    w, h = size.split("x")
    codes, latencies = [], []
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=60, limits=httpx.Limits(max_connections=clients)) as client:

        async def one(k: int) -> None:
            t0 = time.perf_counter()
            r = await client.get(f"/view.jpg?yaw={(k * 37) % 360 - 180}&pitch={(k % 7) * 10 - 30}&fov=90&w={w}&h={h}")
            codes.append(r.status_code)
            latencies.append((time.perf_counter() - t0) * 1e3)

        for r in range(rounds):
            await asyncio.gather(*(one(r * clients + k) for k in range(clients)))
    return codes, latencies


def frame_share(a: dict, b: dict) -> tuple[float, float, int]:
    """Processed fps, the share of captured frames processed, and frames skipped, between two /stats."""
    dt = b["uptime_s"] - a["uptime_s"]
    processed = b["frames_processed"] - a["frames_processed"]
    captured = b["frames_captured"] - a["frames_captured"]
    return processed / dt, processed / max(captured, 1), b["frames_skipped"] - a["frames_skipped"]


async def latency_during(port: int, work) -> tuple[list[float], object]:
    """Capture->WebSocket latencies received while ``work`` runs, and its result."""
    import websockets

    lat: list[float] = []
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks") as ws:

        async def listen() -> None:
            while True:
                msg = json.loads(await ws.recv())
                lat.append((time.time() - msg["timestamp"]) * 1e3)

        listener = asyncio.create_task(listen())
        try:
            result = await work
        finally:
            listener.cancel()
    return lat, result


def views(args) -> None:
    port = free_port()
    proc = start_server(args.source, port)
    try:
        time.sleep(5)  # settle
        a = http_get_json(port, "/stats")
        quiet_lat, _ = asyncio.run(latency_during(port, asyncio.sleep(args.quiet)))
        b = http_get_json(port, "/stats")
        loaded_lat, (codes, view_ms) = asyncio.run(latency_during(port, view_rounds(port, args.clients, args.rounds, args.size)))
        c = http_get_json(port, "/stats")
    finally:
        stop_server(proc)
    q_fps, q_share, q_skipped = frame_share(a, b)
    l_fps, l_share, l_skipped = frame_share(b, c)
    by_code = {k: codes.count(k) for k in sorted(set(codes))}
    print(
        f"without views ({args.quiet:.0f} s): processed {q_fps:.1f} fps, {100 * q_share:.1f}% of captured frames, {q_skipped} skipped, "
        f"capture->WebSocket p50 {pct(quiet_lat, 50):.0f} ms p95 {pct(quiet_lat, 95):.0f} ms"
    )
    print(
        f"{args.rounds} rounds of {args.clients} views {args.size} at once ({c['uptime_s'] - b['uptime_s']:.1f} s): processed {l_fps:.1f} fps, "
        f"{100 * l_share:.1f}% of captured frames, {l_skipped} skipped, capture->WebSocket p50 {pct(loaded_lat, 50):.0f} ms "
        f"p95 {pct(loaded_lat, 95):.0f} ms; answers {by_code}; view latency p50 {pct(view_ms, 50):.0f} ms p95 {pct(view_ms, 95):.0f} ms; "
        f"renders {c.get('renders')} shared {c.get('renders_shared')} refused {c.get('renders_refused')}"
    )
    print(f"ratio loaded/quiet processed fps {l_fps / q_fps:.3f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True)
    default_source = str(ROOT.parent / "shared" / "media" / "app360_meeting.mp4")
    s = sub.add_parser("soak")
    s.add_argument("--source", default=default_source)
    s.add_argument("--duration", type=float, default=600.0)
    s.add_argument("--interval", type=float, default=20.0)
    s.set_defaults(func=soak)
    ld = sub.add_parser("load")
    ld.add_argument("--source", default=default_source)
    ld.add_argument("--duration", type=float, default=30.0)
    ld.add_argument("--rps", type=float, default=500.0)
    ld.add_argument("--connections", type=int, default=8)
    ld.add_argument("--ws", type=int, default=50)
    ld.set_defaults(func=load)
    vw = sub.add_parser("views")
    vw.add_argument("--source", default=default_source)
    vw.add_argument("--clients", type=int, default=40)
    vw.add_argument("--rounds", type=int, default=5)
    vw.add_argument("--size", default="1920x1080")
    vw.add_argument("--quiet", type=float, default=10.0, help="seconds measured without views first")
    vw.set_defaults(func=views)
    args = p.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
