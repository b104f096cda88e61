#!/usr/bin/env python3
"""Where people stand, measured on footage of known geometry: the distance error at 1, 2, 4 and 8 m.

    python tools/ground_check.py [--heights 4,1] [--frames 60] [--edge-noise-deg 0.6] [--json]

Footage: ``camera.synthetic.OverheadScene`` with a camera 4 m above the floor (a mast, a ceiling) and
1 m above it (a ground robot), and eight people standing still: one at each of 1, 2, 4 and 8 m with their
feet visible, and one at each distance with everything below 0.9 m hidden (as behind a table). The
people are red cylinders (1.7 m tall, 0.5 m wide) found by the test suite's stand-in model, so this
measures the geometry (boxes to directions, directions to the floor, the floor filter), not a model. The
stand-in finds each cylinder exactly, so each box's top and bottom edge is moved by Gaussian noise of
``--edge-noise-deg`` (0.6 degrees, what ``ground.edge_std_deg`` assumes of a real detector; 0: none), seeded.
Per person and frame after the first ten: the distance between the published position (``ground``, the
camera frame) and the truth. The predicted one-sigma error (``uncertainty_m``) is printed beside it: at
the horizon a foot point's error grows with the square of the distance.
"""

from __future__ import annotations

import argparse
import json
import sys

from appliance.devkit.floor_scene import floor_position_errors


def f(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f} m"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--heights", default="4,1", help="camera heights in metres, comma-separated")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--edge-noise-deg", type=float, default=0.6, help="noise on each box edge, degrees (0: none)")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args()
    rows = [r for hm in args.heights.split(",") for r in floor_position_errors(float(hm), args.frames, args.edge_noise_deg)]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| camera height | distance | feet | frames | median error | p95 error | predicted sigma | from |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['height_m']:g} m | {r['distance_m']:g} m | {r['feet']} | {r['frames']} | {f(r['median_m'])} | {f(r['p95_m'])} |"
            f" {f(r['predicted_sigma_m'])} | {r['source']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
