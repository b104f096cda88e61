"""The tracker's per-frame arithmetic, compiled (numba): one call per stage instead of dozens of small numpy calls.

At a handful of people a frame's arrays are a few dozen numbers, so numpy's cost was its fixed cost per call
(about 1-3 microseconds) times some 400 calls, not the arithmetic. Each kernel here does one stage over every
track (and detection) in one call: the Kalman prediction, correction and innovation inverses, the overlaps, the
gate, the reach, the lone pairs, the detections' measurements and unit features, the births, the appearance cost.

The formulas and the order of their sums are those of the numpy code they replaced (``KalmanFilter``,
``geometry.cylinder_iou``, ``reach.reach_deg``; the unit features even sum as numpy's pairwise summation does),
so the tracks are the same to the last bit; the one exception is the appearance dot product, summed in whatever
order the vector unit likes, as a BLAS does. ``tests/test_kernels.py`` checks each against a plain numpy
formulation.

Compiled once per machine into numba's cache (beside this file, or ``NUMBA_CACHE_DIR``: the service unit points it
at the cache directory systemd gives it), some 15-20 s; loaded in about half a second, before the loop's first
frame (``warm.compile_kernels``). The kernels release the interpreter lock (``nogil``): the loop's other threads
run while one tracks. numba compiles a kernel once per argument layout, so the callers pass whole arrays, never
slices whose layout would depend on their size.

Shapes: N tracks, M detections; ``mean`` (N, 8) and ``cov`` (N, 8, 8) Kalman states on (cx, cy, aspect,
height) and their velocities; ``width`` the cylinder's circumference, 0 on a plain image.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: gate modes (``association.GATES``): the box's four numbers, the centre's two, or the better of the two
GATE_BOX, GATE_POSITION, GATE_EITHER = 0, 1, 2


def _compiled(**options):
    """A kernel compiled on first call, into numba's cache where one is writable; where none is (a read-only install
    with no ``NUMBA_CACHE_DIR``), compiled anew in each process rather than failing at import."""

    def compile_(kernel):
        try:
            return numba.njit(cache=True, nogil=True, **options)(kernel)
        except RuntimeError:  # numba: "cannot cache function ...: no locator available"
            return numba.njit(nogil=True, **options)(kernel)

    return compile_


_jit = _compiled()


@_jit
def _wrap(x: float, width: float) -> float:
    """x into [0, width) on a cylinder (``np.mod``'s rounding); unchanged on a plain image (width 0)."""
    return x % width if width > 0.0 else x


@_jit
def _short_way(dx: float, width: float) -> float:
    """An offset in x taken the short way round a cylinder of circumference ``width`` (as given on a plain image)."""
    return (dx + width / 2.0) % width - width / 2.0 if width > 0.0 else dx


@_jit
def predict(mean: np.ndarray, cov: np.ndarray, weights: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """One constant-velocity step for all tracks: new (N, 8) means and (N, 8, 8) covariances.

    With P = [[A, B], [C, D]] in 4x4 blocks, F P F^T = [[A + B + C + D, B + D], [C + D, D]]; the process noise
    adds (height x ``weights``)^2 on the diagonal, the aspect's (index 2 and 6) fixed at 1e-2 and 1e-5.
    """
    n = mean.shape[0]
    new_mean = np.empty_like(mean)
    new_cov = np.empty_like(cov)
    for t in range(n):
        for i in range(4):
            new_mean[t, i] = mean[t, i] + mean[t, i + 4]
            new_mean[t, i + 4] = mean[t, i + 4]
            for j in range(4):
                a, b, c, d = cov[t, i, j], cov[t, i, j + 4], cov[t, i + 4, j], cov[t, i + 4, j + 4]
                new_cov[t, i, j] = a + b + c + d
                new_cov[t, i, j + 4] = b + d
                new_cov[t, i + 4, j] = c + d
                new_cov[t, i + 4, j + 4] = d
        h = mean[t, 3]
        for i in range(8):
            s = 1e-2 if i == 2 else 1e-5 if i == 6 else h * weights[i]
            new_cov[t, i, i] += s * s
        new_mean[t, 0] = _wrap(new_mean[t, 0], width)
    return new_mean, new_cov


@_jit
def innovation_covariances(mean: np.ndarray, cov: np.ndarray, weight: float) -> np.ndarray:
    """(N, 4, 4) innovation covariances H P H^T + R: the position block of P plus (height x ``weight``)^2 on the
    diagonal, the aspect's 1e-1 squared."""
    n = mean.shape[0]
    S = np.empty((n, 4, 4))
    for t in range(n):
        h = mean[t, 3]
        for i in range(4):
            for j in range(4):
                S[t, i, j] = cov[t, i, j]
            s = 1e-1 if i == 2 else h * weight
            S[t, i, i] += s * s
    return S


@_jit
def _invert(a: np.ndarray, out: np.ndarray) -> None:
    """``out`` = the inverse of the small square matrix ``a`` (k, k) (Gauss-Jordan with partial pivoting; ``a`` is
    overwritten)."""
    k = a.shape[0]
    for i in range(k):
        for j in range(k):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(k):
        p = c
        for r in range(c + 1, k):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if p != c:
            for j in range(k):
                a[c, j], a[p, j] = a[p, j], a[c, j]
                out[c, j], out[p, j] = out[p, j], out[c, j]
        pivot = a[c, c]
        for j in range(k):
            a[c, j] /= pivot
            out[c, j] /= pivot
        for r in range(k):
            if r != c:
                f = a[r, c]
                if f != 0.0:
                    for j in range(k):
                        a[r, j] -= f * a[c, j]
                        out[r, j] -= f * out[c, j]


@_jit
def innovation_inverses(mean: np.ndarray, cov: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
    """The inverses of the innovation covariances (``innovation_covariances``): of the whole measurement (N, 4, 4)
    and of the centre alone (N, 2, 2)."""
    S = innovation_covariances(mean, cov, weight)
    n = S.shape[0]
    S_inv = np.empty((n, 4, 4))
    S2_inv = np.empty((n, 2, 2))
    work = np.empty((4, 4))
    for t in range(n):
        work[:, :] = S[t]
        _invert(work, S_inv[t])
        work[:2, :2] = S[t, :2, :2]
        _invert(work[:2, :2], S2_inv[t])
    return S_inv, S2_inv


@_jit
def correct_rows(mean: np.ndarray, cov: np.ndarray, z: np.ndarray, S_inv: np.ndarray, rows: np.ndarray, width: float) -> None:
    """The Kalman correction, in place, of the tracks ``rows`` (K,) of ``mean`` (N, 8) and ``cov`` (N, 8, 8) by the
    measurements ``z`` (K, 4), row k with track rows[k], given all N inverse innovation covariances ``S_inv``
    (N, 4, 4): K = P H^T S^-1, mean + K (z - H mean) (x the short way), P - K (P H^T)^T."""
    gain = np.empty((8, 4))
    innov = np.empty(4)
    new_mean = np.empty(8)
    new_cov = np.empty((8, 8))
    for k in range(rows.shape[0]):
        t = rows[k]
        for i in range(8):
            for j in range(4):
                acc = 0.0
                for q in range(4):
                    acc += cov[t, i, q] * S_inv[t, q, j]
                gain[i, j] = acc
        for i in range(4):
            innov[i] = z[k, i] - mean[t, i]
        innov[0] = _short_way(innov[0], width)
        for i in range(8):
            acc = 0.0
            for j in range(4):
                acc += gain[i, j] * innov[j]
            new_mean[i] = mean[t, i] + acc
            for j in range(8):
                acc = 0.0
                for q in range(4):
                    acc += gain[i, q] * cov[t, j, q]
                new_cov[i, j] = cov[t, i, j] - acc
        new_mean[0] = _wrap(new_mean[0], width)
        mean[t] = new_mean
        cov[t] = new_cov


@_jit
def _overlap(ax: float, ay: float, aw: float, ah: float, bx: float, by: float, bw: float, bh: float) -> float:
    """IoU of two boxes (x, y, w, h) placed as given."""
    iw = max(min(ax + aw, bx + bw) - max(ax, bx), 0.0)
    ih = max(min(ay + ah, by + bh) - max(ay, by), 0.0)
    inter = iw * ih
    union = aw * ah + bw * bh - inter
    return inter / max(union, 1e-12) if union > 0 else 0.0


@_jit
def iou_cost(xyah: np.ndarray, boxes: np.ndarray, width: float) -> np.ndarray:
    """(N, M) 1 - IoU of the tracks' boxes (their states' first four numbers ``xyah``, (N, >= 4)) with detection
    ``boxes`` (M, 4) x, y, w, h; on the cylinder each detection at the placement nearest the track (at all
    three where a box is half the width or wider: ``geometry.cylinder_iou``)."""
    n, m = xyah.shape[0], boxes.shape[0]
    a = np.empty((n, 4))
    for t in range(n):
        w = xyah[t, 2] * xyah[t, 3]
        a[t, 0] = _wrap(xyah[t, 0] - w / 2, width)
        a[t, 1] = xyah[t, 1] - xyah[t, 3] / 2
        a[t, 2] = w
        a[t, 3] = xyah[t, 3]
    wide = False
    if width > 0.0:
        for t in range(n):
            wide |= a[t, 2] >= width / 2
        for d in range(m):
            wide |= boxes[d, 2] >= width / 2
    out = np.empty((n, m))
    for t in range(n):
        ax, ay, aw, ah = a[t, 0], a[t, 1], a[t, 2], a[t, 3]
        for d in range(m):
            bx, by, bw, bh = boxes[d, 0], boxes[d, 1], boxes[d, 2], boxes[d, 3]
            if width == 0.0:
                iou = _overlap(ax, ay, aw, ah, bx, by, bw, bh)
            elif wide:  # every placement, of boxes wrapped into [0, W)
                bx = bx % width
                iou = _overlap(ax, ay, aw, ah, bx, by, bw, bh)
                iou = max(iou, _overlap(ax, ay, aw, ah, bx - width, by, bw, bh))
                iou = max(iou, _overlap(ax, ay, aw, ah, bx + width, by, bw, bh))
            else:  # the detection's left edge placed next to the track, centres the short way apart
                dcx = _short_way(bx + bw / 2 - (ax + aw / 2), width)
                iou = _overlap(ax, ay, aw, ah, ax + aw / 2 + dcx - bw / 2, by, bw, bh)
            out[t, d] = 1.0 - iou
    return out


@_jit
def _mahalanobis(S_inv: np.ndarray, t: int, d: np.ndarray, k: int) -> float:
    """d^T S^-1 d over the first k of the offsets ``d`` with track t's inverse covariance."""
    acc = 0.0
    for i in range(k):
        for j in range(k):
            acc += d[i] * S_inv[t, i, j] * d[j]
    return acc


@_jit
def gating(
    proj: np.ndarray,
    S_inv: np.ndarray,
    S2_inv: np.ndarray,
    meas: np.ndarray,
    width: float,
    mode: int,
    centre_rows: np.ndarray,
    centre_scale: float,
) -> np.ndarray:
    """(N, M) squared Mahalanobis distances of the measurements ``meas`` (N, M, 4), each track's own (a chart
    measures the detections in it), or (1, M, 4), the same for all, from the tracks' projected means, the first
    four columns of ``proj`` (N, >= 4) (their states, whole: a slice's layout would depend on N), with inverse innovation
    covariances of the whole measurement ``S_inv`` (N, 4, 4) and of the centre ``S2_inv`` (N, 2, 2).

    ``mode``: ``GATE_BOX``, ``GATE_POSITION`` or ``GATE_EITHER`` (the smaller of the box's and the centre's times
    ``centre_scale``, which brings the centre's to the box's threshold). Rows where ``centre_rows`` (N,) gate on
    the centre alone times ``centre_scale`` (tracks in charts, outside ``GATE_POSITION``).
    """
    n, m = proj.shape[0], meas.shape[1]
    out = np.empty((n, m))
    d = np.empty(4)
    for t in range(n):
        r = t if meas.shape[0] > 1 else 0
        for j in range(m):
            for i in range(4):
                d[i] = meas[r, j, i] - proj[t, i]
            d[0] = _short_way(d[0], width)
            if mode == GATE_POSITION:
                out[t, j] = _mahalanobis(S2_inv, t, d, 2)
            elif centre_rows[t]:
                out[t, j] = _mahalanobis(S2_inv, t, d, 2) * centre_scale
            elif mode == GATE_EITHER:
                out[t, j] = min(_mahalanobis(S_inv, t, d, 4), _mahalanobis(S2_inv, t, d, 2) * centre_scale)
            else:
                out[t, j] = _mahalanobis(S_inv, t, d, 4)
    return out


@_jit
def reach_deg(width_deg: float, gap_s: float, max_speed_mps: float, person_width_m: float, margin_deg: float) -> float:
    """How far (degrees) a person ``width_deg`` wide when last hit can have turned about the camera in ``gap_s``
    seconds (``reach.reach_deg``)."""
    half = math.radians(min(max(width_deg, 1e-6), 179.0)) / 2.0
    distance = person_width_m / (2.0 * math.tan(half))
    turn = math.degrees(max_speed_mps * max(gap_s, 0.0) / distance)
    return min(margin_deg + turn, 180.0)


@_jit
def beyond_reach(
    last: np.ndarray,
    width_deg: np.ndarray,
    hit_time_s: np.ndarray,
    now_s: float,
    centres: np.ndarray,
    max_speed_mps: float,
    person_width_m: float,
    margin_deg: float,
) -> np.ndarray:
    """(N, M) bool: the detection centres (M, 3) that lie beyond the reach at ``now_s`` of tracks last hit at unit
    directions ``last`` (N, 3), ``width_deg`` (N,) wide, at ``hit_time_s`` (N,)."""
    n, m = last.shape[0], centres.shape[0]
    out = np.empty((n, m), dtype=np.bool_)
    for t in range(n):
        reach = reach_deg(width_deg[t], now_s - hit_time_s[t], max_speed_mps, person_width_m, margin_deg)
        limit = math.cos(math.radians(reach)) - 1e-12
        for j in range(m):
            c = last[t, 0] * centres[j, 0] + last[t, 1] * centres[j, 1] + last[t, 2] * centres[j, 2]
            out[t, j] = min(max(c, -1.0), 1.0) < limit
    return out


@_jit
def pixel_directions(xy: np.ndarray, width: float, height: float) -> np.ndarray:
    """(K, 3) unit directions of equirectangular pixels, the first two columns (x, y) of ``xy`` (K, >= 2), in a
    ``width`` x ``height`` panorama (``rotation.pixels_to_vectors``)."""
    k = xy.shape[0]
    out = np.empty((k, 3))
    for i in range(k):
        yaw = xy[i, 0] / width * (2.0 * math.pi) - math.pi
        pitch = math.pi / 2.0 - xy[i, 1] / height * math.pi
        cp = math.cos(pitch)
        out[i, 0] = cp * math.sin(yaw)
        out[i, 1] = math.sin(pitch)
        out[i, 2] = cp * math.cos(yaw)
    return out


@_jit
def hit_directions(mean: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Where tracks in the panorama's pixels were hit: the unit directions (N, 3) of their centres and their
    angular widths (N,) in degrees (a panorama box's yaw extent times the cosine of its pitch)."""
    n = mean.shape[0]
    dirs = pixel_directions(mean, width, height)
    widths = np.empty(n)
    for t in range(n):
        widths[t] = mean[t, 2] * mean[t, 3] * 360.0 / width * math.hypot(dirs[t, 0], dirs[t, 2])
    return dirs, widths


@_jit
def lone_pairs(gating: np.ndarray, iou_cost: np.ndarray, gating_threshold: float, max_iou_distance: float) -> np.ndarray:
    """(N,) for each track the one detection near it (within the gate or overlapping at all) that is near no other
    track, where that holds and their IoU passes ``max_iou_distance``; -1 elsewhere."""
    n, m = gating.shape
    per_detection = np.zeros(m, dtype=np.int64)
    only = np.full(n, -1, dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    for t in range(n):
        for d in range(m):
            if gating[t, d] <= gating_threshold or iou_cost[t, d] < 1.0:
                per_detection[d] += 1
                count[t] += 1
                if only[t] < 0:
                    only[t] = d
    for t in range(n):
        d = only[t]
        if count[t] != 1 or per_detection[d] != 1 or not iou_cost[t, d] <= max_iou_distance:
            only[t] = -1
    return only


@_jit
def box_measurements(boxes: np.ndarray, width: float) -> np.ndarray:
    """(M, 4) boxes x, y, w, h -> centre x (wrapped on a cylinder), centre y, aspect w/h, height."""
    m = boxes.shape[0]
    out = np.empty((m, 4))
    for d in range(m):
        x, y, w, h = boxes[d, 0], boxes[d, 1], boxes[d, 2], boxes[d, 3]
        out[d, 0] = _wrap(x + w / 2, width)
        out[d, 1] = y + h / 2
        out[d, 2] = w / max(h, 1e-9)
        out[d, 3] = h
    return out


@_jit
def _block_sum(a: np.ndarray, lo: int, n: int) -> np.float32:
    """The sum of a[lo:lo + n], n <= 128, in numpy's order: eight running sums (``_pairwise_sum``)."""
    if n < 8:
        res = a[lo]
        for i in range(1, n):
            res += a[lo + i]
        return res
    r = a[lo : lo + 8].copy()
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@_jit
def _pairwise_sum(a: np.ndarray) -> np.float32:
    """The sum of a (float32) in numpy's own order, its pairwise summation: halves (rounded down to eights) until at
    most 128, each summed by ``_block_sum``; so a norm here is the one ``np.add.reduce`` gives, to the bit. (Walked
    with a stack of its own: numba's cache does not keep recursive functions.)"""
    todo_lo = np.empty(64, dtype=np.int64)
    todo_n = np.empty(64, dtype=np.int64)
    split = np.zeros(64, dtype=np.bool_)
    sums = np.empty(64, dtype=np.float32)
    todo_lo[0], todo_n[0], top, done = 0, a.shape[0], 1, 0
    while top:
        top -= 1
        lo, n = todo_lo[top], todo_n[top]
        if n <= 128:
            sums[done] = _block_sum(a, lo, n)
            done += 1
        elif split[top]:  # both halves summed: combine them
            split[top] = False
            done -= 1
            sums[done - 1] = sums[done - 1] + sums[done]
        else:
            half = n // 2
            half -= half % 8
            split[top] = True
            todo_lo[top + 1], todo_n[top + 1] = lo + half, n - half
            todo_lo[top + 2], todo_n[top + 2] = lo, half
            split[top + 1] = split[top + 2] = False
            top += 3
    return sums[0]


@_jit
def unit_features(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Appearance features (M, D) float32, NaN rows where absent -> the rows scaled to unit length (zero rows where
    absent) and (M,) bool, which are present."""
    m, dim = features.shape
    out = np.zeros((m, dim), dtype=np.float32)
    present = np.ones(m, dtype=np.bool_)
    squares = np.empty(dim, dtype=np.float32)
    for d in range(m):
        for j in range(dim):
            if np.isnan(features[d, j]):
                present[d] = False
                break
        if not present[d] or dim == 0:
            continue
        for j in range(dim):
            squares[j] = features[d, j] * features[d, j]
        norm = max(np.sqrt(_pairwise_sum(squares)), np.float32(1e-12))
        for j in range(dim):
            out[d, j] = features[d, j] / norm
    return out, present


@_jit
def initiate(z: np.ndarray, weights: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """New tracks from measurements ``z`` (B, 4): means (B, 8), the measurement and zero velocity, and diagonal
    covariances (B, 8, 8) of (height x ``weights``)^2, the aspect's (index 2 and 6) 1e-2 and 1e-5 squared."""
    b = z.shape[0]
    mean = np.zeros((b, 8))
    cov = np.zeros((b, 8, 8))
    for t in range(b):
        for i in range(4):
            mean[t, i] = z[t, i]
        mean[t, 0] = _wrap(mean[t, 0], width)
        h = z[t, 3]
        for i in range(8):
            s = 1e-2 if i == 2 else 1e-5 if i == 6 else h * weights[i]
            cov[t, i, i] = s * s
    return mean, cov


@_jit
def appearance_pairs(
    gating: np.ndarray, gating_threshold: float, has_feature: np.ndarray, rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """(N, M) bool: the pairs of tracks ``rows`` and detections ``cols`` (index arrays) within the gate whose
    detection has a feature (the pairs whose appearance the cascade reads)."""
    n, m = gating.shape
    out = np.zeros((n, m), dtype=np.bool_)
    for t in rows:
        for d in cols:
            out[t, d] = has_feature[d] and gating[t, d] <= gating_threshold
    return out


@_jit
def pairs_by_row(allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true pairs of ``allowed`` (N, M), row by row: (N + 1,) bounds into (P,) columns (row i's are
    cols[bounds[i]:bounds[i + 1]], in order)."""
    n, m = allowed.shape
    bounds = np.zeros(n + 1, dtype=np.int64)
    cols = np.empty(n * m, dtype=np.int64)
    p = 0
    for t in range(n):
        for d in range(m):
            if allowed[t, d]:
                cols[p] = d
                p += 1
        bounds[t + 1] = p
    return bounds, cols[:p]


@_compiled(fastmath={"reassoc", "nsz", "contract"})
def _best_dot(gallery: np.ndarray, feature: np.ndarray) -> np.float32:
    """The largest dot product (float32) of ``feature`` (D,) with the rows of ``gallery`` (k >= 1, D): summed in
    whatever order the vector unit likes (``reassoc``), as a BLAS would; no NaN or infinity assumed away."""
    best = np.float32(0.0)
    for k in range(gallery.shape[0]):
        acc = np.float32(0.0)
        for j in range(feature.shape[0]):
            acc += gallery[k, j] * feature[j]
        if k == 0 or acc > best:
            best = acc
    return best


@_jit
def nearest_cosine(cost: np.ndarray, row: int, gallery: np.ndarray, features: np.ndarray, cols: np.ndarray) -> None:
    """cost[row, c] = 1 - the largest cosine of feature c (of ``features`` (M, D), unit rows) with the unit rows of
    ``gallery`` (k >= 1, D), for each c in ``cols``; in float32, as the features are."""
    for c in cols:
        cost[row, c] = np.float32(1.0) - _best_dot(gallery, features[c])
