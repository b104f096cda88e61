#!/usr/bin/env python3
"""Tracks beyond the band where nobody is: the meeting clip as filmed, with detection.coverage below and sphere.

    python tools/beyond_band_check.py [--frames 449] [--n-init-views 0,5,8] [--json OUT]

The meeting clip's camera is static at about head height and every person is within the band, so a
track centred outside the band (|pitch| > the band's edge, 40 degrees) is a false one: a ghost of the
floor, the ceiling, a table, or a second track on a real person's legs. For each coverage, with and
without ``detection.rules.enabled`` and for each ``tracker.n_init_views``: the false track-frames per
1,000 frames, the track IDs, and MOTA / IDF1 against the band's own tracks of the same frames (the
paper's detection: what must not get worse). The detector runs once per frame and setting of the
rules; the trackers replay its detections, so the settings are compared on the same boxes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from appliance.camera.sources import open_source
from appliance.config import ApplianceConfig, with_overrides
from appliance.evaluation.metrics import evaluate_sequence, table_row
from appliance.pipeline import Pipeline
from appliance.resources import default_media, shared_dir
from appliance.vision.detections import Detections, StageTimes
from appliance.vision.factory import build_detector


class Replay:
    """A detector that gives back the detections another one found, frame by frame."""

    mode, is_fallback, description = "proposed", False, "replay"

    def __init__(self, frames: list[Detections], tiles_per_frame: int):
        self.frames, self.tiles_per_frame, self.timing, self.k = frames, tiles_per_frame, StageTimes(), 0

    def detect(self, frame: np.ndarray) -> Detections:
        self.k += 1
        return self.frames[self.k - 1]

    def close(self) -> None:
        pass


def track(cfg: ApplianceConfig, images: list[np.ndarray], dets: list[Detections], tiles: int) -> list[list]:
    """Per frame, the published tracks (TrackReport) of a pipeline on the replayed detections."""
    pipe = Pipeline(cfg, detector=Replay(dets, tiles), fps=29.97)
    out = []
    for i, image in enumerate(images):
        out.append(pipe.process(image, i, i / 29.97).tracks)
    pipe.close()
    return out


def mot_rows(frames: list[list]) -> np.ndarray:
    rows = [[i + 1, t.id, *t.box, 1.0] for i, tracks in enumerate(frames) for t in tracks]
    return np.array(rows, dtype=np.float64).reshape(-1, 7)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=449)
    ap.add_argument("--n-init-views", default="0,5,8", help="tracker.n_init_views values (0: n_init)")
    ap.add_argument("--coverages", default="below,sphere")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    clip = default_media()
    if clip is None:
        print("error: the meeting clip is not in ../shared/media", file=sys.stderr)
        return 2
    base = with_overrides(ApplianceConfig(), models_dir=str(shared_dir() / "models"))
    src = open_source(str(clip))
    images = []
    for frame in src:
        images.append(frame.image)
        if len(images) >= args.frames:
            break
    src.close()
    h, w = images[0].shape[:2]
    edge = base.detection.band.pitch_top
    t0 = time.perf_counter()
    band_cfg = with_overrides(base, detection={"coverage": "band"})
    band = build_detector(band_cfg)
    band_dets = [band.detect(im) for im in images]
    reference = mot_rows(track(band_cfg, images, band_dets, band.tiles_per_frame))
    band.close()
    results = []
    print(f"meeting clip as filmed, {len(images)} frames; false: a track centred beyond the band's edge (|pitch| > {edge:g})")
    print(f"{'coverage':8s}{'rules':>7s}{'n_init_views':>14s}{'false per 1000':>16s}{'ids':>5s}{'MOTA':>7s}{'IDF1':>7s}  vs band's tracks")
    for coverage in args.coverages.split(","):
        for rules in (False, True):
            dcfg = with_overrides(base, detection={"coverage": coverage, "rules": {"enabled": rules}})
            det = build_detector(dcfg)
            dets = [det.detect(im) for im in images]
            tiles = det.tiles_per_frame
            det.close()
            for n in (int(v) for v in args.n_init_views.split(",")):
                cfg = with_overrides(dcfg, tracker={"n_init_views": n})
                frames = track(cfg, images, dets, tiles)
                false = sum(abs(t.pitch) > edge for tracks in frames for t in tracks)
                ids = len({t.id for tracks in frames for t in tracks})
                row = table_row(evaluate_sequence("meeting", reference, mot_rows(frames), float(w), len(images)))
                r = {
                    "coverage": coverage,
                    "rules": rules,
                    "n_init_views": n,
                    "false_track_frames": false,
                    "false_per_1000": 1000.0 * false / len(images),
                    "ids": ids,
                    "MOTA": row["MOTA"],
                    "IDF1": row["IDF1"],
                }
                results.append(r)
                print(
                    f"{coverage:8s}{'on' if rules else 'off':>7s}{n:>14d}{r['false_per_1000']:>16.1f}{ids:>5d}{r['MOTA']:>7.1f}{r['IDF1']:>7.1f}"
                )
    print(f"({time.perf_counter() - t0:.0f} s; the band's own tracks: {len(set(reference[:, 1].astype(int)))} ids)")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
