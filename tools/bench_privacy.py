#!/usr/bin/env python3
"""Cost per frame of the privacy masks (appliance.places.privacy): what making one masked panorama takes.

    python tools/bench_privacy.py [--input CLIP] [--repeat 100] [--sizes 1280x720,1920x960]

The panorama is the first frame of the shared meeting clip (``$APPLIANCE_SHARED/media/app360_meeting.mp4``
or ``../shared/media/...``; ``--input`` another clip) resized to each size, or noise when none can be read.
Cases, each the median ms of ``PrivacyMask.apply`` over the repeats (the best in brackets: the cores may be
shared), on one OpenCV thread: privacy off (no sector: the picture is passed through); two camera sectors;
two world sectors with the camera still (the cached mask) and turning 1 degree a frame about a tilted axis
(a new mask every frame); the same with five people pixelated; and a heading too unsure (the whole picture).
Also the one-off cost of the world sectors' distance field (``WorldField``, made once per configuration).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from bench_views import median_ms  # the same timing as the views' benchmark

from appliance.config import PrivacyConfig, PrivacySector
from appliance.places.privacy import PrivacyMask, WorldField
from appliance.resources import shared_dir
from appliance.rotation import ypr_to_matrix

WORLD = [
    PrivacySector(yaw_deg=(150.0, -150.0), pitch_deg=(-40.0, 30.0)),
    PrivacySector(yaw_deg=(20.0, 45.0), pitch_deg=(-10.0, 60.0)),
]
CAMERA = [
    PrivacySector(yaw_deg=(-100.0, -80.0), frame="camera"),
    PrivacySector(yaw_deg=(-180.0, 180.0), pitch_deg=(-90.0, -60.0), frame="camera"),
]


def load_panorama(path: Path, size: tuple[int, int]) -> np.ndarray:
    cap = cv2.VideoCapture(str(path))
    ok, frame = cap.read()
    cap.release()
    if ok and frame is not None:
        return cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
    return np.random.default_rng(0).integers(0, 256, size=(size[1], size[0], 3), dtype=np.uint8)


def run(pano: np.ndarray, repeat: int) -> dict[str, tuple[float, float]]:
    H, W = pano.shape[:2]
    boxes = [(x * W / 5.0 + 10.0, H * 0.4, W / 40.0, H / 5.0) for x in range(5)]
    still = ypr_to_matrix(10.0, 2.0, -1.0)

    def turning(i: int) -> np.ndarray:
        return ypr_to_matrix(10.0 + i, 2.0 + 0.1 * i, -1.0)

    cases: dict[str, tuple[PrivacyConfig, Callable[[int], np.ndarray], float, list]] = {
        "off": (PrivacyConfig(), lambda i: still, 0.0, []),
        "camera sectors": (PrivacyConfig(sectors=CAMERA), lambda i: still, 0.0, []),
        "world sectors, still": (PrivacyConfig(sectors=WORLD), lambda i: still, 1.0, []),
        "world sectors, turning": (PrivacyConfig(sectors=WORLD), turning, 1.0, []),
        "world + camera, turning, 5 people pixelated": (PrivacyConfig(sectors=WORLD + CAMERA, blur_people=True), turning, 1.0, boxes),
        "heading unsure: whole picture": (PrivacyConfig(sectors=WORLD), lambda i: still, 30.0, []),
    }
    out = {}
    for name, (cfg, orientation, unc, people) in cases.items():
        mask = PrivacyMask(cfg)

        def once(i: int, m: PrivacyMask = mask, o: Callable = orientation, u: float = unc, b: list = people) -> object:
            return m.apply(pano, o(i), u, b)

        out[name] = median_ms(once, repeat)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--input", default=None)
    p.add_argument("--repeat", type=int, default=100)
    p.add_argument("--sizes", default="1280x720,1920x960")
    args = p.parse_args(argv)
    path = Path(args.input) if args.input else shared_dir() / "media" / "app360_meeting.mp4"
    cv2.setNumThreads(1)
    print(f"panorama: {path} (first frame); ms per frame, median [best] of {args.repeat}, one OpenCV thread")
    once = median_ms(lambda i: WorldField(WORLD), 5)
    print(f"world field of two sectors, once per configuration: {once[0]:.0f} ms [{once[1]:.0f}]")
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.lower().split("x"))
        for name, (med, best) in run(load_panorama(path, (w, h)), args.repeat).items():
            print(f"{w}x{h}  {name:<46} {med:7.2f} [{best:.2f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
