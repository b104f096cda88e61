#!/usr/bin/env python3
"""Start `appliance serve` on a source, open the dashboard in headless Chromium, save a screenshot.

python tools/dashboard_screenshot.py --out out/dashboard.png [--source VIDEO] [--wait 20]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import time
from pathlib import Path

from appliance.devkit import Daemon
from appliance.resources import PROJECT_ROOT as ROOT


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--source", default=str(ROOT.parent / "shared" / "media" / "app360_meeting.mp4"))
    p.add_argument("--out", default="out/dashboard.png")
    p.add_argument("--wait", type=float, default=20.0, help="seconds of tracking before the screenshot")
    args = p.parse_args()
    subprocess.run(["bash", str(ROOT / "tools" / "install_browser.sh")], check=True)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    daemon = Daemon(args.source).start()
    port = daemon.port
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1500,820",
    ):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(executable_path=shutil.which("chromedriver")), options=opts)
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
