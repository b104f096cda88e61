"""Privacy sectors: burnt into every picture that leaves the appliance, fixed in the world while the camera turns.

The scene: a world of grey texture with a bright green sector (the private one) and a red person beside it.
A camera of known orientation ``C`` sees it exactly (each pixel's world direction ``C @ v`` is looked up),
so a green pixel in any picture is a pixel of the sector left unmasked, whatever the view's geometry; and
where a picture's geometry is known, the sector's pixels are rendered from ``C`` and must all be the mask's
colour. Both checks are also run on pictures made with a camera-fixed mask, which must fail them.
"""

from __future__ import annotations

import math
import threading
import time
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from service_helpers import fast_config, fast_service, track_view, wait_for

from appliance.camera.frames import Frame
from appliance.config import ApplianceConfig, PrivacyConfig, PrivacySector, with_overrides
from appliance.devkit import free_port
from appliance.devkit.blobs import red_detector
from appliance.errors import ConfigError
from appliance.perspective import View, ViewRenderer, view_pixels_to_vectors
from appliance.places import privacy
from appliance.places.privacy import PrivacyMask, near_sector, pixelate_boxes
from appliance.places.sectors import in_sector
from appliance.rotation import pixels_to_vectors, vectors_to_pixels, ypr_to_matrix
from appliance.service.api import create_app
from appliance.service.loop import Published
from appliance.service.pictures import Pictures

W, H = 960, 480
WORLD = {"yaw_deg": (20.0, 70.0), "pitch_deg": (-35.0, 40.0)}
# the robot's own body: below the camera, behind it, across the panorama's seam
BODY = {"yaw_deg": (165.0, -165.0), "pitch_deg": (-90.0, -50.0), "frame": "camera"}
PERSON = {"yaw_deg": (4.0, 14.0), "pitch_deg": (-30.0, 10.0)}
GREEN = (0, 255, 0)
BLACK = (0, 0, 0)
#: headings (yaw, pitch, roll) the camera turns through; at -140 the sector runs across the panorama's seam
HEADINGS = [(0.0, 0.0, 0.0), (60.0, 0.0, 0.0), (-140.0, 0.0, 0.0), (100.0, 12.0, -8.0)]


def texture(w: int = W, h: int = H, seed: int = 0) -> np.ndarray:
    """Grey blobs, 60..200: corners for the camera-motion estimate, never near the mask's black."""
    small = np.random.default_rng(seed).integers(60, 200, (h // 8, w // 8), dtype=np.uint8)
    g = np.clip(cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR), 60, 200)
    return cv2.merge([g, g, g])


WORLD_TEXTURE = texture()


def world_angles(C: np.ndarray, width: int = W, height: int = H) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per panorama pixel of a camera with orientation ``C``: its world yaw, pitch (degrees) and direction."""
    xs, ys = np.arange(width) + 0.5, np.arange(height) + 0.5
    w = pixels_to_vectors(xs[None, :], ys[:, None], width, height) @ np.asarray(C).T
    return _angles(w) + (w,)


def _angles(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.degrees(np.arctan2(w[..., 0], w[..., 2])), np.degrees(np.arcsin(np.clip(w[..., 1], -1, 1)))


def camera_frame(C: np.ndarray, width: int = W, height: int = H) -> np.ndarray:
    """What a camera of orientation ``C`` sees: the world texture, the green sector, the red (textured) person."""
    yaw, pitch, w = world_angles(C, width, height)
    x, y = vectors_to_pixels(w, W, H)
    img = WORLD_TEXTURE[np.clip(y.astype(int), 0, H - 1), np.clip(x.astype(int), 0, W - 1)].copy()
    img[in_sector(yaw, pitch, WORLD["yaw_deg"], WORLD["pitch_deg"])] = GREEN
    person = in_sector(yaw, pitch, PERSON["yaw_deg"], PERSON["pitch_deg"])
    red = 205 + img[..., 0] % 50
    img[person] = np.stack([np.full_like(red, 10), np.full_like(red, 10), red], -1)[person]
    return img


def green_pixels(img: np.ndarray, where: np.ndarray | None = None) -> int:
    """Pixels of the private sector in a picture (``where`` set): pure green, through JPEG. A track's drawn colour
    is never that pure: its other channels are at least 35 / 255 of its largest (``draw.id_color``)."""
    b, g, r = (img[..., i].astype(int) for i in range(3))
    found = (g > 150) & (10 * np.maximum(b, r) < g)
    return int((found if where is None else found & where).sum())


def unmasked(img: np.ndarray, expected: np.ndarray, color=BLACK, tol: int = 40) -> int:
    """Pixels of ``expected`` that are not the mask's colour (``tol`` for JPEG)."""
    diff = np.abs(img.astype(int) - np.array(color)).max(axis=-1)
    return int((expected & (diff > tol)).sum())


def expected_panorama(C: np.ndarray, sector=WORLD, width: int = W, height: int = H) -> np.ndarray:
    """(H, W) the pixels whose world direction lies in the sector (camera sectors: their own yaw, pitch)."""
    if sector.get("frame") == "camera":
        C = np.eye(3)
    yaw, pitch, _ = world_angles(C, width, height)
    return in_sector(yaw, pitch, sector["yaw_deg"], sector["pitch_deg"])


def expected_view(C: np.ndarray, view: View, sector=WORLD) -> np.ndarray:
    """(h, w) the view's pixels whose world direction lies in the sector."""
    xs, ys = np.meshgrid(np.arange(view.width) + 0.5, np.arange(view.height) + 0.5)
    v = view_pixels_to_vectors(xs, ys, view)
    yaw, pitch = _angles(v @ (np.eye(3) if sector.get("frame") == "camera" else np.asarray(C)).T)
    return in_sector(yaw, pitch, sector["yaw_deg"], sector["pitch_deg"])


def privacy_cfg(*sectors, **over) -> PrivacyConfig:
    return PrivacyConfig(sectors=[PrivacySector(**s) for s in sectors], **over)


class CameraFixed(PrivacyMask):
    """The mistake the tests must catch: the mask made for the camera at its start, whatever it turned since."""

    def mask(self, width, height, orientation, uncertainty_deg=0.0):
        return super().mask(width, height, np.eye(3), uncertainty_deg)


# -- the mask ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("heading", HEADINGS + [(35.0, -70.0, 20.0)])
def test_a_world_sector_stays_on_its_piece_of_the_world_as_the_camera_turns(heading):
    C = ypr_to_matrix(*heading)
    mask = PrivacyMask(privacy_cfg(WORLD, margin_deg=2.0)).mask(W, H, C)
    expected = expected_panorama(C)
    assert expected.sum() > 1000
    assert (expected & ~mask).sum() == 0  # every pixel of the sector is masked
    # and not much more: the margin, then a cell's diagonal, the cache's tolerance and two pixels (under 3 degrees here)
    yaw, pitch, w = world_angles(C)
    assert (mask & ~near_sector(w, WORLD["yaw_deg"], WORLD["pitch_deg"], 2.0 + 3.0)).sum() == 0
    # a camera-fixed mask fails the same check once the camera has turned
    fixed = CameraFixed(privacy_cfg(WORLD)).mask(W, H, C)
    assert heading == (0.0, 0.0, 0.0) or (expected & ~fixed).sum() > 1000


def test_the_widening_is_an_angle_on_the_sphere_checked_against_brute_force():
    """``near_sector`` is the directions within the margin of the sector: random directions against the distance to
    a dense sampling of the sector, for sectors across the seam, wider than half the circle and reaching a pole."""
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(1500, 3))
    pts[:500, 1] *= 8  # more near the poles
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    cases = [((20, 70), (-35, 40), 5.0), ((170, -160), (-10, 75), 8.0), ((-60, 150), (50, 90), 4.0), ((0, 10), (-84, 80), 8.0)]
    for yaw_range, pitch_range, margin in cases:
        span = (yaw_range[1] - yaw_range[0]) % 360
        ys = np.radians(yaw_range[0] + np.linspace(0, span, int(span * 2) + 1))
        ps = np.radians(np.linspace(pitch_range[0], pitch_range[1], int((pitch_range[1] - pitch_range[0]) * 2) + 1))
        yy, pp = np.meshgrid(ys, ps)
        sector = np.stack([np.cos(pp) * np.sin(yy), np.sin(pp), np.cos(pp) * np.cos(yy)], -1).reshape(-1, 3)
        dist = np.degrees(np.arccos(np.clip(pts @ sector.T, -1, 1)).min(axis=1))
        inside = near_sector(pts, yaw_range, pitch_range, margin)
        assert inside[dist <= margin - 0.4].all()  # 0.4: the sampling's own error
        assert not inside[dist > margin + 0.4].any()


def test_a_camera_sector_is_fixed_in_the_picture_across_the_seam():
    mask = PrivacyMask(privacy_cfg(BODY)).mask(W, H, ypr_to_matrix(80.0, 10.0, 5.0))
    expected = expected_panorama(np.eye(3), BODY)
    assert (expected & ~mask).sum() == 0
    assert mask[-1, 0] and mask[-1, -1] and not mask[-1, W // 2] and not mask[H // 2].any()
    assert mask.sum() < expected.sum() + 4 * (W + H)  # two pixels more on each side


def test_a_world_sector_across_the_seam_and_one_the_turn_brings_across():
    cfg = privacy_cfg({"yaw_deg": (170.0, -170.0), "pitch_deg": (-20.0, 20.0)}, margin_deg=0.0)
    m = PrivacyMask(cfg).mask(W, H, np.eye(3))
    row = m[H // 2]
    assert row[0] and row[-1] and not row[W // 2] and row[: W // 2].sum() < 40
    turned = PrivacyMask(privacy_cfg(WORLD)).mask(W, H, ypr_to_matrix(-140.0, 0, 0))
    assert turned[H // 2, 0] and turned[H // 2, -1]  # world 20..70 seen at camera 160..-150


def test_the_mask_widens_with_the_heading_uncertainty_and_covers_all_when_unsure():
    cfg = privacy_cfg(WORLD, margin_deg=2.0, max_uncertainty_deg=15.0)
    pm = PrivacyMask(cfg)
    C = ypr_to_matrix(60.0, 0.0, 0.0)
    _, _, w = world_angles(C)
    for unc in (0.0, 5.0, 14.0):
        m = pm.mask(W, H, C, unc)
        assert (near_sector(w, WORLD["yaw_deg"], WORLD["pitch_deg"], 2.0 + unc) & ~m).sum() == 0
        assert not m.all()
    # the heading's error may be anywhere within the uncertainty: every such camera's sector is covered
    for err in (ypr_to_matrix(4.9, 0, 0), ypr_to_matrix(0, -4.9, 0), ypr_to_matrix(0, 0, 4.9)):
        assert (expected_panorama(C @ err) & ~pm.mask(W, H, C, 5.0)).sum() == 0
    assert pm.mask(W, H, C, 15.5).all() and pm.mask(W, H, C, float("nan")).all()
    img = texture()
    assert (pm.apply(img, C, 20.0) == 0).all()
    now = pm.sectors_now(C, 20.0)
    assert len(now) == 1 and now[0]["whole"] and "uncertainty" in now[0]["reason"]
    # camera sectors do not depend on the heading: an unsure one masks no more
    only_body = PrivacyMask(privacy_cfg(BODY))
    assert not only_body.mask(W, H, C, 90.0).all() and not only_body.sectors_now(C, 90.0)[0]["whole"]


def test_a_cached_mask_is_reused_only_within_the_tolerance_and_still_covers():
    pm = PrivacyMask(privacy_cfg(WORLD, margin_deg=0.0), tolerance_deg=0.25)
    a = pm.mask(W, H, ypr_to_matrix(30.0, 0, 0))
    b = pm.mask(W, H, ypr_to_matrix(30.2, 0, 0))
    assert b is a and pm.builds == 1
    assert (expected_panorama(ypr_to_matrix(30.2, 0, 0)) & ~b).sum() == 0
    pm.mask(W, H, ypr_to_matrix(30.6, 0, 0))
    pm.mask(1280, 640, ypr_to_matrix(30.0, 0, 0))
    assert pm.builds == 3
    with pytest.raises(ValueError):
        a[0, 0] = True  # shared between pictures: read-only


def test_views_rendered_from_the_masked_panorama_interpolate_no_sector_pixel_in():
    """A bilinear view takes each pixel from 2 x 2 panorama pixels: the mask's two extra pixels keep the sector's
    view pixels exactly the colour, zoomed in on its edges. Without them the edge leaks."""
    pano = camera_frame(np.eye(3))
    cfg = privacy_cfg(BODY, {"yaw_deg": (-50.0, -10.0), "pitch_deg": (-20.0, 30.0), "frame": "camera"}, margin_deg=0.0)
    views = [
        View(yaw, pitch, 0.0, 8.0, 160, 120) for yaw, pitch in [(-50.0, 0.0), (-10.0, 0.0), (-30.0, 30.0), (-30.0, -20.0), (180.0, -50.0)]
    ]
    views.append(View(0.0, -89.0, 0.0, 30.0, 200, 200))
    renderer = ViewRenderer()

    def leaked(pm: PrivacyMask) -> int:
        masked = pm.apply(pano, np.eye(3))
        return sum(
            unmasked(renderer.render(masked, v), expected_view(np.eye(3), v, s), tol=0) for v in views for s in cfg.model_dump()["sectors"]
        )

    assert leaked(PrivacyMask(cfg)) == 0
    edge = privacy.EDGE_PX
    try:
        privacy.EDGE_PX = 0.0
        assert leaked(PrivacyMask(cfg)) > 20
    finally:
        privacy.EDGE_PX = edge


def test_apply_fills_with_the_colour_and_passes_the_picture_through_when_off():
    img = camera_frame(ypr_to_matrix(60.0, 0, 0))
    off = PrivacyMask(PrivacyConfig())
    assert off.apply(img, np.eye(3)) is img and off.mask(W, H, np.eye(3)) is None
    assert off.apply(img, np.eye(3), copy=True) is not img
    pm = PrivacyMask(privacy_cfg(WORLD, color=(255, 0, 255)))
    out = pm.apply(img, ypr_to_matrix(60.0, 0, 0))
    assert out is not img and green_pixels(out) == 0 and green_pixels(img) > 1000
    assert unmasked(out, expected_panorama(ypr_to_matrix(60.0, 0, 0)), color=(255, 0, 255), tol=0) == 0
    m = pm.mask(W, H, ypr_to_matrix(60.0, 0, 0))
    assert (out[~m] == img[~m]).all()  # the rest untouched


def test_blur_people_pixelates_each_box_across_the_seam_too():
    img = np.random.default_rng(1).integers(0, 256, (H, W, 3), dtype=np.uint8)
    boxes = [(300.0, 150.0, 40.0, 96.0), (W - 15.0, 200.0, 40.0, 80.0)]  # the second runs across the seam
    out = PrivacyMask(PrivacyConfig(blur_people=True)).apply(img, np.eye(3), boxes=boxes)

    def blocky(a: np.ndarray) -> float:  # share of pixels equal to their right neighbour (noise: ~0)
        return float((a[:, 1:] == a[:, :-1]).all(axis=-1).mean())

    assert blocky(out[150:246, 300:340]) > 0.7 and blocky(img[150:246, 300:340]) < 0.01
    assert blocky(out[200:280, W - 15 :]) > 0.6 and blocky(out[200:280, :25]) > 0.7  # both sides of the seam
    assert (out[:, 400:900] == img[:, 400:900]).all() and (out[:100] == img[:100]).all()
    # the means of the blocks are kept: a picture, not a fill
    assert abs(float(out[150:246, 300:340].mean()) - float(img[150:246, 300:340].mean())) < 8
    pixelate_boxes(img, [(10.0, -20.0, 30.0, 40.0), (5.0, 470.0, 20.0, 30.0), (0.0, 0.0, 0.0, 5.0)])  # clipped, empty: no error


def test_ignored_directions_follow_the_world_sector():
    cfg = privacy_cfg({**WORLD, "ignore": True}, {**BODY, "ignore": True}, {"yaw_deg": (-90.0, -60.0)}, margin_deg=2.0)
    pm = PrivacyMask(cfg)
    C = ypr_to_matrix(60.0, 0.0, 0.0)  # world = camera yaw + 60
    yaw = np.array([-30.0, -15.0, 11.0, 13.0, 180.0, 180.0, -140.0])
    pitch = np.array([0.0, 0.0, 0.0, 0.0, -70.0, 0.0, 0.0])
    assert pm.ignored(yaw, pitch, C).tolist() == [True, True, True, False, True, False, False]
    assert pm.ignored(13.0, 0.0, C, uncertainty_deg=2.0).item()  # widened by the uncertainty too
    assert not PrivacyMask(privacy_cfg(WORLD)).ignored(yaw, pitch, C).any()  # no sector ignores


def test_sectors_now_in_the_camera_frame():
    pm = PrivacyMask(privacy_cfg(WORLD, BODY, margin_deg=2.0))
    world, body = pm.sectors_now(ypr_to_matrix(60.0, 0.0, 0.0), 1.0)
    assert world["frame"] == "world" and not world["whole"] and world["margin_deg"] == 3.0
    # world 20..70 seen from a camera at yaw 60: -40..10, widened by 3 degrees (more in yaw at 43 degrees up)
    assert world["yaw_deg"][0] == pytest.approx(-43.0 - 1.2, abs=0.3) and world["yaw_deg"][1] == pytest.approx(13.0 + 1.2, abs=0.3)
    assert world["pitch_deg"] == pytest.approx([-38.0, 43.0], abs=0.1)
    assert body == {
        "frame": "camera",
        "yaw_deg": [165.0, -165.0],
        "pitch_deg": [-90.0, -50.0],
        "margin_deg": 0.0,
        "ignore": False,
        "whole": False,
    }
    seam = pm.sectors_now(ypr_to_matrix(-140.0, 0.0, 0.0))[0]["yaw_deg"]
    assert seam[0] > 150 and seam[1] < -140  # across the seam: from > to
    tilted = pm.sectors_now(ypr_to_matrix(100.0, 12.0, -8.0))[0]
    mask = pm.mask(W, H, ypr_to_matrix(100.0, 12.0, -8.0))
    cols = np.flatnonzero(mask[H // 2 - 60 : H // 2 + 60].any(axis=0))
    xs = ((np.array(tilted["yaw_deg"]) + 180.0) / 360.0 * W) % W
    assert xs[0] - 8 <= cols.min() and cols.max() <= xs[1] + 8  # the bounds hold the mask
    # the camera on its back, its up (the panorama's top) toward world yaw 45: inside the sector, all round
    up = pm.sectors_now(ypr_to_matrix(45.0, -90.0, 0.0))[0]
    assert up["yaw_deg"] == [-180.0, 180.0] and up["pitch_deg"][1] == 90.0 and up["pitch_deg"][0] > 0.0


def test_bad_privacy_config_is_a_clear_error():
    bad = [
        ({"sectors": [{"yaw_deg": [0, 10], "pitch_deg": [30, -30]}]}, "pitch_deg"),
        ({"sectors": [{"yaw_deg": [0, 400]}]}, "yaw_deg"),
        ({"sectors": [{"yaw_deg": [0, 10], "frame": "robot"}]}, "frame"),
        ({"sectors": [{"pitch_deg": [0, 10]}]}, "yaw_deg"),
        ({"margin_deg": -1}, "margin_deg"),
        ({"max_uncertainty_deg": 0}, "max_uncertainty_deg"),
    ]
    for section, key in bad:
        with pytest.raises(ConfigError, match=key):
            with_overrides(ApplianceConfig(), privacy=section)


# -- pictures of published frames ------------------------------------------------------------------------------------
def _published(image, orientation, tracks=(), seq=1, **ego) -> Published:
    result = SimpleNamespace(ego=SimpleNamespace(orientation=orientation, **ego), tracks=list(tracks), size=(W, H), index=seq)
    return Published(result, image, float(seq), b"{}", seq)


def test_pictures_masks_each_frame_once_however_many_ask_at_once():
    C = ypr_to_matrix(60.0, 0.0, 0.0)
    pics = Pictures(privacy_cfg(WORLD, blur_people=True))
    inside, outside = track_view(1, box=[400.0, 150.0, 30.0, 90.0]), track_view(2, box=[100.0, 150.0, 30.0, 90.0])
    pub = _published(camera_frame(C), C, [inside, outside])
    got: list[np.ndarray] = []
    threads = [threading.Thread(target=lambda: got.append(pics.panorama(pub))) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert pics.made == 1 and all(g is got[0] for g in got) and not got[0].flags.writeable
    assert green_pixels(got[0]) == 0 and unmasked(got[0], expected_panorama(C)) == 0
    annotated = pics.annotated(pub)  # the boxes and labels drawn, then the sector covered again
    assert annotated.flags.writeable and unmasked(annotated, expected_panorama(C), tol=0) == 0
    assert (annotated[140:250, 90:140] != got[0][140:250, 90:140]).any()  # the one outside is drawn
    unsure = _published(camera_frame(C), C, seq=2, uncertainty_deg=40.0)
    assert (pics.panorama(unsure) == 0).all() and pics.sectors_now(unsure)[0]["whole"]
    off = Pictures(PrivacyConfig())
    assert off.panorama(pub) is pub.image


# -- every endpoint, the camera turning ------------------------------------------------------------------------------
class TurningCamera:
    """A camera turned by the test: frames of the world scene at the heading of the moment, each remembered."""

    fps, path, skipped = 15.0, "turning", 0

    def __init__(self, headings):
        self.images = {h: camera_frame(ypr_to_matrix(*h)) for h in headings}
        self.heading = headings[0]
        self.heading_of: dict[int, tuple] = {}

    def factory(self):
        return self

    factory.uri = "turning"

    def __iter__(self):
        k = 0
        while True:
            heading = self.heading
            self.heading_of[k] = heading
            yield Frame(k, k / self.fps, self.images[heading])
            k += 1
            time.sleep(1.0 / self.fps)

    def close(self):
        pass


@pytest.fixture
def turning_server():
    import uvicorn

    port = free_port()
    cfg = fast_config(
        privacy={"sectors": [WORLD, BODY], "blur_people": True},
        ego={"estimate": False, "external_max_age_s": 60.0},
        server={"snapshot_quality": 95},
        views={"jpeg_quality": 95, "stream_fps": 30.0, "max_width": 1024, "max_height": 768},
    )
    camera = TurningCamera(HEADINGS)
    svc = fast_service(cfg, detector=red_detector(cfg), factory=camera.factory)
    app = create_app(svc)
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    assert wait_for(lambda: srv.started, timeout=10)
    yield port, svc, camera, app
    srv.should_exit = True
    thread.join(10)


def _decode(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def _stream_frames(port: int, path: str, n: int = 2) -> list[np.ndarray]:
    from appliance.camera.live import MjpegHttpSource

    src = MjpegHttpSource(f"http://127.0.0.1:{port}{path}")
    frames = []
    for f in src:
        frames.append(f.image)
        if len(frames) == n:
            break
    src.close()
    return frames


def _pictures(port: int, tid: int, C: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """Every picture the API makes: (what, the picture, its sector pixels when its geometry is known)."""
    import httpx

    base = f"http://127.0.0.1:{port}"
    out: list[tuple[str, np.ndarray, np.ndarray | None]] = []
    pano = expected_panorama(C) | expected_panorama(C, BODY)
    for path in ("/snapshot.jpg", "/snapshot.jpg?raw=true"):
        out.append((path, _decode(httpx.get(base + path, timeout=10).content), pano))
    heading_yaw = math.degrees(math.atan2(C[0, 2], C[2, 2]))
    for yaw, pitch, fov in [
        (45.0 - heading_yaw, 0.0, 70.0),
        (20.0 - heading_yaw, 40.0, 30.0),
        (70.0 - heading_yaw, -35.0, 20.0),
        (180.0, -70.0, 90.0),
    ]:
        yaw = (yaw + 180.0) % 360.0 - 180.0
        r = httpx.get(base + f"/view.jpg?yaw={yaw:.3f}&pitch={pitch}&fov={fov}&w=320&h=240", timeout=10)
        view = View(float(f"{yaw:.3f}"), pitch, 0.0, fov, 320, 240)
        out.append((f"view {yaw:.0f},{pitch:.0f}", _decode(r.content), expected_view(C, view) | expected_view(C, view, BODY)))
    r = httpx.get(base + f"/tracks/{tid}/view.jpg?w=320&h=240", timeout=10)
    assert r.status_code == 200, r.text
    out.append(("thumbnail", _decode(r.content), None))
    for f in _stream_frames(port, "/stream.mjpeg"):
        out.append(("stream", f, pano))
    for f in _stream_frames(port, f"/tracks/{tid}/stream.mjpeg?w=320&h=240"):
        out.append(("follow stream", f, None))
    return out


def _settled(svc, camera: TurningCamera, heading) -> bool:
    pub = svc.published
    return (
        pub is not None
        and camera.heading_of.get(pub.result.index) == heading
        and np.allclose(pub.result.ego.orientation, ypr_to_matrix(*heading), atol=1e-9)
        and len(pub.result.tracks) > 0
    )


def test_every_picture_from_every_endpoint_hides_the_world_sector_as_the_camera_turns(turning_server):
    import httpx

    port, svc, camera, app = turning_server
    base = f"http://127.0.0.1:{port}"
    for heading in HEADINGS:
        camera.heading = heading
        assert httpx.post(base + "/ego", json=dict(zip(("yaw", "pitch", "roll"), heading))).status_code == 200
        assert wait_for(lambda h=heading: _settled(svc, camera, h), timeout=20), heading
        C = ypr_to_matrix(*heading)
        tid = svc.published.result.tracks[0].id
        pictures = _pictures(port, tid, C)
        assert len(pictures) == 11
        for what, img, expected in pictures:
            assert green_pixels(img) == 0, (heading, what)
            if expected is not None:
                assert expected.sum() > 100, (heading, what)
                assert unmasked(img, expected) == 0, (heading, what)
        # the person beside the sector is pixelated in the raw snapshot (blur_people)
        raw = pictures[1][1]
        assert (raw[..., 2] > 150).sum() > 200  # still there, as blocks
    # the same checks fail on pictures made with a camera-fixed mask
    app.state.pictures.privacy = CameraFixed(svc.cfg.privacy)
    seq = svc.published.seq
    assert wait_for(lambda: svc.published.seq >= seq + 2)  # no picture made before kept
    C = ypr_to_matrix(*HEADINGS[-1])
    leaked = [
        (what, green_pixels(img), expected is not None and unmasked(img, expected)) for what, img, expected in _pictures(port, tid, C)
    ]
    assert all(g > 50 for _, g, _ in leaked[:5]), leaked  # the snapshots and the views into the sector
    assert all(u > 50 for _, _, u in leaked[:5]), leaked


# -- the command line's drawn outputs -------------------------------------------------------------------------------
TURN = [ypr_to_matrix(3.0 * k, 0.5 * k, 0.0) for k in range(24)]


@pytest.fixture(scope="module")
def turning_footage(tmp_path_factory):
    """An image folder of the scene seen by a camera turning 3 degrees a frame (and tilting 0.5), lossless."""
    folder = tmp_path_factory.mktemp("turning")
    for k, C in enumerate(TURN):
        cv2.imwrite(str(folder / f"{k:04d}.png"), camera_frame(C))
    cfg = folder / "privacy.toml"
    cfg.write_text(
        '[detector]\nbackend = "motion"\n[reid]\nenabled = false\n'
        "[privacy]\nmargin_deg = 2.0\n"
        "[[privacy.sectors]]\nyaw_deg = [20.0, 70.0]\npitch_deg = [-35.0, 40.0]\n"
        '[[privacy.sectors]]\nyaw_deg = [165.0, -165.0]\npitch_deg = [-90.0, -50.0]\nframe = "camera"\n'
    )
    return folder, cfg


def _video(path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def test_track_draw_video_masks_the_world_sector_in_every_frame(turning_footage, tmp_path):
    from appliance.cli import main

    folder, cfg = turning_footage
    for no_ego in (False, True):
        video = tmp_path / f"drawn{int(no_ego)}.mp4"
        args = ["track", "--source", str(folder), "--output", str(tmp_path / "r.txt"), "--draw-video", str(video), "--config", str(cfg)]
        assert main(args + (["--no-ego"] if no_ego else [])) == 0
        frames = _video(video)
        assert len(frames) == len(TURN)
        leaks = []
        for f, C in zip(frames, TURN):
            # mp4v smears the mask's edge by a pixel or two: the sector shrunk by a degree must be the colour
            inner = expected_panorama(C, {"yaw_deg": (21.0, 69.0), "pitch_deg": (-34.0, 39.0)})
            leaks.append((green_pixels(f, expected_panorama(C)), unmasked(f, inner, tol=48)))
        if not no_ego:
            assert all(g == 0 and u == 0 for g, u in leaks), leaks
        else:  # the camera's rotation not followed: the mask stays where the sector was at the start
            assert all(g > 500 and u > 500 for g, u in leaks[5:]), leaks


def test_view_command_masks_fixed_and_side_by_side_views(turning_footage, tmp_path):
    from appliance.cli import main

    folder, cfg = turning_footage
    out = tmp_path / "v.mp4"
    args = ["view", "--source", str(folder), "--yaw", "20", "--fov", "100", "--size", "320x240", "--side-by-side"]
    assert main(args + ["--output", str(out), "--config", str(cfg)]) == 0
    frames = _video(out)
    assert len(frames) == len(TURN) and all(green_pixels(f) < 5 for f in frames), [green_pixels(f) for f in frames]
    assert green_pixels(camera_frame(TURN[-1])) > 1000
    fixed = cfg.with_name("fixed.toml")
    fixed.write_text(cfg.read_text() + "[ego]\nenabled = false\n")
    assert main(args + ["--output", str(out), "--config", str(fixed)]) == 0
    assert sum(green_pixels(f) for f in _video(out)) > 5000  # a camera-fixed mask leaks


def test_stitch_and_detect_drawings_are_masked(turning_footage, tmp_path):
    from appliance.camera.profiles import load_profile
    from appliance.camera.stitch import render_dual_fisheye
    from appliance.cli import main

    _, cfg = turning_footage
    dual = tmp_path / "dual.png"
    cv2.imwrite(str(dual), render_dual_fisheye(camera_frame(np.eye(3)), load_profile("generic-dfe"), (W, H)))
    out = tmp_path / "equi.png"
    args = ["stitch", "--input", str(dual), "--output", str(out), "--profile", "generic-dfe", "--equirect-size", f"{W}x{H}"]
    assert main(args + ["--config", str(cfg)]) == 0
    pano = cv2.imread(str(out))
    assert green_pixels(pano) == 0 and unmasked(pano, expected_panorama(np.eye(3)) | expected_panorama(np.eye(3), BODY), tol=0) == 0
    plain = cfg.with_name("plain.toml")
    plain.write_text('[detector]\nbackend = "motion"\n')
    assert main(args + ["--config", str(plain)]) == 0 and green_pixels(cv2.imread(str(out))) > 1000
    drawn = tmp_path / "d.png"
    frame = tmp_path / "frames"
    frame.mkdir()
    cv2.imwrite(str(frame / "0.png"), camera_frame(np.eye(3)))
    args = ["detect", "--source", str(frame), "--output", str(tmp_path / "d.txt"), "--draw", "1", "--draw-out", str(drawn)]
    assert main(args + ["--config", str(cfg)]) == 0
    img = cv2.imread(str(drawn))  # detections are drawn green: only the sector's pixels count here
    assert unmasked(img, expected_panorama(np.eye(3)), tol=0) == 0 and green_pixels(img, expected_panorama(np.eye(3))) == 0
