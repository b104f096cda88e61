#!/usr/bin/env python3
"""People as places on the real meeting clip: positions that are continuous, and zone events that hold still in
the world while the camera turns.

    python tools/places_check.py [--height auto|METRES] [--profiles static,robot,robot+truth] [--max-frames N] [--json]

The clip (``$APPLIANCE_MEDIA`` or the shared meeting clip) is tracked with the configured detector and
re-id, every frame detected, as the static camera filmed it and as a camera turning by a known rotation
(``appliance.evaluation.motion_profiles``: ``robot`` turns on the spot by up to 135 degrees at 180 deg/s)
would see it; ``PROFILE+truth`` pushes the true heading instead of estimating it (as ``POST /ego`` would), which
tells the zones' own share of a difference from the tracking's. The lens's height above the floor is not known for this clip: ``--height auto`` estimates
it from the people whose feet and head are both in the picture (the height at which the distance from
the feet equals the distance from the head of a 1.7 m person; their median).

Printed:
* positions (static camera): the frame-to-frame speed of every track's floor position (p50, p99, max;
  a person runs at about 5 m/s), and for the people who stand (median speed below 0.3 m/s) the range of
  their distance within each second, relative to the distance (p50, p95, max);
* zones: three world sectors and a bearing tripwire on the seam (where one person crosses) and one in
  front; the events of each profile in order, and how many of the static camera's events the turning
  camera gives too (same type, same zone or wire and direction, within ``--tolerance`` frames, in order);
* the cost of zones per frame (FrameMessages with and without them, same frames).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from appliance.config import load_config, with_overrides
from appliance.evaluation.motion_profiles import camera_matrix
from appliance.evaluation.moving import clip_frames
from appliance.pipeline import Pipeline
from appliance.pipeline.messages import FrameMessages
from appliance.resources import default_media
from appliance.rotation import EquirectRotator

ZONES = [
    {"name": "left", "yaw_deg": [-150, -90], "inertia": 3},
    {"name": "front", "yaw_deg": [-30, 30], "inertia": 3},
    {"name": "seam", "yaw_deg": [150, -150], "inertia": 3},
]
TRIPWIRES = [{"name": "seam_line", "yaw_deg": 180, "inertia": 3}, {"name": "front_line", "yaw_deg": 0, "inertia": 3}]


def estimate_height(cfg, clip: Path, max_frames: int | None, person_m: float = 1.7) -> float:
    """The lens's height from boxes whose bottom and top both lie inside the band (feet and head seen)."""
    pipe = Pipeline(cfg, fps=30.0)
    band = cfg.detection.band
    heights = []
    try:
        for k, t, image in clip_frames(clip, 1, max_frames):
            out = pipe.process(image, k, t)
            h = image.shape[0]
            for tr in out.tracks:
                top = 90.0 - tr.box[1] / h * 180.0
                bottom = 90.0 - (tr.box[1] + tr.box[3]) / h * 180.0
                if bottom < band.pitch_bottom + 2.0 or top > band.pitch_top - 2.0 or top <= 0.5 or bottom >= -0.5:
                    continue
                ta, fa = math.tan(math.radians(top)), math.tan(math.radians(-bottom))
                heights.append(person_m / ta / (1.0 / fa + 1.0 / ta))
    finally:
        pipe.close()
    if not heights:
        raise SystemExit("no box with both feet and head inside the band: give --height")
    return float(np.median(heights))


def run(cfg, clip: Path, profile: str, max_frames: int | None, fps: float) -> dict:
    pipe = Pipeline(cfg, fps=fps)
    messages, bare = FrameMessages(cfg), FrameMessages(with_overrides(cfg, zones=[], tripwires=[]))
    rotator = EquirectRotator(cache_size=2)
    events: list[tuple[int, dict]] = []
    positions: dict[int, list[tuple[float, float, float, float]]] = {}  # id -> (t, x, y, distance)
    zone_s = bare_s = 0.0
    frames = 0
    try:
        for k, t, world in clip_frames(clip, 1, max_frames):
            motion, _, truth = profile.partition("+")
            C = camera_matrix(motion, t)
            image = world if motion == "static" else rotator.apply(world, C.T)
            result = pipe.process(image, k, t, external=C if truth else None)
            alive = {tr.track_id for tr in pipe.tracker.tracks} if pipe.tracker else set()
            t0 = time.perf_counter()
            bare.build(result, alive, k + 1, t)
            t1 = time.perf_counter()
            _, evs = messages.build(result, alive, k + 1, t)
            t2 = time.perf_counter()
            bare_s, zone_s, frames = bare_s + (t1 - t0), zone_s + (t2 - t1), frames + 1
            events += [(k, e) for e in evs if e["type"] not in ("new", "lost", "crossed_seam")]
            for tr in result.tracks:
                g = tr.ground
                if g is not None and tr.last_seen == k:  # positions measured this frame (not coasted)
                    positions.setdefault(tr.id, []).append((t, g.world_x_m, g.world_y_m, g.distance_m))
    finally:
        pipe.close()
    return {"events": events, "positions": positions, "frames": frames, "zone_ms": 1e3 * zone_s / frames, "bare_ms": 1e3 * bare_s / frames}


def continuity(positions: dict[int, list[tuple[float, float, float, float]]]) -> dict:
    speeds, ranges = [], []
    for samples in positions.values():
        a = np.array(samples)
        if len(a) < 3:
            continue
        dt = np.diff(a[:, 0])
        ok = dt > 0
        v = np.hypot(np.diff(a[:, 1]), np.diff(a[:, 2]))[ok] / dt[ok]
        speeds += list(v)
        if np.median(v) < 0.3:  # standing: the distance within each second
            for s in range(0, len(a)):
                w = a[(a[:, 0] >= a[s, 0]) & (a[:, 0] < a[s, 0] + 1.0)]
                if len(w) >= 10 and w[-1, 0] - w[0, 0] > 0.9:
                    ranges.append((w[:, 3].max() - w[:, 3].min()) / w[:, 3].mean())
    s, r = np.array(speeds), np.array(ranges)
    pct = lambda x, q: float(np.percentile(x, q)) if len(x) else None  # noqa: E731
    return {
        "speed_p50_mps": pct(s, 50),
        "speed_p99_mps": pct(s, 99),
        "speed_max_mps": float(s.max()) if len(s) else None,
        "standing_windows": len(r),
        "standing_range_p50": pct(r, 50),
        "standing_range_p95": pct(r, 95),
        "standing_range_max": float(r.max()) if len(r) else None,
    }


def key(e: dict) -> tuple:
    return (e["type"], e.get("zone") or e.get("tripwire"), e.get("direction"))


def compare(ref: list[tuple[int, dict]], other: list[tuple[int, dict]], tolerance: int) -> dict:
    """Greedy in order: each reference event matched to the first unused event of the same kind within tolerance."""
    used: set[int] = set()
    matched, offsets, last = 0, [], -1
    in_order = True
    for k, e in ref:
        for j, (k2, e2) in enumerate(other):
            if j not in used and key(e2) == key(e) and abs(k2 - k) <= tolerance:
                used.add(j)
                matched += 1
                offsets.append(k2 - k)
                in_order &= j > last
                last = max(last, j)
                break
    return {
        "reference": len(ref),
        "other": len(other),
        "matched": matched,
        "in_order": in_order,
        "max_offset_frames": max(map(abs, offsets)) if offsets else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="TOML config (default: as serve)")
    ap.add_argument("--clip", help="the clip (default: the shared meeting clip)")
    ap.add_argument("--height", default="auto", help="the lens's height in metres, or auto")
    ap.add_argument("--profiles", default="static,robot")
    ap.add_argument("--max-frames", type=int)
    ap.add_argument("--tolerance", type=int, default=5, help="frames two events may differ by")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    clip = Path(args.clip) if args.clip else default_media()
    if clip is None or not clip.exists():
        raise SystemExit("no clip: give --clip or set APPLIANCE_MEDIA")
    base = load_config(args.config)
    height = estimate_height(base, clip, args.max_frames) if args.height == "auto" else float(args.height)
    cfg = with_overrides(base, mount={"height_m": height}, zones=ZONES, tripwires=TRIPWIRES)
    profiles = args.profiles.split(",")
    runs = {p: run(cfg, clip, p, args.max_frames, 29.97) for p in profiles}
    report = {
        "height_m": height,
        "continuity": continuity(runs[profiles[0]]["positions"]),
        "events": {p: [(k, key(e)) for k, e in r["events"]] for p, r in runs.items()},
        "agreement": {p: compare(runs[profiles[0]]["events"], runs[p]["events"], args.tolerance) for p in profiles[1:]},
        "zone_ms_per_frame": {p: r["zone_ms"] for p, r in runs.items()},
        "bare_ms_per_frame": {p: r["bare_ms"] for p, r in runs.items()},
    }
    if args.json:
        print(json.dumps(report, indent=1, default=str))
        return 0
    print(f"lens height: {height:.2f} m ({'estimated' if args.height == 'auto' else 'given'})")
    print("positions (static):", json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in report["continuity"].items()}))
    for p, evs in report["events"].items():
        print(f"{p}: {len(evs)} zone/tripwire events: " + ", ".join(f"{k}:{'/'.join(str(x) for x in e if x)}" for k, e in evs))
    for p, a in report["agreement"].items():
        print(f"{p} against {profiles[0]}: {a}")
    for p in profiles:
        print(f"{p}: messages {report['bare_ms_per_frame'][p]:.3f} ms/frame without zones, {report['zone_ms_per_frame'][p]:.3f} with")
    return 0


if __name__ == "__main__":
    sys.exit(main())
