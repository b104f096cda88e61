"""Calibration: circle detection, recovering known lens parameters, refusals, the command line, the real Gear 360 frame."""

import math
import time

import cv2
import numpy as np
import pytest
from conftest import need_shared
from test_seam import blocks, with_lens

from appliance.camera.calibrate import calibrate, detect_circle, profile_toml
from appliance.camera.profiles import Profile, load_profile
from appliance.camera.seam import seam_agreement
from appliance.camera.stitch import render_dual_fisheye
from appliance.cli import main
from appliance.errors import SourceError


def test_circle_detection_on_a_synthetic_disc():
    img = np.zeros((720, 1440), np.uint8)
    cv2.circle(img, (371, 355), 338, 140, -1, lineType=cv2.LINE_AA)
    noise = np.random.default_rng(0).normal(0, 6, img.shape)
    img = np.clip(img + noise * (img > 0), 0, 255).astype(np.uint8)
    cx, cy, r = detect_circle(img, (0, 720), (360, 360, 352))
    assert (cx, cy, r) == pytest.approx((371.5, 355.5, 338), abs=1.5)  # within the anti-aliased edge


def truth_profile():
    nominal = load_profile("generic-dfe")
    lenses = [{**lens.model_dump(), "fov_deg": 190.0} for lens in nominal.lenses]
    lenses[1].update(yaw_deg=181.5, pitch_deg=0.8, roll_deg=-1.0)
    return Profile(**{**nominal.model_dump(), "lenses": lenses})


def rendered(truth, seed, near_object=False, size=(1440, 720)):
    """A frame of ``truth``'s camera, with sensor noise; a near object (parallax) seen 4 deg apart by the lenses."""
    scene = blocks(seed=seed)
    frame = render_dual_fisheye(scene, truth, size)
    if near_object:
        other = scene.copy()
        cv2.rectangle(scene, (1060, 250), (1100, 330), (250, 250, 250), -1)
        cv2.rectangle(other, (1076, 250), (1116, 330), (250, 250, 250), -1)
        frame[:, : size[0] // 2] = render_dual_fisheye(scene, truth, size)[:, : size[0] // 2]
        frame[:, size[0] // 2 :] = render_dual_fisheye(other, truth, size)[:, size[0] // 2 :]
    noise = np.random.default_rng(seed).normal(0, 3, frame.shape)
    return np.clip(frame + noise * (frame > 0), 0, 255).astype(np.uint8)


def test_calibration_recovers_known_parameters():
    truth = truth_profile()
    frames = [rendered(truth, 1, near_object=True), rendered(truth, 2)]
    start = load_profile("generic-dfe")  # 195 deg, no rotation: 2-3 deg off at the seams
    t = time.perf_counter()
    result = calibrate(start, frames, refine=False)
    assert time.perf_counter() - t < 20
    assert result.improved and max(result.before_deg) > 1.5
    # the near object caps the agreement of its seam (parallax), not the alignment: the clean frame agrees
    assert max(seam_agreement(frames[1], result.profile)) < 0.3
    got = result.profile.lenses
    assert got[0].fov_deg == pytest.approx(190.0, abs=0.6) and got[1].fov_deg == pytest.approx(190.0, abs=0.6)
    assert got[1].yaw_deg == pytest.approx(181.5, abs=0.2)
    assert got[1].pitch_deg == pytest.approx(0.8, abs=0.2)
    assert got[1].roll_deg == pytest.approx(-1.0, abs=0.2)


def test_calibration_recovers_a_theta_s_with_lenses_on_their_side():
    """The shipped theta-s profile (lenses rolled -90 / +90) as the start; the camera 1.5 deg and 3% of focal away."""
    start = load_profile("theta-s")
    lenses = [{**lens.model_dump(), "fov_deg": 198.0} for lens in start.lenses]
    lenses[1].update(yaw_deg=179.2, pitch_deg=0.7, roll_deg=90.9)
    truth = Profile(**{**start.model_dump(), "lenses": lenses})
    frames = [rendered(truth, 5, size=(1280, 720)), rendered(truth, 6, size=(1280, 720))]
    result = calibrate(start, frames, refine=False)
    assert result.improved and max(result.before_deg) > 1.0
    assert max(seam_agreement(frames[1], result.profile)) < 0.3
    got = result.profile.lenses
    assert got[0].fov_deg == pytest.approx(198.0, abs=0.8) and got[0].roll_deg == -90.0
    assert got[1].yaw_deg == pytest.approx(179.2, abs=0.2)
    assert got[1].pitch_deg == pytest.approx(0.7, abs=0.2)
    assert got[1].roll_deg == pytest.approx(90.9, abs=0.2)


def test_calibration_never_returns_a_worse_profile():
    truth = truth_profile()
    frame = rendered(truth, 3)
    result = calibrate(truth, [frame], refine=False)  # already right: nothing to gain
    assert sum(result.profile.seam_residual_deg) <= sum(result.before_deg) + 1e-9
    if not result.improved:
        assert result.profile == truth.model_copy(update={"seam_residual_deg": result.profile.seam_residual_deg})


def test_calibration_refuses_blank_and_featureless_frames():
    prof = load_profile("generic-dfe")
    with pytest.raises(SourceError, match="blank"):
        calibrate(prof, [np.full((720, 1440, 3), 128, np.uint8)])
    smooth = np.zeros((720, 1440, 3), np.uint8)
    cv2.circle(smooth, (360, 360), 360, (90, 90, 90), -1)
    cv2.circle(smooth, (1080, 360), 360, (140, 140, 140), -1)
    with pytest.raises(SourceError, match="featureless"):
        calibrate(prof, [smooth])
    with pytest.raises(SourceError, match="aspect"):
        calibrate(prof, [np.zeros((720, 720, 3), np.uint8)])


def test_calibrate_command_writes_a_better_profile_and_refuses_grey(tmp_path, capsys):
    frame = rendered(truth_profile(), 4)
    img = tmp_path / "dual.png"
    cv2.imwrite(str(img), frame)
    out = tmp_path / "mine.toml"
    assert main(["calibrate", "--input", str(img), "--profile", "generic-dfe", "--output", str(out), "--no-refine"]) == 0
    text = capsys.readouterr().out
    assert "seam misalignment: before east" in text and out.exists()
    mine = load_profile(str(out))
    assert mine.name == "mine" and max(mine.seam_residual_deg) < 0.3
    assert load_profile(str(out)) == Profile(**__import__("tomllib").loads(profile_toml(mine)))
    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.full((720, 1440, 3), 128, np.uint8))
    bad = tmp_path / "bad.toml"
    assert main(["calibrate", "--input", str(grey), "--profile", "generic-dfe", "--output", str(bad)]) == 2
    assert "blank" in capsys.readouterr().err and not bad.exists()


def test_profile_toml_survives_quotes_and_backslashes(tmp_path):
    """A description with '"' and '\\' (a Windows path, a quoted model name) reads back unchanged."""
    import tomllib

    nominal = with_lens(load_profile("generic-dfe"), 1, gain_bgr=(1.01, 0.99, 1.0), k1=0.01)
    odd = Profile(**{**nominal.model_dump(), "description": 'Gear 360 "SM-C200" from C:\\cams\\unit 7', "name": 'my "cam"'})
    text = profile_toml(odd)
    assert Profile(**tomllib.loads(text)) == odd
    path = tmp_path / "odd.toml"
    path.write_text(text)
    assert load_profile(str(path)) == odd


def test_shipped_gear360_profile_on_the_real_frame():
    """The Gear 360 (SM-C200) sample: the 195-degree preset is 8-9 deg off at both seams, the shipped profile under 0.5."""
    frame = cv2.imread(str(need_shared("media/gear360_c200_dualfisheye.png")))
    shipped = load_profile("gear360")
    lenses = [{"center_x": cx, "center_y": 0.5, "radius": 0.49, "fov_deg": 195.0, "yaw_deg": yaw} for cx, yaw in ((0.5, 0.0), (1.5, 180.0))]
    preset = Profile(name="preset", layout="dual_fisheye", lenses=lenses)
    assert min(seam_agreement(frame, preset)) > 6.0
    after = seam_agreement(frame, shipped)
    assert all(math.isfinite(v) and v < 0.5 for v in after), after
