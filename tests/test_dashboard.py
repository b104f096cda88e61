"""The dashboard in a real headless Chromium (Debian's chromium and chromedriver, through selenium)."""

import os
import shutil
import socket
import statistics
import subprocess
import threading
import time
from pathlib import Path

import pytest
from service_helpers import fast_service, synthetic_factory, wait_for

from appliance.service.api import create_app

ROOT = Path(__file__).resolve().parent.parent


def ensure_browser() -> tuple[str, str]:
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        r = subprocess.run(["bash", str(ROOT / "tools" / "install_browser.sh")], capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            reason = f"no browser: chromium could not be installed ({r.stderr.strip()[-300:]})"
            if os.environ.get("CI", "").lower() == "true":
                pytest.fail(f"under CI the browser must be available: {reason}")
            pytest.skip(reason)
    return shutil.which("chromium"), shutil.which("chromedriver")


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as DriverService

    chromium, chromedriver = ensure_browser()
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1400,900",
    ):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=DriverService(executable_path=chromedriver), options=opts)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


class ServerThread:
    """uvicorn serving the API over a fast service, on a fixed port so a restart is the same address."""

    def __init__(self, port: int, token: str = "", factory=None, min_tracks: int = 2):
        import uvicorn

        self.service = fast_service(factory=factory or synthetic_factory(fps=15.0))
        self.min_tracks = min_tracks
        app = create_app(self.service, token)
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def start(self):
        self.thread.start()
        assert wait_for(lambda: self.server.started, timeout=15)
        assert wait_for(
            lambda: self.service.published is not None and len(self.service.published.result.tracks) >= self.min_tracks, timeout=20
        )
        return self

    def stop(self):
        self.server.should_exit = True
        self.thread.join(15)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rows(driver):
    """{track id: bearing} as the page lists them (read in one script: the table is redrawn on every update)."""
    pairs = driver.execute_script(
        "return [...document.querySelectorAll('#tracks tr')].map(r => [r.dataset.id, r.querySelector('.bearing').textContent]);"
    )
    return {int(i): float(b.rstrip("°")) for i, b in pairs}


def test_dashboard_shows_follows_and_survives_a_restart(browser, tmp_path):
    port = free_port()
    srv = ServerThread(port).start()
    try:
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=15)
        assert wait_for(lambda: len(rows(browser)) >= 2, timeout=15), "no tracks listed"
        # the page lists the tracks the API reports
        api_ids = {t.id for t in srv.service.published.result.tracks}
        assert wait_for(lambda: set(rows(browser)) & api_ids, timeout=5)
        # it follows them: bearings change as the figures walk
        first = rows(browser)
        assert wait_for(lambda: any(abs(rows(browser).get(i, b) - b) > 1.0 for i, b in first.items()), timeout=10)

        # the canvas has boxes drawn, the stats are filled in, the panorama loaded
        # (the boxes are drawn once their picture has loaded)
        def painted() -> int:
            return browser.execute_script(
                "const c = document.getElementById('overlay'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
                "let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;"
            )

        assert wait_for(lambda: painted() > 100, timeout=10), f"{painted()} pixels painted"
        assert wait_for(
            lambda: (
                browser.execute_script("return document.querySelector('#stats dd[data-key=processed_fps]')?.textContent") not in (None, "–")
            ),
            timeout=5,
        )
        assert browser.execute_script("return document.getElementById('panorama').naturalWidth") > 0
        # a thumbnail per track, and a follow view of the one clicked
        assert wait_for(
            lambda: (
                browser.execute_script(
                    "return [...document.querySelectorAll('img.thumb')].filter(i => i.complete && i.naturalWidth === 64).length"
                )
                >= 1
            ),
            timeout=10,
        )
        browser.execute_script("document.querySelector('#tracks tr[data-id]').click()")
        assert wait_for(lambda: browser.execute_script("return document.getElementById('follow').naturalWidth") == 320, timeout=10)
        assert not browser.execute_script("return document.getElementById('follow-card').hidden")
        browser.save_screenshot(str(tmp_path / "dashboard.png"))
        out_dir = os.environ.get("APPLIANCE_TEST_ARTIFACTS")
        if out_dir:
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            browser.save_screenshot(str(Path(out_dir) / "dashboard.png"))
    finally:
        srv.stop()
    # the server goes away: the page says so
    assert wait_for(lambda: browser.find_element("id", "connection").text != "live", timeout=10)
    # and comes back: the page reconnects by itself and shows tracks again
    srv2 = ServerThread(port).start()
    try:
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=20)
        new_ids = {t.id for t in srv2.service.published.result.tracks}
        assert wait_for(lambda: set(rows(browser)) & new_ids, timeout=10)
    finally:
        srv2.stop()


def test_dashboard_works_with_a_token(browser):
    """The page and its scripts are public; the data comes with the token the page was opened with."""
    from urllib.parse import quote

    port, token = free_port(), "t/k+n= 🔑"
    srv = ServerThread(port, token=token).start()
    try:
        browser.get(f"http://127.0.0.1:{port}/?token={quote(token, safe='')}")
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=15)
        assert wait_for(lambda: len(rows(browser)) >= 2, timeout=15), "no tracks listed with a token"
        assert wait_for(lambda: browser.execute_script("return document.getElementById('panorama').naturalWidth") > 0, timeout=10)
        assert wait_for(lambda: "live frame" in browser.find_element("id", "staleness").text, timeout=10)
    finally:
        srv.stop()


class OtherOrigin:
    """A page served from another origin (another port) that tries to read the appliance's WebSocket."""

    def __init__(self, target_port: int):
        import http.server

        page = (
            "<!doctype html><title>elsewhere</title><script>"
            f"window.got = []; window.closed = null; const ws = new WebSocket('ws://127.0.0.1:{target_port}/ws/tracks');"
            "ws.onmessage = (e) => window.got.push(e.data.length); ws.onclose = (e) => { window.closed = e.code; };"
            "</script>"
        ).encode()

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.end_headers()
                self.wfile.write(page)

            def log_message(self, *args):
                pass

        self.port = free_port()
        self.httpd = http.server.HTTPServer(("127.0.0.1", self.port), Handler)
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def stop(self):
        self.httpd.shutdown()


def test_a_page_of_another_origin_cannot_read_the_tracks(browser):
    port = free_port()
    srv = ServerThread(port).start()
    other = OtherOrigin(port)
    try:
        browser.get(f"http://127.0.0.1:{other.port}/")
        assert wait_for(lambda: browser.execute_script("return window.closed") is not None, timeout=10)
        assert browser.execute_script("return window.got.length") == 0  # not one update read
        # the appliance's own page on its own origin still reads them
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: len(rows(browser)) >= 2, timeout=15)
    finally:
        other.stop()
        srv.stop()


def test_dashboard_draws_a_box_around_the_nadir_and_one_across_the_seam(browser):
    """A person under the camera has a hull spanning every yaw: a dashed strip with their centre marked; a person on
    the seam is drawn on both edges. Drawn from tracks set in the page (the same code the WebSocket feeds)."""
    port = free_port()
    srv = ServerThread(port).start()
    try:
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=15)
        alpha = browser.execute_script(
            """
            refreshPanorama = () => {};  // the picture stays: only these boxes are drawn
            shown.seq = -1;
            shown.msg = {seq: -1, size: [1280, 640], tracks: [
              {id: 1, box: [0, 560, 1280, 80], yaw: 90, pitch: -85, height_deg: 10, age: 1, last_seen: 0},
              {id: 2, box: [1250, 300, 60, 100], yaw: 179, pitch: -10, height_deg: 20, age: 1, last_seen: 0},
            ]};
            drawOverlay();
            const c = document.getElementById('overlay'), ctx = c.getContext('2d');
            const sx = c.width / 1280, sy = c.height / 640;
            const at = (x, y) => ctx.getImageData(Math.round(x * sx), Math.round(y * sy), 1, 1).data[3];
            const strip = []; for (let x = 0; x < 1280; x += 2) strip.push(at(x, 560) > 0 ? 1 : 0);
            return {
              centre: at((90 + 180) / 360 * 1280, (90 + 85) / 180 * 640),
              dashed: strip.filter((v, i) => i > 0 && v !== strip[i - 1]).length,
              // outlines: the copy on the left edge ends at x = 30, the one on the right starts at 1250
              left_edge: Math.max(...[28, 29, 30, 31, 32].map((x) => at(x, 350))),
              right_edge: Math.max(...[1248, 1249, 1250, 1251, 1252].map((x) => at(x, 350))),
              middle: at(640, 350),
            };
            """
        )
        assert alpha["centre"] > 0  # the marker at the person's yaw and pitch
        assert alpha["dashed"] > 20  # the strip's top edge runs dashed across the whole width
        assert alpha["left_edge"] > 0 and alpha["right_edge"] > 0 and alpha["middle"] == 0
    finally:
        srv.stop()


FAST_WALKER_DPS = 90.0  # a quarter turn a second: a picture 0.3 s older than its boxes would put them 27 degrees off


def fast_walker_factory():
    """The synthetic scene with one person in pure red walking fast around the camera."""
    from appliance.camera.synthetic import SyntheticSource, Walker

    def factory():
        src = SyntheticSource(width=640, height=320, fps=15.0, paced=True)
        src.walkers = [Walker(0.0, FAST_WALKER_DPS, 0.0, 40.0, (0, 0, 255))]
        return src

    factory.uri = "synthetic"
    return factory


# In the page: the person in the picture shown (the circular mean of its red pixels' columns) and the box drawn over
# it (the circular mean of the overlay's columns along the person's middle row, which cross only the box's two sides),
# both as degrees of yaw; read in one script, so both are of the same moment.
MEASURE_JS = """
const img = document.getElementById('panorama'), c = document.getElementById('overlay');
if (!img.naturalWidth || !c.width) return null;
const W = c.width, H = c.height, row = Math.round(H / 2);
const t = document.createElement('canvas'); t.width = W; t.height = H;
const tx = t.getContext('2d'); tx.drawImage(img, 0, 0, W, H);
const pic = tx.getImageData(0, row - 3, W, 7).data, over = c.getContext('2d').getImageData(0, row, W, 1).data;
const mean = (cols) => {
  if (!cols.length) return null;
  let s = 0, k = 0;
  for (const x of cols) { const a = 2 * Math.PI * (x + 0.5) / W; s += Math.sin(a); k += Math.cos(a); }
  return (Math.atan2(s, k) * 180 / Math.PI + 360) % 360;
};
const red = [], drawn = [];
for (let y = 0; y < 7; y++) for (let x = 0; x < W; x++) {
  const i = 4 * (y * W + x);
  if (pic[i] > 170 && pic[i + 1] < 90 && pic[i + 2] < 90) red.push(x);
}
for (let x = 0; x < W; x++) if (over[4 * x + 3] > 0) drawn.push(x);
return {person: mean(red), box: mean(drawn), sides: drawn.length, seq: Number(img.dataset.seq), drawn_seq: Number(c.dataset.seq)};
"""


def test_the_boxes_drawn_sit_on_the_person_in_the_picture_shown(browser):
    """A person walking a quarter turn a second: the box drawn over the panorama is where the person is in the
    picture the page shows, not where they are in the newest message (the picture is always a little older)."""
    port = free_port()
    srv = ServerThread(port, factory=fast_walker_factory(), min_tracks=1).start()
    try:
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=15)
        offsets, matched = [], 0
        end = time.monotonic() + 30
        while len(offsets) < 25 and time.monotonic() < end:
            m = browser.execute_script(MEASURE_JS)
            if m and m["person"] is not None and m["box"] is not None and m["sides"] >= 2:
                offsets.append(abs((m["box"] - m["person"] + 180.0) % 360.0 - 180.0))
                matched += m["seq"] == m["drawn_seq"]
            time.sleep(0.17)
        assert len(offsets) >= 15, f"only {len(offsets)} measurements with a person and a box"
        median = statistics.median(offsets)
        assert median < 2.0, f"boxes {median:.1f} degrees off the person (median of {len(offsets)}; all {sorted(offsets)})"
        assert matched >= 0.8 * len(offsets), f"the drawn update was the picture's in only {matched} of {len(offsets)}"
    finally:
        srv.stop()
