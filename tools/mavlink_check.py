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
import threading
import time

import numpy as np

from appliance.config import MavlinkConfig
from appliance.devkit import free_udp_port
from appliance.evaluation.autopilot import SimulatedAutopilot
from appliance.pipeline.attitude import ned_to_camera
from appliance.rotation import rotation_angle_deg
from appliance.service.mavlink import MavlinkListener


def angle(a: np.ndarray, b: np.ndarray) -> float:
    return rotation_angle_deg(a.T @ b)


def summary(errors: list[float]) -> dict:
    e = np.asarray(errors)
    return {"median_deg": round(float(np.median(e)), 3), "p95_deg": round(float(np.percentile(e, 95)), 3), "n": len(e)}


def measure(seconds: float, fps: float, rate_hz: float, jitter_s: float, max_age_s: float = 0.5, seed: int = 0) -> dict:
    port = free_udp_port()
    stop = threading.Event()
    listener = MavlinkListener(MavlinkConfig(enabled=True, url=f"udpin:127.0.0.1:{port}", max_age_s=max_age_s), stop)
    listener.start()
    deadline = time.time() + 5.0
    while not listener.connected and time.time() < deadline:
        time.sleep(0.01)
    pilot = SimulatedAutopilot(f"udpout:127.0.0.1:{port}", rate_hz=rate_hz, jitter_s=jitter_s, seed=seed).start()
    try:
        while listener.messages < 10 and time.time() < deadline:
            time.sleep(0.01)
        frames: list[float] = []
        live_extra: list[float] = []
        live_held: list[float] = []
        end = time.time() + seconds
        while time.time() < end:
            t = time.time()
            frames.append(t)
            truth = ned_to_camera(pilot.truth(t - pilot.boot_at))
            with listener._lock:
                ts = listener.offset.to_sender(t)
                extra = listener.timeline.at(ts)
                listener.timeline.extrapolate = False
                held = listener.timeline.at(ts)
                listener.timeline.extrapolate = True
            if extra is not None and held is not None:
                live_extra.append(angle(extra.matrix, truth))
                live_held.append(angle(held.matrix, truth))
            time.sleep(max(0.0, 1.0 / fps - (time.time() - t)))
        offset_error_ms = (listener.offset.offset() - pilot.boot_at) * 1e3
        slerped: list[float] = []
        nearest: list[float] = []
        with listener._lock:
            for t in frames[int(fps) :]:  # the first second: the offset is still settling
                ts = listener.offset.to_sender(t)
                found, near = listener.timeline.at(ts), listener.timeline.nearest(ts)
                if found is None or near is None or found.how != "interpolated":
                    continue
                truth = ned_to_camera(pilot.truth(t - pilot.boot_at))
                slerped.append(angle(found.matrix, truth))
                nearest.append(angle(near.matrix, truth))
        stats = listener.stats(time.time())
    finally:
        pilot.stop()
    last = listener.last_arrival or time.time()
    while listener.state(time.time()) == "ok" and time.time() < last + 10.0:
        time.sleep(0.005)
    fallback_s = time.time() - last
    stop.set()
    listener.join(2.0)
    return {
        "messages": stats.messages,
        "rate_hz": round(stats.rate_hz, 1),
        "offset_error_ms": round(offset_error_ms, 3),
        "drift_ppm": round(stats.clock_drift_ppm, 1),
        "slerp": summary(slerped),
        "nearest": summary(nearest),
        "live_extrapolated": summary(live_extra),
        "live_held": summary(live_held),
        "fallback_s": round(fallback_s, 3),
        "max_age_s": max_age_s,
    }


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
