#!/usr/bin/env python3
"""Tracking on the moving-platform footage with the flight controller's attitude: the image estimate, MAVLink, both.

    python tools/mavlink_tracking_check.py [--profiles robot,drone] [--rates 30,15] [--gap 6,8] [--max-frames N]

For each profile (``evaluation.motion_profiles``), a simulated flight controller (``evaluation.autopilot``,
pymavlink) sends the profile's true attitude as ATTITUDE at ``--rate`` Hz to the appliance's listener
(``service.mavlink``, ``udpin`` on loopback), from its own clock (an offset of 123.456 s) and each
message after a random delay (``--jitter-ms``, exponential); from ``--gap`` A to B seconds of the clip
it sends nothing (a link that drops out). In real time, for each frame of the clip (29.97 fps), the
listener is asked, ``--delay-ms`` after the frame's capture as the daemon asks it, for the attitude at
the capture time: slerped between the samples around it (what the appliance uses), and, for the
comparison, the sample nearest in time and the newest sample (an attitude used as it arrives). Printed:
the attitude error against the truth at frame times (median, p95, degrees) of each, and how soon after
the last message before the gap the listener had no attitude for a frame (the frame's capture time
further past the newest sample than ``mavlink.max_extrapolation_s``, or the stream stale), so that
the image estimate takes over.

Then the clip, re-rendered as the moving camera sees it (``evaluation.moving``), is tracked offline
with each ``--modes``: ``image`` (the estimate alone, today's default), ``mavlink`` (the attitude alone,
``ego.estimate = false``: no rotation in the gap), ``both`` (the attitude while fresh, the estimate on,
taking over in the gap: what the daemon does with ``[mavlink]`` on) and ``held`` (both, with the
newest sample instead of the slerped one). Each run is scored against the static run's own tracks
rotated the same way (MOTA, IDF1, ID switches, and IDs per person as in ``tools/moving_platform.py``),
at 30 fps (every frame) and 15 fps (every second one), the external orientation being the one asked
for that frame.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from moving_platform import people_summary, world_clip, write_rows

from appliance.config import load_config, with_overrides
from appliance.devkit.attitude import CLIP_FPS, errors, stream, summary
from appliance.evaluation import moving
from appliance.evaluation.motion_profiles import camera_matrix

MODES = ("image", "mavlink", "both", "held")


def frame_count(clip: Path, max_frames: int | None) -> int:
    cap = cv2.VideoCapture(str(clip))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return n if max_frames is None else min(n, max_frames)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--source", default=None, help="world-aligned equirect video (default: the shared meeting clip)")
    ap.add_argument("--profiles", default="robot,drone")
    ap.add_argument("--rates", default="30,15")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--rate", type=float, default=50.0, help="ATTITUDE messages per second")
    ap.add_argument("--jitter-ms", type=float, default=4.0, help="the mean extra delay of each message")
    ap.add_argument("--delay-ms", type=float, default=33.0, help="how long after a frame's capture the attitude is asked for")
    ap.add_argument("--gap", default="6,8", help="seconds of the clip without a message (A,B; 0,0: none)")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--out", default="out/mavlink-tracking")
    ap.add_argument("--config")
    args = ap.parse_args()
    clip = world_clip(args.source)
    if clip is None:
        return 2
    modes = args.modes.split(",")
    if unknown := set(modes) - set(MODES):
        print(f"error: unknown modes {sorted(unknown)}; choose from {', '.join(MODES)}", file=sys.stderr)
        return 2
    gap_a, gap_b = (float(x) for x in args.gap.split(","))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_config(args.config)
    width, height = 1280, 720
    n = frame_count(clip, args.max_frames)
    records = {}
    print(f"clip {clip.name}, {n} frames; ATTITUDE at {args.rate:g} Hz, jitter {args.jitter_ms:g} ms, gap {gap_a:g}-{gap_b:g} s")
    print(f"{'profile':<8}{'fps':>5}  {'attitude at frame times (deg)':<30}{'slerped':>16}{'nearest':>16}{'newest':>16}")
    for profile in args.profiles.split(","):
        rec = records[profile] = stream(profile, n, args.rate, args.jitter_ms / 1e3, (gap_a, gap_b), args.delay_ms / 1e3)
        for rate in (int(r) for r in args.rates.split(",")):
            step = 1 if rate >= 30 else 2
            cells = []
            for found in (rec.slerped, rec.nearest, rec.newest):
                s = summary(errors(found, rec.truth, step))
                cells.append(f"{s['median_deg']:.3f} / {s['p95_deg']:.3f}")
            print(f"{profile:<8}{rate:>5}  {'median / p95':<30}{cells[0]:>16}{cells[1]:>16}{cells[2]:>16}")
        fallback = "never" if rec.fallback_s is None else f"{rec.fallback_s:.3f} s"
        print(
            f"{profile:<8}       {rec.messages} messages; clock offset error {rec.offset_error_ms:+.2f} ms; "
            f"no attitude for the frame {fallback} after the last message before the gap (the estimate takes over)"
        )
    print()
    print("people as 'static id: distinct ids / switches'; MOTA, IDF1 against the static run rotated")
    print(f"{'profile':<8}{'fps':>5}{'mode':>9}{'MOTA':>7}{'IDF1':>7}{'IDSW':>6}{'ext':>6}{'img':>6}{'none':>6}{'fps run':>9}  people")
    for rate in (int(r) for r in args.rates.split(",")):
        divisor = 1 if rate >= 30 else 2
        fps = CLIP_FPS / divisor
        static = moving.track(base, moving.clip_frames(clip, divisor, args.max_frames), fps)
        counts = {int(i): int((static.rows[:, 1] == i).sum()) for i in np.unique(static.rows[:, 1])}
        main_people = sorted(i for i, c in counts.items() if c >= 50)  # as tools/moving_platform.py
        for profile, rec in records.items():
            ref = moving.rotate_rows(static.rows, [camera_matrix(profile, t) for t in static.times], width, height)
            write_rows(out / f"{profile}-{rate}-ref.txt", ref)
            for mode in modes:
                cfg = with_overrides(base, ego={"estimate": mode != "mavlink"})
                external = None if mode == "image" else (rec.newest if mode == "held" else rec.slerped)
                run = moving.track(cfg, moving.clip_frames(clip, divisor, args.max_frames), fps, profile, external=external)
                write_rows(out / f"{profile}-{rate}-{mode}.txt", run.rows)
                s = moving.score(ref, run.rows, width, run.frames)
                used = {k: sum(1 for x in run.sources if x == k) for k in ("external", "image", "none")}
                print(
                    f"{profile:<8}{rate:>5}{mode:>9}{s['MOTA']:7.1f}{s['IDF1']:7.1f}{s['IDSW']:6d}"
                    f"{used['external']:6d}{used['image']:6d}{used['none']:6d}{run.frames / run.seconds:9.1f}  "
                    f"{people_summary(moving.ids_per_person(ref, run.rows, width), main_people)}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
