#!/usr/bin/env python3
"""Measure ROS 2 over DDS: `appliance serve` on the meeting clip (paced at its 30 fps) with [ros2] on, a subscriber
in a second process (tools/ros2_listen.py, Cyclone DDS), both on loopback.

    python tools/ros2_check.py --seconds 60 [--baseline]

Prints the track messages received against those published while the subscriber listened (from the updates'
numbers: every update is one message, so a gap is a loss), the rate, the latency from the frame's capture stamp to
the subscriber's receipt (p50 / p95 / max, one clock: the same host), and the pictures and orientations received.
``--baseline`` runs the same first with [ros2] off, for the loop's figures without it on the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from appliance.devkit import Daemon, daemon_env, pct, stats_delta, write_toml
from appliance.resources import PROJECT_ROOT as ROOT
from appliance.resources import shared_dir

LOOPBACK = '<CycloneDDS><Domain><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces></General></Domain></CycloneDDS>'


def loop_figures(before: dict, after: dict) -> str:
    d = {k: after[k] - before[k] for k in ("frames_processed", "frames_skipped")}
    p50, p95 = after["latency_ms_p50"], after["latency_ms_p95"]
    late = "" if p50 is None or p95 is None else f"; capture -> publication in the loop p50 {p50:.1f}, p95 {p95:.1f} ms"
    return f"{d['frames_processed']} frames processed, {d['frames_skipped']} skipped, {after['processed_fps']:.1f} fps{late}"


def baseline(source: str, seconds: float) -> None:
    """The same run with [ros2] off: the loop's figures over the same time."""
    with tempfile.TemporaryDirectory() as tmp:
        config = write_toml(Path(tmp) / "appliance.toml", {"source": {"paced": True, "loop": True}})
        with Daemon(source, config=config, log=Path(tmp) / "serve.log") as server:
            time.sleep(3.0)
            d = stats_delta(server.port, seconds, pid=server.pid)
    print(f"baseline, [ros2] off, {seconds:.0f} s: {loop_figures(d.before, d.after)}; serve used {d.cores:.2f} cores")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="how long the subscriber listens")
    ap.add_argument("--source", default=None, help="footage (default: the shared meeting clip)")
    ap.add_argument("--domain", type=int, default=100 + os.getpid() % 100, help="the DDS domain (default: one of this run's own)")
    ap.add_argument("--image-hz", type=float, default=1.0)
    ap.add_argument("--baseline", action="store_true", help="first the same run with [ros2] off (what the loop does without it)")
    args = ap.parse_args(argv)
    source = args.source or str(shared_dir() / "media" / "app360_meeting.mp4")
    if not Path(source).exists():
        raise SystemExit(f"{source}: not found (set APPLIANCE_SHARED or --source)")
    if args.baseline:
        baseline(source, args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "cyclonedds.xml").write_text(LOOPBACK)
        env = {"CYCLONEDDS_URI": (folder / "cyclonedds.xml").as_uri()}
        ns = "/appliance"
        config = write_toml(
            folder / "appliance.toml",
            {
                "source": {"paced": True, "loop": True},
                "ros2": {"enabled": True, "domain_id": args.domain, "namespace": ns, "image_hz": args.image_hz},
            },
        )
        server = Daemon(source, config=config, env=env, log=folder / "serve.log").start()
        port = server.port
        try:
            time.sleep(3.0)  # past the first frames: the rate is steady
            cmd = [sys.executable, str(ROOT / "tools" / "ros2_listen.py"), "--domain", str(args.domain), "--seconds", str(args.seconds)]
            for name in ("tracks", "image/compressed", "camera_orientation"):
                cmd += ["--topic", f"rt{ns}/{name}"]
            listener = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=daemon_env(env), cwd=ROOT)
            assert listener.stdout is not None
            json.loads(listener.stdout.readline())  # ready
            window = stats_delta(port, during=lambda: listener.communicate(timeout=args.seconds + 60)[0], pid=server.pid)
            before, after, out = window.before, window.after, window.result
            health = server.get("/health")
        finally:
            server.stop()
    lines = [json.loads(x) for x in out.splitlines()]
    tracks = [x for x in lines if x.get("topic", "").endswith("/tracks")]
    images = [x for x in lines if x.get("topic", "").endswith("/image/compressed")]
    turns = [x for x in lines if x.get("topic", "").endswith("/camera_orientation")]
    if not tracks:
        raise SystemExit("no track message received")
    seqs = [x["seq"] for x in tracks]
    published = max(seqs) - min(seqs) + 1  # every update between the first and the last received was one message
    span = tracks[-1]["received"] - tracks[0]["received"]
    latency = [(x["received"] - x["stamp"]) * 1e3 for x in tracks]
    people = [x["tracks"] for x in tracks]
    print(f"source: {source} (paced), {args.seconds:.0f} s subscribed, domain {args.domain}, loopback; detector: {health['detector']}")
    print(
        f"tracks: received {len(tracks)} of {published} published while subscribed ({published - len(tracks)} lost, "
        f"{len(seqs) - len(set(seqs))} twice, in order: {seqs == sorted(seqs)}); {len(tracks) / span:.1f} messages/s; "
        f"{sum(people) / len(people):.1f} people per message"
    )
    print(f"latency capture stamp -> receipt, ms: p50 {pct(latency, 50):.1f}, p95 {pct(latency, 95):.1f}, max {max(latency):.1f}")
    sizes = [x["bytes"] for x in images]
    print(
        f"pictures: {len(images)} received ({len(images) / args.seconds:.2f}/s, image_hz {args.image_hz}), "
        f"JPEG {sum(sizes) / max(1, len(sizes)) / 1024:.0f} KiB on average; orientations: {len(turns)}"
    )
    d = {k: window[k] for k in ("ros2_tracks_sent", "ros2_images_sent", "ros2_dropped")}
    print(
        f"service over the same time (/stats): {d['ros2_tracks_sent']} track messages sent, {d['ros2_images_sent']} pictures, "
        f"{d['ros2_dropped']} dropped from the queue, ros2_state {after['ros2_state']}, error {after['ros2_error']}; "
        f"{loop_figures(before, after)}"
    )
    done = lines[-1]
    print(f"CPU: serve used {window.cores:.2f} cores, the subscriber {done.get('cpu_s', float('nan')) / args.seconds:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
