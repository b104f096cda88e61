#!/usr/bin/env python3
"""The MAVLink attitude on the frame clock, measured: a simulated flight controller on loopback, the appliance's listener.

    python tools/mavlink_check.py --seconds 10    # 50 Hz ATTITUDE, 4 ms jitter, frames at 30 fps

The controller (``evaluation.autopilot``) sends ATTITUDE at ``--rate`` Hz from its own clock
(``time_boot_ms`` = wall clock - a boot time), each sent after a random delay; the listener
(``service.mavlink``) reads it on ``udpin:127.0.0.1:PORT``. Printed:

* the clock offset's error (estimate - the true boot time), ms;
* the attitude's error at frame times, degrees (median, p95): slerped between the samples
  around the frame against the nearest sample, for frames already passed; and for frames
  asked at once (the newest sample older than the frame): extrapolated at the last rate
  against holding the newest;
* the fallback: how long after the last message the listener says stale.
"""

from __future__ import annotations

import argparse
import json
import sys

from appliance.devkit.attitude import measure


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fps", type=float, default=30.0, help="frame times per second")
    ap.add_argument("--rate", type=float, default=50.0, help="ATTITUDE messages per second")
    ap.add_argument("--jitter-ms", type=float, default=4.0, help="the mean extra delay of each message")
    ap.add_argument("--max-age", type=float, default=0.5, help="mavlink.max_age_s")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = measure(args.seconds, args.fps, args.rate, args.jitter_ms / 1e3, args.max_age)
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"messages {out['messages']} at {out['rate_hz']} Hz; clock offset error {out['offset_error_ms']:+.3f} ms, drift {out['drift_ppm']} ppm"
    )
    for key, what in (
        ("slerp", "frames passed, slerped"),
        ("nearest", "frames passed, nearest sample"),
        ("live_extrapolated", "frames at once, extrapolated"),
        ("live_held", "frames at once, newest held"),
    ):
        s = out[key]
        print(f"{what:34s} median {s['median_deg']:.3f} deg  p95 {s['p95_deg']:.3f} deg  ({s['n']} frames)")
    print(f"stale {out['fallback_s']:.3f} s after the last message (max_age_s {out['max_age_s']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
