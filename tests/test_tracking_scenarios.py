"""Scenario tests on scripted detections (no images): one ID per person, all the way round."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from track_helpers import ids_per_person, run_tracker

from appliance.evaluation.simulate import Scenario, SimulatedDetector, ground_truth, person

W, H, N = 1280, 720, 180
t = np.arange(N) / 30.0


def scenario(name, *people, frames=N):
    return Scenario(name, list(people), frames, W, H)


SCENARIOS = {
    "cross left to right": scenario("lr", person(160 + 20 * t)),
    "cross right to left": scenario("rl", person(-160 - 20 * t)),
    "stand on the seam": scenario("stand", person(180 + 0.5 * np.sin(t), frames=N)),
    "two cross each other on the seam": scenario("two", person(165 + 15 * t, pitch=-4), person(-165 - 15 * t, pitch=-6, depth=2.0)),
    "run around the camera": scenario("run", person(-180 + 120 * t), frames=N),
    "occluded behind another": scenario(
        "occl", person(-30 + 20 * t, depth=1.0), person(0, pitch=-3, width_deg=7, height_deg=22, frames=N, depth=2.0)
    ),
}


def crosses(sc):
    return any(np.floor((p.yaw + 180) / 360).min() != np.floor((p.yaw + 180) / 360).max() for p in sc.people)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_one_id_per_person(name):
    sc = SCENARIOS[name]
    gt = ground_truth(sc)
    dets = SimulatedDetector(miss_rate=0.05, jitter=0.03, false_positives=0.0, seed=3).run(sc, gt)
    ids, dup = ids_per_person(run_tracker(dets, W), gt, W)
    assert set(ids) == set(range(1, len(sc.people) + 1)), f"someone was never tracked: {ids}"
    for pid, lst in ids.items():
        assert len(lst) == 1, f"person {pid} got IDs {lst}"
    assert dup == 0
    assert len({lst[0] for lst in ids.values()}) == len(ids)  # nobody shares an ID


def test_scenarios_cross_the_seam():
    # the test above would prove little if the people never reached the seam
    for name in ("cross left to right", "cross right to left", "two cross each other on the seam", "run around the camera"):
        assert crosses(SCENARIOS[name]), name


@pytest.mark.parametrize("name", ["cross left to right", "cross right to left", "run around the camera"])
def test_plain_deepsort_breaks_at_the_seam(name):
    """The baseline without cylinder handling switches ID where the cylinder tracker does not."""
    sc = SCENARIOS[name]
    gt = ground_truth(sc)
    dets = SimulatedDetector(miss_rate=0.0, jitter=0.02, false_positives=0.0, seed=1).run(sc, gt)
    # plain: boxes across the seam are cut at the edge, as a plain detector gives them
    plain = []
    for fd in dets:
        b = fd.boxes.copy()
        x2 = np.minimum(b[:, 0] + b[:, 2], W)
        b[:, 2] = x2 - b[:, 0]
        plain.append(type(fd)(b, fd.scores, fd.features, fd.gt_ids))
    ids, _ = ids_per_person(run_tracker(plain, None, use_features=False), gt, W)
    assert max(len(v) for v in ids.values()) >= 2


def test_seam_crossings_are_counted():
    from track_helpers import params

    from appliance.pipeline import build_tracker

    sc = SCENARIOS["cross left to right"]
    dets = SimulatedDetector(miss_rate=0.0, jitter=0.01, false_positives=0.0).run(sc)
    tr = build_tracker(params(), W)
    for fd in dets:
        tr.predict()
        tr.update(fd.boxes, fd.scores, fd.features)
    (track,) = tr.output_tracks()
    assert track.seam_crossings == 1


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(shift=st.floats(0, W, exclude_max=True), name=st.sampled_from(list(SCENARIOS)))
def test_yaw_rotation_changes_nothing(shift, name):
    """Rolling every frame by any number of pixels keeps the IDs' continuity and the number of tracks."""
    sc = SCENARIOS[name]
    gt = ground_truth(sc)
    dets = SimulatedDetector(miss_rate=0.05, jitter=0.03, false_positives=0.05, seed=5).run(sc, gt)
    ref = run_tracker(dets, W)
    rolled = run_tracker(dets, W, shift=shift)
    assert [len(f) for f in ref] == [len(f) for f in rolled]
    assert [[tid for tid, _ in f] for f in ref] == [[tid for tid, _ in f] for f in rolled]
    ids_ref, dup_ref = ids_per_person(ref, gt, W)
    ids_rot, dup_rot = ids_per_person(rolled, gt, W, shift=shift)
    assert ids_ref == ids_rot and dup_ref == dup_rot
