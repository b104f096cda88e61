#!/usr/bin/env python3
"""Cost of rendering virtual-camera views (appliance.perspective), against the stitcher's own remap.

    python tools/bench_views.py [--input CLIP] [--repeat 200] [--rebuild-repeat 10]

The panorama is the first frame of the shared meeting clip (``$APPLIANCE_SHARED/media/app360_meeting.mp4``
or ``../shared/media/...``; ``--input`` another clip), resized to 1280x720, or a synthetic texture when
none can be read. For 640x480 and 1280x720 views it reports ms per view with the maps cached (the steady
state: one ``cv2.remap``) and with the maps rebuilt for every view (a moving view: yaw changes each time).
The baseline, in the same run, is the project's stitcher: ``Stitcher`` with the generic-dfe profile,
1440x720 dual fisheye -> 1280x720, on a frame rendered from the panorama by ``render_dual_fisheye``;
without blending (one remap of the whole output) and with it (as it runs in the appliance). Each
figure is the median over the repeats (the best in brackets: the cores may be shared), on one OpenCV
thread and with OpenCV's default thread count. Exit status 1 when the 640x480 target is missed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from appliance.camera.profiles import load_profile
from appliance.camera.stitch import Stitcher, render_dual_fisheye
from appliance.perspective import View, ViewRenderer
from appliance.resources import shared_dir

PANO = (1280, 720)
VIEW_SIZES = ((640, 480), (1280, 720))
TARGET_MS = 2.0  # 640x480, one core, cached maps


def load_panorama(path: Path) -> tuple[np.ndarray, str]:
    """(720, 1280, 3) uint8 panorama and where it came from."""
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read()
    cap.release()
    if ok and frame is not None:
        return cv2.resize(frame, PANO, interpolation=cv2.INTER_AREA), f"{path} (first frame)"
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, size=(PANO[1] // 8, PANO[0] // 8, 3), dtype=np.uint8)
    return cv2.resize(noise, PANO, interpolation=cv2.INTER_CUBIC), f"synthetic texture ({path} unreadable)"


def median_ms(fn: Callable[[int], object], repeat: int) -> tuple[float, float]:
    """Median and best wall time (ms) of ``fn(i)`` over ``repeat`` calls, after one warm-up call."""
    fn(-1)
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        fn(i)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times)


def run(pano: np.ndarray, repeat: int, rebuild_repeat: int) -> dict[str, tuple[float, float]]:
    """The figures (median ms, best ms) at the current OpenCV thread count."""
    out: dict[str, tuple[float, float]] = {}
    for w, h in VIEW_SIZES:
        view = View(150.0, -10.0, 0.0, 70.0, w, h)
        cached = ViewRenderer()

        def steady(_i: int, r: ViewRenderer = cached, v: View = view) -> object:
            return r.render(pano, v)

        def moving(i: int, v: View = view) -> object:
            # A fresh renderer each call and a yaw that moves by a degree: the maps are built every time.
            return ViewRenderer().render(pano, View(v.yaw_deg + i, v.pitch_deg, 0.0, v.hfov_deg, v.width, v.height))

        out[f"view {w}x{h} cached"] = median_ms(steady, repeat)
        out[f"view {w}x{h} rebuilt"] = median_ms(moving, rebuild_repeat)
    profile = load_profile("generic-dfe")
    dfe = render_dual_fisheye(pano, profile, (1440, 720))
    for blend in (False, True):
        stitcher = Stitcher(profile, (1440, 720), PANO, blend=blend)

        def stitch(_i: int, s: Stitcher = stitcher) -> object:
            return s(dfe)

        out[f"stitcher 1440x720->1280x720 blend={blend}"] = median_ms(stitch, repeat)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--input", type=Path, default=None, help="clip whose first frame is the panorama (default: the meeting clip)")
    p.add_argument("--repeat", type=int, default=200, help="timed calls per cached figure")
    p.add_argument("--rebuild-repeat", type=int, default=10, help="timed calls per rebuilt figure")
    args = p.parse_args(argv)
    pano, origin = load_panorama(args.input or shared_dir() / "media" / "app360_meeting.mp4")
    print(f"panorama {PANO[0]}x{PANO[1]}: {origin}")
    default_threads = cv2.getNumThreads()
    results = {}
    for threads in (1, default_threads):
        cv2.setNumThreads(threads)
        results[threads] = run(pano, args.repeat, args.rebuild_repeat)
        if threads == default_threads == 1:
            break
    cv2.setNumThreads(default_threads)
    for threads, figures in results.items():
        base = figures["stitcher 1440x720->1280x720 blend=False"][0]
        print(f"\ncv2 threads {threads}{' (default)' if threads == default_threads else ''}:")
        for name, (ms, best) in figures.items():
            print(f"  {name:42s} median {ms:8.3f} ms (best {best:7.3f})   {ms / base:5.2f} x the stitcher's remap")
    one = results[1]["view 640x480 cached"][0]
    verdict = "meets" if one <= TARGET_MS else "MISSES"
    print(f"\n640x480 view, one thread, cached maps: {one:.3f} ms ({verdict} the {TARGET_MS:g} ms target)")
    return 0 if one <= TARGET_MS else 1


if __name__ == "__main__":
    sys.exit(main())
