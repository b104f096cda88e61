"""DeepSORT (Wojke, Bewley, Paulus 2017) on the cylinder of an equirectangular frame.

Per frame: ``predict()`` every track with the Kalman filter, then
``update(boxes, scores, features)``:

1. matching cascade on appearance (smallest cosine distance to each confirmed
   track's gallery), gated by the Mahalanobis distance of the Kalman state,
   tracks seen most recently first;
2. IoU matching for tentative tracks and tracks missed for one frame only
   (and, beyond DeepSORT, tracks that have no appearance feature at all);
   both stages within each track's reach (``reach``);
3. matched tracks are corrected, unmatched ones marked missed (a tentative
   track dies at its first miss, a confirmed one after ``max_age`` misses),
   unmatched detections start tentative tracks (``births``), confirmed after ``n_init`` hits.

Each stage has a module of its own: ``association`` (the gates, the cost matrices
and the cascade), ``births`` (new tracks and their ids), ``pole_charts`` (tracks near
the poles in charts of their own), ``reach`` (how far a track's person can have
moved since it was last hit) and ``detections`` (a frame's detections as they are
read); ``Tracker`` runs them frame by frame.

A detection that looked at part of the panorama only (some of its sections)
passes a ``Footprint``: tracks outside what it saw are neither matched nor
missed, and their miss count does not grow.

On the cylinder (``width`` set) the Kalman innovation, the gate and IoU all take
the short way round the seam, so nothing special happens at x = 0 = W.

Re-id cost is bounded by not embedding a detection whose match is unambiguous
(``needs_embedding``, ``Association.unambiguous_pairs``); the gallery of such a
track is refreshed anyway every ``reid_refresh_frames``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..charts import SphereBoxes
from .association import GATES, Association, PairCosts, Pairs, box_area
from .births import Births
from .detections import Detections
from .kalman import KalmanFilter
from .pole_charts import CHART_HYSTERESIS_DEG, PoleCharts
from .reach import Reach, reach_deg
from .track import Track, TrackState

__all__ = ["CHART_HYSTERESIS_DEG", "GATES", "Footprint", "Tracker", "box_area", "miss_steps", "reach_deg"]


@dataclass(frozen=True)
class Footprint:
    """What one detection looked at, per track (``Tracker.tracks`` order), each (N,) bool.

    ``seen``: the track lay in the part of the picture the detector looked at, so a
    detection may be matched to it. ``expected``: the detector would have kept a box
    where the track lies (a subset of ``seen``): finding none is a miss. A track
    outside ``seen`` coasts, as on a frame without detection.
    """

    seen: np.ndarray
    expected: np.ndarray

    def __post_init__(self):
        if self.seen.shape != self.expected.shape or bool((self.expected & ~self.seen).any()):
            raise ValueError("footprint: expected must be a subset of seen, one flag per track")

    def check(self, tracks: int) -> None:
        """That it holds one flag per track of a tracker with that many."""
        if len(self.seen) != tracks:
            raise ValueError(f"footprint of {len(self.seen)} tracks for {tracks} tracks")


def miss_steps(tracks: int, detection_follows: bool, footprint: Footprint | None) -> np.ndarray:
    """(tracks,) int: 1 for a track whose miss count a predicted frame grows (a detection follows and, with a
    ``footprint``, expects it), else 0."""
    if footprint is not None:
        footprint.check(tracks)
        return footprint.expected.astype(int) if detection_follows else np.zeros(tracks, int)
    return np.full(tracks, 1 if detection_follows else 0)


class Tracker:
    """DeepSORT over a cylinder of circumference ``width`` (None: a plain image, the paper's baseline).

    Parameters are DeepSORT's (the values of its reference application are the
    defaults): ``max_age`` frames a confirmed track survives unseen, ``n_init``
    hits that confirm a track, ``max_iou_distance`` and ``max_cosine_distance``
    the ceilings of the IoU and appearance stages, ``nn_budget`` features kept
    per track, ``gate`` which pairs the gate lets through: "box" (DeepSORT's, within the Kalman gate of
    position, aspect and height), "position" (of the centre alone) or "either" (of one of the two). Re-id cost:
    ``reid_skip_unambiguous`` leaves certain matches unembedded, refreshed every
    ``reid_refresh_frames``. ``kalman`` is the motion model (default: a
    KalmanFilter on the same cylinder). ``height``: the panorama's, which
    turns on charts for tracks beyond ``chart_beyond_deg`` of pitch (90: never).
    On the cylinder a pair is matched only within the track's reach (``reach_deg``:
    ``max_speed_mps``, ``person_width_m``, ``reach_margin_deg``); ``fps`` turns the frame
    count into seconds where ``update`` is given no time, and a panorama with no
    ``height`` given is taken to be an equirectangular ``width`` x ``width / 2``.
    The parameters hold for the tracker's life: its parts are built from them.
    """

    def __init__(
        self,
        width: float | None = None,
        *,
        max_age: int = 30,
        n_init: int = 3,
        n_init_views: int | None = None,
        max_iou_distance: float = 0.7,
        max_cosine_distance: float = 0.2,
        nn_budget: int = 100,
        gate: str = "box",
        reid_skip_unambiguous: bool = True,
        reid_refresh_frames: int = 10,
        kalman: KalmanFilter | None = None,
        height: float | None = None,
        chart_beyond_deg: float = 90.0,
        first_id: int = 1,
        fps: float = 30.0,
        max_speed_mps: float = 1.5,
        person_width_m: float = 0.5,
        reach_margin_deg: float = 10.0,
    ):
        self.width = width
        self.height = height
        self.chart_beyond_deg = chart_beyond_deg
        self._poles = PoleCharts(width, height, chart_beyond_deg)
        self.charts_on = self._poles.on
        self.max_age = max_age
        self.n_init = n_init
        self.n_init_views = n_init if n_init_views is None else n_init_views
        self.max_iou_distance = max_iou_distance
        self.max_cosine_distance = max_cosine_distance
        self.nn_budget = nn_budget
        if gate not in GATES:
            raise ValueError(f"gate must be one of {GATES}, got {gate!r}")
        self.gate = gate
        self.reid_skip_unambiguous = reid_skip_unambiguous
        self.reid_refresh_frames = reid_refresh_frames
        self.kf = kalman or KalmanFilter(width)
        if (self.kf.width or None) != (width or None):
            raise ValueError("the Kalman filter and the tracker must agree on the cylinder width")
        if fps <= 0 or max_speed_mps <= 0 or person_width_m <= 0 or reach_margin_deg < 0:
            raise ValueError("fps, max_speed_mps and person_width_m must be positive, reach_margin_deg not negative")
        self.fps = fps
        self.max_speed_mps = max_speed_mps
        self.person_width_m = person_width_m
        self.reach_margin_deg = reach_margin_deg
        #: measured on the panorama's sphere (2:1 where no height is given); None on a plain image
        self._reach = Reach(float(width), float(height or width / 2.0), max_speed_mps, person_width_m, reach_margin_deg) if width else None
        self._association = Association(self.kf, width, gate, max_iou_distance, max_cosine_distance, self._poles, self._reach)
        self.gating_threshold = self._association.gating_threshold
        self._births = Births(self.kf, n_init, self.n_init_views, nn_budget, first_id)
        self.tracks: list[Track] = []
        self.frame = 0
        #: the states ``predict`` made, stacked, and the rows it handed each track (``states`` reuses them)
        self._stacked: tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]] | None = None

    @property
    def gate_position_only(self) -> bool:
        """Whether the gate is the centre's alone (``gate == "position"``)."""
        return self.gate == "position"

    @property
    def next_id(self) -> int:
        """The id the next new track gets (a tracker built for a new run starts from here: no id means two people)."""
        return self._births.next_id

    def predict(self, detection_follows: bool = True, footprint: Footprint | None = None) -> None:
        """Advance every track one frame.

        ``detection_follows=False`` coasts: a frame the loop does not detect in
        (to keep within its time budget) moves the tracks on their prediction
        without counting as a miss. ``footprint``: a detection follows that looks
        at part of the panorama; only the tracks it ``expected`` count a miss.
        """
        self.frame += 1
        if not self.tracks:
            return
        mean, cov = self.kf.predict(*self.states())
        means, covs = list(mean), list(cov)
        if footprint is None:
            step = 1 if detection_follows else 0
            for t, m, c in zip(self.tracks, means, covs):
                t.advance(m, c, step)
        else:
            for t, m, c, s in zip(self.tracks, means, covs, miss_steps(len(self.tracks), detection_follows, footprint).tolist()):
                t.advance(m, c, s)
        self._stacked = (mean, cov, means, covs)

    def directions(self) -> np.ndarray:
        """(N, 3) unit directions of every track's centre at the next frame (the motion model's prediction), in the
        panorama's frame, for tracks in the panorama or in charts alike (needs the panorama's width and height)."""
        if not self.tracks:
            return np.zeros((0, 3))
        if not self.height or not self.width:
            raise ValueError("directions need the panorama's width and height")
        return self._poles.directions(self.tracks, self.kf.predict(*self.states())[0])

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """All tracks' Kalman means (N, 8) and covariances (N, 8, 8), in ``self.tracks`` order (to read: after
        ``predict`` their rows are the tracks' own states)."""
        if not self.tracks:
            return np.zeros((0, 8)), np.zeros((0, 8, 8))
        st = self._stacked
        # what predict stacked, while every track still holds the very rows it was given (a hit, a birth, a chart or a
        # turn gives tracks states of their own)
        if st is not None and len(st[2]) == len(self.tracks):
            if all(t.mean is m and t.cov is c for t, m, c in zip(self.tracks, st[2], st[3])):
                return st[0], st[1]
        return np.array([t.mean for t in self.tracks]), np.array([t.cov for t in self.tracks])  # np.stack's result, at a third of its cost

    def rotate(self, R: np.ndarray) -> None:
        """The camera turned by R (``v_cur = R @ v_prev``, ``appliance.rotation``): tracks in the panorama are carried
        through it (``carry_states_through_rotation``), a track in a chart keeps its state and its chart turns with it."""
        if not self.tracks:
            return
        if self.height is None or not self.width:
            raise ValueError("carrying tracks through a rotation needs the panorama's width and height")
        self._poles.turn(self.tracks, R)
        self._settle_charts()
        self._association.forget()

    def step(
        self,
        boxes: np.ndarray,
        scores: np.ndarray,
        features: np.ndarray | None = None,
        frame_index: int | None = None,
        time_s: float | None = None,
    ) -> None:
        """One frame with detections: predict, then update."""
        self.predict()
        self.update(boxes, scores, features, frame_index, time_s=time_s)

    def needs_embedding(
        self, boxes: np.ndarray, limit: int = 0, sphere: SphereBoxes | None = None, time_s: float | None = None
    ) -> np.ndarray:
        """(M,) bool: which detections of this frame need an appearance feature (call after predict).

        ``limit`` > 0 caps how many: the most ambiguous first (near the most
        tracks), so re-id cost stays bounded however many people there are.
        A detection left out is matched on motion and IoU alone this frame.
        ``sphere`` and ``time_s``: the boxes on the sphere and the frame's time, as for ``update``.
        """
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        if not self.tracks or not len(boxes):
            return np.arange(len(boxes)) < limit if limit else np.ones(len(boxes), dtype=bool)
        costs = self._context(boxes, sphere, self._now(time_s))
        return self._association.embedding_needs(costs, self.tracks, limit, self.reid_skip_unambiguous, self.reid_refresh_frames)

    def update(
        self,
        boxes: np.ndarray,
        scores: np.ndarray,
        features: np.ndarray | None = None,
        frame_index: int | None = None,
        footprint: Footprint | None = None,
        sphere: SphereBoxes | None = None,
        from_view: np.ndarray | None = None,
        time_s: float | None = None,
    ) -> None:
        """Associate this frame's detections (M, 4) with the tracks, with features (M, D) or NaN rows where absent.

        ``frame_index``: the caller's number for this frame (a source frame index), kept as each
        updated track's ``last_seen``; default the tracker's own frame count. ``footprint``: the
        one passed to ``predict`` (a detection on part of the panorama). ``sphere``: the same
        boxes on the sphere (where a detector found them in a view, its centre and angular size
        there); default from the panorama boxes. Only tracks in charts use it. ``from_view`` (M,) bool: the
        detections a perspective view found beyond the band, where the model's false boxes are likelier: a track
        one of them starts needs ``n_init_views`` hits to be confirmed. ``time_s``: the frame's time in seconds, on
        any clock that never goes back (default the frame count over ``fps``; give it every frame or never), what a
        track's reach grows with while it is unseen.
        """
        if footprint is not None:
            footprint.check(len(self.tracks))
        seen = self.frame if frame_index is None else int(frame_index)
        now = self._now(time_s)
        dets = Detections.read(boxes, scores, features, self.width, from_view)
        on_sphere = self._poles.sphere(dets.boxes, sphere, self.tracks)

        matches: Pairs = []
        candidates = list(range(len(self.tracks))) if footprint is None else np.flatnonzero(footprint.seen).tolist()
        unmatched_t = candidates
        unmatched_d = list(range(len(dets)))
        if candidates and len(dets):
            ctx = self._context(dets.boxes, sphere, now, dets.meas)  # the reach takes the detections' centres from the caller's sphere
            if footprint is None:  # every track a candidate: the costs' rows are the tracks'
                matches, unmatched_t, unmatched_d = self._association.match(ctx, dets, self.tracks)
            else:
                rows = np.array(candidates, dtype=np.int64)
                sub_m, sub_t, unmatched_d = self._association.match(ctx.rows(rows), dets, [self.tracks[i] for i in candidates])
                matches = [(candidates[t], d) for t, d in sub_m]
                unmatched_t = [candidates[t] for t in sub_t]
        if footprint is not None:
            unmatched_t = [i for i in unmatched_t if footprint.expected[i]]

        hit = self._correct(matches, ctx, dets, seen) if matches else []
        for i in unmatched_t:
            self.tracks[i].mark_missed(self.max_age)
        if unmatched_d:
            born = self._births.start(unmatched_d, *self._poles.starts(unmatched_d, dets.meas, on_sphere), dets, seen, self.frame)
            self.tracks += born
            hit += born
        if self._reach is not None:
            self._reach.remember_hits(hit, now)
        self.tracks = [t for t in self.tracks if t.state != TrackState.DELETED]
        self._settle_charts()

    def _correct(self, matches: Pairs, ctx: PairCosts, dets: Detections, seen: int) -> list[Track]:
        """The tracks of ``matches`` (into ``self.tracks`` x ``dets``) corrected by their detections, in that order."""
        ti = [t for t, _ in matches]
        di = [d for _, d in matches]
        z = ctx.meas[ti, di] if ctx.meas.ndim == 3 else dets.meas[di]
        # in place, in the states the costs were computed from: where those are the rows the tracks hold (``states``),
        # they hold their corrected states already, and the next frame need not stack them anew
        self.kf.update_rows(ctx.mean, ctx.cov, z, np.array(ti, dtype=np.int64), ctx.S_inv)
        self._association.forget()  # the costs' states are corrected now: no later ask this frame may take them up
        st = self._stacked
        means, covs = (st[2], st[3]) if st is not None and st[0] is ctx.mean and st[1] is ctx.cov else (list(ctx.mean), list(ctx.cov))
        scores, has_feat = dets.scores.tolist(), dets.has_feat.tolist()
        hit = [self.tracks[i] for i in ti]
        for t, i, d in zip(hit, ti, di):
            t.mark_hit(means[i], covs[i], scores[d], dets.feats[d] if has_feat[d] else None, seen, self.frame, self.width)
        return hit

    def _settle_charts(self) -> None:
        """Tracks into charts and out of them (``PoleCharts.settle``); the frame's costs are stale then."""
        if self.charts_on and self.tracks:
            self._poles.settle(self.tracks)
            self._association.forget()

    def panorama_box(self, t: Track) -> np.ndarray:
        """(4,) a track's box in the panorama: its own for a track there; for one in a chart, the hull of its chart
        box carried to the panorama (the whole width, down to the bottom, around the nadir)."""
        if t.chart is None:
            return t.box(self.width)
        return self._poles.panorama_hull(t)

    def panorama_boxes(self) -> np.ndarray:
        """(N, 4) every track's ``panorama_box``, in ``self.tracks`` order."""
        return np.array([self.panorama_box(t) for t in self.tracks], dtype=np.float64).reshape(-1, 4)

    def output_tracks(self) -> list[Track]:
        """DeepSORT's output rule (deep_sort_app): confirmed tracks updated this frame or missed for one frame only."""
        return [t for t in self.tracks if t.is_confirmed() and t.time_since_update <= 1]

    def _context(self, boxes: np.ndarray, sphere: SphereBoxes | None, now: float, meas: np.ndarray | None = None) -> PairCosts:
        """Gate and IoU of all tracks x detections ``boxes`` (M, 4) (``meas``: as xyah, where known) at time ``now``
        (``Association.costs``), computed once per frame: needs_embedding and update share them."""
        return self._association.costs(self.tracks, self.states(), boxes, sphere, now, self.frame, meas)

    def _now(self, time_s: float | None) -> float:
        """The frame's time in seconds: the caller's, else the frame count over ``fps``."""
        return self.frame / self.fps if time_s is None else float(time_s)
