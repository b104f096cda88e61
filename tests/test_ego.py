"""Tracking on a moving platform: the camera's rotation per frame, pushed headings, the mount, rates from timestamps."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from service_helpers import IterSource, fast_service, wait_for

from appliance.camera.frames import Frame
from appliance.camera.mount import INVERTED, MountedSource, mount_matrix
from appliance.camera.synthetic import SyntheticSource
from appliance.config import ApplianceConfig, EgoConfig, MountConfig, with_overrides
from appliance.errors import ConfigError
from appliance.pipeline import CameraMotion, Pipeline
from appliance.rotation import matrix_to_ypr, ypr_to_matrix
from appliance.service.api import create_app
from appliance.service.heading import ExternalHeading, HeadingJump
from appliance.vision.detections import Detections, StageTimes
from appliance.vision.egomotion import RotationEstimate

W, H = 1280, 640


class WorldPerson:
    """A detector that sees one person standing still in the world while the camera turns by ``camera_yaw(t)``."""

    mode, is_fallback, description, tiles_per_frame, timing = "proposed", False, "scripted", 1, StageTimes()

    def __init__(self, world_yaw=30.0, yaw_speed=0.0):
        self.world_yaw, self.yaw_speed, self.camera_yaw, self.t = world_yaw, yaw_speed, 0.0, 0.0

    def detect(self, frame):
        yaw = self.world_yaw + self.yaw_speed * self.t - self.camera_yaw  # where a camera turned right sees it
        cx = ((yaw + 180.0) / 360.0 * W) % W
        box = np.array([[(cx - 16) % W, 300.0, 32.0, 96.0]])
        return Detections(box, np.array([0.9]), np.array([0]))

    def close(self):
        pass


def run_turning(compensate: bool, deg_per_frame: float, frames: int = 60, fps: float = 15.0):
    cfg = with_overrides(ApplianceConfig(), reid={"enabled": False}, ego={"enabled": compensate, "estimate": False})
    det = WorldPerson()
    pipe = Pipeline(cfg, detector=det, embedder=None, fps=fps)
    image = np.zeros((H, W, 3), np.uint8)
    ids, world, tracked = set(), [], 0
    for k in range(frames):
        det.t, det.camera_yaw = k / fps, deg_per_frame * max(0, k - 10)  # still, then turning at once
        result = pipe.process(image, k, k / fps, external=ypr_to_matrix(det.camera_yaw, 0.0, 0.0) if compensate else None)
        ids |= {t.id for t in result.tracks}
        world += [t.world_yaw for t in result.tracks]
        tracked += k > 10 and len(result.tracks) == 1
    return ids, world, result, tracked / (frames - 11)


def test_tracks_are_carried_through_the_camera_rotation():
    """A robot turning 8 deg (28 px) a frame at 15 fps: one ID when compensated, lost without."""
    ids, world, last, tracked = run_turning(True, 8.0)
    assert len(ids) == 1 and tracked == 1.0
    assert np.ptp(world[-20:]) < 1.0 and abs(world[-1] - 30.0) < 1.0  # the person stays put in the world
    assert abs(last.tracks[0].yaw_rate) < 3.0  # the person's own motion: none
    assert last.ego.source == "external" and last.ego.rate_dps == pytest.approx(8.0 * 15, rel=0.05)
    _, _, _, tracked_off = run_turning(False, 8.0)
    assert tracked_off < 0.1  # each new position is too far from the prediction: the person is lost while it turns


def test_rates_come_from_timestamps_at_15_and_30_fps():
    for fps in (15.0, 30.0):
        cfg = with_overrides(ApplianceConfig(), reid={"enabled": False}, ego={"enabled": False})
        det = WorldPerson(world_yaw=-60.0, yaw_speed=20.0)
        pipe = Pipeline(cfg, detector=det, embedder=None, fps=30.0)  # the nominal rate is not what counts
        image = np.zeros((H, W, 3), np.uint8)
        for k in range(int(4 * fps)):
            det.t = k / fps
            result = pipe.process(image, k, k / fps)
        (track,) = result.tracks
        assert track.yaw_rate == pytest.approx(20.0, rel=0.1), fps
        assert abs(track.pitch_rate) < 1.0


class FixedEstimator:
    def __init__(self, R):
        self.R = R

    def estimate(self, frame, exclude_boxes=None):
        return RotationEstimate(self.R, True, "features", 50, "", 1.0)


def test_a_pushed_heading_overrides_the_estimate_and_expires():
    image = np.zeros((8, 16, 3), np.uint8)
    motion = CameraMotion(EgoConfig(), estimator=FixedEstimator(ypr_to_matrix(-2.0, 0, 0)))
    first = motion.update(image, 1 / 15, external=ypr_to_matrix(90.0, 0, 0))
    assert first.source == "external" and matrix_to_ypr(first.rotation)[0] == pytest.approx(-2.0)  # the first: the image's
    second = motion.update(image, 1 / 15, external=ypr_to_matrix(100.0, 0, 0))
    assert second.source == "external" and matrix_to_ypr(second.rotation)[0] == pytest.approx(-10.0)
    assert matrix_to_ypr(second.orientation)[0] == pytest.approx(100.0)
    third = motion.update(image, 1 / 15, external=None)  # expired: back to the estimate, from the pushed heading on
    assert third.source == "image" and matrix_to_ypr(third.orientation)[0] == pytest.approx(102.0)

    heading = ExternalHeading(max_age_s=0.5)
    assert heading.fresh(100.0) is None
    heading.push(45.0, 0.0, 0.0, timestamp=100.0, now=100.0)
    assert heading.fresh(100.4) is not None and heading.fresh(100.6) is None
    heading.push(10.0, 0.0, 0.0, timestamp=99.0, now=100.7)  # older than the one held: changes nothing
    assert matrix_to_ypr(heading.fresh(100.2))[0] == pytest.approx(45.0)


def test_an_unsure_estimate_is_no_rotation():
    motion = CameraMotion(EgoConfig(), estimator=type("E", (), {"estimate": lambda self, f, b=None: RotationEstimate(reason="blank")})())
    ego = motion.update(np.zeros((8, 16, 3), np.uint8), 1 / 30)
    assert ego.source == "none" and not ego.reliable and np.allclose(ego.rotation, np.eye(3)) and ego.reason == "blank"


def test_an_inverted_mount_is_turned_upright():
    scene = SyntheticSource(width=W, height=H).render(1.0)
    from appliance.rotation import EquirectRotator

    upside_down = EquirectRotator().apply(scene, INVERTED)  # what a camera hung upside down delivers
    assert np.abs(upside_down.astype(int) - scene).mean() > 20
    src = MountedSource(IterSource([Frame(0, 0.0, upside_down)], fps=15.0), mount_matrix(MountConfig(orientation="inverted")))
    (frame,) = list(src)
    band = slice(H // 4, 3 * H // 4)
    assert np.abs(frame.image[band].astype(int) - scene[band]).mean() < 6  # two bilinear resamplings
    assert mount_matrix(MountConfig()) is None
    tilted = mount_matrix(MountConfig(pitch_deg=10.0))
    assert math.isclose(matrix_to_ypr(tilted)[1], 10.0, abs_tol=1e-9)
    with pytest.raises(ConfigError, match="mount.orientation"):
        with_overrides(ApplianceConfig(), mount={"orientation": "sideways"})


def test_post_ego_validates_and_changes_nothing_on_bad_input():
    svc = fast_service()
    with TestClient(create_app(svc)) as c:
        bad = [
            {"yaw": 1000},
            {"yaw": 10, "pitch": 91},
            {"yaw": "NaN"},
            {"pitch": 3},
            {"yaw": 1, "speed": 2},
            {"yaw": 1, "timestamp": 4e9},
            {"yaw": 1, "timestamp": -5},
        ]
        for body in bad:
            r = c.post("/ego", json=body)
            assert r.status_code == 422, body
        assert c.post("/ego", content=b"not json", headers={"Content-Type": "application/json"}).status_code == 422
        assert svc.heading.pushed == 0 and svc.heading.latest is None
        assert c.get("/stats").json()["external_headings"] == 0
        ok = c.post("/ego", json={"yaw": 30.0, "pitch": 2.0, "roll": -1.0})
        assert ok.status_code == 200 and ok.json()["fresh"] is True
        assert svc.heading.latest.yaw_deg == 30.0
        stale = c.post("/ego", json={"yaw": 31.0, "timestamp": 1.0}).json()
        assert stale["accepted"] and not stale["fresh"]
        assert wait_for(lambda: "camera" in c.get("/tracks").json())
        st = c.get("/stats").json()
        assert st["external_headings"] == 2 and st["ego_source"] in ("external", "none", "image")


def test_post_ego_refuses_a_heading_that_jumps_and_counts_it():
    svc = fast_service()  # ego.max_rate_deg_s 720, external_max_age_s 0.5
    t0 = time.time() - 3.0
    with TestClient(create_app(svc)) as c:
        assert c.post("/ego", json={"yaw": 0.0, "timestamp": t0}).status_code == 200
        flipped = c.post("/ego", json={"yaw": 180.0, "timestamp": t0 + 0.01})  # half a turn in 10 ms: 18,000 deg/s
        assert flipped.status_code == 409
        assert "max_rate_deg_s" in flipped.json()["detail"] and "180.0 deg" in flipped.json()["detail"]
        assert svc.heading.latest.yaw_deg == 0.0 and svc.heading.pushed == 1 and svc.heading.refused_jumps == 1
        st = c.get("/stats").json()
        assert st["external_heading_jumps_refused"] == 1 and st["external_headings"] == 1
        # stamped at the same instant: the pair counts as 10 ms apart, so 90 deg at once is refused too
        assert c.post("/ego", json={"yaw": 90.0, "timestamp": t0}).status_code == 409
        # the full rotation counts, not the yaw alone: rolled over in 20 ms
        assert c.post("/ego", json={"yaw": 0.0, "roll": 170.0, "timestamp": t0 + 0.02}).status_code == 409
        assert svc.heading.refused_jumps == 3 and svc.heading.latest.yaw_deg == 0.0
        # a plausible turn: 30 deg over 0.4 s (75 deg/s)
        assert c.post("/ego", json={"yaw": 30.0, "timestamp": t0 + 0.4}).status_code == 200
        assert svc.heading.latest.yaw_deg == 30.0
        # more than external_max_age_s after the latest accepted: a new start, whatever the turn
        anchor = c.post("/ego", json={"yaw": -150.0, "timestamp": t0 + 1.0})
        assert anchor.status_code == 200 and anchor.json()["accepted"]
        assert svc.heading.latest.yaw_deg == -150.0 and svc.heading.pushed == 3
        assert c.get("/stats").json()["external_heading_jumps_refused"] == 3


def test_the_rate_limit_of_pushed_headings():
    heading = ExternalHeading(max_age_s=0.5, max_rate_deg_s=720.0)
    heading.push(179.0, 0.0, 0.0, timestamp=100.0, now=100.0)
    heading.push(-179.0, 0.0, 0.0, timestamp=100.005, now=100.0)  # across +-180: a 2 deg turn
    heading.push(-176.0, 0.0, 0.0, timestamp=100.005, now=100.0)  # 3 deg at once: within the 10 ms floor's 7.2
    with pytest.raises(HeadingJump):
        heading.push(-160.0, 0.0, 0.0, timestamp=100.015, now=100.0)  # 16 deg in 10 ms: 1,600 deg/s
    heading.push(150.0, 0.0, 0.0, timestamp=99.95, now=100.1)  # a late sample, 34 deg over 55 ms before the latest: 618 deg/s
    assert heading.latest.yaw_deg == -176.0 and heading.refused_jumps == 1 and heading.pushed == 4
    with pytest.raises(HeadingJump):
        heading.push(0.0, 0.0, 0.0, timestamp=100.2, now=100.2)  # 176 deg in 195 ms: 903 deg/s
    assert heading.refused_jumps == 2
    heading.push(0.0, 0.0, 0.0, timestamp=100.506, now=100.506)  # 0.501 s after the latest accepted: a new start
    assert heading.latest.yaw_deg == 0.0
    with pytest.raises(ValueError, match="finite"):
        heading.push(float("nan"), 0.0, 0.0, timestamp=101.0, now=101.0)
    unlimited = ExternalHeading(max_age_s=0.5, max_rate_deg_s=0.0)
    unlimited.push(0.0, 0.0, 0.0, timestamp=1.0, now=1.0)
    unlimited.push(180.0, 0.0, 0.0, timestamp=1.0, now=1.0)
    assert unlimited.latest.yaw_deg == 180.0 and unlimited.refused_jumps == 0
    assert EgoConfig().max_rate_deg_s == 720.0
