"""Record a clip with `appliance record`, replay it with `appliance track --source run.mcap`, compare with the live run.

    python tools/replay_check.py [--source CLIP] [--frames 100] [--pictures jpeg:90,jpeg:100,png]

The live run is `appliance track` on the clip itself; each recording keeps every frame. For each
picture format: the file's size, and MOTA / IDF1 of the replay's tracks against the live run's
(appliance.evaluation.metrics), and whether the rows are byte for byte the same.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
from pathlib import Path

from appliance.cli import main
from appliance.evaluation.metrics import evaluate
from appliance.resources import default_media


def _quiet(argv: list[str]) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        if main(argv) != 0:
            raise SystemExit(f"failed: appliance {' '.join(argv)}")


def run(source: str, frames: int, pictures: list[str], config: str | None) -> list[dict]:
    cfg = ["--config", config] if config else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        live = d / "live.txt"
        _quiet(["track", *cfg, "--source", source, "--output", str(live), "--max-frames", str(frames)])
        for spec in pictures:
            fmt, _, quality = spec.partition(":")
            rec, replay = d / f"{fmt}{quality}.mcap", d / f"{fmt}{quality}.txt"
            extra = ["--image-format", fmt] + (["--jpeg-quality", quality] if quality else [])
            _quiet(["record", *cfg, "--source", source, "--output", str(rec), "--max-frames", str(frames), "--image-hz", "0", *extra])
            _quiet(["track", *cfg, "--source", str(rec), "--output", str(replay)])
            m = evaluate([("replay", live, replay)])["Total"]
            rows.append(
                {
                    "pictures": spec,
                    "MB": rec.stat().st_size / 1e6,
                    "MOTA": m["MOTA"],
                    "IDF1": m["IDF1"],
                    "FN": m["FN"],
                    "FP": m["FP"],
                    "identical": replay.read_bytes() == live.read_bytes(),
                }
            )
    return rows


def main_check() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", default=None, help="the clip (default: the meeting clip)")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--pictures", default="jpeg:90,jpeg:100,png", help="FORMAT[:QUALITY],...")
    p.add_argument("--config")
    a = p.parse_args()
    source = a.source or default_media()
    if source is None:
        raise SystemExit("no clip: pass --source (the meeting clip is not here)")
    rows = run(str(source), a.frames, a.pictures.split(","), a.config)
    print(f"{a.frames} frames of {source}, every frame recorded; the replay's tracks against the live run's")
    print(f"{'pictures':<10} {'MB':>7} {'MOTA':>6} {'IDF1':>6} {'FN':>4} {'FP':>4}  identical")
    for r in rows:
        print(f"{r['pictures']:<10} {r['MB']:7.1f} {r['MOTA']:6.1f} {r['IDF1']:6.1f} {r['FN']:4d} {r['FP']:4d}  {r['identical']}")


if __name__ == "__main__":
    main_check()
