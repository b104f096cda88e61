#!/usr/bin/env python3
"""People below (and above) the band: recall, precision and cost of each detection.coverage on real footage.

    python tools/coverage_check.py [--frames 45] [--tilt 55] [--pole-rotations K] [--pole-view-size N]

Footage: frames of the shared meeting clip with the sphere turned so that part of the room sits
``--tilt`` degrees below the horizon (and the opposite part as far above): frame i is turned about
the horizontal axis at yaw 45 * (i mod 8), so that every person is below, level or above in some
frames. Reference: the people the band finds in the frame as filmed (upright), carried through the
same turn. A detection matches a reference person when its centre lies within 0.6 of the person's
width of theirs (greedy, nearest first); unmatched detections count against precision (some may be
people the upright band missed). Cost: the detector's median ms per frame, the coverages taking turns
on each frame. "no rules": the same coverage with ``detection.rules.enabled = false``; "no zoom": with
the rules but ``detection.zoom.below_deg = 0`` (no second look at the views' small boxes).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from appliance import geometry
from appliance.camera.stills import sample_frames
from appliance.config import ApplianceConfig, with_overrides
from appliance.resources import default_media, shared_dir
from appliance.rotation import EquirectRotator, pixels_to_vectors, ypr_to_matrix
from appliance.vision.factory import build_detector

COVERAGES = ("band", "below", "sphere")
#: each coverage beyond the band also without detection.rules, and with them but without the second look at small
#: boxes (detection.zoom.below_deg = 0): the effect of each, measured in the same run
VARIANTS = {
    "band": {"coverage": "band"},
    "below, no rules": {"coverage": "below", "rules": {"enabled": False}},
    "below, no zoom": {"coverage": "below", "zoom": {"below_deg": 0.0}},
    "below": {"coverage": "below"},
    "sphere, no rules": {"coverage": "sphere", "rules": {"enabled": False}},
    "sphere, no zoom": {"coverage": "sphere", "zoom": {"below_deg": 0.0}},
    "sphere": {"coverage": "sphere"},
}


def centres_and_widths(boxes: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) unit directions of the boxes' centres and (N,) their angular widths (degrees, on the sphere)."""
    cx = np.mod(boxes[:, 0] + boxes[:, 2] / 2, w)
    cy = boxes[:, 1] + boxes[:, 3] / 2
    _, pitch = geometry.pixel_to_angles(cx, cy, w, h)
    widths = boxes[:, 2] / w * 360.0 * np.cos(np.radians(pitch))
    return pixels_to_vectors(cx, cy, w, h).reshape(-1, 3), widths


def match(ref: np.ndarray, ref_w: np.ndarray, det: np.ndarray) -> tuple[set[int], set[int]]:
    """(reference people, detections) matched, each at most once, nearest first: indices into ref (N, 3), det (M, 3)."""
    if not len(ref) or not len(det):
        return set(), set()
    ang = np.degrees(np.arccos(np.clip(ref @ det.T, -1.0, 1.0)))
    pairs = sorted((ang[i, j], i, j) for i in range(len(ref)) for j in range(len(det)) if ang[i, j] < 0.6 * ref_w[i])
    used_r, used_d = set(), set()
    for _, i, j in pairs:
        if i not in used_r and j not in used_d:
            used_r.add(i)
            used_d.add(j)
    return used_r, used_d


def place(pitch_deg: float) -> str:
    return "below" if pitch_deg < -40 else ("above" if pitch_deg > 40 else "level")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=45)
    ap.add_argument("--tilt", type=float, default=55.0)
    ap.add_argument(
        "--pole-rotations", type=int, default=None, help="detection.views.pole_rotations for below and sphere (default: the config's)"
    )
    ap.add_argument(
        "--pole-view-size", type=int, default=None, help="detection.views.pole_size for below and sphere (default: the config's)"
    )
    args = ap.parse_args()
    clip = default_media()
    if clip is None:
        print("error: the meeting clip is not in ../shared/media", file=sys.stderr)
        return 2
    models = shared_dir() / "models"
    base = with_overrides(ApplianceConfig(), models_dir=str(models))
    poles: dict = {"pole_rotations": args.pole_rotations} if args.pole_rotations else {}
    if args.pole_view_size is not None:
        poles["pole_size"] = args.pole_view_size
    detectors = {c: build_detector(with_overrides(base, detection={**v, "views": poles})) for c, v in VARIANTS.items()}
    rotator = EquirectRotator(cache_size=8)
    places = ("below", "level", "above")
    # per coverage and place: [reference people found, reference people, detections matched, detections]
    tally = {c: {p: [0, 0, 0, 0] for p in places} for c in VARIANTS}
    ms: dict[str, list[float]] = {c: [] for c in VARIANTS}
    for i, frame in enumerate(sample_frames(clip, args.frames)):
        h, w = frame.shape[:2]
        yaw = 45.0 * (i % 8)
        R = ypr_to_matrix(yaw, 0.0, 0.0) @ ypr_to_matrix(0.0, -args.tilt, 0.0) @ ypr_to_matrix(yaw, 0.0, 0.0).T
        turned = rotator.apply(frame, R)
        ref = detectors["band"].detect(frame)
        ref_dirs, ref_w = centres_and_widths(ref.boxes, w, h)
        ref_dirs = ref_dirs @ R.T  # content at v appears at R v
        ref_place = [place(v) for v in np.degrees(np.arcsin(np.clip(ref_dirs[:, 1], -1, 1)))]
        order = list(VARIANTS) if i % 2 == 0 else list(reversed(VARIANTS))
        for c in order:
            t = time.perf_counter()
            d = detectors[c].detect(turned)
            ms[c].append((time.perf_counter() - t) * 1e3)
            # where a view found the box, its centre on the sphere (near a pole the panorama box is a hull around it)
            det_dirs = d.sphere.centres if d.sphere is not None else centres_and_widths(d.boxes, w, h)[0]
            det_place = [place(v) for v in np.degrees(np.arcsin(np.clip(det_dirs[:, 1], -1, 1)))]
            got_r, got_d = match(ref_dirs, ref_w, det_dirs)
            for j, p in enumerate(ref_place):
                tally[c][p][0] += j in got_r
                tally[c][p][1] += 1
            for j, p in enumerate(det_place):
                tally[c][p][2] += j in got_d
                tally[c][p][3] += 1
    counts = {p: tally["band"][p][1] for p in places}
    print(f"meeting clip, {args.frames} frames, the sphere turned {args.tilt:g} deg; reference people (the upright band's): {counts}")
    print("recall / precision by where the person (the detection) lies: below pitch -40, level, above +40")
    print(f"{'coverage':18s}" + "".join(f"{p:>14s}" for p in places) + f"{'det ms':>9s}{'vs band':>9s}")
    band_ms = statistics.median(ms["band"])
    for c in VARIANTS:
        cells = "".join(f"{t[0] / max(1, t[1]):7.2f} /{t[2] / max(1, t[3]):5.2f}" for t in (tally[c][p] for p in places))
        med = statistics.median(ms[c])
        print(f"{c:18s}{cells}{med:9.1f}{med / band_ms:8.2f}x")
    print("(level people lie across the turn's axis: the turn rolls them over by up to the tilt, as a tilted camera would)")
    print("counts, people found / people and detections matched / detections:")
    for c in VARIANTS:
        print(f"  {c:18s}" + "".join(f"{p}: {t[0]}/{t[1]}, {t[2]}/{t[3]}   " for p, t in ((p, tally[c][p]) for p in places)))
    for c, d in detectors.items():
        if getattr(d, "zoom", None) is not None:
            print(
                f"{c}: {d.zoomed / args.frames:.2f} zoomed views per frame (small boxes looked at again), {d.rejected['zoom']} view boxes dropped"
            )
    for d in detectors.values():
        d.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
