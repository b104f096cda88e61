#!/usr/bin/env python3
"""What looking beyond the band costs, and what it changes, with the tile scheduler: the meeting clip as filmed.

    python tools/sphere_cost_check.py [--frames 300] [--per-call below:0,8,10 sphere:0,8,10] [--without-zoom]

Each setting is a Pipeline that detects on every frame (``appliance track``'s way), taking turns frame by
frame with the others so that they share the machine's noise. ``tiles_per_call`` 0 takes as many tiles (the
band's sections and the views) as the measured cost per tile fits into the frame's time, never fewer than the
coverage's share; k takes k; either chosen by ``vision.schedule.TileScheduler`` (the
occupied tiles first, every tile within ``scan_period_s``). Per setting: the detector's mean and median ms per
frame and their ratio to the band's, the frames per second of the whole pipeline, MOTA / IDF1 against the
band's own tracks (what the paper's detection gives: everybody here is within the band), and the false
track-frames beyond the band (|pitch| > 40) per 1,000 frames, and the zoomed views per frame (the views'
small boxes looked at again, ``detection.zoom.below_deg``). The scheduler's bound on the time from a person appearing in a
tile to their first detection (``worst_case_scan_s``) is given for the calls measured. ``--without-zoom``:
each setting beyond the band also with ``detection.zoom.below_deg = 0`` ("-zoom"), in the same run. A coverage written
``below@320`` has ``detection.views.pole_size = 320`` (the poles' views 320 pixels square).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from beyond_band_check import mot_rows  # a sibling in tools/

from appliance.camera.sources import open_source
from appliance.config import ApplianceConfig, with_overrides
from appliance.evaluation.metrics import evaluate_sequence, table_row
from appliance.pipeline import Pipeline
from appliance.resources import default_media, shared_dir


def parse_per_call(spec: list[str], without_zoom: bool = False) -> list[tuple[str, int, bool]]:
    """(coverage, tiles_per_call, the second look on) per setting, the band's first."""
    out = [("band", 0, True)]
    for item in spec:
        coverage, _, values = item.partition(":")
        out += [(coverage, int(v), zoom) for v in values.split(",") for zoom in ((True, False) if without_zoom else (True,))]
    return out


def detection_of(setting: tuple[str, int, bool]) -> dict:
    """The ``detection`` overrides of a setting: ``coverage@size`` sets ``views.pole_size`` too."""
    coverage, _, size = setting[0].partition("@")
    return {
        "coverage": coverage,
        "schedule": {"tiles_per_call": setting[1]},
        **({"views": {"pole_size": int(size)}} if size else {}),
        **({} if setting[2] else {"zoom": {"below_deg": 0.0}}),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--per-call", nargs="+", default=["below:0,8,10", "sphere:0,8,10"])
    ap.add_argument("--without-zoom", action="store_true", help="each setting also with detection.zoom.below_deg = 0")
    args = ap.parse_args()
    clip = default_media()
    if clip is None:
        print("error: the meeting clip is not in ../shared/media", file=sys.stderr)
        return 2
    base = with_overrides(ApplianceConfig(), models_dir=str(shared_dir() / "models"))
    settings = parse_per_call(args.per_call, args.without_zoom)
    pipes = {s: Pipeline(with_overrides(base, detection=detection_of(s)), fps=29.97) for s in settings}
    detect_ms: dict = {s: [] for s in settings}
    total_s: dict = dict.fromkeys(settings, 0.0)
    tracks: dict = {s: [] for s in settings}
    src = open_source(str(clip))
    n = 0
    for frame in src:
        if n >= args.frames:
            break
        order = settings if n % 2 == 0 else list(reversed(settings))
        for s in order:
            t0 = time.perf_counter()
            out = pipes[s].process(frame.image, n, n / 29.97)
            total_s[s] += time.perf_counter() - t0
            detect_ms[s].append(out.times.detect_ms)
            tracks[s].append(out.tracks)
        n += 1
    src.close()
    w = pipes[settings[0]].tracker.width if pipes[settings[0]].tracker else 1280.0
    reference = mot_rows(tracks[settings[0]])
    band_mean = statistics.fmean(detect_ms[settings[0]])
    print(f"meeting clip as filmed, {n} frames, every frame detected; settings take turns frame by frame")
    print(
        f"{'coverage':13s}{'per call':>9s}{'tiles':>7s}{'det ms mean':>13s}{'median':>8s}{'vs band':>9s}{'fps':>7s}"
        f"{'MOTA':>7s}{'IDF1':>7s}{'false/1000':>12s}{'scan bound s':>14s}{'zoom/frame':>12s}"
    )
    for s in settings:
        pipe = pipes[s]
        mean = statistics.fmean(detect_ms[s])
        row = table_row(evaluate_sequence("meeting", reference, mot_rows(tracks[s]), float(w or 1280.0), n))
        false = sum(abs(t.pitch) > 40.0 for frame_tracks in tracks[s] for t in frame_tracks)
        sched = pipe.scheduler
        tiles = pipe.detector.tiles_per_frame
        bound = sched.worst_case_scan_s(max(mean, 1.0) / 1e3) if sched is not None else float("nan")
        zoomed = getattr(pipe.detector, "zoomed", 0) / n
        print(
            f"{s[0] + ('' if s[2] else ' -zoom'):13s}{pipe.scheduler.tiles_now() if pipe.scheduler else tiles:>9d}{tiles:>7d}{mean:>13.1f}{statistics.median(detect_ms[s]):>8.1f}"
            f"{mean / band_mean:>8.2f}x{n / total_s[s]:>7.1f}{row['MOTA']:>7.1f}{row['IDF1']:>7.1f}{1000.0 * false / n:>12.1f}"
            f"{bound:>14.2f}{zoomed:>12.2f}"
        )
        pipe.close()
    print(
        "per call: tiles the next detector call takes (where tiles_per_call is 0, what fits the frame's time at the end); scan bound: the longest a person in"
    )
    print("a tile can wait for a detection, calls back to back at the mean ms (TileScheduler.worst_case_scan_s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
