"""DeepSORT (Wojke, Bewley, Paulus 2017) on the cylinder of an equirectangular frame.

Per frame: ``predict()`` every track with the Kalman filter, then
``update(boxes, scores, features)``:

1. matching cascade on appearance (smallest cosine distance to each confirmed
   track's gallery), gated by the Mahalanobis distance of the Kalman state,
   tracks seen most recently first;
2. IoU matching for tentative tracks and tracks missed for one frame only
   (and, beyond DeepSORT, tracks that have no appearance feature at all);
   both stages within each track's reach (below);
3. matched tracks are corrected, unmatched ones marked missed (a tentative
   track dies at its first miss, a confirmed one after ``max_age`` misses),
   unmatched detections start tentative tracks, confirmed after ``n_init`` hits.

Beyond DeepSORT, on the cylinder, a pair is matched only within the track's reach:
the angle its person could have moved since the track was last hit. The Kalman
gate alone does not bound it: the covariance grows while a track is unseen, so
after a few seconds the gate holds most of the panorama, and a lost track would
be taken up by anyone who looks alike. The reach is
``reach_margin_deg + degrees(max_speed_mps * gap / distance)``, at most 180, with
``gap`` the seconds since the last hit (``update``'s ``time_s``; default the
frame count over ``fps``) and ``distance`` the person's, estimated from the track's
angular width at that hit for a person ``person_width_m`` across (``reach_deg``).
Each track remembers the direction of its centre at its last hit (its birth until
then), turned with the camera by ``rotate``.

A detection that looked at part of the panorama only (some of its sections)
passes a ``Footprint``: tracks outside what it saw are neither matched nor
missed, and their miss count does not grow.

On the cylinder (``width`` set) the Kalman innovation, the gate and IoU all take
the short way round the seam, so nothing special happens at x = 0 = W.

Near the poles (with the panorama's ``height`` set, beyond ``chart_beyond_deg`` of
pitch) a track keeps its state in a chart of its own (``appliance.charts``): the
sphere turned so that the track sits at the chart's centre, where pixels are square.
There the detections are measured by their centre's direction and angular size, so
a person who walks under the camera moves smoothly through their chart instead of
crossing every yaw. Seen from above, a person has no steady box shape (a view of
the nadir shows them lying at any angle), so in a chart the gate takes the centre
alone and the overlap is that of the track's box moved onto the detection's centre.
A track is moved to a new chart when it drifts ``RECENTRE_DEG`` from its chart's
centre, and back to the panorama ``CHART_HYSTERESIS_DEG`` inside the limit.

Re-id cost is bounded by not embedding a detection whose match is unambiguous
(``needs_embedding``): a confirmed track seen last frame whose gate and overlap
hold exactly one detection, which no other track's gate or overlap holds, and
whose IoU with it passes the IoU stage. Full DeepSORT would match that pair
whatever its appearance (in the cascade, or else in the IoU stage), so the
outcome is the same; only the gallery is not refreshed, and it is refreshed
anyway every ``reid_refresh_frames``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import charts as sphere_charts
from .. import geometry
from ..charts import SphereBoxes
from ..rotation import carry_states_through_rotation, pixels_to_vectors
from . import distances, matching
from .kalman import CHI2INV95, KalmanFilter
from .track import Track, TrackState, boxes_to_xyah, xyah_to_boxes

#: what ``Tracker(gate=...)`` takes
GATES = ("box", "position", "either")

#: a track in a chart returns to the panorama this far (degrees) inside ``chart_beyond_deg``
CHART_HYSTERESIS_DEG = 5.0


def reach_deg(width_deg, gap_s, max_speed_mps: float, person_width_m: float, margin_deg: float) -> np.ndarray:
    """Degrees a person can have moved in ``gap_s`` seconds, seen ``width_deg`` wide when last hit (arrays broadcast).

    Their distance is that at which a person ``person_width_m`` across is ``width_deg`` wide,
    ``person_width_m / (2 tan(width / 2))``; walking at most ``max_speed_mps`` along the circle around the camera
    (the way that changes their direction most at that distance), they turn ``max_speed_mps * gap / distance``
    radians; ``margin_deg`` on top for the box's own jitter. At most 180: anywhere.
    """
    half = np.radians(np.clip(np.asarray(width_deg, dtype=np.float64), 1e-6, 179.0)) / 2.0
    distance = person_width_m / (2.0 * np.tan(half))
    turn = np.degrees(max_speed_mps * np.maximum(np.asarray(gap_s, dtype=np.float64), 0.0) / distance)
    return np.minimum(margin_deg + turn, 180.0)


def box_area(boxes: np.ndarray) -> np.ndarray:
    """Box area: among equally ambiguous detections the larger (nearer) person is embedded first."""
    return boxes[:, 2] * boxes[:, 3]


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
        self.charts_on = bool(width and height and chart_beyond_deg < 90.0)
        self._panorama: tuple[float, float] = (float(width or 0.0), float(height or 0.0))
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
        self.gating_threshold = CHI2INV95[2 if self.gate_position_only else 4]
        if fps <= 0 or max_speed_mps <= 0 or person_width_m <= 0 or reach_margin_deg < 0:
            raise ValueError("fps, max_speed_mps and person_width_m must be positive, reach_margin_deg not negative")
        self.fps = fps
        self.max_speed_mps = max_speed_mps
        self.person_width_m = person_width_m
        self.reach_margin_deg = reach_margin_deg
        #: the sphere the reach is measured on: the panorama (2:1 where no height is given); None on a plain image
        self._reach_size: tuple[float, float] | None = (float(width), float(height or width / 2.0)) if width else None
        self.tracks: list[Track] = []
        self.frame = 0
        self._next_id = first_id
        self._ctx_cache: dict | None = None

    @property
    def gate_position_only(self) -> bool:
        """Whether the gate is the centre's alone (``gate == "position"``)."""
        return self.gate == "position"

    @property
    def next_id(self) -> int:
        """The id the next new track gets (a tracker built for a new run starts from here: no id means two people)."""
        return self._next_id

    # -- per frame --------------------------------------------------------------------------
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
        mean = np.stack([t.mean for t in self.tracks])
        cov = np.stack([t.cov for t in self.tracks])
        mean, cov = self.kf.predict(mean, cov)
        if footprint is not None:
            self._check_footprint(footprint)
            steps = footprint.expected.astype(int) if detection_follows else np.zeros(len(self.tracks), int)
        else:
            steps = np.full(len(self.tracks), 1 if detection_follows else 0)
        for t, m, c, step in zip(self.tracks, mean, cov, steps):
            t.mean, t.cov = m, c
            t.age += 1
            t.time_since_update += int(step)

    def _check_footprint(self, footprint: Footprint) -> None:
        if len(footprint.seen) != len(self.tracks):
            raise ValueError(f"footprint of {len(footprint.seen)} tracks for {len(self.tracks)} tracks")

    def directions(self) -> np.ndarray:
        """(N, 3) unit directions of every track's centre at the next frame (the motion model's prediction), in the
        panorama's frame, for tracks in the panorama or in charts alike (needs the panorama's width and height)."""
        if not self.tracks:
            return np.zeros((0, 3))
        if not self.height or not self.width:
            raise ValueError("directions need the panorama's width and height")
        mean = self.kf.predict(*self.states())[0]
        out = pixels_to_vectors(mean[:, 0], mean[:, 1], *self._panorama).reshape(-1, 3)
        charted = self._charted()
        if charted:
            out[charted] = sphere_charts.chart_centres(mean[charted, :2], self._charts(charted), *self._panorama)
        return out

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """All tracks' Kalman means (N, 8) and covariances (N, 8, 8), in ``self.tracks`` order."""
        if not self.tracks:
            return np.zeros((0, 8)), np.zeros((0, 8, 8))
        return np.stack([t.mean for t in self.tracks]), np.stack([t.cov for t in self.tracks])

    def rotate(self, R: np.ndarray) -> None:
        """The camera turned by R (``v_cur = R @ v_prev``, ``appliance.rotation``): tracks in the panorama are carried
        through it (``carry_states_through_rotation``), a track in a chart keeps its state and its chart turns with it."""
        if not self.tracks:
            return
        if self.height is None or not self.width:
            raise ValueError("carrying tracks through a rotation needs the panorama's width and height")
        plain = [i for i, t in enumerate(self.tracks) if t.chart is None]
        if plain:
            mean = np.stack([self.tracks[i].mean for i in plain])
            cov = np.stack([self.tracks[i].cov for i in plain])
            mean, cov = carry_states_through_rotation(mean, cov, R, *self._panorama)
            for i, m, c in zip(plain, mean, cov):
                self.tracks[i].mean, self.tracks[i].cov = m, c  # last_cx stays: a turn that carries a person over the seam counts
        R = np.asarray(R, dtype=np.float64)
        for t in self.tracks:
            t.hit_direction = R @ t.hit_direction  # where it was last hit, in the turned camera's frame
            if t.chart is not None:
                t.chart = R @ t.chart
        self._settle_charts()
        self._ctx_cache = None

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
        need = np.ones(len(boxes), dtype=bool)
        if not self.tracks or not len(boxes):
            return need if not limit else need & (np.arange(len(boxes)) < limit)
        ctx = self._context(boxes, sphere, self._now(time_s))
        if self.reid_skip_unambiguous:
            for ti, di in self._unambiguous_pairs(ctx, self.tracks):
                if self.frame - self.tracks[ti].last_feature_frame < self.reid_refresh_frames:
                    need[di] = False
        if limit and need.sum() > limit:
            near = ((ctx["gating"] <= self.gating_threshold) | (ctx["iou_cost"] < 1.0)).sum(axis=0)
            order = np.lexsort((-box_area(boxes), -near))  # most tracks nearby first, then the larger box
            chosen = [d for d in order if need[d]][:limit]
            need[:] = False
            need[chosen] = True
        return need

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
            self._check_footprint(footprint)
        seen = self.frame if frame_index is None else int(frame_index)
        now = self._now(time_s)
        given = sphere  # the reach takes the detections' centres from it
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        m = len(boxes)
        has_feat = np.zeros(m, dtype=bool) if features is None else ~np.isnan(features).any(axis=1)
        feats = np.zeros((m, 0), np.float32) if features is None else distances.normalize(np.where(has_feat[:, None], features, 0.0))
        meas = boxes_to_xyah(boxes, self.width)
        sphere = self._sphere(boxes, sphere)

        matches: list[tuple[int, int]] = []
        candidates = np.arange(len(self.tracks)) if footprint is None else np.flatnonzero(footprint.seen)
        unmatched_t = [int(i) for i in candidates]
        unmatched_d = list(range(m))
        if len(candidates) and m:
            ctx = self._context(boxes, given, now)
            sub_m, sub_t, unmatched_d = self._associate(_rows(ctx, candidates), feats, has_feat, [self.tracks[i] for i in candidates])
            matches = [(int(candidates[t]), d) for t, d in sub_m]
            unmatched_t = [int(candidates[t]) for t in sub_t]
        if footprint is not None:
            unmatched_t = [i for i in unmatched_t if footprint.expected[i]]

        hit: list[Track] = []
        if matches:
            ti = np.array([t for t, _ in matches])
            di = np.array([d for _, d in matches])
            z = ctx["meas"][ti, di] if ctx["meas"].ndim == 3 else meas[di]
            new_mean, new_cov = self.kf.update(ctx["mean"][ti], ctx["cov"][ti], z, ctx["S_inv"][ti])
            for k, (i, d) in enumerate(zip(ti, di)):
                self._mark_hit(self.tracks[i], new_mean[k], new_cov[k], scores[d], feats[d] if has_feat[d] else None, seen)
                hit.append(self.tracks[i])
        for i in unmatched_t:
            self._mark_missed(self.tracks[i])
        if unmatched_d:
            hit += self._start_tracks(unmatched_d, meas, sphere, scores, feats, has_feat, from_view, seen)
        self._remember_hits(hit, now)
        self.tracks = [t for t in self.tracks if t.state != TrackState.DELETED]
        self._settle_charts()

    def _start_tracks(
        self,
        rows: list[int],
        meas: np.ndarray,
        sphere: SphereBoxes | None,
        scores: np.ndarray,
        feats: np.ndarray,
        has_feat: np.ndarray,
        from_view: np.ndarray | None,
        seen: int,
    ) -> list[Track]:
        """A tentative track for each unmatched detection ``rows`` (indices into ``meas`` (M, 4), the detections in
        xyah, and the other per-detection arrays), appended to ``tracks`` and returned. One that starts beyond
        ``chart_beyond_deg`` starts in a chart centred on its box; one a view found needs ``n_init_views`` hits."""
        starts = meas[rows].copy()
        start_charts: list[np.ndarray | None] = [None] * len(rows)
        if sphere is not None:
            beyond = np.abs(sphere.pitch_deg()[rows]) > self.chart_beyond_deg
            for k in map(int, np.flatnonzero(beyond)):
                chart = sphere_charts.chart_at(sphere.centres[rows[k]])
                start_charts[k] = chart
                starts[k] = sphere_charts.measure_in_charts(chart, sphere.take([rows[k]]), *self._panorama)[0][0, 0]
        new_mean, new_cov = self.kf.initiate(starts)
        born = []
        for k, d in enumerate(rows):
            n_init = self.n_init_views if from_view is not None and from_view[d] else self.n_init
            t = Track(self._next_id, new_mean[k], new_cov[k], float(scores[d]), seen, n_init, self.nn_budget)
            t.chart = start_charts[k]
            self._next_id += 1
            if has_feat[d]:
                t.add_feature(feats[d], self.frame)
            self.tracks.append(t)
            born.append(t)
        return born

    # -- charts ----------------------------------------------------------------------------
    def _sphere(self, boxes: np.ndarray, sphere: SphereBoxes | None) -> SphereBoxes | None:
        """The boxes on the sphere where charts need them (a track in one, or a box beyond the limit); else None."""
        if not self.charts_on or not len(boxes):
            return None
        if sphere is not None:
            if len(sphere) != len(boxes):
                raise ValueError(f"{len(sphere)} sphere boxes for {len(boxes)} boxes")
            return sphere
        # every frame: the boxes' centre rows tell whether any lies beyond the limit before any sphere is built
        centre_pitch = 90.0 - (boxes[:, 1] + boxes[:, 3] / 2.0) / self._panorama[1] * 180.0
        if self._charted() or (np.abs(centre_pitch) > self.chart_beyond_deg).any():
            return SphereBoxes.from_panorama(boxes, *self._panorama)
        return None

    def _settle_charts(self) -> None:
        """Tracks beyond the limit into charts, back into the panorama once well inside it, and a chart re-centred
        on its track once it drifted ``RECENTRE_DEG``; each state carried through the change of pixels."""
        if not self.charts_on or not self.tracks:
            return
        W, H = self._panorama
        for t in self.tracks:
            if t.chart is None:
                pitch = 90.0 - t.mean[1] / H * 180.0
                if abs(pitch) <= self.chart_beyond_deg:
                    continue
                chart = sphere_charts.chart_at(pixels_to_vectors(t.mean[0], t.mean[1], W, H).reshape(3))
                # panorama -> chart: c = C^T d; widths shrink by cos(pitch) to their arc, as a chart measures them
                m, c = carry_states_through_rotation(t.mean[None], t.cov[None], chart.T, W, H)
                t.mean, t.cov, t.chart = m[0], c[0], chart
                continue
            d = sphere_charts.chart_centres(t.mean[None, :2], t.chart[None], W, H)[0]
            if abs(sphere_charts.direction_angles(d)[1]) < self.chart_beyond_deg - CHART_HYSTERESIS_DEG:
                m, c = carry_states_through_rotation(t.mean[None], t.cov[None], t.chart, W, H)
                t.mean, t.cov, t.chart = m[0], c[0], None
                t.last_cx = float(t.mean[0])
            elif float(t.chart[:, 2] @ d) < np.cos(np.radians(sphere_charts.RECENTRE_DEG)):
                chart = sphere_charts.chart_at(d)
                m, c = carry_states_through_rotation(t.mean[None], t.cov[None], chart.T @ t.chart, W, H, scale_aspect=False)
                t.mean, t.cov, t.chart = m[0], c[0], chart
        self._ctx_cache = None

    def panorama_box(self, t: Track) -> np.ndarray:
        """(4,) a track's box in the panorama: its own for a track there; for one in a chart, the hull of its chart
        box carried to the panorama (the whole width, down to the bottom, around the nadir)."""
        if t.chart is None:
            return t.box(self.width)
        hull, _ = sphere_charts.chart_box_to_panorama(t.mean[:4], t.chart, int(self._panorama[0]), int(self._panorama[1]))
        return np.array(hull, dtype=np.float64)

    def _charted(self) -> list[int]:
        """Indices of the tracks in charts."""
        return [i for i, t in enumerate(self.tracks) if t.chart is not None]

    def _charts(self, rows: list[int]) -> np.ndarray:
        """(len(rows), 3, 3) the charts of those tracks (all in charts)."""
        return np.stack([c for c in (self.tracks[i].chart for i in rows) if c is not None])

    def panorama_boxes(self) -> np.ndarray:
        """(N, 4) every track's ``panorama_box``, in ``self.tracks`` order."""
        return np.array([self.panorama_box(t) for t in self.tracks], dtype=np.float64).reshape(-1, 4)

    # -- output -----------------------------------------------------------------------------
    def output_tracks(self) -> list[Track]:
        """DeepSORT's output rule (deep_sort_app): confirmed tracks updated this frame or missed for one frame only."""
        return [t for t in self.tracks if t.is_confirmed() and t.time_since_update <= 1]

    # -- internals ----------------------------------------------------------------------------
    def _context(self, boxes: np.ndarray, sphere: SphereBoxes | None, now: float) -> dict:
        """Gate and IoU of all tracks x detections, computed once per frame (needs_embedding and update share it).

        ``meas``: the detections in each track's pixels, (M, 4) where all tracks are in the panorama, else
        (N, M, 4), a chart's rows measured in that chart (``appliance.charts``). A pair beyond the track's reach
        at time ``now`` is outside the gate and costs ``INFTY_COST`` in the IoU stage."""
        cached = self._ctx_cache
        if cached is not None and cached["frame"] == self.frame and cached["now"] == now and np.array_equal(cached["boxes"], boxes):
            return cached
        mean = np.stack([t.mean for t in self.tracks])
        cov = np.stack([t.cov for t in self.tracks])
        meas = boxes_to_xyah(boxes, self.width)
        track_boxes = xyah_to_boxes(mean[:, :4], self.width)
        iou_cost = distances.iou_cost(track_boxes, boxes, self.width)
        charted = self._charted()
        far = None
        if charted:
            sphere = self._sphere(boxes, sphere) or SphereBoxes.from_panorama(boxes, *self._panorama)
            in_chart, near = sphere_charts.measure_in_charts(self._charts(charted), sphere, *self._panorama)
            meas = np.broadcast_to(meas, (len(self.tracks),) + meas.shape).copy()
            meas[charted] = in_chart
            far = np.zeros((len(self.tracks), len(boxes)), dtype=bool)
            far[charted] = ~near
            for k, i in enumerate(charted):  # overlap in the track's own chart, of its box moved to each detection
                iou_cost[i] = distances.offset_iou_cost(mean[i, :4], in_chart[k, :, :2], self.width)
            iou_cost[far] = 1.0
        full, centre_only = self.kf.innovation_inverses(mean, cov)
        gating = self.kf.gating_distance(
            mean, cov, meas, self.gate_position_only, projected=centre_only if self.gate_position_only else full
        )
        if self.gate == "either":  # within the box's gate or the centre's, scaled to the same threshold
            centre = self.kf.gating_distance(mean, cov, meas, True, projected=centre_only)
            gating = np.minimum(gating, centre * (CHI2INV95[4] / CHI2INV95[2]))
        if far is not None:
            if not self.gate_position_only:  # a chart's rows gate on the centre alone, scaled to the same threshold
                rows = np.array(charted)
                pos = self.kf.gating_distance(
                    mean[rows], cov[rows], meas[rows], True, projected=(centre_only[0][rows], centre_only[1][rows])
                )
                gating[rows] = pos * (CHI2INV95[4] / CHI2INV95[2])
            gating[far] = np.inf
        if self._reach_size is not None:
            beyond = ~self._within_reach(self._detection_directions(boxes, sphere), now)
            gating[beyond] = np.inf
            iou_cost[beyond] = matching.INFTY_COST
        ctx = {
            "frame": self.frame,
            "now": now,
            "boxes": boxes.copy(),
            "mean": mean,
            "cov": cov,
            "S_inv": full[1],
            "meas": meas,
            "gating": gating,
            "iou_cost": iou_cost,
        }
        self._ctx_cache = ctx
        return ctx

    def _now(self, time_s: float | None) -> float:
        """The frame's time in seconds: the caller's, else the frame count over ``fps``."""
        return self.frame / self.fps if time_s is None else float(time_s)

    def _detection_directions(self, boxes: np.ndarray, sphere: SphereBoxes | None) -> np.ndarray:
        """(M, 3) unit directions of the detections' centres: the sphere's where given, else the panorama boxes'."""
        if sphere is not None:
            if len(sphere) != len(boxes):
                raise ValueError(f"{len(sphere)} sphere boxes for {len(boxes)} boxes")
            return np.asarray(sphere.centres, dtype=np.float64)
        assert self._reach_size is not None
        W, H = self._reach_size
        return pixels_to_vectors(np.mod(boxes[:, 0] + boxes[:, 2] / 2.0, W), boxes[:, 1] + boxes[:, 3] / 2.0, W, H).reshape(-1, 3)

    def _within_reach(self, centres: np.ndarray, now: float) -> np.ndarray:
        """(N, M) bool: whether each detection centre (M, 3) lies within each track's reach of where it was last hit."""
        last = np.stack([t.hit_direction for t in self.tracks])
        width = np.array([t.hit_width_deg for t in self.tracks])
        gap = now - np.array([t.hit_time_s for t in self.tracks])
        reach = reach_deg(width, gap, self.max_speed_mps, self.person_width_m, self.reach_margin_deg)
        cos = np.clip(last @ centres.T, -1.0, 1.0)
        return cos >= np.cos(np.radians(reach))[:, None] - 1e-12

    def _remember_hits(self, tracks: list[Track], now: float) -> None:
        """Each of ``tracks`` (hit or born this frame) remembers its centre's direction and angular width, and ``now``."""
        if self._reach_size is None or not tracks:
            return
        W, H = self._reach_size
        mean = np.stack([t.mean for t in tracks])
        dirs = pixels_to_vectors(mean[:, 0], mean[:, 1], W, H).reshape(-1, 3)
        # a panorama box's width in arc: its yaw extent times cos(pitch); a chart measures arc already
        width = mean[:, 2] * mean[:, 3] * 360.0 / W * np.hypot(dirs[:, 0], dirs[:, 2])
        charted = [k for k, t in enumerate(tracks) if t.chart is not None]
        if charted:
            charts = np.stack([c for c in (tracks[k].chart for k in charted) if c is not None])
            dirs[charted] = sphere_charts.chart_centres(mean[charted, :2], charts, W, H)
            width[charted] = mean[charted, 2] * mean[charted, 3] * 360.0 / W
        for t, d, w in zip(tracks, dirs, width):
            t.remember_hit(d, float(w), now)

    def _associate(
        self, ctx: dict, feats: np.ndarray, has_feat: np.ndarray, tracks: list[Track]
    ) -> tuple[list[tuple[int, int]], list[int], list[int]]:
        """DeepSORT's association of ``tracks`` (the rows of ``ctx``) with all detections:
        (matches, unmatched tracks, unmatched detections), tracks as indices into ``tracks``."""
        # Pairs whose match is certain and that were not embedded: matched directly.
        direct = [(t, d) for t, d in self._unambiguous_pairs(ctx, tracks) if not has_feat[d]]
        taken_t = {t for t, _ in direct}
        taken_d = {d for _, d in direct}
        unmatched_d = [d for d in range(len(has_feat)) if d not in taken_d]
        confirmed = [i for i, t in enumerate(tracks) if t.is_confirmed() and i not in taken_t]
        unconfirmed = [i for i, t in enumerate(tracks) if not t.is_confirmed()]

        gated = self._gated_appearance(ctx, feats, has_feat, tracks)
        m_a, um_a, unmatched_d = matching.matching_cascade(
            lambda ti, di: gated[np.ix_(ti, di)],
            self.max_cosine_distance,
            [tracks[i].time_since_update for i in confirmed],
            confirmed,
            unmatched_d,
        )
        # DeepSORT gives the IoU stage only tracks missed for one frame; a track with no
        # appearance evidence (re-id off or missing) could never come back otherwise.
        second = [i for i in um_a if tracks[i].time_since_update == 1 or tracks[i].gallery_size == 0]
        um_a = [i for i in um_a if i not in set(second)]
        iou = ctx["iou_cost"]
        m_b, um_b, unmatched_d = matching.min_cost_matching(
            lambda ti, di: iou[np.ix_(ti, di)],
            self.max_iou_distance,
            unconfirmed + second,
            unmatched_d,
        )
        return direct + m_a + m_b, um_a + um_b, unmatched_d

    def _gated_appearance(self, ctx: dict, feats: np.ndarray | None, has_feat: np.ndarray, tracks: list[Track]) -> np.ndarray:
        """Appearance cost of confirmed tracks, computed only inside the gate; INFTY elsewhere."""
        n, m = ctx["gating"].shape
        if feats is None or not has_feat.any():
            return np.full((n, m), matching.INFTY_COST)
        allowed = (ctx["gating"] <= self.gating_threshold) & has_feat[None, :]
        galleries = [t.gallery if t.is_confirmed() else t.gallery[:0] for t in tracks]
        return distances.nearest_cosine_cost(galleries, feats, allowed, fill=matching.INFTY_COST)

    def _unambiguous_pairs(self, ctx: dict, tracks: list[Track]) -> list[tuple[int, int]]:
        """(track, detection) pairs, indices into ``tracks`` (the rows of ``ctx``), that DeepSORT would match whatever their appearance."""
        near = (ctx["gating"] <= self.gating_threshold) | (ctx["iou_cost"] < 1.0)  # (N, M)
        per_track = near.sum(axis=1)
        per_det = near.sum(axis=0)
        pairs = []
        for ti, t in enumerate(tracks):
            if not t.is_confirmed() or t.time_since_update != 1 or per_track[ti] != 1:
                continue
            di = int(np.argmax(near[ti]))
            if per_det[di] == 1 and ctx["iou_cost"][ti, di] <= self.max_iou_distance:
                pairs.append((ti, di))
        return pairs

    def _mark_hit(self, t: Track, mean, cov, score, feature, seen: int) -> None:
        if self.width and t.chart is None:
            # the short way from the last corrected center to this one leaves [0, W): it crossed the seam
            moved = t.last_cx + geometry.circular_dx(mean[0], t.last_cx, self.width)
            if moved < 0 or moved >= self.width:
                t.seam_crossings += 1
        t.mean, t.cov = mean, cov
        t.last_cx = float(mean[0])
        t.score = float(score)
        t.hits += 1
        t.time_since_update = 0
        t.last_seen = seen
        if feature is not None:
            t.add_feature(feature, self.frame)
        if t.state == TrackState.TENTATIVE and t.hits >= t.n_init:
            t.state = TrackState.CONFIRMED

    def _mark_missed(self, t: Track) -> None:
        if t.state == TrackState.TENTATIVE or t.time_since_update > self.max_age:
            t.state = TrackState.DELETED


def _rows(ctx: dict, rows: np.ndarray) -> dict:
    """The per-frame context of some tracks only (``rows`` into ``Tracker.tracks``)."""
    if len(rows) == len(ctx["mean"]):
        return ctx
    per_track = ["mean", "cov", "S_inv", "gating", "iou_cost"] + (["meas"] if ctx["meas"].ndim == 3 else [])
    return {**ctx, **{k: ctx[k][rows] for k in per_track}}
