"""The real Theta S live frame (2:1, 1920x960) stitched with theta-s-2to1: seams that agree, and an upright panorama in
which the person seated beside the camera is found.

What was measured on that frame (appliance/camera/profiles/theta-s-2to1.toml says how the profile was fitted):
calibrate's seam measure gives 0.22 / 0.28 deg of misalignment and a zero-shift gradient correlation of 0.76 / 0.62
at the east / west seam with theta-s-2to1, and no alignment with generic-dfe (nan / 9.0 deg, 0.03 / 0.03: its lenses
are not turned by 90 degrees). The band finds the man at the desk at yaw +16.3, pitch -28.4, 23.3 x 22.4 deg, score
0.82 (the box ends at the band's bottom, -40: his head and shoulders, arms out to the keyboard, so not taller than
wide); coverage "below" finds the whole of him, 30.9 x 41.8 deg at yaw +11.2, pitch -38.0, from the view looking
down at yaw 0. The same panorama upside down: the band finds nobody.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import need_shared

from appliance.camera.calibrate import seam_figures
from appliance.camera.checks import check_frame
from appliance.camera.mount import INVERTED
from appliance.camera.profiles import load_profile
from appliance.camera.stitch import Stitcher
from appliance.charts import SphereBoxes
from appliance.config import ApplianceConfig, with_overrides
from appliance.errors import SourceError
from appliance.rotation import EquirectRotator
from appliance.vision.factory import build_detector

SIZE = (1920, 960)
#: where the man at the desk is (centre yaw, degrees; measured +16.3 by the band, +11.2 and +16.2 by the views)
PERSON_YAW = (5.0, 25.0)


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    image = cv2.imread(str(need_shared("media/theta_s_live_dualfisheye.png")))
    assert image is not None and image.shape == (960, 1920, 3)
    return image


@pytest.fixture(scope="module")
def panorama(frame) -> np.ndarray:
    return Stitcher(load_profile("theta-s-2to1"), (frame.shape[1], frame.shape[0]), SIZE)(frame)


def people(detector, image: np.ndarray) -> list[tuple[float, float, float, float, float, int]]:
    """(yaw, pitch, width, height in degrees, score, tile) of every box ``detector`` keeps in ``image``."""
    d = detector.detect(image)
    sphere = d.sphere if d.sphere is not None else SphereBoxes.from_panorama(d.boxes, image.shape[1], image.shape[0])
    c = sphere.centres
    yaw = np.degrees(np.arctan2(c[:, 0], c[:, 2]))
    pitch = np.degrees(np.arcsin(np.clip(c[:, 1], -1.0, 1.0)))
    sizes = sphere.sizes_deg
    return [
        (float(yaw[i]), float(pitch[i]), float(sizes[i, 0]), float(sizes[i, 1]), float(d.scores[i]), int(d.tiles[i])) for i in range(len(d))
    ]


def test_the_2to1_frame_is_theta_s_2to1s_not_theta_ss(frame):
    check_frame(frame, load_profile("theta-s-2to1"))
    with pytest.raises(SourceError, match="aspect"):
        check_frame(frame, load_profile("theta-s"))


def test_the_lenses_agree_across_both_seams_and_generic_dfes_do_not(frame):
    """calibrate's own seam measure: the best shift of lens 1's gradients onto lens 0's, and their correlation unshifted."""
    ours = seam_figures([frame], load_profile("theta-s-2to1"))
    generic = seam_figures([frame], load_profile("generic-dfe"))
    assert all(abs(s) < 1.0 for s in ours.shift_deg), ours  # measured 0.22, 0.28
    assert min(ours.zero_corr) > 0.5, ours  # measured 0.76, 0.62
    assert max(generic.zero_corr) < 0.2, generic  # measured 0.03, 0.03
    assert min(ours.zero_corr) > max(generic.zero_corr) + 0.3


def test_the_person_beside_the_camera_is_found_upright_in_the_band(panorama, yolox_path):
    base = with_overrides(ApplianceConfig(), models_dir=str(yolox_path.parent))
    band = build_detector(base)
    try:
        found = people(band, panorama)
        upside_down = people(band, EquirectRotator().apply(panorama, INVERTED))
    finally:
        band.close()
    near = [p for p in found if PERSON_YAW[0] <= p[0] <= PERSON_YAW[1]]
    assert len(near) == 1, found
    yaw, pitch, w, h, score, _ = near[0]
    assert -35.0 < pitch < -20.0 and score > 0.6, near  # seated at the desk, below the horizon: -28.4, 0.82
    assert pitch + h / 2 > -22.0, near  # his head at the box's top: -17.2 (upside down his feet would be there)
    assert 15.0 < w < 35.0 and 15.0 < h < 35.0, near  # 23.3 x 22.4
    # the same panorama turned upside down (what the other pair of rolls would give): he is at yaw -16, pitch +28, head
    # down, and not found there (nor anyone anywhere: measured)
    assert not [p for p in upside_down if abs(p[0] + yaw) < 20.0], upside_down


def test_below_sees_the_whole_person_taller_than_wide(panorama, yolox_path):
    base = with_overrides(ApplianceConfig(), models_dir=str(yolox_path.parent), detection={"coverage": "below"})
    below = build_detector(base)
    try:
        found = people(below, panorama)
        nb = below.band.tiles_per_frame
    finally:
        below.close()
    near = [p for p in found if PERSON_YAW[0] <= p[0] <= PERSON_YAW[1]]
    assert len(near) == 1, found
    yaw, pitch, w, h, score, tile = near[0]
    assert tile >= nb, near  # from a view looking down: the band's box ends at its bottom
    assert h > 1.15 * w and 30.0 < h < 60.0, near  # 30.9 x 41.8: seated, upright
    assert -50.0 < pitch < -25.0 and score > 0.6, near  # -38.0, 0.80
