import numpy as np
import pytest

from appliance.tracking import KalmanFilter
from appliance.tracking.distances import nearest_cosine_cost, normalize
from appliance.tracking.matching import matching_cascade, min_cost_matching
from appliance.tracking.track import boxes_to_xyah, xyah_to_boxes
from appliance.vision.reid import crop_wrapped

W = 1280.0


def test_xyah_round_trip_across_the_seam():
    boxes = np.array([[1270.0, 100, 30, 90], [5.0, 200, 40, 100]])
    xyah = boxes_to_xyah(boxes, W)
    assert xyah[0, 0] == pytest.approx(5.0)  # center past the seam
    np.testing.assert_allclose(xyah_to_boxes(xyah, W), boxes)


def test_kalman_innovation_takes_the_short_way():
    kf = KalmanFilter(W)
    mean, cov = kf.initiate(np.array([[1278.0, 300, 0.4, 100]]))
    for _ in range(3):
        mean, cov = kf.predict(mean, cov)
    # a measurement 4 px further right, i.e. past the seam at x = 2
    d = kf.gating_distance(mean, cov, np.array([[2.0, 300, 0.4, 100], [640.0, 300, 0.4, 100]]))
    assert d[0, 0] < 1.0 and d[0, 1] > 100  # the gate is 9.49
    mean, cov = kf.update(mean, cov, np.array([[2.0, 300, 0.4, 100]]))
    assert 0 <= mean[0, 0] < 10  # wrapped, not pulled back through the whole panorama


def test_kalman_matches_plain_filter_away_from_the_seam():
    z = np.array([[600.0, 300, 0.4, 100]])
    a, b = KalmanFilter(W), KalmanFilter(None)
    ma, ca = a.initiate(z)
    mb, cb = b.initiate(z)
    for k in range(5):
        ma, ca = a.predict(ma, ca)
        mb, cb = b.predict(mb, cb)
        zz = z + [[3.0 * k, 0.5, 0, 0.2]]
        ma, ca = a.update(ma, ca, zz)
        mb, cb = b.update(mb, cb, zz)
    np.testing.assert_allclose(ma, mb)
    np.testing.assert_allclose(ca, cb)
    assert ma[0, 4] > 1.0  # it learned the velocity


def test_constant_velocity_prediction_wraps():
    kf = KalmanFilter(W)
    mean, cov = kf.initiate(np.array([[1270.0, 300, 0.4, 100]]))
    mean[0, 4] = 5.0
    for _ in range(4):
        mean, cov = kf.predict(mean, cov)
    assert mean[0, 0] == pytest.approx(10.0)


def test_min_cost_matching_refuses_expensive_pairs():
    cost = np.array([[0.1, 0.9], [0.8, 0.95]])
    m, ut, ud = min_cost_matching(lambda t, d: cost[np.ix_(t, d)], 0.5, [0, 1], [0, 1])
    assert m == [(0, 0)] and ut == [1] and ud == [1]


def test_cascade_lets_recent_tracks_choose_first():
    cost = np.array([[0.3], [0.1]])  # track 1 fits better, but track 0 was seen more recently
    m, ut, ud = matching_cascade(lambda t, d: cost[np.ix_(t, d)], 0.5, [1, 2], [0, 1], [0])
    assert m == [(0, 0)] and ut == [1] and ud == []


def test_nearest_cosine_cost():
    g = [normalize(np.array([[1.0, 0], [0, 1.0]])), np.zeros((0, 2), np.float32), normalize(np.array([[-1.0, 0]]))]
    f = normalize(np.array([[1.0, 0.0], [0.6, 0.8]]))
    c = nearest_cosine_cost(g, f)
    np.testing.assert_allclose(c, [[0.0, 0.2], [1.0, 1.0], [2.0, 1.6]], atol=1e-6)


def test_crop_across_the_seam_is_stitched():
    frame = np.zeros((100, 200, 3), np.uint8)
    frame[:, :, 0] = np.arange(200)[None, :]
    crop = crop_wrapped(frame, (190, 10, 20, 30), width=200)
    assert crop.shape == (30, 20, 3)
    assert crop[0, :, 0].tolist() == list(range(190, 200)) + list(range(0, 10))
    rolled = np.roll(frame, -100, axis=1)  # the same scene seen with yaw turned by half a turn
    np.testing.assert_array_equal(crop_wrapped(rolled, (90, 10, 20, 30), width=200), crop)
    # plain crops are clipped at the image edge
    assert crop_wrapped(frame, (190, 10, 20, 30)).shape == (30, 10, 3)


def test_kalman_equals_the_textbook_equations():
    """The written-out predict and the update with a cached inverse equal F P F^T + Q and K = P H^T S^-1."""
    rng = np.random.default_rng(4)
    kf = KalmanFilter(None)
    mean, cov = kf.initiate(rng.uniform(50, 500, (3, 4)))
    A = rng.normal(size=(3, 8, 8))
    cov = cov + 0.1 * A @ A.transpose(0, 2, 1)  # a full covariance, not just the diagonal
    F = np.eye(8)
    F[:4, 4:] = np.eye(4)
    h = mean[:, 3]
    q = np.stack(
        [np.diag(np.array([h[i] / 20, h[i] / 20, 1e-2, h[i] / 20, h[i] / 160, h[i] / 160, 1e-5, h[i] / 160]) ** 2) for i in range(3)]
    )
    m2, c2 = kf.predict(mean, cov)
    np.testing.assert_allclose(m2, mean @ F.T)
    np.testing.assert_allclose(c2, F @ cov @ F.T + q, rtol=1e-12, atol=1e-9)
    z = m2[:, :4] + rng.normal(size=(3, 4))
    H = np.eye(4, 8)
    r = np.stack([np.diag(np.array([m2[i, 3] / 20, m2[i, 3] / 20, 1e-1, m2[i, 3] / 20]) ** 2) for i in range(3)])
    S = H @ c2 @ H.T + r
    K = c2 @ H.T @ np.linalg.inv(S)
    want_m = m2 + np.einsum("nij,nj->ni", K, z - m2[:, :4])
    want_c = (np.eye(8) - K @ H) @ c2
    m3, c3 = kf.update(m2, c2, z)
    np.testing.assert_allclose(m3, want_m, rtol=1e-9)
    np.testing.assert_allclose(c3, want_c, rtol=1e-7, atol=1e-7)


# -- detections that looked at part of the panorama --------------------------------------------------


def confirmed_tracker(boxes, frames=4):
    from appliance.tracking import Tracker

    tr = Tracker(640.0, n_init=2, max_age=3)
    for _ in range(frames):
        tr.step(np.array(boxes, float), np.full(len(boxes), 0.9))
    assert all(t.is_confirmed() for t in tr.tracks)
    return tr


def test_a_track_the_detection_did_not_look_at_is_neither_matched_nor_missed():
    from appliance.tracking import Footprint

    tr = confirmed_tracker([[100, 100, 20, 50], [400, 100, 20, 50]])
    ids = [t.track_id for t in tr.tracks]
    only_first = Footprint(np.array([True, False]), np.array([True, False]))
    for _ in range(10):  # far beyond max_age: the second track must survive, unmissed
        tr.predict(footprint=only_first)
        tr.update(np.array([[100, 100, 20, 50.0]]), np.array([0.9]), footprint=only_first)
    assert [t.track_id for t in tr.tracks] == ids
    assert [t.time_since_update for t in tr.tracks] == [0, 0]
    # the same frames with a full detection that finds only the first person: the second one dies
    tr.predict()
    tr.update(np.array([[100, 100, 20, 50.0]]), np.array([0.9]))
    assert tr.tracks[1].time_since_update == 1
    for _ in range(4):
        tr.step(np.array([[100, 100, 20, 50.0]]), np.array([0.9]))
    assert [t.track_id for t in tr.tracks] == ids[:1]


def test_a_seen_track_may_match_a_detection_and_a_box_outside_never_takes_an_unseen_track():
    from appliance.tracking import Footprint

    tr = confirmed_tracker([[100, 100, 20, 50], [400, 100, 20, 50]])
    ids = [t.track_id for t in tr.tracks]
    # both seen (in the picture), the second not expected: it matches the box that is there, or is left alone
    seen_only = Footprint(np.array([True, True]), np.array([True, False]))
    tr.predict(footprint=seen_only)
    tr.update(np.array([[100, 100, 20, 50.0], [402, 100, 20, 50.0]]), np.array([0.9, 0.9]), footprint=seen_only)
    assert [t.track_id for t in tr.tracks] == ids and tr.tracks[1].mean[0] > 410.5
    tr.predict(footprint=seen_only)
    tr.update(np.array([[100, 100, 20, 50.0]]), np.array([0.9]), footprint=seen_only)
    assert tr.tracks[1].time_since_update == 0  # not expected: no miss
    # not seen: a box right on it starts a new track instead of updating the unseen one
    unseen = Footprint(np.array([True, False]), np.array([True, False]))
    tr.predict(footprint=unseen)
    tr.update(np.array([[100, 100, 20, 50.0], [402, 100, 20, 50.0]]), np.array([0.9, 0.9]), footprint=unseen)
    assert len(tr.tracks) == 3 and tr.tracks[2].hits == 1


def test_a_tentative_track_outside_the_detection_survives():
    from appliance.tracking import Footprint, Tracker

    tr = Tracker(640.0, n_init=3)
    tr.step(np.array([[100, 100, 20, 50.0], [400, 100, 20, 50.0]]), np.array([0.9, 0.9]))
    cov = Footprint(np.array([True, False]), np.array([True, False]))
    tr.predict(footprint=cov)
    tr.update(np.zeros((0, 4)), np.zeros(0), footprint=cov)
    assert len(tr.tracks) == 1 and tr.tracks[0].mean[0] > 300  # the first died at its miss, the second waits


def test_footprint_must_fit_the_tracks():
    from appliance.tracking import Footprint

    with pytest.raises(ValueError, match="subset"):
        Footprint(np.array([False]), np.array([True]))
    tr = confirmed_tracker([[100, 100, 20, 50]])
    with pytest.raises(ValueError, match="footprint of 2 tracks for 1"):
        tr.predict(footprint=Footprint(np.ones(2, bool), np.ones(2, bool)))


def test_a_track_a_view_started_needs_n_init_views_hits():
    from appliance.tracking import Tracker

    tr = Tracker(640.0, n_init=2, n_init_views=4)
    boxes, scores = np.array([[100, 100, 20, 50.0], [400, 100, 20, 50.0]]), np.array([0.9, 0.9])
    from_view = np.array([False, True])  # the second person only a perspective view saw
    for hits in range(1, 5):
        tr.predict()
        tr.update(boxes, scores, from_view=from_view)
        confirmed = [t.is_confirmed() for t in tr.tracks]
        assert confirmed == [hits >= 2, hits >= 4], hits
    # a miss before the fourth hit ends a view-born track, as any tentative one
    tr2 = Tracker(640.0, n_init=2, n_init_views=4)
    for _ in range(2):
        tr2.predict()
        tr2.update(boxes[1:], scores[1:], from_view=np.array([True]))
    tr2.predict()
    tr2.update(np.zeros((0, 4)), np.zeros(0))
    assert tr2.tracks == []
