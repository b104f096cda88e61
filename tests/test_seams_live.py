"""The daemon and a dual-fisheye camera's seams: agreement watched in /stats and /health, seams moved off people."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from service_helpers import fast_config, fast_service, wait_for
from test_stitch import texture

from appliance.camera.profiles import Profile, load_profile
from appliance.camera.stitch import render_dual_fisheye
from appliance.config import StitchConfig
from appliance.pipeline import TrackedFrame, TrackReport
from appliance.service.capture import SourceOpener
from appliance.service.seams import SeamKeeper
from appliance.vision.detections import Detections


def _camera_folder(tmp_path, truth: Profile, frames: int = 6, scene=None):
    folder = tmp_path / "dual"
    folder.mkdir()
    for k in range(frames):
        scene_k = np.roll(texture(1440, 720, seed=3) if scene is None else scene, 7 * k, axis=1)
        cv2.imwrite(str(folder / f"{k:03d}.png"), render_dual_fisheye(scene_k, truth, (1440, 720)))
    return folder


def _service(tmp_path, truth: Profile, profile_path: str, scene=None, **stitch):
    folder = _camera_folder(tmp_path, truth, scene=scene)
    cfg = fast_config(source={"uri": str(folder), "paced": True}, stitch={"profile": profile_path, "seam_check_s": 0.3, **stitch})
    return fast_service(cfg, factory=SourceOpener.from_config(cfg))


def _knocked(yaw_deg: float = 184.0) -> Profile:
    nominal = load_profile("generic-dfe")
    lenses = [nominal.lenses[0].model_dump(), {**nominal.lenses[1].model_dump(), "yaw_deg": yaw_deg}]
    return Profile(**{**nominal.model_dump(), "lenses": lenses})


def test_a_calibrated_camera_reports_agreeing_seams(tmp_path):
    svc = _service(tmp_path, load_profile("generic-dfe"), "generic-dfe")
    svc.start()
    try:
        assert wait_for(lambda: svc.stats().as_dict()["seam_agreement_deg"] is not None, timeout=20)
        east, west = svc.stats().as_dict()["seam_agreement_deg"]
        assert east < 0.5 and west < 0.5
        assert svc.health()["seams"] == "ok"
    finally:
        svc.stop()


def test_a_knocked_lens_shows_in_health(tmp_path):
    """The camera's lens 1 was knocked 4 degrees; the profile in use does not know."""
    svc = _service(tmp_path, _knocked(), "generic-dfe")
    svc.start()
    try:
        assert wait_for(lambda: svc.stats().as_dict()["seam_agreement_deg"] is not None, timeout=20)
        assert min(svc.stats().as_dict()["seam_agreement_deg"]) > 1.5
        h = svc.health()
        assert h["seams"].startswith("misaligned") and h["status"] == "degraded"
    finally:
        svc.stop()


def test_a_knocked_lens_is_recalibrated_in_the_background(tmp_path):
    """With recalibrate on, the daemon fits the profile again on live frames, stitches with it and writes it."""
    from test_seam import blocks

    written = tmp_path / "state" / "calibrated.toml"
    written.parent.mkdir()
    svc = _service(tmp_path, _knocked(), "generic-dfe", scene=blocks(seed=2), recalibrate=True, calibrated_profile=str(written))
    svc.start()
    try:
        assert wait_for(lambda: svc.stats().as_dict()["recalibrations"] >= 1, timeout=120), svc.stats().as_dict()
        st = svc.stats().as_dict()
        assert max(st["seam_agreement_deg"]) < 0.5 and st["recalibration_error"] is None
        assert svc.health()["seams"] == "ok"
        # what the stitcher uses from its next frame on is the fit: lens 1 near the knocked camera's 184 degrees
        assert wait_for(lambda: svc.capture.source.profile.lenses[1].yaw_deg != 180.0, timeout=5)
        assert svc.capture.source.profile.lenses[1].yaw_deg == pytest.approx(184.0, abs=0.3)
    finally:
        svc.stop()
    fitted = load_profile(str(written))
    assert fitted.lenses[1].yaw_deg == pytest.approx(184.0, abs=0.3) and max(fitted.seam_residual_deg) < 0.5


def test_a_recalibration_that_cannot_help_keeps_the_profile(tmp_path):
    """A smooth scene, rendered with a knocked lens: the seams' gradients show the misalignment, but there are no
    features to fit on; the fit is refused, the profile stays, the reason shows."""
    svc = _service(tmp_path, _knocked(), "generic-dfe", recalibrate=True)
    svc.start()
    try:
        assert wait_for(
            lambda: svc.stats().as_dict()["recalibration_attempts"] >= 1 and svc.stats().as_dict()["recalibration_error"], timeout=60
        )
        st = svc.stats().as_dict()
        assert st["recalibrations"] == 0 and svc.capture.source.profile.lenses[1].yaw_deg == 180.0
        assert "featureless" in st["recalibration_error"] and svc.health()["seams"].startswith("misaligned")
    finally:
        svc.stop()


class FakeStitched:
    def __init__(self, profile):
        self.profile, self.last_raw, self._offsets = profile, None, (0.0, 0.0)

    @property
    def seam_offsets_deg(self):
        return self._offsets

    def set_seam_offsets(self, offsets):
        self._offsets = tuple(offsets)

    def set_profile(self, profile):
        self.profile = profile


def test_seams_move_off_a_person_standing_on_one(tmp_path):
    profile = load_profile("gear360")
    capture = type("C", (), {"source": FakeStitched(profile)})()
    keeper = SeamKeeper(StitchConfig(), capture, stop=None)
    W, H = 1280, 640
    # gear360's seams are at yaw +-90 deg: a person 6 degrees wide standing on the east one (x = 960)
    box = [960.0 - 10.0, 250.0, 21.0, 120.0]
    view = TrackReport(
        id=1,
        box=box,
        yaw=90.0,
        pitch=-5.0,
        world_yaw=90.0,
        world_pitch=-5.0,
        width_deg=6.0,
        height_deg=34.0,
        yaw_rate=0.0,
        pitch_rate=0.0,
        age=5,
        last_seen=0,
        confidence=0.9,
        seam_crossings=0,
    )
    result = TrackedFrame(0, 0.0, (W, H), [view], Detections.empty())
    keeper.follow(result, now=10.0)
    east, west = capture.source.seam_offsets_deg
    assert abs(east) > 0.5 and abs(west) < 0.25  # only the seam with the person moves (west stays on its grid step nearest 0)
    keeper.follow(result, now=10.1)  # within PLACE_EVERY_S: not again
    assert capture.source.seam_offsets_deg == (east, west)


def test_recalibration_settings_and_profiles_are_checked():
    from appliance.camera.stitch import StitchedSource
    from appliance.errors import ConfigError

    with pytest.raises(ConfigError, match="calibrated_profile"):
        fast_config(stitch={"calibrated_profile": "/var/lib/appliance/fit.txt"})
    src = StitchedSource(type("S", (), {"fps": 30.0, "path": None, "skipped": 0})(), load_profile("generic-dfe"))
    with pytest.raises(ConfigError, match="theta-s does not describe"):
        src.set_profile(load_profile("theta-s"))  # 16:9, not this camera's 2:1
    src.set_profile(load_profile("gear360"))
    assert src.profile.name == "generic-dfe"  # taken at the next frame, on the capture thread
