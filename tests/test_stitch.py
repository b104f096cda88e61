import math

import cv2
import numpy as np
import pytest

from appliance.camera.profiles import Profile, list_profiles, load_profile
from appliance.camera.stitch import StitchedSource, Stitcher, fisheye_project, psnr, render_dual_fisheye
from appliance.cli import main
from appliance.errors import ConfigError

BAND = slice(200, 520)  # pitch +40..-40 of a 720-row frame


def test_shipped_profiles_load():
    names = {p.name for p in list_profiles()}
    assert {"generic-dfe", "theta-s", "theta-s-2to1", "theta-v", "gear360", "gear360-2017"} <= names
    assert load_profile("theta-v").layout == "equirect"
    assert "05ca:2711" in load_profile("theta-s").usb_ids


def test_profile_errors(tmp_path):
    with pytest.raises(ConfigError, match="known profiles: .*generic-dfe"):
        load_profile("no-such-camera")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nlayout = "dual_fisheye"\n[[lenses]]\ncenter_x = 0.5\ncenter_y = 0.5\nradius = -1\n')
    with pytest.raises(ConfigError) as exc:
        load_profile(str(bad))
    assert "lenses.0.radius" in str(exc.value)
    bad.write_text('name = "x"\nlayout = "dual_fisheye"\nlenses = []\n')
    with pytest.raises(ConfigError, match="exactly two lenses"):
        load_profile(str(bad))
    bad.write_text('name = "x"\nlayout = "equirect"\nlensez = 1\n')
    with pytest.raises(ConfigError, match="lensez: unknown key"):
        load_profile(str(bad))


def test_generic_dfe_geometry():
    """The generic-dfe definition: lens 0 at yaw 0 in the left square, lens 1 at yaw 180 in the right."""
    prof = load_profile("generic-dfe")
    h = 720
    l0, l1 = prof.lenses

    def d(yaw, pitch):
        return np.array(
            [
                math.cos(math.radians(pitch)) * math.sin(math.radians(yaw)),
                math.sin(math.radians(pitch)),
                math.cos(math.radians(pitch)) * math.cos(math.radians(yaw)),
            ]
        )

    x, y, th = fisheye_project(d(0, 0), l0, h)
    assert (x, y, th) == pytest.approx((360, 360, 0), abs=1e-6)
    x, y, th = fisheye_project(d(180, 0), l1, h)
    assert (x, y, th) == pytest.approx((1080, 360, 0), abs=1e-6)
    # increasing yaw is image right in lens 0; 97.5 deg off axis is the image circle's edge (195 deg)
    x, y, th = fisheye_project(d(97.5, 0), l0, h)
    assert x == pytest.approx(720) and y == pytest.approx(360) and math.degrees(th) == pytest.approx(97.5)
    # world up is image up
    x, y, _ = fisheye_project(d(0, 45), l0, h)
    assert x == pytest.approx(360) and y == pytest.approx(360 - 360 * 45 / 97.5)


def texture(w=1280, h=720, seed=0):
    """A detailed equirect test image with no seam (periodic in x)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.float64)
    yaw = np.linspace(0, 2 * np.pi, w, endpoint=False)[None, :]
    pitch = np.linspace(0, np.pi, h)[:, None]
    for c in range(3):
        for _k in range(6):
            fx, fy = rng.integers(1, 12), rng.integers(1, 10)
            img[..., c] += np.sin(fx * yaw + rng.uniform(0, 6)) * np.cos(fy * pitch + rng.uniform(0, 6))
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


@pytest.mark.parametrize("blend", [False, True])
def test_round_trip_on_a_texture(blend):
    eq = texture()
    prof = load_profile("generic-dfe")
    dfe = render_dual_fisheye(eq, prof, (1440, 720))
    back = Stitcher(prof, (1440, 720), (1280, 720), blend=blend)(dfe)
    assert psnr(back[BAND], eq[BAND]) > 35  # smooth texture: little is lost by resampling twice


@pytest.mark.parametrize("name", ["gear360", "gear360-2017", "theta-s", "theta-s-2to1"])
def test_shipped_profiles_stitch_their_own_camera_upright(name):
    """Each shipped dual-fisheye profile stitches back what its camera would see (a check of the model, rolls of
    90 degrees included: a lens turned the wrong way loses some 10 dB), at the frame size of its layout."""
    eq = texture()
    shipped = load_profile(name)  # its exposure gains and fall-off are its real camera's; render_dual_fisheye darkens nothing
    neutral = [lens.model_copy(update={"gain_bgr": (1.0, 1.0, 1.0), "seam_gains": (1.0, 1.0)}).model_dump() for lens in shipped.lenses]
    prof = Profile(**{**shipped.model_dump(), "lenses": neutral, "compensate_falloff": False})
    size = (int(round(prof.aspect * 720)), 720)
    dfe = render_dual_fisheye(eq, prof, size)
    back = Stitcher(prof, size, (1280, 720))(dfe)
    assert psnr(back[BAND], eq[BAND]) > 33
    # the same frame read with no roll, where the profile has one: far worse
    if any(lens.roll_deg for lens in prof.lenses):
        unrolled = [lens.model_copy(update={"roll_deg": 0.0}).model_dump() for lens in prof.lenses]
        plain = Profile(**{**prof.model_dump(), "lenses": unrolled})
        assert psnr(Stitcher(plain, size, (1280, 720))(dfe)[BAND], eq[BAND]) < psnr(back[BAND], eq[BAND]) - 8


def test_theta_s_lenses_lie_on_their_side():
    """Theta S: world up is the image's left in lens 0 (roll -90) and its right in lens 1 (roll +90); centres at 0.448 H."""
    prof = load_profile("theta-s")
    h = 1080
    l0, l1 = prof.lenses
    up_front = np.array([0.0, math.sin(math.radians(30)), math.cos(math.radians(30))])
    up_back = np.array([0.0, math.sin(math.radians(30)), -math.cos(math.radians(30))])
    x, y, _ = fisheye_project(up_front, l0, h)
    assert y == pytest.approx(0.448 * h) and x < 0.4444 * h - 100
    x, y, _ = fisheye_project(up_back, l1, h)
    assert y == pytest.approx(0.448 * h) and x > 1.3333 * h + 100


def test_round_trip_catches_a_wrong_profile():
    eq = texture()
    prof = load_profile("generic-dfe")
    dfe = render_dual_fisheye(eq, prof, (1440, 720))
    lenses = [prof.lenses[0], prof.lenses[1].model_copy(update={"yaw_deg": 182.0})]
    wrong = Profile(**{**prof.model_dump(), "lenses": [lens.model_dump() for lens in lenses]})
    good = psnr(Stitcher(prof, (1440, 720), (1280, 720))(dfe)[BAND], eq[BAND])
    bad = psnr(Stitcher(wrong, (1440, 720), (1280, 720))(dfe)[BAND], eq[BAND])
    assert bad < good - 6


def test_round_trip_on_real_footage(meeting_frames):
    """Frames of the meeting clip rendered into generic-dfe and stitched back.

    Floor 27 dB over the band: measured 29.3 dB (two bilinear resamplings of real,
    detailed footage at about the same resolution); a lens 1 deg off costs far more
    than 2 dB (see test_round_trip_catches_a_wrong_profile).
    """
    prof = load_profile("generic-dfe")
    st = Stitcher(prof, (1440, 720), (1280, 720), blend=True)
    values = []
    for eq in meeting_frames[::3]:
        back = st(render_dual_fisheye(eq, prof, (1440, 720)))
        values.append(psnr(back[BAND], eq[BAND]))
    assert min(values) > 27.0, values


def test_falloff_compensation_undoes_vignetting():
    eq = np.full((720, 1280, 3), 160, np.uint8)
    prof = load_profile("generic-dfe")
    dark = [lens.model_copy(update={"edge_brightness": 0.7}) for lens in prof.lenses]
    vignetted_prof = Profile(**{**prof.model_dump(), "lenses": [lens.model_dump() for lens in dark], "compensate_falloff": True})
    dfe = render_dual_fisheye(eq, prof, (1440, 720)).astype(np.float64)
    # darken the rendered image as such a lens would
    ys, xs = np.mgrid[0:720, 0:1440] + 0.5
    for cx in (360, 1080):
        r = np.hypot(xs - cx, ys - 360) / 360
        inside = (r <= 1) & (np.abs(xs - cx) < 360)
        dfe[inside] *= (1 - 0.3 * r[inside] ** 2)[..., None]
    dfe = dfe.astype(np.uint8)
    plain = Stitcher(Profile(**{**vignetted_prof.model_dump(), "compensate_falloff": False}), (1440, 720), (1280, 720))(dfe)
    fixed = Stitcher(vignetted_prof, (1440, 720), (1280, 720))(dfe)
    assert psnr(fixed[BAND], eq[BAND]) > psnr(plain[BAND], eq[BAND]) + 5


def test_stitch_command_and_stitched_detect(tmp_path):
    eq = texture(640, 320)
    prof = load_profile("generic-dfe")
    dual = tmp_path / "dual.avi"
    vw = cv2.VideoWriter(str(dual), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 320))
    for k in range(5):
        vw.write(render_dual_fisheye(np.roll(eq, 8 * k, axis=1), prof, (640, 320)))
    vw.release()
    out = tmp_path / "equi.mp4"
    assert main(["stitch", "--input", str(dual), "--output", str(out), "--profile", "generic-dfe", "--equirect-size", "640x320"]) == 0
    cap = cv2.VideoCapture(str(out))
    ok, frame = cap.read()
    assert ok and frame.shape == (320, 640, 3)
    assert psnr(frame[90:230], eq[90:230]) > 25  # JPEG and mp4 on top of the resampling
    # detect takes a dual-fisheye source with --profile: coordinates are the stitched frame's
    dets = tmp_path / "d.txt"
    cfg = tmp_path / "c.toml"
    cfg.write_text('[detector]\nbackend = "motion"\n')
    assert (
        main(
            [
                "detect",
                "--config",
                str(cfg),
                "--source",
                str(dual),
                "--output",
                str(dets),
                "--profile",
                "generic-dfe",
                "--equirect-size",
                "1280x640",
            ]
        )
        == 0
    )


def test_stitch_rejects_equirect_profile(tmp_path, capsys):
    assert main(["stitch", "--input", "x.mp4", "--output", str(tmp_path / "o.mp4"), "--profile", "theta-v"]) == 2
    assert "nothing to stitch" in capsys.readouterr().err


def test_stitched_source_follows_a_size_change():
    from service_helpers import IterSource

    from appliance.camera.frames import Frame

    prof = load_profile("generic-dfe")
    frames = [
        Frame(0, 0, render_dual_fisheye(texture(720, 360), prof, (720, 360))),
        Frame(1, 0.1, render_dual_fisheye(texture(), prof, (1440, 720))),
    ]
    out = list(StitchedSource(IterSource(frames), prof))
    assert [f.image.shape for f in out] == [(360, 720, 3), (720, 1440, 3)]


def test_stitched_source_skips_blank_and_cut_frames_and_refuses_the_wrong_aspect():
    from service_helpers import IterSource

    from appliance.camera.frames import Frame
    from appliance.errors import SourceError

    prof = load_profile("generic-dfe")
    good = render_dual_fisheye(texture(720, 360), prof, (720, 360))
    cut = good.copy()
    cut[200:] = 128  # what a JPEG cut short decodes to
    frames = [Frame(0, 0, good), Frame(1, 0.1, np.full_like(good, 128)), Frame(2, 0.2, cut), Frame(3, 0.3, good)]
    src = StitchedSource(IterSource(frames), prof)
    assert len(list(src)) == 2 and src.skipped == 2
    wrong = StitchedSource(IterSource([Frame(0, 0, render_dual_fisheye(texture(), prof, (1280, 720)))]), prof)
    with pytest.raises(SourceError, match="aspect"):
        list(wrong)


def test_stitch_command_image_to_image_and_one_lens(tmp_path, capsys):
    prof = load_profile("generic-dfe")
    eq = texture()
    dual = tmp_path / "dual.png"
    cv2.imwrite(str(dual), render_dual_fisheye(eq, prof, (1440, 720)))
    out = tmp_path / "equi.png"
    assert main(["stitch", "--input", str(dual), "--profile", "generic-dfe", "--output", str(out), "--equirect-size", "1280x720"]) == 0
    assert psnr(cv2.imread(str(out))[BAND], eq[BAND]) > 33
    one = tmp_path / "lens1.png"
    assert (
        main(
            ["stitch", "--input", str(dual), "--profile", "generic-dfe", "--lens", "1", "--output", str(one), "--equirect-size", "1280x720"]
        )
        == 0
    )
    lens1 = cv2.imread(str(one))
    assert lens1[360, 640].max() == 0 and lens1[360, 10].max() > 0  # yaw 0 is lens 0's alone; yaw -180 is lens 1's


@pytest.mark.parametrize(
    "what,message",
    [("aspect", "aspect"), ("grey", "blank"), ("cut", "truncated JPEG")],
)
def test_stitch_command_refuses_bad_input(tmp_path, capsys, what, message):
    prof = load_profile("generic-dfe")
    path = tmp_path / "in.jpg"
    if what == "aspect":
        cv2.imwrite(str(path), render_dual_fisheye(texture(), prof, (960, 720)))
    elif what == "grey":
        cv2.imwrite(str(path), np.full((720, 1440, 3), 128, np.uint8))
    else:
        ok, data = cv2.imencode(".jpg", render_dual_fisheye(texture(), prof, (1440, 720)))
        path.write_bytes(data.tobytes()[: len(data) // 10])
    out = tmp_path / "o.png"
    assert main(["stitch", "--input", str(path), "--profile", "generic-dfe", "--output", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and not out.exists()


def test_check_frame_on_a_decoded_cut_jpeg(tmp_path):
    """A cut JPEG read by OpenCV comes back whole-sized with grey rows: the frame check refuses it too."""
    from appliance.camera.checks import check_frame
    from appliance.errors import SourceError

    prof = load_profile("generic-dfe")
    ok, data = cv2.imencode(".jpg", render_dual_fisheye(texture(), prof, (1440, 720)))
    path = tmp_path / "cut.jpg"
    path.write_bytes(data.tobytes()[: len(data) // 2])
    img = cv2.imread(str(path))
    with pytest.raises(SourceError, match="truncated"):
        check_frame(img, prof)
    check_frame(render_dual_fisheye(texture(), prof, (1440, 720)), prof)  # a good frame passes


def test_one_fisheye_from_the_ceiling_fills_the_lower_hemisphere():
    """ceiling-fisheye: one 185-degree lens looking down, stitched to the panorama's lower half, black above."""
    prof = load_profile("ceiling-fisheye")
    assert prof.layout == "fisheye" and len(prof.lenses) == 1
    eq = texture(1280, 640)
    frame = render_dual_fisheye(eq, prof, (640, 640))
    back = Stitcher(prof, (640, 640), (1280, 640))(frame)
    below = slice(340, 620)  # pitch -5.6 to -84
    assert psnr(back[below], eq[below]) > 35
    assert back[:300].max() == 0  # above pitch +5: beyond the lens, black
    # the same lens looking up fills the upper half instead
    up = Profile(**{**prof.model_dump(), "lenses": [{**prof.lenses[0].model_dump(), "pitch_deg": 90.0}]})
    back_up = Stitcher(up, (640, 640), (1280, 640))(render_dual_fisheye(eq, up, (640, 640)))
    assert psnr(back_up[20:300], eq[20:300]) > 35 and back_up[340:].max() == 0
    with pytest.raises(ValueError, match="exactly one lens"):
        Profile(name="x", layout="fisheye", lenses=[prof.lenses[0].model_dump()] * 2)
    with pytest.raises(ConfigError, match="lenses 0 to 0"):
        Stitcher(prof, (640, 640), (1280, 640), lens_only=1)
