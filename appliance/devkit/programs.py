"""The programs the harness drives that are not Python packages: Debian's ffmpeg, Mosquitto, Chromium and its
driver. Each is found on the PATH; ``install=True`` runs the project's ``tools/install_*.sh`` where it is missing (what
the tests do; a tool says how to install it instead). What cannot be found is a HarnessError with the reason."""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Callable
from typing import Any

from appliance.resources import PROJECT_ROOT as ROOT

from .process import HarnessError

#: headless Chromium as the dashboard's test and the tools drive it: no GPU, no sandbox (root in a container), nothing
#: fetched in the background that would load the machine or reach the network
CHROMIUM_FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def installed_program(find: Callable[[], str | None], script: str, what: str, install: bool) -> str:
    """``find()``'s path; where it gives none and ``install``, after running ``tools/<script>`` once more."""
    found = find()
    if found is None and install:
        r = subprocess.run(["bash", str(ROOT / "tools" / script)], capture_output=True, text=True, timeout=900)
        found = find()
        if r.returncode != 0 or found is None:
            raise HarnessError(f"no {what}: it could not be installed ({r.stderr.strip()[-300:]})")
    if found is None:
        raise HarnessError(f"no {what}: run tools/{script} (as root)")
    return found


def ffmpeg_binary(install: bool = False) -> str:
    """The ffmpeg program (Debian's, with its H.264 encoder and SRT/RTSP muxers)."""
    return installed_program(lambda: shutil.which("ffmpeg"), "install_ffmpeg.sh", "ffmpeg", install)


def mosquitto_binary(install: bool = False) -> str:
    """The mosquitto program (Debian's puts it in /usr/sbin, off a user's PATH)."""

    def find() -> str | None:
        return shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if os.path.exists("/usr/sbin/mosquitto") else None)

    return installed_program(find, "install_mosquitto.sh", "MQTT broker (mosquitto)", install)


def chromium_binaries(install: bool = False) -> tuple[str, str]:
    """Chromium and its chromedriver, which come together (tools/install_browser.sh)."""

    def find() -> str | None:
        return shutil.which("chromium") if shutil.which("chromedriver") else None

    chromium = installed_program(find, "install_browser.sh", "browser (chromium and chromedriver)", install)
    return chromium, str(shutil.which("chromedriver"))


def chromium_driver(window: tuple[int, int] = (1400, 900), install: bool = False) -> Any:
    """A selenium driver of headless Chromium (CHROMIUM_FLAGS) with a window of ``window`` pixels; the caller quits it."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as DriverService

    chromium, chromedriver = chromium_binaries(install)
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in (*CHROMIUM_FLAGS, f"--window-size={window[0]},{window[1]}"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=DriverService(executable_path=chromedriver), options=opts)
    driver.set_page_load_timeout(30)
    return driver
