"""The tracker's compiled kernels against plain numpy formulations of the same arithmetic (``appliance.tracking.kernels``)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from appliance import geometry
from appliance.rotation import pixels_to_vectors
from appliance.tracking import kernels
from appliance.tracking.kalman import CHI2INV95, KalmanFilter
from appliance.tracking.track import boxes_to_xyah

W, H = 1280.0, 640.0


def states(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Kalman states (n, 8) and full symmetric positive definite covariances (n, 8, 8), not the diagonal ones a
    fresh track has (those invert exactly whatever the method)."""
    rng = np.random.default_rng(seed)
    mean = np.column_stack([rng.uniform(0, W, n), rng.uniform(200, 400, n), rng.uniform(0.3, 0.6, n), rng.uniform(40, 200, n)])
    mean = np.column_stack([mean, rng.normal(0, 2, (n, 4))])
    a = rng.normal(0, 1, (n, 8, 8))
    return mean, a @ a.transpose(0, 2, 1) + 0.5 * np.eye(8)


def boxes(m: int, seed: int = 1, width: float = 60.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-50, W + 50, m), rng.uniform(150, 350, m), rng.uniform(10, width, m), rng.uniform(40, 200, m)])


def test_the_prediction_is_f_p_f_transposed_plus_the_process_noise():
    mean, cov = states(7)
    w = np.array([0.05, 0.05, 0.0, 0.05, 0.00625, 0.00625, 0.0, 0.00625])
    new_mean, new_cov = kernels.predict(mean, cov, w, W)
    F = np.eye(8)
    F[:4, 4:] = np.eye(4)
    std = mean[:, 3:4] * w
    std[:, 2], std[:, 6] = 1e-2, 1e-5
    expected = F @ cov @ F.T + np.stack([np.diag(s**2) for s in std])
    np.testing.assert_allclose(new_cov, expected, rtol=1e-12, atol=1e-12)
    moved = mean @ F.T
    moved[:, 0] %= W
    np.testing.assert_allclose(new_mean, moved, rtol=1e-12, atol=1e-9)
    assert (new_mean[:, 0] >= 0).all() and (new_mean[:, 0] < W).all()


def test_the_innovation_inverses_are_those_of_the_projected_covariances():
    mean, cov = states(9, seed=3)
    S_inv, S2_inv = kernels.innovation_inverses(mean, cov, 0.05)
    std = mean[:, 3:4] * np.array([0.05, 0.05, 0.0, 0.05])
    std[:, 2] = 1e-1
    S = cov[:, :4, :4] + np.stack([np.diag(s**2) for s in std])
    np.testing.assert_allclose(S_inv, np.linalg.inv(S), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(S2_inv, np.linalg.inv(S[:, :2, :2]), rtol=1e-9, atol=1e-12)
    # a pivot is needed: a matrix whose first diagonal entry is zero still inverts
    a = np.array([[0.0, 1.0], [1.0, 0.0]])
    out = np.empty((2, 2))
    kernels._invert(a.copy(), out)
    np.testing.assert_allclose(out, np.linalg.inv(a))


def test_the_correction_in_place_is_the_textbook_gain_on_the_rows_given_only():
    mean, cov = states(6, seed=5)
    kf = KalmanFilter(W)
    S_inv = kernels.innovation_inverses(mean, cov, kf.std_pos)[0]
    rows = np.array([4, 1])
    z = mean[rows, :4] + np.array([[3.0, -2.0, 0.01, 4.0], [-W + 5.0, 1.0, -0.02, -3.0]])  # the second across the seam
    m, c = mean.copy(), cov.copy()
    kf.update_rows(m, c, z, rows, S_inv)
    H = np.eye(4, 8)
    for k, t in enumerate(rows):
        gain = cov[t] @ H.T @ S_inv[t]
        innov = z[k] - H @ mean[t]
        innov[0] = (innov[0] + W / 2) % W - W / 2  # the short way round
        expected = mean[t] + gain @ innov
        expected[0] %= W
        np.testing.assert_allclose(m[t], expected, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(c[t], cov[t] - gain @ H @ cov[t], rtol=1e-10, atol=1e-12)
    others = [0, 2, 3, 5]
    assert np.array_equal(m[others], mean[others]) and np.array_equal(c[others], cov[others])
    # the copying form gives the same
    new_mean, new_cov = kf.update(mean[rows], cov[rows], z, S_inv[rows])
    assert np.array_equal(new_mean, m[rows]) and np.array_equal(new_cov, c[rows])


@pytest.mark.parametrize("width", [W, 0.0])
@pytest.mark.parametrize("widest", [60.0, 0.6 * W])
def test_the_overlaps_are_those_of_the_cylinder_and_of_the_plane(width, widest):
    mean, _ = states(8, seed=7)
    b = boxes(9, seed=8, width=widest)
    cost = kernels.iou_cost(mean, b, width)
    track_boxes = np.column_stack(
        [mean[:, 0] - mean[:, 2] * mean[:, 3] / 2, mean[:, 1] - mean[:, 3] / 2, mean[:, 2] * mean[:, 3], mean[:, 3]]
    )
    if width:
        track_boxes[:, 0] %= width
        expected = 1.0 - geometry.cylinder_iou(track_boxes, b, width)
    else:
        expected = 1.0 - geometry.box_iou(track_boxes, b)
    np.testing.assert_allclose(cost, expected, rtol=0, atol=1e-12)
    assert (cost < 1.0).any(), "the scene must hold overlapping pairs to check anything"


@pytest.mark.parametrize("gate", ["box", "position", "either"])
def test_the_gate_is_the_squared_mahalanobis_distance_of_the_filter(gate):
    mean, cov = states(5, seed=11)
    kf = KalmanFilter(W)
    meas = boxes_to_xyah(boxes(7, seed=12), W)
    (proj, S_inv), (_, S2_inv) = kf.innovation_inverses(mean, cov)
    mode = {"box": kernels.GATE_BOX, "position": kernels.GATE_POSITION, "either": kernels.GATE_EITHER}[gate]
    scale = CHI2INV95[4] / CHI2INV95[2]
    charted = np.zeros(5, dtype=bool)
    got = kernels.gating(proj, S_inv, S2_inv, meas[None], W, mode, charted, scale)
    full = kf.gating_distance(mean, cov, meas)
    centre = kf.gating_distance(mean, cov, meas, only_position=True)
    expected = {"box": full, "position": centre, "either": np.minimum(full, centre * scale)}[gate]
    np.testing.assert_allclose(got, expected, rtol=1e-10)
    # a track in a chart (rows of its own measurements) gates on the centre alone, scaled
    charted[2] = True
    per_track = np.broadcast_to(meas, (5,) + meas.shape).copy()
    got = kernels.gating(proj, S_inv, S2_inv, per_track, W, mode, charted, scale)
    np.testing.assert_allclose(got[2], centre[2] * (1.0 if gate == "position" else scale), rtol=1e-10)


def test_the_reach_is_the_angle_a_walker_can_turn():
    rng = np.random.default_rng(13)
    last = pixels_to_vectors(rng.uniform(0, W, 6), rng.uniform(200, 400, 6), W, H).reshape(-1, 3)
    centres = pixels_to_vectors(rng.uniform(0, W, 8), rng.uniform(200, 400, 8), W, H).reshape(-1, 3)
    width = rng.uniform(3, 40, 6)
    hit = rng.uniform(0, 2, 6)
    got = kernels.beyond_reach(last, width, hit, 2.5, centres, 1.5, 0.5, 10.0)
    distance = 0.5 / (2 * np.tan(np.radians(width) / 2))
    reach = np.minimum(10.0 + np.degrees(1.5 * (2.5 - hit) / distance), 180.0)
    angle = np.degrees(np.arccos(np.clip(last @ centres.T, -1, 1)))
    clear = np.abs(angle - reach[:, None]) > 1e-6  # away from the boundary, where rounding could go either way
    assert clear.all()
    assert np.array_equal(got, angle > reach[:, None])
    assert got.any() and not got.all(), "the scene must hold pairs on both sides of the reach"


def test_unit_features_are_numpys_norms_to_the_bit():
    rng = np.random.default_rng(17)
    for dim in (3, 7, 100, 128, 136, 256, 512, 1000):
        f = rng.standard_normal((12, dim)).astype(np.float32)
        f[3] = np.nan
        f[5, 1] = np.nan
        f[7] = 0.0
        present = ~np.isnan(f).any(axis=1)
        g = np.where(present[:, None], f, 0.0).astype(np.float32)
        expected = g / np.maximum(np.sqrt(np.add.reduce(g * g, axis=1, keepdims=True)), 1e-12)
        got, has = kernels.unit_features(f)
        assert np.array_equal(has, present)
        np.testing.assert_array_equal(got, expected)  # the same sums: not one bit off


def test_a_lone_pair_is_a_tracks_only_detection_that_no_other_track_is_near():
    gating = np.array([[1.0, 50.0, 50.0], [50.0, 2.0, 50.0], [50.0, 3.0, 50.0], [50.0, 50.0, 50.0]])
    iou = np.ones((4, 3))
    iou[0, 0] = 0.3
    iou[3, 2] = 0.5  # overlapping, outside the gate: near
    only = kernels.lone_pairs(gating, iou, 9.4877, 0.7)
    # track 0 alone with detection 0; detection 1 is near two tracks; track 3's overlap passes the IoU stage
    assert only.tolist() == [0, -1, -1, 2]
    iou[3, 2] = 0.8  # overlapping but beyond the IoU stage's ceiling
    assert kernels.lone_pairs(gating, iou, 9.4877, 0.7).tolist() == [0, -1, -1, -1]


def test_pairs_by_row_are_the_nonzero_pairs_in_order():
    allowed = np.random.default_rng(19).random((6, 9)) < 0.3
    bounds, cols = kernels.pairs_by_row(allowed)
    rows, expected = np.nonzero(allowed)
    assert cols.tolist() == expected.tolist()
    assert bounds.tolist() == np.searchsorted(rows, np.arange(7)).tolist()


def test_the_nearest_cosine_is_the_largest_dot_product():
    rng = np.random.default_rng(23)
    gallery = rng.standard_normal((40, 256)).astype(np.float32)
    gallery /= np.linalg.norm(gallery, axis=1, keepdims=True)
    features = rng.standard_normal((5, 256)).astype(np.float32)
    features /= np.linalg.norm(features, axis=1, keepdims=True)
    cost = np.full((3, 5), 7.0)
    kernels.nearest_cosine(cost, 1, gallery, features, np.array([0, 3, 4]))
    expected = 1.0 - (gallery.astype(np.float64) @ features.T.astype(np.float64)).max(axis=0)
    np.testing.assert_allclose(cost[1, [0, 3, 4]], expected[[0, 3, 4]], atol=1e-5)
    assert (cost[[0, 2]] == 7.0).all() and (cost[1, [1, 2]] == 7.0).all()


def test_measurements_and_new_tracks():
    b = boxes(5, seed=29)
    z = kernels.box_measurements(b, W)
    np.testing.assert_allclose(z[:, 0], np.mod(b[:, 0] + b[:, 2] / 2, W))
    np.testing.assert_allclose(z[:, 1:], np.column_stack([b[:, 1] + b[:, 3] / 2, b[:, 2] / b[:, 3], b[:, 3]]))
    w = np.array([0.1, 0.1, 0.0, 0.1, 0.0625, 0.0625, 0.0, 0.0625])
    mean, cov = kernels.initiate(z, w, W)
    assert np.array_equal(mean[:, :4], z) and not mean[:, 4:].any()
    std = z[:, 3:4] * w
    std[:, 2], std[:, 6] = 1e-2, 1e-5
    assert np.array_equal(cov, np.stack([np.diag(s**2) for s in std]))


def test_the_kernels_run_where_nothing_can_be_cached(tmp_path):
    """A read-only install with no NUMBA_CACHE_DIR: numba finds nowhere to cache (here: no locator but the zip
    file's, which declines), and the tracking package still imports and its kernels run, compiled in the process."""
    code = (
        "import numpy as np\n"
        "from appliance.tracking import Tracker, kernels\n"
        "print(kernels.box_measurements(np.array([[1270.0, 300.0, 40.0, 120.0]]), 1280.0)[0].tolist())\n"
    )
    env = {**os.environ, "NUMBA_CACHE_LOCATOR_CLASSES": "numba.core.caching.ZipCacheLocator"}
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == str([10.0, 360.0, 40.0 / 120.0, 120.0])
