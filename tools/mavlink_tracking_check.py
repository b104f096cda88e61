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
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from mavlink_check import angle, summary
from moving_platform import people_summary, world_clip, write_rows

from appliance.config import MavlinkConfig, load_config, with_overrides
from appliance.devkit import free_udp_port
from appliance.evaluation import moving
from appliance.evaluation.autopilot import SimulatedAutopilot, camera_motion
from appliance.evaluation.motion_profiles import camera_matrix
from appliance.service.mavlink import MavlinkListener

CLIP_FPS = 29.97
MODES = ("image", "mavlink", "both", "held")


@dataclass
class AttitudeRecord:
    """What the listener answered for each frame of the clip (source index): None where it had nothing fresh."""

    slerped: list[np.ndarray | None] = field(default_factory=list)
    nearest: list[np.ndarray | None] = field(default_factory=list)
    newest: list[np.ndarray | None] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    messages: int = 0
    offset_error_ms: float = 0.0
    fallback_s: float | None = None  # no attitude for a frame this long after the last message before the gap


def stream(profile: str, frames: int, rate_hz: float, jitter_s: float, gap: tuple[float, float], delay_s: float) -> AttitudeRecord:
    """The profile's attitude over MAVLink on loopback, asked for at each frame's capture time, in real time."""
    port = free_udp_port()
    stop = threading.Event()
    listener = MavlinkListener(MavlinkConfig(enabled=True, url=f"udpin:127.0.0.1:{port}", max_age_s=0.5), stop)
    listener.start()
    boot_at = time.time() - 123.456
    clip_start = time.time() + 3.0  # the clock offset settles before the clip starts
    clip_boot = clip_start - boot_at
    pilot = SimulatedAutopilot(
        f"udpout:127.0.0.1:{port}",
        rate_hz=rate_hz,
        boot_at=boot_at,
        jitter_s=jitter_s,
        motion=camera_motion(profile, clip_boot),
        silent=lambda tb: gap[0] <= tb - clip_boot < gap[1],
    ).start()
    record = AttitudeRecord()
    try:
        for i in range(frames):
            captured = clip_start + i / CLIP_FPS
            time.sleep(max(0.0, captured + delay_s - time.time()))
            now = time.time()
            record.truth.append(camera_matrix(profile, i / CLIP_FPS))
            found = listener.orientation_at(captured, now)
            record.slerped.append(found)
            with listener._lock:  # the comparisons, from the same timeline
                ts = listener.offset.to_sender(captured)
                near = listener.timeline.nearest(ts) if found is not None else None
                newest = listener.timeline.nearest(float("inf")) if found is not None else None
            record.nearest.append(None if near is None else near.matrix)
            record.newest.append(None if newest is None else newest.matrix)
            if i / CLIP_FPS >= gap[0] and found is None and record.fallback_s is None and listener.last_arrival is not None:
                record.fallback_s = now - listener.last_arrival  # nothing arrives in the gap: the last one is before it
        record.messages = listener.messages
        record.offset_error_ms = (listener.offset.offset() - boot_at) * 1e3
    finally:
        pilot.stop()
        stop.set()
        listener.join(2.0)
    return record


def frame_count(clip: Path, max_frames: int | None) -> int:
    cap = cv2.VideoCapture(str(clip))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return n if max_frames is None else min(n, max_frames)


def errors(found: list[np.ndarray | None], truth: list[np.ndarray], step: int) -> list[float]:
    return [angle(f, t) for f, t in zip(found[::step], truth[::step]) if f is not None]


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
