"""The dashboard in a real headless Chromium (Debian's chromium and chromedriver, through selenium)."""

import json
import os
import re
import statistics
import threading
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import unavailable
from service_helpers import fast_config, fast_service, synthetic_factory, wait_for

from appliance.config import with_overrides
from appliance.devkit import HarnessError, chromium_driver, free_port
from appliance.service.api import create_app


@pytest.fixture(scope="module")
def browser():
    try:
        driver = chromium_driver(install=True)
    except HarnessError as exc:
        unavailable("the browser", str(exc))
    yield driver
    driver.quit()


class ServerThread:
    """uvicorn serving the API over a fast service, on a fixed port so a restart is the same address."""

    def __init__(self, port: int, token: str = "", factory=None, min_tracks: int = 2, cfg=None):
        import uvicorn

        self.service = fast_service(cfg, factory=factory or synthetic_factory(fps=15.0))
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


# -- places: zones, tripwires, the floor view, privacy masks --------------------------------------------------
class HeldScene:
    """The synthetic scene, paused on demand: while ``hold`` is set no frame comes, so the last update stays the
    published one (GET /tracks and the page's newest message are then the same frame)."""

    def __init__(self):
        self.hold = threading.Event()

    def factory(self):
        from appliance.camera.synthetic import SyntheticSource

        hold = self.hold

        class Held(SyntheticSource):
            def __iter__(self):
                for frame in super().__iter__():
                    while hold.is_set():
                        time.sleep(0.02)
                    yield frame

        return Held(width=640, height=320, fps=15.0, paced=True)

    factory.uri = "synthetic"


def places_config():
    """The lens 2 m up; a world sector across the seam, a floor zone, a bearing tripwire and a floor one."""
    cfg = fast_config(mount={"height_m": 2.0})
    return with_overrides(
        cfg,
        zones=[
            {"name": "door", "yaw_deg": [150.0, -150.0]},
            {"name": "desk", "polygon_m": [[1.0, 1.0], [4.0, 1.0], [4.0, 4.0], [1.0, 4.0]], "frame": "camera"},
        ],
        tripwires=[{"name": "aisle", "yaw_deg": 90.0}, {"name": "line", "from_m": [0.0, -3.0], "to_m": [5.0, -3.0]}],
    )


def get_json(port: int, path: str) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5) as r:
        return json.loads(r.read())


def script_errors(driver) -> list[str]:
    """The page's own errors from the browser's console (failed image loads of a lost track are not the page's)."""
    try:
        entries = driver.get_log("browser")
    except Exception:  # a driver without the log endpoint: nothing to read
        return []
    return [e["message"] for e in entries if e.get("level") == "SEVERE" and e.get("source") != "network"]


def panorama_x(yaw: float, width: int) -> float:
    return ((yaw + 180.0) % 360.0) / 360.0 * width


# In the page: the floor view's record of what it drew, and each track's dot colour beside the canvas's pixels
# around where the test expects the dot (the colours read from a 1-pixel canvas filled as the page fills a dot).
FLOOR_JS = """
const c = document.getElementById('floor'), ctx = c.getContext('2d');
const probe = document.createElement('canvas'); probe.width = probe.height = 1;
const px = probe.getContext('2d');
const colour = (id) => { px.clearRect(0, 0, 1, 1); px.fillStyle = colorFor(id); px.fillRect(0, 0, 1, 1); return [...px.getImageData(0, 0, 1, 1).data]; };
const at = (x, y) => [...ctx.getImageData(Math.round(x) - 2, Math.round(y) - 2, 5, 5).data];
return {data: {...c.dataset}, width: c.width, height: c.height,
        colours: Object.fromEntries(arguments[0].map(([id, x, y]) => [id, colour(id)])),
        pixels: Object.fromEntries(arguments[0].map(([id, x, y]) => [id, at(x, y)]))};
"""


def floor_dots(data: dict) -> dict[int, tuple[float, float]]:
    out = {}
    for item in data.get("dots", "").split():
        tid, xy = item.split(":")
        x, y = xy.split(",")
        out[int(tid)] = (float(x), float(y))
    return out


def test_floor_view_and_zones_show_where_people_and_places_are(browser):
    """With the lens height and zones configured: one dot per placed person on the floor view at the pixel their
    metres in GET /tracks give (forward up, left to the left), the world sector across the seam tinted on both
    edges of the panorama at its bearing, its count in the zone table, and zone events in the event list."""
    scene = HeldScene()
    port = free_port()
    srv = ServerThread(port, factory=scene.factory, cfg=places_config()).start()
    try:
        script_errors(browser)  # drop what earlier pages logged
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=15)
        assert wait_for(lambda: sum(t["ground"] is not None for t in get_json(port, "/tracks")["tracks"]) >= 2, timeout=20)
        # people walk into the zones within seconds: the event list says so
        assert wait_for(
            lambda: browser.execute_script("return document.querySelectorAll('#events li[data-type=zone_enter]').length") > 0,
            timeout=20,
        ), "no zone_enter in the event list"
        assert re.search(r"#\d+ entered (door|desk)", browser.find_element("id", "events").text)

        last = {"seq": None}

        def settled() -> bool:  # the published update no longer changes
            seq = srv.service.published.seq
            same = seq == last["seq"]
            last["seq"] = seq
            return same

        # held on a frame with at least two people placed (one may be between detections without a position)
        for _ in range(10):
            scene.hold.set()
            assert wait_for(settled, timeout=5, step=0.4)
            body = get_json(port, "/tracks")
            placed = [t for t in body["tracks"] if t["ground"] is not None]
            if len(placed) >= 2:
                break
            scene.hold.clear()
            time.sleep(0.7)
        assert len(placed) >= 2, f"only {len(placed)} people placed"
        zones = get_json(port, "/zones")
        seq = body["seq"]
        assert wait_for(lambda: browser.execute_script("return document.getElementById('floor').dataset.seq") == str(seq), timeout=5)
        assert wait_for(lambda: browser.execute_script("return document.getElementById('overlay').dataset.seq") == str(seq), timeout=5)

        # -- the floor view: where the metres put each dot, and the dot's colour there
        data = browser.execute_script("return {...document.getElementById('floor').dataset}")
        scale, cx, cy = float(data["scale"]), float(data["cx"]), float(data["cy"])
        expected = {t["id"]: (cx - t["ground"]["y_m"] * scale, cy - t["ground"]["x_m"] * scale) for t in placed}
        floor = browser.execute_script(FLOOR_JS, [[i, x, y] for i, (x, y) in expected.items()])
        assert (cx, cy) == (floor["width"] / 2, floor["height"] / 2)  # the camera at the centre
        drawn = floor_dots(floor["data"])
        assert set(drawn) == set(expected), f"dots {sorted(drawn)} for the placed tracks {sorted(expected)}"
        for tid, (x, y) in expected.items():
            assert 0 <= x < floor["width"] and 0 <= y < floor["height"], f"#{tid} off the floor view at {x:.0f},{y:.0f}"
            dx, dy = drawn[tid][0] - x, drawn[tid][1] - y
            assert abs(dx) <= 1.5 and abs(dy) <= 1.5, f"#{tid} drawn {dx:+.1f},{dy:+.1f} px from its position"
            want, block = floor["colours"][str(tid)], floor["pixels"][str(tid)]
            near = min(sum(abs(block[k + j] - want[j]) for j in range(3)) for k in range(0, len(block), 4))
            assert near <= 30, f"no dot of #{tid}'s colour at {x:.0f},{y:.0f} (nearest colour off by {near})"
        assert browser.find_element("id", "floor-note").is_displayed() is False

        # -- the panorama: the door sector [150, -150] (world) where the camera's heading puts it, on both edges
        head = body["camera"]["yaw"]
        row = browser.execute_script(
            "const c = document.getElementById('overlay'), y = Math.round(c.height * 0.25);"
            "return {w: c.width, alpha: [...c.getContext('2d').getImageData(0, y, c.width, 1).data].filter((v, i) => i % 4 === 3)};"
        )
        w, alpha = row["w"], row["alpha"]
        x_from, x_to = panorama_x(150.0 - head, w), panorama_x(-150.0 - head, w)
        right = next(x for x in range(int(panorama_x(120.0 - head, w)), w) if alpha[x] > 0)
        left = next(x for x in range(int(panorama_x(-120.0 - head, w)), -1, -1) if alpha[x] > 0)
        assert abs(right - x_from) <= 2, f"the sector starts at x {right}, expected {x_from:.1f} (heading {head:.1f})"
        assert abs(left - x_to) <= 2, f"the sector ends at x {left}, expected {x_to:.1f}"
        assert alpha[w - 3] > 0 and alpha[2] > 0  # tinted up to both edges
        assert alpha[int(panorama_x(-60.0 - head, w))] == 0  # and nowhere else on that row
        # the bearing tripwire at 90: a dashed line, painted within a few rows below
        x_wire = int(panorama_x(90.0 - head, w))
        wire = browser.execute_script(
            "const c = document.getElementById('overlay'), y = Math.round(c.height * 0.25);"
            f"return Math.max(...[...c.getContext('2d').getImageData({x_wire} - 1, y, 3, 12).data].filter((v, i) => i % 4 === 3));"
        )
        assert wire > 0, "no tripwire line at its bearing"
        # the zone table: the counts GET /zones gives
        door = next(z for z in zones["zones"] if z["name"] == "door")
        assert wait_for(
            lambda: (
                browser.execute_script("return document.querySelector('#places tr[data-zone=door] .count')?.textContent")
                == str(door["count"])
            ),
            timeout=5,
        )
        assert script_errors(browser) == []
    finally:
        scene.hold.clear()
        srv.stop()


def test_floor_view_says_how_to_get_positions_without_a_mount_height(browser):
    port = free_port()
    srv = ServerThread(port).start()
    try:
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: len(rows(browser)) >= 2, timeout=15)
        note = browser.find_element("id", "floor-note")
        assert wait_for(lambda: note.is_displayed() and "mount.height_m" in note.text, timeout=5), note.text
        assert browser.execute_script("return document.getElementById('floor').dataset.dots") == ""
        assert not browser.find_element("id", "places-card").is_displayed()  # no zones configured: no table
        assert script_errors(browser) == []
    finally:
        srv.stop()


# In the page: fraction of painted pixels (alpha > 0) in a block of the overlay, at panorama coordinates of a
# 1280 x 640 picture.
PAINTED_JS = """
window.painted = (x, y, w, h) => {
  const c = document.getElementById('overlay'), sx = c.width / 1280, sy = c.height / 640;
  const d = c.getContext('2d').getImageData(Math.round(x * sx), Math.round(y * sy), Math.max(1, Math.round(w * sx)), Math.max(1, Math.round(h * sy))).data;
  let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n / (d.length / 4);
};
refreshPanorama = () => {};  // the picture stays: only what is set here is drawn
pollPlaces = async () => {};  // and the zones set here stay
onUpdate = () => {};  // and the plot around the camera keeps the message set here
"""


def test_world_zones_follow_the_heading_and_masks_are_drawn_where_sent(browser):
    """Drawn from messages set in the page (the code the WebSocket and GET /zones feed): a world sector moves across
    the panorama against the camera's heading, a camera one stays; a masked sector is hatched on both edges across the
    seam, within its pitch; a whole-picture mask covers everything; the plot around the camera shows both; a world floor
    zone turns on the floor view with the heading."""
    port = free_port()
    srv = ServerThread(port).start()
    try:
        browser.get(f"http://127.0.0.1:{port}/")
        assert wait_for(lambda: browser.find_element("id", "connection").text == "live", timeout=15)
        assert wait_for(lambda: browser.execute_script("return document.getElementById('panorama').naturalWidth") > 0, timeout=10)
        browser.execute_script(PAINTED_JS)
        time.sleep(1.5)  # a snapshot, poll or update already under way when stubbed ends before anything is set

        def show(head: float, privacy) -> None:
            browser.execute_script(
                """
                places.zones = [
                  {name: 'door', kind: 'sector', frame: 'world', yaw_deg: [0, 30], pitch_deg: [-30, 0], count: 1, people: []},
                  {name: 'till', kind: 'sector', frame: 'camera', yaw_deg: [-90, -60], pitch_deg: null, count: 0, people: []},
                  {name: 'hall', kind: 'floor', frame: 'world', yaw_deg: null, pitch_deg: null, count: 0, people: [],
                   polygon_m: [[2, 0.5], [3, 0.5], [3, 1.5], [2, 1.5]]},
                ];
                places.tripwires = [];
                shown.seq = -1;
                state.tracks = [];
                shown.msg = state.msg = {seq: -1, size: [1280, 640], tracks: [], camera: {yaw: arguments[0]}, privacy: arguments[1]};
                drawOverlay(); drawPolar(); drawFloor();
                """,
                head,
                privacy,
            )

        def fraction(yaw0: float, yaw1: float, pitch0: float, pitch1: float) -> float:
            """Painted fraction of the panorama block [yaw0, yaw1] x [pitch0, pitch1] (degrees, not across the seam)."""
            x0, x1 = panorama_x(yaw0, 1280), panorama_x(yaw1, 1280)
            y0, y1 = (90 - pitch1) / 180 * 640, (90 - pitch0) / 180 * 640
            return browser.execute_script("return painted(...arguments)", x0, y0, x1 - x0, y1 - y0)

        for head in (0.0, 40.0):
            show(head, None)
            # the world sector [0, 30] is at [-head, 30 - head] in the picture; inside its pitch [-30, 0] only
            assert fraction(5 - head, 25 - head, -25, -5) > 0.9, f"world sector not at its bearing with heading {head}"
            assert fraction(5 - head, 25 - head, 10, 30) == 0  # above its pitch
            assert fraction(40 - head, 55 - head, -25, -5) == 0  # beside it
            # the camera sector stays where it is, top to bottom
            assert fraction(-85, -65, -80, 80) > 0.9
        assert fraction(35, 50, -25, -5) == 0 and fraction(5, 25, -25, -5) == 0  # heading 40: nothing left at [0, 30]

        def floor_painted(x_m: float, y_m: float) -> float:
            """Painted fraction of a 5 x 5 block of the floor view around a point in the camera's frame (metres)."""
            return browser.execute_script(
                "const c = document.getElementById('floor'), d = c.dataset, s = Number(d.scale);"
                "const x = Math.round(Number(d.cx) - arguments[1] * s), y = Math.round(Number(d.cy) - arguments[0] * s);"
                "const a = [...c.getContext('2d').getImageData(x - 2, y - 2, 5, 5).data].filter((v, i) => i % 4 === 3);"
                "return a.filter((v) => v > 0).length / a.length;",
                x_m,
                y_m,
            )

        # the world floor zone around (2.5, 1.0): ahead and to the left, then, the camera turned right by 90, to its
        # left and behind (x = -1, y = 2.5), not to its right
        show(0.0, None)
        assert floor_painted(2.5, 1.0) > 0.9 and floor_painted(-1.0, 2.5) == 0
        show(90.0, None)
        assert floor_painted(-1.0, 2.5) > 0.9, "the world floor zone did not turn with the heading"
        assert floor_painted(2.5, 1.0) == 0 and floor_painted(1.0, -2.5) == 0

        # a masked sector across the seam, within its pitch: hatched (partly painted) on both edges
        show(0.0, [{"yaw_deg": [160.0, -170.0], "pitch_deg": [-30.0, 30.0], "whole": False}])
        right, left = fraction(163, 178, -25, 25), fraction(-178, -172, -25, 25)
        assert 0.15 < right < 0.95 and 0.15 < left < 0.95, (right, left)
        assert fraction(140, 155, -25, 25) == 0 and fraction(-165, -150, -25, 25) == 0  # beside it
        assert fraction(163, 178, 40, 80) == 0  # above it
        # the plot around the camera: the masked wedge (behind, a little to the left) is drawn over, the front left is not
        probe = (
            "const c = document.getElementById('polar'), k = c.width / 2, r = k - 16, a = arguments[0] * Math.PI / 180;"
            "const x = Math.round(k + 0.8 * r * Math.sin(a)), y = Math.round(k - 0.8 * r * Math.cos(a));"
            "return [...c.getContext('2d').getImageData(x - 3, y - 3, 7, 7).data].filter((v, i) => i % 4 === 3).filter((v) => v > 0).length;"
        )
        masked_plot, front_plot = browser.execute_script(probe, 175.0), browser.execute_script(probe, -30.0)
        show(0.0, None)
        assert browser.execute_script(probe, 175.0) == 0 and masked_plot > 5 and front_plot == 0

        # the whole picture masked (the heading too unsure): hatched everywhere
        show(0.0, [{"yaw_deg": [-180.0, 180.0], "pitch_deg": [-90.0, 90.0], "whole": True}])
        for yaw in (-150, -60, 30, 120):
            assert fraction(yaw, yaw + 20, 40, 70) > 0.15, f"whole mask missing at yaw {yaw}"
        assert script_errors(browser) == []
    finally:
        srv.stop()
