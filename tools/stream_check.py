#!/usr/bin/env python3
"""What follow streams cost the daemon: processed fps with none and with N follow views open, in one run.

    python tools/stream_check.py [--streams 4] [--seconds 20] [--source VIDEO]

Starts `appliance serve` on loopback (default source: the shared meeting clip paced at its rate),
measures /stats processed_fps with no stream, then with N clients each reading a
/tracks/{id}/stream.mjpeg to the end, then with none again.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
import urllib.request
from pathlib import Path

from appliance.devkit import Daemon, http_get_json
from appliance.resources import default_media


def sample_fps(port: int, seconds: float) -> float:
    values = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(1.0)
        values.append(http_get_json(port, "/stats")["processed_fps"])
    return statistics.median(values[2:] or values)


def reader(port: int, track_id: int, stop: threading.Event, counts: list[int], k: int) -> None:
    while not stop.is_set():
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/tracks/{track_id}/stream.mjpeg?w=640&h=480", timeout=10) as r:
                while not stop.is_set():
                    chunk = r.read1(65536)
                    if not chunk:
                        break
                    counts[k] += chunk.count(b"--frame")
        except OSError:
            time.sleep(0.5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--streams", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--source", default=None)
    args = ap.parse_args()
    source = args.source or str(default_media() or "synthetic")
    daemon = Daemon(source).start()
    port = daemon.port
    try:
        time.sleep(5)  # settle
        none_before = sample_fps(port, args.seconds)
        ids = [t["id"] for t in http_get_json(port, "/tracks")["tracks"]] or [1]
        stop, counts = threading.Event(), [0] * args.streams
        threads = [
            threading.Thread(target=reader, args=(port, ids[k % len(ids)], stop, counts, k), daemon=True) for k in range(args.streams)
        ]
        for t in threads:
            t.start()
        t0 = time.monotonic()
        with_streams = sample_fps(port, args.seconds)
        sent = sum(counts) / (time.monotonic() - t0)
        stop.set()
        for t in threads:
            t.join(12)
        none_after = sample_fps(port, args.seconds)
    finally:
        daemon.stop()
    base = (none_before + none_after) / 2
    print(f"source {Path(source).name}; processed fps (median of 1 s samples)")
    print(
        f"no stream: {none_before:.2f} before, {none_after:.2f} after; {args.streams} follow streams: {with_streams:.2f} "
        f"({(with_streams / base - 1) * 100:+.1f}% against the mean without), {sent:.1f} stream frames/s sent in all"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
