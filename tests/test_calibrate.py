"""Calibration: circle detection, recovering known lens parameters, refusals, held-out figures, the command line,
the real Gear 360 frame."""

import json
import math
import time

import cv2
import numpy as np
import pytest
from conftest import need_shared
from test_seam import blocks, with_lens

import appliance.camera.calibrate as calibration
from appliance.camera.calibrate import (
    Matches,
    calibrate,
    detect_circle,
    held_out_band,
    match_overlap,
    profile_toml,
    ray_angles_deg,
    seam_figures,
    sector_fold,
)
from appliance.camera.lens import unproject
from appliance.camera.profiles import Profile, load_profile
from appliance.camera.seam import seam_agreement
from appliance.camera.stitch import render_dual_fisheye
from appliance.cli import main
from appliance.config import tomllib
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
    # held out (bands of the overlap the fit never saw): the correction shows there too
    assert result.held_out_ray_before_deg > 1.5 and result.held_out_ray_after_deg < 0.3
    assert min(result.held_out_before_deg) > 1.0 and min(result.held_out_after_deg) < 0.1
    assert max(seam_figures(frames[1:], result.profile, held_out_band).shift_deg) < 0.3  # the clean frame, as above
    assert all(a > b for a, b in zip(result.held_out_corr_after, result.held_out_corr_before))
    assert result.fit_matches >= 8 and result.held_out_matches >= 6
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
    """Already right, nothing to gain: the profile returned is no worse than the start where the fit did not look."""
    truth = truth_profile()
    frame = rendered(truth, 3)
    result = calibrate(truth, [frame], refine=False)
    held = seam_figures([frame], result.profile, held_out_band).shift_deg
    # measured again, on threads: the same figure to within float noise (1e-7 deg seen), far below any real change
    assert sum(held) <= sum(result.held_out_before_deg) + 1e-5
    kept_ray = result.held_out_ray_after_deg if result.improved else result.held_out_ray_before_deg
    assert kept_ray <= result.held_out_ray_before_deg
    if not result.improved:
        assert result.profile == truth.model_copy(update={"seam_residual_deg": result.profile.seam_residual_deg})
        assert result.profile.seam_residual_deg == pytest.approx(result.before_deg, abs=1e-3)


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
    assert "held-out seam misalignment: before east" in text and "wrote the fit -> " in text and out.exists()
    mine = load_profile(str(out))
    assert mine.name == "mine" and max(mine.seam_residual_deg) < 0.3
    assert load_profile(str(out)) == Profile(**tomllib.loads(profile_toml(mine)))
    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.full((720, 1440, 3), 128, np.uint8))
    bad = tmp_path / "bad.toml"
    assert main(["calibrate", "--input", str(grey), "--profile", "generic-dfe", "--output", str(bad)]) == 2
    assert "blank" in capsys.readouterr().err and not bad.exists()


def test_calibrate_command_writes_the_start_when_the_fit_is_not_better(tmp_path, capsys, monkeypatch):
    """A fit worse than the start on held-out data is not an error: the start is written, the command says so and
    exits 0; --json tells a script which was written. Real errors (unreadable input, a profile that is not
    dual-fisheye) stay errors."""
    truth = truth_profile()
    img = tmp_path / "dual.png"
    cv2.imwrite(str(img), rendered(truth, 4))
    start = tmp_path / "start.toml"
    start.write_text(profile_toml(truth))

    def knocked_fit(matches, base, frame_h):  # a fit 3 degrees off: worse than the start everywhere
        return with_lens(base, 1, yaw_deg=base.lenses[1].yaw_deg + 3.0), np.ones(len(matches), bool)

    monkeypatch.setattr(calibration, "fit_lenses", knocked_fit)
    out = tmp_path / "out" / "kept.toml"
    args = ["calibrate", "--input", str(img), "--profile", str(start), "--output", str(out), "--no-refine"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "wrote profile generic-dfe unchanged -> " in text and "held-out" in text and "worse than the start's" in text
    kept = load_profile(str(out))
    assert kept.name == "kept" and kept.lenses == truth.lenses
    assert main([*args, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["written"] == "start" and summary["output"] == str(out) and summary["improved"] is False
    assert sum(summary["held_out_after_deg"]) > sum(summary["held_out_before_deg"]) + 2.0
    assert {"before_deg", "after_deg", "held_out_ray_before_deg", "held_out_ray_after_deg", "held_out_corr_after", "reason"} <= set(summary)
    for bad in (
        ["--input", str(tmp_path / "missing.png"), "--profile", "generic-dfe"],
        ["--input", str(img), "--profile", "ceiling-fisheye"],
    ):
        gone = tmp_path / "never.toml"
        assert main(["calibrate", *bad, "--output", str(gone), "--json"]) == 2
        assert "error:" in capsys.readouterr().err and not gone.exists()


def _held_out_bands_knocked(truth, seed, dyaw=2.0):
    """A frame of ``truth``'s camera whose lens 1 shows, in the held-out bands only, a camera with lens 1 ``dyaw`` deg further round."""
    a = rendered(truth, seed)
    b = rendered(with_lens(truth, 1, yaw_deg=truth.lenses[1].yaw_deg + dyaw), seed)
    h, w = a.shape[:2]
    yy, xx = np.mgrid[0:h, w // 2 : w] + 0.5
    d, _ = unproject(xx, yy, truth.lenses[1], h)
    held = sector_fold(np.degrees(np.arcsin(np.clip(d[..., 1], -1.0, 1.0)))) == 1
    a[:, w // 2 :][held] = b[:, w // 2 :][held]
    return a


def test_the_held_out_figures_are_read_where_the_fit_did_not_look():
    """Lens 1 agrees with the profile in the fitted bands and is 2 deg off in the held-out ones: the in-sample figure
    sees nothing wrong, the held-out figures see the 2 degrees."""
    truth = truth_profile()
    frames = [_held_out_bands_knocked(truth, 1), _held_out_bands_knocked(truth, 2)]
    result = calibrate(truth, frames, circles=False, refine=False, exposure=False)
    assert result.ray_error_after_deg < 0.3 and result.held_out_ray_after_deg > 1.5
    assert all(v == pytest.approx(2.0, abs=0.3) for v in result.held_out_after_deg), result.held_out_after_deg
    assert result.profile.lenses[1].yaw_deg == pytest.approx(181.5, abs=0.3)  # the fit followed the fitted bands only
    # the held-out matches are other matches: the frame's matches in the held-out bands, not the fitted ones
    found = Matches.join([match_overlap(f, truth) for f in frames])
    held = found.subset(sector_fold(found.pitch) == 1)
    assert result.held_out_matches == len(held) and result.fit_matches == int((sector_fold(found.pitch) == 0).sum())
    h = float(frames[0].shape[0])
    assert result.held_out_ray_before_deg == pytest.approx(float(np.median(ray_angles_deg(held, truth, h))))


def test_profile_toml_survives_quotes_and_backslashes(tmp_path):
    """A description with '"' and '\\' (a Windows path, a quoted model name) reads back unchanged."""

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


def test_calibration_on_the_real_gear360_frame_is_not_worse_held_out():
    """The real Gear 360 frame, from the 195-degree preset (8-9 deg off) and from the shipped profile (fitted on this
    frame): in the held-out bands the profile calibrate returns is never worse than its start, and from the preset
    it is far better."""
    frame = cv2.imread(str(need_shared("media/gear360_c200_dualfisheye.png")))
    lenses = [{"center_x": cx, "center_y": 0.5, "radius": 0.49, "fov_deg": 195.0, "yaw_deg": yaw} for cx, yaw in ((0.5, 0.0), (1.5, 180.0))]
    preset = Profile(name="preset", layout="dual_fisheye", lenses=lenses)
    results = {}
    for start in (preset, load_profile("gear360")):
        result = results[start.name] = calibrate(start, [frame], refine=False)
        # read again here, from the profiles themselves
        before, after = (seam_figures([frame], p, held_out_band) for p in (start, result.profile))
        assert after.shift_deg == pytest.approx(result.held_out_after_deg if result.improved else result.held_out_before_deg)
        assert sum(after.shift_deg) <= sum(before.shift_deg) + 1e-9, (start.name, before, after)
        ray_after = result.held_out_ray_after_deg if result.improved else result.held_out_ray_before_deg
        assert ray_after <= result.held_out_ray_before_deg
        assert result.held_out_ray_after_deg != pytest.approx(result.ray_error_after_deg, abs=0.05)  # other data
    assert result.held_out_matches >= 30
    preset_result = results["preset"]
    assert preset_result.improved and sum(preset_result.held_out_before_deg) > 12.0 and preset_result.held_out_after_deg[0] < 0.5
    assert preset_result.held_out_ray_before_deg > 5.0 and preset_result.held_out_ray_after_deg < 0.6
