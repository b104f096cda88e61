"""Constant-velocity Kalman filter on (cx, cy, aspect, height), batched, optionally on a cylinder.

State, shape (N, 8): center x, center y, aspect ratio w/h, height, and their
velocities per frame. Covariances have shape (N, 8, 8). Noise follows DeepSORT
(Wojke et al. 2017): standard deviations proportional to the box height.

With ``width`` set, x lives on a circle of that circumference: every innovation
(measurement minus prediction) takes the short way round, and center x is kept
in [0, width). This is what makes the gate, the update and the prediction
continuous across the left/right seam of an equirectangular frame.
"""

from __future__ import annotations

import numpy as np

from . import kernels

# 0.95 quantile of the chi-square distribution, by degrees of freedom (DeepSORT's gate).
CHI2INV95 = {1: 3.8415, 2: 5.9915, 3: 7.8147, 4: 9.4877, 5: 11.070, 6: 12.592, 7: 14.067, 8: 15.507, 9: 16.919}


class KalmanFilter:
    def __init__(self, width: float | None = None, std_weight_position: float = 1.0 / 20, std_weight_velocity: float = 1.0 / 160):
        self.width = width
        self.std_pos = std_weight_position
        self.std_vel = std_weight_velocity
        self.F = np.eye(8)
        self.F[:4, 4:] = np.eye(4)
        self.H = np.eye(4, 8)
        p, v = std_weight_position, std_weight_velocity
        # the noise standard deviations per unit of box height; the aspect's (zero here) are constants set apart
        self._initiate_weights = np.array([2 * p, 2 * p, 0.0, 2 * p, 10 * v, 10 * v, 0.0, 10 * v])
        self._predict_weights = np.array([p, p, 0.0, p, v, v, 0.0, v])

    # -- helpers --------------------------------------------------------------------------
    def innovation(self, measurements: np.ndarray, projected: np.ndarray) -> np.ndarray:
        """measurements - projected, broadcasting; x the short way round on a cylinder."""
        d = measurements - projected
        if self.width:
            d[..., 0] = np.mod(d[..., 0] + self.width / 2.0, self.width) - self.width / 2.0
        return d

    # -- filter -----------------------------------------------------------------------------
    def initiate(self, measurements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4) measurements (cx, cy, a, h) -> new tracks' means (N, 8) and covariances (N, 8, 8)."""
        z = np.asarray(measurements, dtype=np.float64).reshape(-1, 4)
        return kernels.initiate(z, self._initiate_weights, float(self.width or 0.0))

    def predict(self, mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step ahead for all tracks: (N, 8), (N, 8, 8) -> same shapes (``kernels.predict``)."""
        return kernels.predict(mean, cov, self._predict_weights, float(self.width or 0.0))

    def update(
        self, mean: np.ndarray, cov: np.ndarray, measurements: np.ndarray, S_inv: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Correct N tracks with N matched measurements (row i with row i): new arrays.

        ``S_inv``: the innovation covariances' inverses if already computed (the gate has them).
        """
        mean, cov = mean.copy(), cov.copy()
        self.update_rows(mean, cov, measurements, np.arange(len(mean)), S_inv)
        return mean, cov

    def update_rows(
        self, mean: np.ndarray, cov: np.ndarray, measurements: np.ndarray, rows: np.ndarray, S_inv: np.ndarray | None = None
    ) -> None:
        """Correct the tracks ``rows`` (K,) of ``mean`` (N, 8) and ``cov`` (N, 8, 8) in place with measurements (K, 4),
        row k with track rows[k]; ``S_inv``: all N tracks' inverse innovation covariances if already computed."""
        if S_inv is None:
            S_inv = kernels.innovation_inverses(mean, cov, float(self.std_pos))[0]
        z = np.asarray(measurements, dtype=np.float64).reshape(-1, 4)
        kernels.correct_rows(mean, cov, z, S_inv, np.asarray(rows, dtype=np.int64), float(self.width or 0.0))

    def innovation_inverse(self, mean: np.ndarray, cov: np.ndarray, only_position: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Projected means (N, k) and inverse innovation covariances (N, k, k); k = 2 for position only."""
        full, centre = self.innovation_inverses(mean, cov)
        return centre if only_position else full

    def innovation_inverses(self, mean: np.ndarray, cov: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """``innovation_inverse`` of the whole measurement and of the position alone, projecting once:
        ((N, 4) means, (N, 4, 4) inverses), ((N, 2) means, (N, 2, 2) inverses) (the means views of ``mean``)."""
        S_inv, S2_inv = kernels.innovation_inverses(mean, cov, float(self.std_pos))
        return (mean[:, :4], S_inv), (mean[:, :2], S2_inv)

    def gating_distance(
        self,
        mean: np.ndarray,
        cov: np.ndarray,
        measurements: np.ndarray,
        only_position: bool = False,
        projected: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Squared Mahalanobis distance (N tracks, M measurements) in measurement space.

        ``measurements``: (M, 4), the same for every track, or (N, M, 4), each track's own (a track in a chart
        measures the detections in it)."""
        proj, S_inv = projected or self.innovation_inverse(mean, cov, only_position)
        return squared_mahalanobis(self.offsets(measurements, proj), S_inv)

    def offsets(self, measurements: np.ndarray, projected: np.ndarray) -> np.ndarray:
        """(N, M, k) innovations of measurements (M, 4) or (N, M, 4) from projected means (N, k), in the first k
        of (cx, cy, a, h); its first two columns are the innovations of the position alone."""
        z = np.asarray(measurements, dtype=np.float64)
        k = projected.shape[1]
        z = z[..., :k] if z.ndim == 3 else z.reshape(-1, 4)[None, :, :k]
        return self.innovation(z, projected[:, None, :])


def squared_mahalanobis(offsets: np.ndarray, S_inv: np.ndarray) -> np.ndarray:
    """(N, M) d^T S^-1 d of innovations (N, M, k) with inverse covariances (N, k, k) (contiguous, as ``offsets``
    makes them: the sum's order then does not depend on the caller)."""
    return np.einsum("nmi,nij,nmj->nm", offsets, S_inv, offsets)
