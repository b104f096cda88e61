#!/usr/bin/env python3
"""Every camera frame: the daemon with detection inline (the former default) against async, in the same run.

    python tools/async_check.py daemon --seconds 60    # the meeting clip paced at 29.97 fps: fps, fresh detections, latency
    python tools/async_check.py appear --trials 6      # a walker appearing in an empty part of the panorama: time to first detection

"inline" is the former default (target_fps 15, the loop detects every k-th frame itself);
"async" the new one (every frame, detection on its worker, all six sections per call);
"scheduled" async with ``detection.schedule.tiles_per_call`` sections per call (``--per-call``, default 3),
chosen where the people are (vision.schedule). The modes take turns.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from appliance.devkit import Daemon, stats_delta
from appliance.devkit import pct_linear as pct
from appliance.resources import shared_dir

MODES = ("inline", "async", "scheduled")


def mode_toml(mode: str, per_call: int) -> str:
    return {
        "inline": '[pipeline]\ndetection = "inline"\ntarget_fps = 15.0\n',
        "async": '[pipeline]\ndetection = "async"\n',
        "scheduled": f'[pipeline]\ndetection = "async"\n[detection.schedule]\ntiles_per_call = {per_call}\n',
    }[mode]


def mode_overrides(mode: str, per_call: int) -> dict:
    return {
        "inline": {"pipeline": {"detection": "inline", "target_fps": 15.0}},
        "async": {"pipeline": {"detection": "async"}},
        "scheduled": {"pipeline": {"detection": "async"}, "detection": {"schedule": {"tiles_per_call": per_call}}},
    }[mode]


def ws_latencies(port: int, seconds: float, out: list[float]) -> None:
    from websockets.sync.client import connect

    end = time.monotonic() + seconds
    with connect(f"ws://127.0.0.1:{port}/ws/tracks", open_timeout=10) as ws:
        while time.monotonic() < end:
            msg = json.loads(ws.recv(timeout=5))
            out.append((time.time() - msg["timestamp"]) * 1e3)


def run_daemon(mode: str, seconds: float, warmup: float, folder: Path, per_call: int) -> dict:
    clip = shared_dir() / "media" / "app360_meeting.mp4"
    cfg = folder / f"{mode}.toml"
    cfg.write_text(f'[source]\nuri = "{clip}"\npaced = true\nloop = true\n' + mode_toml(mode, per_call))
    lat: list[float] = []
    with Daemon(config=cfg) as server:
        time.sleep(warmup)
        delta = stats_delta(server.port, during=lambda: ws_latencies(server.port, seconds, lat))
    s0, s1, dt = delta.before, delta.after, delta.seconds
    d = {k: delta[k] for k in ("frames_processed", "frames_captured", "frames_detected")}
    per_section = [(b - a) / max(1, d["frames_processed"]) for a, b in zip(s0["tile_detections"], s1["tile_detections"])]
    return {
        "camera_fps": d["frames_captured"] / dt,
        "processed_fps": d["frames_processed"] / dt,
        "processed_ratio": d["frames_processed"] / max(1, d["frames_captured"]),
        "detections_per_s": d["frames_detected"] / dt,
        "fresh_fraction": d["frames_detected"] / max(1, d["frames_processed"]),
        # per section: the fraction of processed frames after which that section had a fresh detection
        "section_fresh_min": min(per_section) if per_section else float("nan"),
        "section_fresh_max": max(per_section) if per_section else float("nan"),
        "tile_age_max_s": max((a for a in s1["tile_age_s"] if a is not None), default=float("nan")),
        "lag_frames": s1.get("detection_lag_frames", 0.0),
        "detect_ms": s1["detect_ms"],
        "ws_p50": pct(lat[len(lat) // 10 :], 50),
        "ws_p95": pct(lat[len(lat) // 10 :], 95),
    }


def daemon(args) -> None:
    results: dict[str, list[dict]] = {m: [] for m in MODES}
    with tempfile.TemporaryDirectory() as tmp:
        for turn in range(args.turns):
            for mode in MODES:
                r = run_daemon(mode, args.seconds, args.warmup, Path(tmp), args.per_call)
                results[mode].append(r)
                print(f"turn {turn} {mode:6s} " + "  ".join(f"{k} {v:.3g}" for k, v in r.items()), flush=True)
    print(f"\nthe meeting clip paced at 29.97 fps, {args.turns} turns of {args.seconds:.0f} s per mode")
    keys = list(results["async"][0])
    print(f"{'':24s}" + "".join(f"{m:>10s}" for m in MODES))
    for k in keys:
        print(f"{k:24s}" + "".join(f"{statistics.mean(r[k] for r in results[m]):10.3g}" for m in MODES))


# -- a walker appearing --------------------------------------------------------------------------------


def appear(args) -> None:
    from appliance.camera.synthetic import SyntheticSource
    from appliance.config import ApplianceConfig, with_overrides
    from appliance.pipeline import Pipeline
    from appliance.service.loop import Service
    from appliance.vision.detect import BandTiles, band_sections
    from appliance.vision.detections import Detections
    from appliance.vision.motion import MotionDetector
    from appliance.vision.schedule import covered_by_subset

    class Appearing(SyntheticSource):
        """The synthetic scene with its third walker hidden until ``appear_at`` seconds."""

        appear_at = 1e9

        def render(self, t: float) -> np.ndarray:
            hidden = t < self.appear_at
            saved = self.walkers
            if hidden:
                self.walkers = [w for i, w in enumerate(saved) if i != 2]
            try:
                return super().render(t)
            finally:
                self.walkers = saved

    class SlowMotion(BandTiles, MotionDetector):
        """The motion detector at a real detector's cost (the shared YOLOX-Nano's six sections on these cores),
        that can look at some sections only, at that share of the cost (as the sectioned detector)."""

        delay = args.detect_ms / 1e3

        def sections_for(self, width: int, height: int):
            return band_sections(self.cfg, width, height)

        def detect(self, frame, tiles=None):
            n = self.cfg.band.sections
            time.sleep(self.delay * (n if tiles is None else len(tiles)) / n)
            dets = super().detect(frame)
            if tiles is None or not len(dets):
                return dets
            h, w = frame.shape[:2]
            _, kept = covered_by_subset(np.mod(dets.boxes[:, 0] + dets.boxes[:, 2] / 2, w), self.sections_for(w, h), tiles, w)
            return Detections(dets.boxes[kept], dets.scores[kept], dets.tiles[kept])

    rng = np.random.default_rng(0)
    delays: dict[str, list[float]] = {m: [] for m in MODES}
    for trial in range(args.trials):
        appear_at = float(rng.uniform(2.5, 3.5))
        for mode in MODES:
            over = mode_overrides(mode, args.per_call)
            cfg = with_overrides(
                ApplianceConfig(),
                source={"uri": "synthetic", "paced": True},
                reid={"enabled": False},
                detector={"backend": "motion"},
                pipeline=over["pipeline"],
                detection=over.get("detection", {}),
            )
            src = Appearing(width=1280, height=640, fps=30.0, paced=True)
            src.appear_at = appear_at
            factory = lambda src=src: src  # noqa: E731
            factory.uri = "synthetic"  # type: ignore[attr-defined]
            svc = Service(cfg, factory, Pipeline(cfg, detector=SlowMotion(cfg.detection), embedder=None))
            walker = src.walkers[2]
            seen_track: list[float] = []

            def listener(message: bytes, walker=walker, seen_track=seen_track, appear_at=appear_at) -> None:
                body = json.loads(message)
                t = body["frame"] / 30.0
                if t < appear_at:
                    return
                yaw = (walker.yaw0 + walker.yaw_speed * t + 180.0) % 360.0 - 180.0
                if not seen_track and any(abs((tr["yaw"] - yaw + 180) % 360 - 180) < 6 for tr in body["tracks"]):
                    seen_track.append(t - appear_at)

            svc.add_listener(listener)
            svc.start()
            try:
                end = time.monotonic() + appear_at + 4.0
                while time.monotonic() < end and not seen_track:
                    time.sleep(0.02)
            finally:
                svc.stop()
            delays[mode].append(seen_track[0] if seen_track else float("nan"))
            print(
                f"trial {trial} {mode:6s}: appears at {appear_at:.2f} s, published as a track after {delays[mode][-1] * 1e3:.0f} ms",
                flush=True,
            )
    print(f"\na walker appearing in an empty part of the scene ({args.trials} trials, detector {args.detect_ms:.0f} ms per call, n_init 3)")
    for mode in MODES:
        d = np.array(delays[mode]) * 1e3
        print(
            f"{mode:6s}: first published track after median {np.nanmedian(d):.0f} ms, max {np.nanmax(d):.0f} ms, missed {int(np.isnan(d).sum())}"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="part", required=True)
    d = sub.add_parser("daemon")
    d.add_argument("--seconds", type=float, default=60.0)
    d.add_argument("--warmup", type=float, default=10.0)
    d.add_argument("--turns", type=int, default=1)
    d.add_argument("--per-call", type=int, default=3, help="sections per detector call in the scheduled mode")
    d.set_defaults(func=daemon)
    a = sub.add_parser("appear")
    a.add_argument("--trials", type=int, default=6)
    a.add_argument("--detect-ms", type=float, default=60.0)
    a.add_argument("--per-call", type=int, default=3, help="sections per detector call in the scheduled mode")
    a.set_defaults(func=appear)
    args = p.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
