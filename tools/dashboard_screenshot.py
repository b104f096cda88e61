#!/usr/bin/env python3
"""Start `appliance serve` on a source, open the dashboard in headless Chromium, save a screenshot.

python tools/dashboard_screenshot.py --out out/dashboard.png [--source VIDEO] [--wait 20]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from appliance.devkit import Daemon, chromium_driver
from appliance.resources import PROJECT_ROOT as ROOT


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", default=str(ROOT.parent / "shared" / "media" / "app360_meeting.mp4"))
    p.add_argument("--out", default="out/dashboard.png")
    p.add_argument("--wait", type=float, default=20.0, help="seconds of tracking before the screenshot")
    args = p.parse_args()
    driver = chromium_driver(window=(1500, 820), install=True)
    daemon = Daemon(args.source).start()
    port = daemon.port
    try:
        driver.get(f"http://127.0.0.1:{port}/")
        time.sleep(args.wait)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(args.out)
        print(f"screenshot -> {args.out}")
    finally:
        driver.quit()
        daemon.stop()


if __name__ == "__main__":
    main()
