"""The tracker's compiled kernels made ready before the first frame needs them.

Compiling every kernel (``kernels``) takes some twenty seconds on a small computer; loading them from numba's
cache about half a second. Either would otherwise fall on the processing loop's first frames, long enough
for its watchdog to call it stuck. ``compile_kernels`` runs a short scripted scene through the tracker, so
that every kernel is compiled (or loaded) for the very argument types the tracker passes it: people at the
level and under the camera (their tracks in charts), with and without appearance features, on the cylinder
and on a plain image, a partial footprint, a turn of the camera. The service calls it before the loop
starts; ``python -m appliance.tracking.warm`` fills the cache at install time.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from .tracker import Footprint, Tracker

log = logging.getLogger(__name__)

#: the scripted scene's panorama
_W, _H = 1280.0, 640.0


def _scene(frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (3, 4) and features (3, 8) of frame ``frame``: two people side by side at the level (alike enough for
    the appearance cascade to choose between them), one under the camera; the second has no feature every other
    frame."""
    x = 300.0 + 4.0 * frame
    boxes = np.array([[x, 260.0, 40.0, 120.0], [x + 30.0, 262.0, 40.0, 118.0], [_W / 2 + 20.0 * frame, 590.0, 60.0, 45.0]])
    rng = np.random.default_rng(frame)
    feats = np.ones((3, 8), np.float32) + 0.05 * rng.standard_normal((3, 8)).astype(np.float32)
    if frame % 2:
        feats[1] = np.nan
    return boxes, feats


def compile_kernels() -> float:
    """Run the scripted scene (every kernel compiled or loaded); the seconds it took."""
    t0 = time.perf_counter()
    for width, height in ((_W, _H), (_W, None), (None, None)):  # with charts, on the cylinder alone, on a plain image
        tracker = Tracker(width, height=height, chart_beyond_deg=50.0 if height else 90.0, n_init=2)
        for frame in range(8):
            boxes, feats = _scene(frame)
            if frame == 5 and tracker.tracks:  # a detection that looked at part of the panorama only
                seen = np.ones(len(tracker.tracks), dtype=bool)
                tracker.predict(footprint=Footprint(seen, seen))
                tracker.update(boxes, np.full(3, 0.9), feats, footprint=Footprint(seen, seen))
                continue
            tracker.predict()
            tracker.needs_embedding(boxes, limit=1)
            tracker.update(boxes, np.full(3, 0.9), feats)
            tracker.output_tracks()
        if height:
            turn = math.radians(5.0)
            tracker.rotate(np.array([[math.cos(turn), 0.0, math.sin(turn)], [0.0, 1.0, 0.0], [-math.sin(turn), 0.0, math.cos(turn)]]))
            tracker.directions()
            tracker.panorama_boxes()
    return time.perf_counter() - t0


def main() -> None:
    print(f"tracker kernels ready in {compile_kernels():.1f} s")


if __name__ == "__main__":
    main()
