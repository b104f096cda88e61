#!/usr/bin/env python3
"""Calibrate a dual-fisheye camera profile: the same as ``appliance calibrate`` (kept for old scripts).

python tools/calibrate_profile.py --input DUAL.mp4 --profile gear360 --output my-gear360.toml [--frames 10]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from appliance.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["calibrate", *sys.argv[1:]]))
