#!/usr/bin/env python3
"""The daemon beyond the band: detections per second, and how soon a person appearing below the band is found.

    python tools/appear_below_check.py [--trials 4] [--section-ms 12.7] [--view-ms 16.2]

Footage: ``camera.synthetic.OverheadScene``, a camera 4 m above a floor, paced at 15 fps: one person standing
7 m away, one circling at 4 m, and a third who appears at a random moment 2 m from the camera (pitch about -57,
below the band) where nobody else is. The people are pure red, found by the test suite's stand-in model; each
detector call sleeps as long as the shared YOLOX-Nano takes for the tiles it is given on this machine
(``--section-ms`` per band section, ``--view-ms`` per view: tools/sphere_cost_check.py's means, 76 ms for six
sections and 303 ms for the band and 14 views), so the scheduler and the async worker run at a real detector's
pace. The service runs as the daemon does (async detection, every frame). Per setting: detector calls per second,
tiles per second, and, from the first frame showing the new person, the time to the first call whose boxes
hold them and to their first published (confirmed) track; the scheduler's bound for the calls measured.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np

from appliance.camera.frames import Frame
from appliance.camera.synthetic import GroundWalker, OverheadScene
from appliance.charts import directions_to_angles
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import red_detector
from appliance.pipeline import Pipeline
from appliance.service.loop import Service

FPS = 15.0
#: where the new person stands: 2 m from the point below the camera, at yaw 90 (x to the right)
NEWCOMER = GroundWalker(2.0, 0.0, 0.0, 0.0)
SETTINGS = {
    "below, every tile": ("below", 20),
    "below, 8 per call": ("below", 8),
    "sphere, every tile": ("sphere", 34),
    "sphere, 8 per call": ("sphere", 8),
}


class Appearing:
    """The overhead scene paced in wall time, the newcomer hidden until ``appear_at`` seconds after the start."""

    path = uri = "synthetic"

    def __init__(self, appear_at: float, seconds: float):
        # walker 1 is the one OverheadScene moves on a circle
        self.scene = OverheadScene(
            camera_height_m=4.0, walkers=[GroundWalker(-5.0, -5.0, 0.0, 0.0), GroundWalker(0.0, 4.0, 0.0, 0.0), NEWCOMER], fps=FPS
        )
        self.appear_at, self.seconds = appear_at, seconds
        self.shown_at: float | None = None  # monotonic time of the first frame with the newcomer
        self.fps = FPS
        self.skipped = 0

    def __iter__(self) -> Iterator[Frame]:
        start = time.monotonic()
        for index in range(int(self.seconds * FPS)):
            t = index / FPS
            time.sleep(max(0.0, start + t - time.monotonic()))
            walkers = self.scene.walkers
            if t < self.appear_at:
                self.scene.walkers = walkers[:2]
            try:
                image = self.scene.render(t)
            finally:
                self.scene.walkers = walkers
            if t >= self.appear_at and self.shown_at is None:
                self.shown_at = time.monotonic()
            yield Frame(index, time.time(), image)

    def close(self) -> None:
        pass


def newcomer_in(yaw: np.ndarray, pitch: np.ndarray) -> bool:
    return bool(np.any((np.abs((yaw - 90.0 + 180.0) % 360.0 - 180.0) < 8.0) & (pitch < -40.0)))


def trial(coverage: str, per_call: int, appear_at: float, section_ms: float, view_ms: float) -> dict:
    cfg = with_overrides(
        ApplianceConfig(),
        source={"uri": "synthetic", "paced": True, "loop": False},
        detection={"coverage": coverage, "schedule": {"tiles_per_call": per_call}},
        ego={"enabled": False},
        reid={"enabled": False},
        pipeline={"detection": "async"},
    )
    detector = red_detector(cfg)
    sections = cfg.detection.band.sections
    found: list[float] = []
    calls: list[tuple[int, float]] = []  # per call: tiles, seconds
    inner = detector.detect

    def costly(frame, tiles=None):  # a real detector's time for the tiles it is given
        t0 = time.monotonic()
        chosen = range(detector.tiles_per_frame) if tiles is None else tiles
        n_sections = sum(1 for k in chosen if k < sections)
        time.sleep((n_sections * section_ms + (len(chosen) - n_sections) * view_ms) / 1e3)
        dets = inner(frame, tiles)
        calls.append((len(chosen), time.monotonic() - t0))
        if dets.sphere is not None and len(dets) and not found:
            yaw, pitch = directions_to_angles(dets.sphere.centres)
            if newcomer_in(yaw, pitch) and src.shown_at is not None:
                found.append(time.monotonic())
        return dets

    detector.detect = costly  # type: ignore[method-assign]
    src = Appearing(appear_at, appear_at + 5.0)
    factory = lambda: src  # noqa: E731
    factory.uri = "synthetic"  # type: ignore[attr-defined]
    svc = Service(cfg, factory, Pipeline(cfg, detector=detector, embedder=None, fps=FPS))
    tracked: list[float] = []
    lock = threading.Lock()

    def listener(message: bytes) -> None:
        body = json.loads(message)
        if tracked or src.shown_at is None:
            return
        yaw = np.array([t["yaw"] for t in body["tracks"]])
        pitch = np.array([t["pitch"] for t in body["tracks"]])
        if len(yaw) and newcomer_in(yaw, pitch):
            with lock:
                tracked.append(time.monotonic())

    svc.add_listener(listener)
    started = time.monotonic()
    svc.start()
    try:
        while time.monotonic() < started + appear_at + 5.0 and not tracked:
            time.sleep(0.02)
        elapsed = time.monotonic() - started
        n_calls, n_tiles = len(calls), sum(c for c, _ in calls)
        scheduler = svc.pipeline.scheduler
        bound = scheduler.worst_case_scan_s(statistics.fmean(d for _, d in calls)) if scheduler is not None and calls else math.nan
    finally:
        svc.stop()
    shown = src.shown_at
    return {
        "calls_per_s": n_calls / elapsed,
        "tiles_per_s": n_tiles / elapsed,
        "first_detection_s": (found[0] - shown) if found and shown else math.nan,
        "first_track_s": (tracked[0] - shown) if tracked and shown else math.nan,
        "bound_s": bound,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--section-ms", type=float, default=12.7)
    ap.add_argument("--view-ms", type=float, default=16.2)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    rows: dict[str, list[dict]] = {name: [] for name in SETTINGS}
    for k in range(args.trials):
        appear_at = float(rng.uniform(2.0, 3.0))
        for name, (coverage, per_call) in SETTINGS.items():
            r = trial(coverage, per_call, appear_at, args.section_ms, args.view_ms)
            rows[name].append(r)
            print(f"trial {k} {name:20s} appears at {appear_at:.2f} s: {json.dumps({a: round(b, 3) for a, b in r.items()})}", flush=True)
    print(f"\noverhead scene, 4 m, paced at {FPS:g} fps, async detection; medians of {args.trials} trials (max in brackets)")
    print(f"{'setting':22s}{'calls/s':>9s}{'tiles/s':>9s}{'first detection s':>20s}{'first track s':>16s}{'bound s':>9s}")
    for name, rs in rows.items():

        def med(key: str, rs=rs) -> str:
            v = [r[key] for r in rs]
            return f"{statistics.median(v):.2f} ({max(v):.2f})"

        print(
            f"{name:22s}{statistics.median(r['calls_per_s'] for r in rs):>9.1f}{statistics.median(r['tiles_per_s'] for r in rs):>9.1f}"
            f"{med('first_detection_s'):>20s}{med('first_track_s'):>16s}{statistics.median(r['bound_s'] for r in rs):>9.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
