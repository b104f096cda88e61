"""DeepSORT's association of tracks with a frame's detections, on the cylinder and in charts.

``Association.costs`` gates and overlaps every track x detection pair once a frame (``PairCosts``);
``Association.match`` runs DeepSORT's matching cascade on appearance (smallest cosine distance to
each confirmed track's gallery, inside the gate, tracks seen most recently first), then IoU matching
for tentative tracks, tracks missed for one frame only and (beyond DeepSORT) tracks with no
appearance feature at all. A pair beyond the track's reach (``reach``) is in neither stage.

In a chart (``pole_charts``) a person seen from above has no steady box shape (a view of the nadir
shows them lying at any angle), so there the gate takes the centre alone and the overlap is that of
the track's box moved onto the detection's centre.

Re-id cost is bounded by not embedding a detection whose match is unambiguous
(``unambiguous_pairs``): a confirmed track seen last frame whose gate and overlap hold exactly one
detection, which no other track's gate or overlap holds, and whose IoU with it passes the IoU stage.
Full DeepSORT would match that pair whatever its appearance (in the cascade, or else in the IoU
stage), so the outcome is the same; only the gallery is not refreshed. For the same reason ``match``
pairs them before the cascade, embedded or not: their appearance costs are never computed (a
feature they carry still joins the gallery).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .. import charts as sphere_charts
from ..charts import SphereBoxes
from . import distances, kernels, matching
from .detections import Detections
from .kalman import CHI2INV95, KalmanFilter
from .pole_charts import PoleCharts
from .reach import Reach
from .track import Track, boxes_to_xyah

#: what ``Tracker(gate=...)`` takes
GATES = ("box", "position", "either")

#: (track, detection) index pairs
Pairs = list[tuple[int, int]]


def box_area(boxes: np.ndarray) -> np.ndarray:
    """(M,) areas of boxes (M, 4): among equally ambiguous detections the larger (nearer) person is embedded first."""
    return boxes[:, 2] * boxes[:, 3]


@dataclass(frozen=True)
class PairCosts:
    """Gate and IoU of N tracks x M detections at tracker frame ``frame`` and time ``now``, for ``boxes`` (M, 4).

    ``mean`` (N, 8) and ``cov`` (N, 8, 8): the tracks' predicted states (the update corrects the matched rows in place); ``S_inv`` (N, 4, 4): their inverse
    innovation covariances; ``meas``: the detections in each track's pixels, (M, 4) where all tracks are in the
    panorama, else (N, M, 4), a chart's rows measured in that chart. ``gating`` (N, M): squared Mahalanobis
    distances, inf where a detection is too far from a track's chart to be measured in it or beyond the track's
    reach; ``iou_cost`` (N, M): 1 - IoU (``INFTY_COST`` beyond the track's reach).
    """

    frame: int
    now: float
    boxes: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    S_inv: np.ndarray
    meas: np.ndarray
    gating: np.ndarray
    iou_cost: np.ndarray

    def holds(self, frame: int, now: float, boxes: np.ndarray) -> bool:
        """Whether these are the costs of ``boxes`` (M, 4) at that frame and time."""
        return self.frame == frame and self.now == now and np.array_equal(self.boxes, boxes)

    def rows(self, rows: np.ndarray) -> PairCosts:
        """The costs of some tracks only (``rows`` into the N tracks)."""
        if len(rows) == len(self.mean):
            return self
        per_track = ["mean", "cov", "S_inv", "gating", "iou_cost"] + (["meas"] if self.meas.ndim == 3 else [])
        return dataclasses.replace(self, **{k: getattr(self, k)[rows] for k in per_track})


class Association:
    """How tracks meet detections: the motion model ``kf`` on a cylinder of circumference ``width`` (None: a plain
    image), which ``gate`` (``GATES``), the ceilings of the IoU and appearance stages, the tracks' charts and,
    on the cylinder, their ``reach`` (None: unbounded)."""

    def __init__(
        self,
        kf: KalmanFilter,
        width: float | None,
        gate: str,
        max_iou_distance: float,
        max_cosine_distance: float,
        poles: PoleCharts,
        reach: Reach | None,
    ):
        self.kf = kf
        self.width = width
        self.gate = gate
        self.position_only = gate == "position"
        self.gating_threshold = CHI2INV95[2 if self.position_only else 4]
        self._gate_mode = {"box": kernels.GATE_BOX, "position": kernels.GATE_POSITION, "either": kernels.GATE_EITHER}[gate]
        self.max_iou_distance = max_iou_distance
        self.max_cosine_distance = max_cosine_distance
        self.poles = poles
        self.reach = reach
        #: the costs last computed, kept for the same frame's next ask (``needs_embedding``, then ``update``)
        self._last: PairCosts | None = None

    # -- costs ------------------------------------------------------------------------------
    def costs(
        self,
        tracks: list[Track],
        states: tuple[np.ndarray, np.ndarray],
        boxes: np.ndarray,
        sphere: SphereBoxes | None,
        now: float,
        frame: int,
        meas: np.ndarray | None = None,
    ) -> PairCosts:
        """The ``PairCosts`` of ``tracks`` (N > 0), whose ``states`` are (N, 8) means and (N, 8, 8) covariances, with
        detections ``boxes`` (M > 0, 4) (``meas``: the same as xyah, where the caller has them), on ``sphere`` where
        given: those last computed where they are of the same boxes, frame and time and the tracks did not change
        since (``forget``)."""
        last = self._last
        if last is not None and last.holds(frame, now, boxes):
            return last
        if meas is None:
            meas = boxes_to_xyah(boxes, self.width)
        self._last = self._costs(tracks, states, boxes, meas, sphere, now, frame)
        return self._last

    def forget(self) -> None:
        """The tracks changed (carried through a turn, into or out of charts): the next costs are computed anew."""
        self._last = None

    def _costs(
        self,
        tracks: list[Track],
        states: tuple[np.ndarray, np.ndarray],
        boxes: np.ndarray,
        meas: np.ndarray,
        sphere: SphereBoxes | None,
        now: float,
        frame: int,
    ) -> PairCosts:
        """``costs`` computed anew."""
        mean, cov = states
        cylinder = float(self.width or 0.0)
        iou_cost = kernels.iou_cost(mean, boxes, cylinder)
        charted = self.poles.charted(tracks)
        far = None
        panorama_meas = meas
        if charted:
            sphere = self.poles.sphere(boxes, sphere, tracks) or SphereBoxes.from_panorama(boxes, self.poles.width, self.poles.height)
            meas, far = self._measure_in_charts(tracks, charted, mean, sphere, meas, iou_cost)
        full, centre_only = self.kf.innovation_inverses(mean, cov)
        gating = self._gating(mean, meas, full[1], centre_only[1], charted, far)
        if self.reach is not None:
            beyond = self.reach.beyond(tracks, self.reach.detection_directions(panorama_meas, sphere), now)
            gating[beyond] = np.inf
            iou_cost[beyond] = matching.INFTY_COST
        return PairCosts(frame, now, boxes.copy(), mean, cov, full[1], meas, gating, iou_cost)

    def _measure_in_charts(
        self, tracks: list[Track], charted: list[int], mean: np.ndarray, sphere: SphereBoxes, meas: np.ndarray, iou_cost: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The detections ``meas`` (M, 4) measured in the charts of tracks ``charted``: (N, M, 4), and (N, M) bool,
        the pairs too far from a chart to be measured in it. Their rows of ``iou_cost`` (N, M) become the overlap in
        the track's own chart of its box moved to each detection, 1 where too far."""
        in_chart, near = sphere_charts.measure_in_charts(self.poles.charts(tracks, charted), sphere, self.poles.width, self.poles.height)
        m = len(meas)
        meas = np.broadcast_to(meas, (len(tracks),) + meas.shape).copy()
        meas[charted] = in_chart
        far = np.zeros((len(tracks), m), dtype=bool)
        far[charted] = ~near
        for k, i in enumerate(charted):
            iou_cost[i] = distances.offset_iou_cost(mean[i, :4], in_chart[k, :, :2], self.width)
        iou_cost[far] = 1.0
        return meas, far

    def _gating(
        self, mean: np.ndarray, meas: np.ndarray, S_inv: np.ndarray, S2_inv: np.ndarray, charted: list[int], far: np.ndarray | None
    ) -> np.ndarray:
        """(N, M) gating distances of the tracks' states ``mean`` (N, 8) to ``meas`` (``PairCosts.meas``), given the
        inverse innovation covariances of the whole measurement ``S_inv`` (N, 4, 4) and of the centre ``S2_inv``
        (N, 2, 2) (``KalmanFilter.innovation_inverses``); inf where ``far``. A chart's rows gate on the centre
        alone, scaled to the box's threshold."""
        centre_rows = np.zeros(len(mean), dtype=bool)
        if charted and not self.position_only:
            centre_rows[charted] = True
        gating = kernels.gating(
            mean,
            S_inv,
            S2_inv,
            meas if meas.ndim == 3 else meas[None],
            float(self.width or 0.0),
            self._gate_mode,
            centre_rows,
            CHI2INV95[4] / CHI2INV95[2],
        )
        if far is not None:
            gating[far] = np.inf
        return gating

    # -- matching ---------------------------------------------------------------------------
    def near(self, costs: PairCosts) -> np.ndarray:
        """(N, M) bool: the pairs within the gate or overlapping at all."""
        return (costs.gating <= self.gating_threshold) | (costs.iou_cost < 1.0)

    def unambiguous_pairs(self, costs: PairCosts, tracks: list[Track]) -> Pairs:
        """(track, detection) pairs, indices into ``tracks`` (the rows of ``costs``), that DeepSORT would match whatever
        their appearance."""
        only = kernels.lone_pairs(costs.gating, costs.iou_cost, self.gating_threshold, self.max_iou_distance)
        pairs = []
        for ti, di in enumerate(only.tolist()):
            if di >= 0:
                t = tracks[ti]
                if t.is_confirmed() and t.time_since_update == 1:
                    pairs.append((ti, di))
        return pairs

    def embedding_needs(self, costs: PairCosts, tracks: list[Track], limit: int, skip_unambiguous: bool, refresh_frames: int) -> np.ndarray:
        """(M,) bool: which detections (``costs.boxes``) need an appearance feature: all but those of unambiguous pairs
        whose track took a feature within ``refresh_frames`` (where ``skip_unambiguous``); at most ``limit`` (0: no
        cap), those near the most tracks first, then the larger box."""
        need = np.ones(len(costs.boxes), dtype=bool)
        if skip_unambiguous:
            for ti, di in self.unambiguous_pairs(costs, tracks):
                if costs.frame - tracks[ti].last_feature_frame < refresh_frames:
                    need[di] = False
        if limit and need.sum() > limit:
            near = self.near(costs).sum(axis=0)
            order = np.lexsort((-box_area(costs.boxes), -near))  # most tracks nearby first, then the larger box
            chosen = [d for d in order if need[d]][:limit]
            need[:] = False
            need[chosen] = True
        return need

    def match(self, costs: PairCosts, dets: Detections, tracks: list[Track]) -> tuple[Pairs, list[int], list[int]]:
        """DeepSORT's association of ``tracks`` (the rows of ``costs``) with all detections ``dets``: (matches,
        unmatched tracks, unmatched detections), tracks as indices into ``tracks``."""
        feats, has_feat = dets.feats, dets.has_feat
        # Pairs whose match is certain: matched directly, whatever their appearance.
        direct = self.unambiguous_pairs(costs, tracks)
        taken_t = {t for t, _ in direct}
        taken_d = {d for _, d in direct}
        unmatched_d = [d for d in range(len(has_feat)) if d not in taken_d]
        confirmed, unconfirmed = [], []
        for i, t in enumerate(tracks):
            if not t.is_confirmed():
                unconfirmed.append(i)
            elif i not in taken_t:
                confirmed.append(i)

        m_a: Pairs = []
        um_a: list[int] = []
        if confirmed:  # no confirmed track: no appearance cost to compute, no cascade
            gated = self._gated_appearance(costs, feats, has_feat, tracks, confirmed, unmatched_d)
            m_a, um_a, unmatched_d = matching.matching_cascade(
                lambda ti, di: gated[ti][:, di],
                self.max_cosine_distance,
                [tracks[i].time_since_update for i in confirmed],
                confirmed,
                unmatched_d,
            )
        # DeepSORT gives the IoU stage only tracks missed for one frame; a track with no
        # appearance evidence (re-id off or missing) could never come back otherwise.
        second = [i for i in um_a if tracks[i].time_since_update == 1 or tracks[i].gallery_size == 0]
        if second:
            taken = set(second)
            um_a = [i for i in um_a if i not in taken]
        iou = costs.iou_cost
        m_b, um_b, unmatched_d = matching.min_cost_matching(
            lambda ti, di: iou[ti][:, di],
            self.max_iou_distance,
            unconfirmed + second,
            unmatched_d,
        )
        return direct + m_a + m_b, um_a + um_b, unmatched_d

    def _gated_appearance(
        self, costs: PairCosts, feats: np.ndarray | None, has_feat: np.ndarray, tracks: list[Track], rows: list[int], cols: list[int]
    ) -> np.ndarray:
        """(N, M) appearance cost of the tracks ``rows`` (confirmed ones) to the detections ``cols``, computed only
        inside the gate; INFTY elsewhere (and in every other row and column: the cascade reads none of them)."""
        n, m = costs.gating.shape
        if feats is None or not has_feat.any():
            return np.full((n, m), matching.INFTY_COST)
        allowed = kernels.appearance_pairs(
            costs.gating, self.gating_threshold, has_feat, np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)
        )
        return distances.nearest_cosine_cost([t.gallery for t in tracks], feats, allowed, fill=matching.INFTY_COST)
