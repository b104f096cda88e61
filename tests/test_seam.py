"""Seam measures and placement: misalignment of a known shift, exposure gains, a person kept whole."""

import cv2
import numpy as np
import pytest

from appliance.camera.profiles import Profile, load_profile
from appliance.camera.seam import exposure_gains, exposure_step, place_seams, seam_band_yaw, seam_misalignment
from appliance.camera.stitch import Stitcher, render_dual_fisheye


def blocks(w=1440, h=720, seed=0):
    """An equirect scene with corners everywhere (what features and gradients need), periodic in x."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 90, np.uint8)
    for _ in range(900):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(rng.integers(4, 24))
        c = tuple(int(v) for v in rng.integers(30, 230, 3))
        cv2.rectangle(img, (x, y), (x + s, y + int(rng.integers(4, 24))), c, -1)
    img[:, : w // 40] = img[:, w - w // 40 :]  # no break where yaw wraps
    return cv2.GaussianBlur(img, (3, 3), 0)


def with_lens(profile, k, **update):
    lenses = [lens.model_dump() for lens in profile.lenses]
    lenses[k].update(update)
    return Profile(**{**profile.model_dump(), "lenses": lenses})


def test_misalignment_is_zero_for_the_true_profile_and_sees_a_turned_lens():
    prof = load_profile("generic-dfe")
    frame = render_dual_fisheye(blocks(), prof, (1440, 720))
    for s in seam_misalignment(frame, prof):
        assert s.degrees < 0.15 and s.score > 0.5
    # lens 1 turned by 2 deg of yaw in the profile: its picture of both seams moves by 2 deg of yaw
    east, west = seam_misalignment(frame, with_lens(prof, 1, yaw_deg=182.0))
    assert east.yaw_deg == pytest.approx(2.0, abs=0.2) and west.yaw_deg == pytest.approx(2.0, abs=0.2)


def test_blank_overlap_is_not_measured():
    prof = load_profile("generic-dfe")
    flat = np.full((720, 1440, 3), 120, np.uint8)
    assert all(np.isnan(s.degrees) for s in seam_misalignment(flat, prof))


def test_exposure_gains_remove_the_step():
    prof = load_profile("generic-dfe")
    frame = render_dual_fisheye(blocks(), prof, (1440, 720)).astype(np.float64)
    frame[:, 720:] *= 0.8  # lens 1 exposes 20% darker
    frame = frame.astype(np.uint8)
    before = exposure_step(frame, prof)
    assert min(before) > 10
    gains = exposure_gains([frame], prof)
    fixed = Profile(**{**prof.model_dump(), "lenses": [{**ln.model_dump(), **g} for ln, g in zip(prof.lenses, gains)]})
    assert max(abs(v) for v in exposure_step(frame, fixed)) < 1.0
    pano = Stitcher(fixed, (1440, 720), (1440, 720), blend=False)(frame).astype(np.float64)
    # either side of the east seam (yaw +90 at x = 1080), the stitched picture has no step any more
    assert abs(pano[300:420, 1040:1075].mean() - pano[300:420, 1085:1120].mean()) < 6


def vignetted(scene, prof, edge, gains=(1.0, 1.0)):
    """What ``prof``'s camera sees of ``scene`` through lenses whose brightness falls to ``edge`` at the field of view's
    edge (lens.falloff's model), each lens with its own exposure gain."""
    from appliance.camera.lens import falloff, unproject

    h, w = 720, 1440
    frame = render_dual_fisheye(scene, prof, (w, h)).astype(np.float64)
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    for k, lens in enumerate(prof.lenses):
        half = slice(k * w // 2, (k + 1) * w // 2)
        _, theta = unproject(xs[:, half], ys[:, half], lens, h)
        dark = lens.model_copy(update={"edge_brightness": edge})
        frame[:, half] *= (gains[k] * falloff(theta, dark))[..., None]
    return np.clip(frame, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("edge", [0.6, 0.8, 1.0])
def test_the_lenses_fall_off_is_recovered_from_the_overlap(edge):
    from appliance.camera.seam import fit_falloff

    prof = load_profile("generic-dfe")  # 195 degrees: 7.5 degrees of overlap either side of each seam
    frames = [vignetted(blocks(seed=s), prof, edge, gains=(1.0, 0.85)) for s in (1, 2)]
    assert fit_falloff(frames, prof) == pytest.approx(edge, abs=0.05)


def test_seams_that_disagree_about_the_fall_off_tell_nothing():
    """East of the camera the lenses fall off to 0.6, west of it not at all (the light, not the lenses): no answer."""
    from appliance.camera.lens import unproject
    from appliance.camera.seam import fit_falloff

    prof = load_profile("generic-dfe")
    scene = blocks(seed=4)
    dark, plain = vignetted(scene, prof, 0.6), vignetted(scene, prof, 1.0)
    ys, xs = np.mgrid[0:720, 0:1440] + 0.5
    east = np.zeros((720, 1440), bool)
    for k, lens in enumerate(prof.lenses):
        half = slice(k * 720, (k + 1) * 720)
        d, _ = unproject(xs[:, half], ys[:, half], lens, 720)
        east[:, half] = d[..., 0] > 0
    mixed = np.where(east[..., None], dark, plain)
    assert fit_falloff([dark], prof) == pytest.approx(0.6, abs=0.05)
    assert fit_falloff([mixed], prof) is None


def test_a_compensated_fall_off_leaves_no_brightness_ramp_across_the_seam():
    """Stitched across the overlap, an uncompensated fall-off dims the band the blend spans; compensated, it is the scene's."""
    from appliance.camera.calibrate import _with_falloff

    prof = load_profile("generic-dfe")
    scene = np.full((720, 1440, 3), 150, np.uint8)
    frames = [vignetted(blocks(seed=3), prof, 0.6)]
    notes: list[str] = []
    fitted = _with_falloff(frames, prof, notes)
    assert fitted.compensate_falloff and fitted.lenses[0].edge_brightness == pytest.approx(0.6, abs=0.05) and "fall-off" in notes[0]
    flat = vignetted(scene, prof, 0.6)
    band = slice(300, 420)  # rows about the horizon
    east = slice(1060, 1100)  # the columns of the east seam's overlap in a 1440-wide panorama (yaw 82-98)
    plain = Stitcher(prof, (1440, 720), (1440, 720))(flat)[band, east].astype(float)
    fixed = Stitcher(fitted, (1440, 720), (1440, 720))(flat)[band, east].astype(float)
    assert abs(plain.mean() - 150) > 40 and abs(fixed.mean() - 150) < 6
    # a frame whose overlap shows nothing (too dark to read) leaves the profile as it was, and says so
    notes = []
    assert _with_falloff([np.full((720, 1440, 3), 8, np.uint8)], prof, notes) == prof and "left as it was" in notes[0]


def test_seam_placement_keeps_a_person_whole():
    """Lens 1 sees a near person 1.5 deg off (parallax): a seam through her doubles her; a placed seam does not."""
    prof = Profile(**{**load_profile("generic-dfe").model_dump(), "blend_deg": 2.0})
    w, h = 1440, 720
    scene = blocks(w, h)
    near0, near1 = scene.copy(), scene.copy()
    x0 = int((90.0 + 180) / 360 * w)  # at the east seam
    shift = int(1.5 / 360 * w)
    for img, dx in ((near0, 0), (near1, shift)):
        cv2.rectangle(img, (x0 - 6 + dx, 300), (x0 + 6 + dx, 420), (20, 20, 200), -1)
        for yy in range(305, 420, 10):
            cv2.line(img, (x0 - 6 + dx, yy), (x0 + 6 + dx, yy), (240, 240, 240), 2)
    frame = render_dual_fisheye(near0, prof, (w, h))
    frame[:, w // 2 :] = render_dual_fisheye(near1, prof, (w, h))[:, w // 2 :]
    box = np.array([[x0 - 8, 296, 16 + shift, 128]], float)  # what the tracker reports, both pictures of her
    offsets = place_seams(box, w, h, prof)
    (a, b), _ = seam_band_yaw(prof, offsets)
    box_yaw = (box[0, 0] / w * 360 - 180, (box[0, 0] + box[0, 2]) / w * 360 - 180)
    assert b <= box_yaw[0] or a >= box_yaw[1], (offsets, (a, b), box_yaw)
    placed = Stitcher(prof, (w, h), (w, h), seam_offsets_deg=offsets)(frame)
    middle = Stitcher(prof, (w, h), (w, h))(frame)
    rows, cols = slice(300, 420), slice(x0 - 10, x0 + 10 + shift)
    one_lens = [Stitcher(prof, (w, h), (w, h), lens_only=k)(frame)[rows, cols].astype(float) for k in (0, 1)]
    err_placed = min(np.abs(placed[rows, cols] - o).mean() for o in one_lens)
    err_middle = min(np.abs(middle[rows, cols] - o).mean() for o in one_lens)
    assert err_placed < 1.0 < err_middle  # placed: she comes from one lens only, whole


def test_seam_placement_holds_still_and_stays_in_the_overlap():
    prof = load_profile("generic-dfe")
    assert place_seams(np.zeros((0, 4)), 1440, 720, prof) == (0.0, 0.0)
    assert place_seams(np.zeros((0, 4)), 1440, 720, prof, previous=(1.0, -1.0)) == (1.0, -1.0)
    # a box across the left/right edge (x + w > W) lies far from both seams: nothing moves
    assert place_seams(np.array([[1420, 300, 40, 100]]), 1440, 720, prof) == (0.0, 0.0)
    wide = np.array([[1000, 300, 200, 100]])  # wider than the overlap: the seam cannot leave it, and stays within its limit
    east, _ = place_seams(wide, 1440, 720, prof)
    assert abs(east) <= 7.5 - 2.5
