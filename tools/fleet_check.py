#!/usr/bin/env python3
"""Measure the fleet outlets: MQTT, /metrics and the history, against a real Mosquitto on loopback.

    python tools/fleet_check.py overhead --seconds 45   # the daemon on the meeting clip, outlets off / on, taking turns
    python tools/fleet_check.py fleet --seconds 300     # 10 publishers into one broker, restarted half-way
    python tools/fleet_check.py history                 # history bytes per hour of the meeting clip; GET /events p99 at 10k rows

Each part starts what it needs (mosquitto, `appliance serve`) on 127.0.0.1 and stops it.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

from appliance.config import MqttConfig
from appliance.devkit import Broker, Daemon, Subscriber, free_port, stats_delta
from appliance.devkit import pct_linear as pct
from appliance.resources import shared_dir
from appliance.service.mqtt import MqttPublisher


def collector(port: int, topics: list[str]) -> Subscriber:
    """A subscriber with a persistent session (QoS 1): what it misses while away, the broker keeps for it."""
    return Subscriber(port, topics, persistent=True, client_id="fleet-collector")


# -- overhead: the daemon with the outlets off and on -------------------------------------------------


def write_config(folder: Path, clip: str, outlets: bool, broker_port: int, name: str) -> Path:
    text = f'[source]\nuri = "{clip}"\npaced = true\nloop = true\n'
    if outlets:
        text += f'[mqtt]\nenabled = true\nport = {broker_port}\ndevice = "{name}"\n[history]\npath = "{folder / (name + ".db")}"\n'
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def run_daemon(cfg: Path, seconds: float, warmup: float, scrape: bool) -> dict:
    with Daemon(config=cfg) as daemon:
        port = daemon.port
        time.sleep(warmup)

        def watch() -> None:
            t0 = next_scrape = time.monotonic()
            while time.monotonic() - t0 < seconds:
                if scrape and time.monotonic() >= next_scrape:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read()  # as Prometheus would, every 5 s
                    next_scrape += 5.0
                time.sleep(0.2)

        d = stats_delta(port, during=watch)
    return {
        "processed_fps": d.rate("frames_processed"),
        "detections_per_s": d.rate("frames_detected"),
        "camera_fps": d.rate("frames_captured"),
        "ws_p95": d.after["latency_ms_p95"],
        "mqtt_connected": d.after.get("mqtt_connected"),
        "history_rows": d.after.get("history_rows_written"),
    }


def overhead(args) -> None:
    clip = str(shared_dir() / "media" / "app360_meeting.mp4")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        broker = Broker(folder, persistent=True).start()
        sub = collector(broker.port, ["appliance/+/tracks"])
        results: dict[str, list[dict]] = {"off": [], "on": []}
        latencies: list[float] = []
        try:
            for turn in range(args.turns):
                for mode in ("off", "on"):
                    cfg = write_config(folder, clip, mode == "on", broker.port, f"unit{turn}")
                    sub.clear()
                    r = run_daemon(cfg, args.seconds, args.warmup, scrape=mode == "on")
                    if mode == "on":
                        got = sub.on()
                        # capture to subscriber: the payload's capture time against the arrival
                        lat = [(t - json.loads(p)["timestamp"]) * 1e3 for _, p, _, t in got[len(got) // 4 :]]
                        latencies += lat
                        r["mqtt_msgs"] = len(got)
                    results[mode].append(r)
                    print(
                        f"turn {turn} {mode:3s}: "
                        + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()),
                        flush=True,
                    )
        finally:
            sub.close()
            broker.stop()
    off = statistics.mean(r["processed_fps"] for r in results["off"])
    on = statistics.mean(r["processed_fps"] for r in results["on"])
    print(f"\nprocessed fps: outlets off {off:.2f}, on {on:.2f} (ratio {on / off:.3f}; {args.turns} turns of {args.seconds:.0f} s each)")
    d_off = statistics.mean(r["detections_per_s"] for r in results["off"])
    d_on = statistics.mean(r["detections_per_s"] for r in results["on"])
    print(f"detections per second: outlets off {d_off:.2f}, on {d_on:.2f} (ratio {d_on / d_off:.3f})")
    print(
        f"capture -> MQTT subscriber latency: p50 {pct(latencies, 50):.1f} ms, p95 {pct(latencies, 95):.1f} ms ({len(latencies)} messages)"
    )
    print(
        f"capture -> WebSocket-ready p95 (the daemon's own): off {statistics.mean(r['ws_p95'] for r in results['off']):.1f} ms, on {statistics.mean(r['ws_p95'] for r in results['on']):.1f} ms"
    )


# -- a fleet: 10 publishers into one broker -------------------------------------------------------------


def fake_tracks(rng: random.Random, frame: int, ids: list[int]) -> bytes:
    tracks = []
    for i in ids:
        yaw = rng.uniform(-180, 180)
        tracks.append(
            {
                "id": i,
                "box": [rng.uniform(0, 1280), 250.0, 40.0, 110.0],
                "yaw": yaw,
                "pitch": -5.0,
                "world_yaw": yaw,
                "world_pitch": -5.0,
                "width_deg": 11.0,
                "height_deg": 31.0,
                "yaw_rate": 1.0,
                "pitch_rate": 0.0,
                "age": frame,
                "last_seen": frame,
                "confidence": 0.8,
                "seam_crossings": 0,
            }
        )
    body = {"frame": frame, "seq": frame, "timestamp": time.time(), "size": [1280, 640], "detected": True, "camera": None, "tracks": tracks}
    return json.dumps(body).encode()


def fleet(args) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        broker = Broker(Path(tmp), persistent=True).start()
        sub = collector(broker.port, ["appliance/+/events"])
        time.sleep(0.5)
        pubs = [
            MqttPublisher(MqttConfig(enabled=True, port=broker.port, device=f"robot{i:02d}", reconnect_min_s=1, reconnect_max_s=4))
            for i in range(args.devices)
        ]
        for p in pubs:
            p.start()
        rngs = [random.Random(i) for i in range(args.devices)]
        alive: list[list[int]] = [[] for _ in pubs]
        next_id = [1] * args.devices
        offered = [0] * args.devices
        period = 1.0 / args.hz
        t0 = time.monotonic()
        restarted = False
        frame = 0
        try:
            while time.monotonic() - t0 < args.seconds:
                frame += 1
                for d, p in enumerate(pubs):
                    rng, events = rngs[d], []
                    if rng.random() < args.events_per_s / 2 / args.hz:  # new and lost: two events per person
                        alive[d].append(next_id[d])
                        events.append({"type": "new", "id": next_id[d]})
                        next_id[d] += 1
                        if len(alive[d]) > 6:
                            events.append({"type": "lost", "id": alive[d].pop(0)})
                    p.offer(fake_tracks(rng, frame, alive[d]), events, len(alive[d]), time.time())
                    offered[d] += len(events)
                if not restarted and time.monotonic() - t0 > args.seconds / 2:
                    restarted = True
                    print(f"{time.monotonic() - t0:.0f} s: broker restart ({args.down_s:.0f} s down)", flush=True)
                    broker.stop()
                    time.sleep(args.down_s)
                    broker.start()
                time.sleep(max(0.0, t0 + frame * period - time.monotonic()))
            drain_until = time.monotonic() + 60
            while time.monotonic() < drain_until and any(p.stats().queue for p in pubs):
                time.sleep(0.2)
            time.sleep(2.0)
        finally:
            states = [p.stats() for p in pubs]
            for p in pubs:
                p.stop()
            sub.close()
            broker.stop()
    received: dict[str, list[int]] = {}
    ids: dict[str, set] = {}
    for topic, payload, _, _ in sub.on():
        dev = topic.split("/")[1]
        ev = json.loads(payload)
        received.setdefault(dev, []).append(ev["seq"])
        ids.setdefault(dev, set()).add(ev["event_id"])
    total_offered = sum(offered)
    total_raw = sum(len(v) for v in received.values())
    total_unique = sum(len(v) for v in ids.values())
    missing = 0
    for d, p in enumerate(pubs):
        want = set(range(1, offered[d] + 1))
        missing += len(want - set(received.get(p.device, [])))
    print(f"\n{args.devices} publishers, {args.seconds:.0f} s at {args.hz:.0f} Hz, a broker restart of {args.down_s:.0f} s half-way")
    print(
        f"events offered {total_offered}, received {total_raw} ({total_unique} distinct ids), missing {missing}, duplicates {total_raw - total_unique}"
    )
    print(f"publisher reconnects: {[s.connects - 1 for s in states]}, dropped: {sum(s.events_dropped for s in states)}")


# -- the history: bytes per hour, GET /events p99 ---------------------------------------------------------


def history(args) -> None:
    import httpx
    import uvicorn

    from appliance.camera.sources import open_source
    from appliance.config import load_config, with_overrides
    from appliance.pipeline import Pipeline
    from appliance.pipeline.events import TrackEvents
    from appliance.service.api import create_app
    from appliance.service.history import EventRow, HistoryStore, HistoryWriter
    from appliance.service.loop import Service

    cfg = load_config()
    clip = shared_dir() / "media" / "app360_meeting.mp4"
    pipe = Pipeline(cfg)
    frames = []
    for loop in range(args.loops):  # the clip looped, as the daemon plays it: ids change at each restart of the clip
        src = open_source(str(clip), paced=False)
        events = TrackEvents()
        for f in src:
            r = pipe.process(f.image, f.index + loop * 10_000, f.timestamp)
            alive = {t.track_id for t in pipe.tracker.tracks} if pipe.tracker else set()
            frames.append((r.tracks, events.update(r.tracks, alive)))
        src.close()
    clip_s = len(frames) / 29.97
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "history.db"
        writer = HistoryWriter(lambda: HistoryStore(db), batch_s=0.05, queue_size=100_000)
        writer.start()
        t = 1_765_000_000.0
        hours = 1.0
        reps = int(np.ceil(hours * 3600 / clip_s))
        n_events = 0
        for rep in range(reps):
            for tracks, evs in frames:
                shifted = [type(x)(**{**x.__dict__, "id": x.id + rep * 100_000}) for x in tracks]
                evs2 = [{**e, "id": e["id"] + rep * 100_000} for e in evs]
                n_events += len(evs2)
                writer.offer(shifted, evs2, t)
                t += 1 / 29.97
            time.sleep(0.01)
        writer.stop(timeout=30)
        st = writer.stats()
        with HistoryStore(db, readonly=True) as store:
            counts = store.counts()
        wal = Path(f"{db}-wal")
        print(
            f"one hour of the meeting clip looped (its tracks over {clip_s:.1f} s, repeated {reps} times): {counts['tracks']} tracks, {counts['events']} events"
        )
        print(
            f"history file {db.stat().st_size / 1024:.0f} KiB (+ WAL {wal.stat().st_size / 1024 if wal.exists() else 0:.0f} KiB); rows written {st.rows_written}, dropped {st.dropped}"
        )

        # 10k events, then GET /events through the real server
        db2 = Path(tmp) / "events.db"
        with HistoryStore(db2) as store:
            base = time.time() - 3600
            rows = [EventRow(base + i * 0.36, ("new", "lost", "crossed_seam")[i % 3], i // 3, None) for i in range(10_000)]
            store.write_batch([], rows)
        svc = Service(with_overrides(cfg, history={"path": str(db2)}, source={"uri": "synthetic"}))
        port = free_port()
        server = uvicorn.Server(uvicorn.Config(create_app(svc, manage_service=False), host="127.0.0.1", port=port, log_level="warning"))
        th = threading.Thread(target=server.run, daemon=True)
        th.start()
        while not server.started:
            time.sleep(0.05)
        queries = [
            {"limit": 100},
            {"type": "lost", "limit": 100},
            {"since": "30m", "limit": 100},
            {"after": 9000, "limit": 100},
            {"since": "1h", "until": "30m", "type": "new"},
        ]
        lat: dict[int, list[float]] = {i: [] for i in range(len(queries))}
        with httpx.Client(base_url=f"http://127.0.0.1:{port}") as c:
            for _ in range(args.requests // len(queries)):
                for i, q in enumerate(queries):
                    t0 = time.perf_counter()
                    r = c.get("/events", params=q)
                    lat[i].append((time.perf_counter() - t0) * 1e3)
                    assert r.status_code == 200 and r.json()["events"], (q, r.text[:200])
        server.should_exit = True
        th.join(5)
        allq = [x for v in lat.values() for x in v]
        print(
            f"GET /events at 10k rows over HTTP ({len(allq)} requests, limit 100): p50 {pct(allq, 50):.2f} ms, p99 {pct(allq, 99):.2f} ms"
        )
        for i, q in enumerate(queries):
            print(f"  {q}: p50 {pct(lat[i], 50):.2f} ms, p99 {pct(lat[i], 99):.2f} ms")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="part", required=True)
    o = sub.add_parser("overhead")
    o.add_argument("--seconds", type=float, default=45.0)
    o.add_argument("--warmup", type=float, default=15.0)
    o.add_argument("--turns", type=int, default=2)
    o.set_defaults(func=overhead)
    f = sub.add_parser("fleet")
    f.add_argument("--devices", type=int, default=10)
    f.add_argument("--seconds", type=float, default=300.0)
    f.add_argument("--hz", type=float, default=15.0)
    f.add_argument("--events-per-s", type=float, default=4.0, help="per device")
    f.add_argument("--down-s", type=float, default=5.0)
    f.set_defaults(func=fleet)
    h = sub.add_parser("history")
    h.add_argument("--loops", type=int, default=2, help="times the clip is tracked (ids change as the clip starts over)")
    h.add_argument("--requests", type=int, default=2000)
    h.set_defaults(func=history)
    args = p.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
