"""The daemon and a dual-fisheye camera's seams: agreement watched in /stats and /health, seams moved off people."""

from __future__ import annotations

import cv2
import numpy as np
from service_helpers import fast_config, fast_service, wait_for
from test_stitch import texture

from appliance.camera.profiles import Profile, load_profile
from appliance.camera.stitch import render_dual_fisheye
from appliance.config import StitchConfig
from appliance.pipeline import TrackedFrame, TrackView
from appliance.service.capture import SourceOpener
from appliance.service.seams import SeamKeeper
from appliance.vision.detections import Detections


def _camera_folder(tmp_path, truth: Profile, frames: int = 6):
    folder = tmp_path / "dual"
    folder.mkdir()
    for k in range(frames):
        scene = np.roll(texture(1440, 720, seed=3), 7 * k, axis=1)
        cv2.imwrite(str(folder / f"{k:03d}.png"), render_dual_fisheye(scene, truth, (1440, 720)))
    return folder


def _service(tmp_path, truth: Profile, profile_path: str):
    folder = _camera_folder(tmp_path, truth)
    cfg = fast_config(source={"uri": str(folder), "paced": True}, stitch={"profile": profile_path, "seam_check_s": 0.3})
    return fast_service(cfg, factory=SourceOpener.from_config(cfg))


def test_a_calibrated_camera_reports_agreeing_seams(tmp_path):
    svc = _service(tmp_path, load_profile("generic-dfe"), "generic-dfe")
    svc.start()
    try:
        assert wait_for(lambda: svc.stats()["seam_agreement_deg"] is not None, timeout=20)
        east, west = svc.stats()["seam_agreement_deg"]
        assert east < 0.5 and west < 0.5
        assert svc.health()["seams"] == "ok"
    finally:
        svc.stop()


def test_a_knocked_lens_shows_in_health(tmp_path):
    """The camera's lens 1 was knocked 4 degrees; the profile in use does not know."""
    nominal = load_profile("generic-dfe")
    lenses = [nominal.lenses[0].model_dump(), {**nominal.lenses[1].model_dump(), "yaw_deg": 184.0}]
    knocked = Profile(**{**nominal.model_dump(), "lenses": lenses})
    svc = _service(tmp_path, knocked, "generic-dfe")
    svc.start()
    try:
        assert wait_for(lambda: svc.stats()["seam_agreement_deg"] is not None, timeout=20)
        assert min(svc.stats()["seam_agreement_deg"]) > 1.5
        h = svc.health()
        assert h["seams"].startswith("misaligned") and h["status"] == "degraded"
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


def test_seams_move_off_a_person_standing_on_one(tmp_path):
    profile = load_profile("gear360")
    capture = type("C", (), {"source": FakeStitched(profile)})()
    keeper = SeamKeeper(StitchConfig(), capture, stop=None)
    W, H = 1280, 640
    # gear360's seams are at yaw +-90 deg: a person 6 degrees wide standing on the east one (x = 960)
    box = [960.0 - 10.0, 250.0, 21.0, 120.0]
    view = TrackView(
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
