#!/usr/bin/env python3
"""Hostile clients against a running daemon on loopback: RSS and GET /tracks latency while they run.

    python tools/hostile_check.py headers [--clients 50] [--duration 20]   # huge headers, trickled forever
    python tools/hostile_check.py idle [--clients 1100] [--nofile 1024]    # idle sockets under a descriptor limit

Both start `appliance serve` on 127.0.0.1 (the synthetic scene, the motion detector: the API is what is
measured), probe GET /tracks a few times a second and read RSS from /proc while the attack runs.
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import sys
import threading
import time

from appliance.devkit import Daemon, pct
from appliance.resources import PROJECT_ROOT as ROOT


def start(nofile: int | None) -> Daemon:
    """The daemon on the synthetic scene with the motion detector, under an open-files limit of ``nofile``."""
    cfg = ROOT / "out" / "hostile.toml"
    cfg.parent.mkdir(exist_ok=True)
    cfg.write_text('[source]\nuri = "synthetic"\n[detector]\nbackend = "motion"\n[reid]\nenabled = false\n')

    def limit():
        if nofile:
            resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))

    return Daemon(config=cfg, ready_s=60.0, stop_s=15.0, preexec_fn=limit).start()


def probe(port: int) -> float | None:
    """ms for GET /tracks, None when it is refused or fails."""
    t0 = time.perf_counter()
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=3) as s:
            s.sendall(b"GET /tracks HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
            data = b""
            while chunk := s.recv(65536):
                data += chunk
        return (time.perf_counter() - t0) * 1e3 if data.startswith(b"HTTP/1.1 200") else None
    except OSError:
        return None


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def header_flood(port: int, stop: threading.Event) -> None:
    """Connect, send 1 KiB header lines without end, reconnect when closed."""
    line = b"X-Pad: " + b"a" * 1016 + b"\r\n"
    while not stop.is_set():
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
                s.sendall(b"GET /tracks HTTP/1.1\r\nHost: 127.0.0.1\r\n")
                while not stop.is_set():
                    s.sendall(line * 64)
        except OSError:
            time.sleep(0.05)


def idle_client(port: int, stop: threading.Event, reconnect: bool = False) -> None:
    """Connect and say nothing (``reconnect``: and again whenever the daemon closes the socket)."""
    while not stop.is_set():
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=60) as s:
                s.recv(1)
        except OSError:
            pass
        if not reconnect:
            return
        time.sleep(0.2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("attack", choices=["headers", "idle"])
    ap.add_argument("--clients", type=int, default=None)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--nofile", type=int, default=None, help="the daemon's open-files limit (soft = hard)")
    ap.add_argument("--reconnect", action="store_true", help="idle clients connect again as soon as they are closed")
    args = ap.parse_args()
    clients = args.clients or (50 if args.attack == "headers" else 1100)
    if args.attack == "idle":
        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, max(soft, clients + 256)), hard))
    daemon = start(args.nofile if args.attack == "idle" else None)
    port, proc = daemon.port, daemon.proc
    try:
        base = [probe(port) for _ in range(20)]
        rss0 = rss_mb(proc.pid)
        stop = threading.Event()
        target = header_flood if args.attack == "headers" else idle_client
        extra = (args.reconnect,) if args.attack == "idle" else ()
        threads = [threading.Thread(target=target, args=(port, stop, *extra), daemon=True) for _ in range(clients)]
        for t in threads:
            t.start()
        lat, failed, rss = [], 0, [rss0]
        end = time.monotonic() + args.duration
        while time.monotonic() < end:
            ms = probe(port)
            if ms is None:
                failed += 1
            else:
                lat.append(ms)
            rss.append(rss_mb(proc.pid))
            time.sleep(0.2)
        stop.set()
        alive = proc.poll() is None
        after = [probe(port) for _ in range(10)]
    finally:
        if not daemon.stop():
            print("the daemon did not stop within 15 s of SIGTERM")
    ok_base = [v for v in base if v is not None]
    print(f"{args.attack}: {clients} clients for {args.duration:g} s" + (f", daemon open-files limit {args.nofile}" if args.nofile else ""))
    print(f"GET /tracks before: p50 {pct(ok_base, 50):.1f} ms, p99 {pct(ok_base, 99):.1f} ms")
    print(f"GET /tracks during: {len(lat)} answered, {failed} refused or failed; p50 {pct(lat, 50):.1f} ms, p99 {pct(lat, 99):.1f} ms")
    print(
        f"RSS: {rss0:.0f} MB before, {max(rss):.0f} MB at most; daemon alive after: {alive}; "
        f"answers after: {sum(v is not None for v in after)}/10"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
