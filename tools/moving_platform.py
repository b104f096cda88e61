#!/usr/bin/env python3
"""The moving-platform evaluation on the real meeting clip: rotation estimate accuracy, IDs per person, MOTA/IDF1.

    python tools/moving_platform.py [--profiles robot,drone,inverted] [--rates 30,15] [--out out/moving] [--max-frames N]

For each profile and frame rate (30: the clip's 29.97 fps; 15: every 2nd frame) it tracks the clip
re-rendered under the profile's camera rotation with compensation on (the default) and off
(`ego.enabled = false`), and compares each with the static run's own output rotated the same way.
The MOT files it writes reproduce the table with `appliance eval --width 1280 --gt REF --res RUN`.
Profiles: appliance/evaluation/motion_profiles.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from appliance.config import load_config, with_overrides
from appliance.evaluation import moving
from appliance.evaluation.mot import format_row
from appliance.resources import default_media


def world_clip(source: str | None) -> Path | None:
    """The world-aligned clip (``--source``, else the shared meeting clip), or None with the error printed."""
    clip = Path(source) if source else default_media()
    if clip is None or not clip.is_file():
        print("error: no clip (give --source or put the meeting clip in ../shared/media)", file=sys.stderr)
        return None
    return clip


def write_rows(path: Path, rows: np.ndarray) -> None:
    with path.open("w") as f:
        for r in rows:
            f.write(format_row(int(r[0]), int(r[1]), r[2:6], r[6]))


def people_summary(ids: dict[int, list[int]], main: list[int]) -> str:
    """'ref id: distinct ids/switches' for the static run's main people."""
    return "  ".join(f"{p}:{len(set(ids.get(p, [])))}/{max(0, len(ids.get(p, [])) - 1)}" for p in main)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default=None, help="world-aligned equirect video (default: the shared meeting clip)")
    ap.add_argument("--profiles", default="robot,drone,inverted")
    ap.add_argument("--rates", default="30,15", help="30: every frame of the clip; 15: every second frame")
    ap.add_argument("--out", default="out/moving")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument(
        "--detection",
        default="every",
        help="every: detect each frame on time; async: as the daemon's worker in real time (results applied as late as they took)",
    )
    ap.add_argument("--config")
    args = ap.parse_args()
    clip = world_clip(args.source)
    if clip is None:
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(args.config)
    width, height = 1280, 720
    print(f"clip {clip.name}; people as 'static id: distinct ids / switches'; MOTA, IDF1 against the static run rotated")
    print(
        f"{'profile':<10}{'fps':>5}{'comp':>6}{'err p50':>9}{'err p95':>9}{'unsure':>8}{'est ms':>8}{'MOTA':>7}{'IDF1':>7}{'IDSW':>6}"
        f"{'fps run':>9}  people"
    )
    for rate in (int(r) for r in args.rates.split(",")):
        divisor = 1 if rate >= 30 else 2
        fps = 29.97 / divisor
        # the reference is always detected on time, in every frame
        static = moving.track(base, moving.clip_frames(clip, divisor, args.max_frames), fps)
        write_rows(out / f"static-{rate}.txt", static.rows)
        counts = {int(i): int((static.rows[:, 1] == i).sum()) for i in np.unique(static.rows[:, 1])}
        main = sorted(i for i, n in counts.items() if n >= 50)  # the people the static run follows for 50+ frames
        ids = moving.ids_per_person(static.rows, static.rows, width)
        print(
            f"{'static':<10}{rate:>5}{'on':>6}{'':>9}{'':>9}{'':>8}{'':>8}{'':>7}{'':>7}{'':>6}{static.frames / static.seconds:9.1f}  "
            f"{people_summary(ids, main)}"
        )
        if args.detection != "every":  # the static clip itself, detected as the daemon does
            run = moving.track(base, moving.clip_frames(clip, divisor, args.max_frames), fps, detection=args.detection)
            write_rows(out / f"static-{rate}-{args.detection}.txt", run.rows)
            s = moving.score(static.rows, run.rows, width, run.frames)
            print(
                f"{'static':<10}{rate:>5}{args.detection:>6}{'':>9}{'':>9}{'':>8}{'':>8}{s['MOTA']:7.1f}{s['IDF1']:7.1f}{s['IDSW']:6d}"
                f"{run.frames / run.seconds:9.1f}  {people_summary(moving.ids_per_person(static.rows, run.rows, width), main)}"
                f"  ({run.detections} detections in {run.frames} frames)"
            )
        for profile in args.profiles.split(","):
            inverted = profile == "inverted"
            cfg = with_overrides(base, mount={"orientation": "inverted"}) if inverted else base
            orientations = [moving.effective_orientation(profile, t, inverted) for t in static.times]
            ref = moving.rotate_rows(static.rows, orientations, width, height)
            write_rows(out / f"{profile}-{rate}-ref.txt", ref)
            for compensate in (True, False):
                run = moving.track(
                    moving.config_with(cfg, compensate),
                    moving.clip_frames(clip, divisor, args.max_frames),
                    fps,
                    profile,
                    inverted,
                    detection=args.detection,
                )
                tag = "on" if compensate else "off"
                write_rows(out / f"{profile}-{rate}-{tag}.txt", run.rows)
                s = moving.score(ref, run.rows, width, run.frames)
                err = np.array(run.rotation_errors_deg) if run.rotation_errors_deg else np.array([np.nan])
                est = np.median(run.estimate_ms) if run.estimate_ms else float("nan")
                unsure = run.unreliable / max(1, run.frames - 1)
                e50, e95 = (np.median(err), np.percentile(err, 95)) if compensate else (np.nan, np.nan)
                print(
                    f"{profile:<10}{rate:>5}{tag:>6}{e50:9.3f}{e95:9.3f}{unsure if compensate else np.nan:8.1%}{est:8.2f}"
                    f"{s['MOTA']:7.1f}{s['IDF1']:7.1f}{s['IDSW']:6d}{run.frames / run.seconds:9.1f}  "
                    f"{people_summary(moving.ids_per_person(ref, run.rows, width), main)}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
