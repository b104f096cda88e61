"""Detection beyond the band: perspective views of the sphere below (and above) the paper's crop.

``detection.coverage``:

* ``"band"``: the band's sections only (the paper; ``detect.SectionedDetector``);
* ``"below"``: the band, a ring of ``views`` perspective views looking down at ``view_pitch_deg`` (evenly
  spaced in yaw, ``view_fov_deg`` wide, ``view_size`` pixels square) and ``pole_rotations`` views of the nadir
  (``pole_fov_deg`` wide, ``pole_view_size`` pixels square);
* ``"sphere"``: also the mirror ring looking up and the zenith's views.

Views are gnomonic (``appliance.perspective``), rendered with cached maps. The rings are upright (roll
0): a person below the camera stands up in a ring view as in a photograph taken looking down. Around a
pole people lie radially, so its views are turned in equal steps, and each keeps the boxes of the
people who stand upright in it (within half a step and ``POLE_SECTOR_MARGIN_DEG``). Every box
found in a view is carried to the sphere (``perspective.box_to_panorama``: its hull in the panorama,
wrapping the seam, its centre's direction and its angular size). Duplicates are settled on the
sphere, not by pixel IoU in the distorted panorama. A person centred in the inner three quarters of
the band is the band's alone (views there see parts of people, and the band is the paper's
detection, so a scene within the band is tracked as with "band"). Elsewhere boxes are taken best placed first (their centre
nearest the centre of the source that saw them, the band or a view, relative to its half-size, so a
person is taken from where they are seen whole), and a box whose centre lies inside one taken already
(on the sphere, within the larger half-width and half-height of the two) is the same person, or a part
of them that a view's edge cut off; then a box mostly inside a larger one (a part of a person,
from a view's edge) is dropped, and NMS on the cylinder merges what is left.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from .. import geometry
from ..charts import SphereBoxes, angles_to_directions, directions_to_angles
from ..config import DetectionConfig
from ..perspective import View, ViewRenderer, box_to_panorama, view_vectors_to_pixels
from ..rotation import tangent_bases
from .backends import DetectorBackend
from .detect import PAD_VALUE, SectionedDetector
from .detections import Detections, StageTimes, finish_boxes
from .plausibility import RULES, PlausibilityRules, near_look, plausible
from .verify import ZoomCheck, near_check, verify

#: a box this much inside a larger one (intersection over its own area) is a part of that one
CONTAINED = 0.7
#: a box this much inside a larger one on the sphere (the share of its angular area) is a part of that one
CONTAINED_ON_SPHERE = 0.5
#: the pole views' sectors overlap by this much (degrees) each side, so that a person on a sector's edge is kept
POLE_SECTOR_MARGIN_DEG = 10.0
#: the band's own part, as a fraction of its half-height about its middle: a person centred there is the
#: band's (the paper's detection, as with coverage "band"); views only add the people beyond it
BAND_INNER = 0.75


def fit_to_input(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float]:
    """``image`` letterboxed into a model's fixed input ``size`` (width, height): scaled to fit, top-left, padded as the
    band's sections are; and the scale (a box found in it, divided by the scale, is in ``image``'s pixels)."""
    in_w, in_h = size
    h, w = image.shape[:2]
    scale = min(in_w / w, in_h / h)
    rw, rh = max(1, round(w * scale)), max(1, round(h * scale))
    out = np.full((in_h, in_w, 3), PAD_VALUE, dtype=np.uint8)
    out[:rh, :rw] = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    return out, scale


def coverage_views(dc: DetectionConfig) -> list[View]:
    """The perspective views the coverage setting adds to the band (``DetectionConfig.view_aims``), lowest first: the
    rings' ``view_size`` pixels square, the poles' ``pole_view_size`` (0: ``view_size``)."""
    pole = dc.views.pole_size or dc.views.size
    sizes = [pole if abs(a.pitch_deg) == 90.0 else dc.views.size for a in dc.view_aims()]
    return [View(a.yaw_deg, a.pitch_deg, a.roll_deg, a.fov_deg, n, n) for a, n in zip(dc.view_aims(), sizes)]


@dataclass(frozen=True)
class _Sources:
    """Where each source looks: view axes (V, 3) and half-sizes (V,) in degrees; the band's middle pitch and half-height."""

    axes: np.ndarray
    half_deg: np.ndarray
    band_mid: float
    band_half: float

    def off_centre(self, d: np.ndarray, pitch_deg: np.ndarray) -> np.ndarray:
        """(N, 1 + V): how far each direction (N, 3), at pitch (N,), lies from the band's middle and from each view's
        axis, in half-sizes."""
        angles = np.degrees(np.arccos(np.clip(d @ self.axes.T, -1.0, 1.0)))
        band = np.abs(pitch_deg - self.band_mid) / self.band_half
        return np.concatenate([band[:, None], angles / self.half_deg[None, :]], axis=1)


def _local_offsets(origin: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) degrees east and north of ``origin`` (3,) at which ``points`` (N, 3) lie (its tangent plane, gnomonic)."""
    (east,), (north,), _ = tangent_bases(origin[None])
    depth = np.maximum(points @ origin, 1e-6)
    return np.degrees(np.arctan(np.stack([points @ east, points @ north], axis=1) / depth[:, None]))


def merge_on_sphere(centres: np.ndarray, sizes_deg: np.ndarray, placement: np.ndarray, settled: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool keep-mask: the best-placed box (lowest ``placement``) of each person.

    ``centres`` (N, 3) unit directions of the boxes' centres, ``sizes_deg`` (N, 2) their angular widths and
    heights. A box whose centre lies inside a box kept already (an ellipse of the two boxes' larger width and
    height, in that box's tangent plane) is a duplicate, and so is a smaller box lying more than
    ``CONTAINED_ON_SPHERE`` inside a kept one there: a part of a person that a view's edge cut off. Two people
    side by side are about a width apart, so neither rule joins them. Two ``settled`` boxes (N,) bool (the
    band's, which its own NMS settled: one person half behind another is two) are never merged.
    """
    settled = np.zeros(len(centres), dtype=bool) if settled is None else np.asarray(settled, dtype=bool)
    keep = np.zeros(len(centres), dtype=bool)
    taken: list[int] = []
    for i in np.argsort(placement, kind="stable"):
        near = False
        for j in taken:
            if settled[i] and settled[j]:
                continue
            dx, dy = _local_offsets(centres[j], centres[i : i + 1])[0]
            half_w = 0.5 * max(sizes_deg[i, 0], sizes_deg[j, 0])
            half_h = 0.5 * max(sizes_deg[i, 1], sizes_deg[j, 1])
            if (dx / max(half_w, 1e-6)) ** 2 + (dy / max(half_h, 1e-6)) ** 2 < 1.0:
                near = True
                break
            wi, hi = sizes_deg[i]
            wj, hj = sizes_deg[j]
            if wi * hi < wj * hj:  # the share of box i inside box j, in j's tangent plane
                ox = max(0.0, min(dx + wi / 2, wj / 2) - max(dx - wi / 2, -wj / 2))
                oy = max(0.0, min(dy + hi / 2, hj / 2) - max(dy - hi / 2, -hj / 2))
                if ox * oy > CONTAINED_ON_SPHERE * wi * hi:
                    near = True
                    break
        if not near:
            keep[i] = True
            taken.append(int(i))
    return keep


def _intersection(a: np.ndarray, b: np.ndarray, width: float) -> float:
    """Area shared by boxes a and b (x, y, w, h) on a cylinder of circumference ``width``."""
    dx = float(geometry.circular_dx(b[0], a[0], width))  # b's left edge relative to a's
    ix = max(0.0, min(a[2], dx + b[2]) - max(0.0, dx))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy


def drop_contained(boxes: np.ndarray, width: float, fraction: float = CONTAINED, settled: np.ndarray | None = None) -> np.ndarray:
    """(N,) bool keep-mask over boxes (N, 4) on the cylinder: False for a box lying more than ``fraction`` inside a
    larger box (a part of a person), and for a box holding that much of a ``settled`` one (N,) bool, which is
    kept whatever holds it (the same person, seen bigger)."""
    n = len(boxes)
    settled = np.zeros(n, dtype=bool) if settled is None else np.asarray(settled, dtype=bool)
    keep = np.ones(n, dtype=bool)
    area = boxes[:, 2] * boxes[:, 3]
    for i in range(n):
        if settled[i]:
            continue
        for j in range(n):
            if i == j:
                continue
            shared = _intersection(boxes[i], boxes[j], width)
            if (area[j] > area[i] and shared > fraction * area[i]) or (settled[j] and shared > fraction * area[j]):
                keep[i] = False
                break
    return keep


class CoverageDetector:
    """The band's sections and perspective views of the rest of the sphere (module docstring), in one detection."""

    mode = "proposed"
    is_fallback = False

    def __init__(
        self,
        band: SectionedDetector,
        backend: DetectorBackend,
        dc: DetectionConfig,
        threads: int,
        rules: PlausibilityRules | None = None,
        zoom: ZoomCheck | None = None,
    ):
        """``rules``: the views' boxes that cannot be a person are dropped before the merge (None: none is); ``zoom``:
        then the small ones are looked at again, zoomed in, and dropped where no person is found (``verify``; None: not).
        With both, so are the boxes whose size cannot be judged, which a person within reach could fill
        (``plausibility.near_look``), in a view centred on each that holds it whole (``verify.near_check``)."""
        self.band = band
        self.rules = rules
        self.zoom = zoom
        self.near = near_check(zoom) if zoom is not None and rules is not None else None
        #: the views' boxes each rule dropped so far (``plausibility.RULES``), the second look at the small ones
        #: ("zoom") and at those a person within reach could fill ("near")
        self.rejected = dict.fromkeys((*RULES, "zoom", "near"), 0)
        #: the views' boxes looked at again so far (one zoomed view, one detector run each), small or near
        self.zoomed = 0
        #: of which the near ones
        self.near_looked = 0
        self.backend = backend
        self.cfg = dc
        self.views = coverage_views(dc)
        self.threads = max(1, threads)
        self.timing = StageTimes()
        self.renderer = ViewRenderer(cache_size=max(8, len(self.views)))
        self._zoom_renderer = ViewRenderer(cache_size=4)  # the zoomed views change every frame: not in the views' cache
        top, bottom = dc.band.pitch_top, dc.band.pitch_bottom
        self._sources = _Sources(
            np.array([v.matrix[:, 2] for v in self.views]).reshape(-1, 3),  # each view's optical axis
            np.array([v.hfov_deg / 2.0 for v in self.views]),
            (top + bottom) / 2.0,
            (top - bottom) / 2.0,
        )
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="views") if self.threads > 1 else None

    @property
    def tiles_per_frame(self) -> int:
        return self.band.tiles_per_frame + len(self.views)

    @property
    def description(self) -> str:
        return f"{self.band.description} + {len(self.views)} views ({self.cfg.coverage})"

    def close(self) -> None:
        self.band.close()
        if self._pool:
            self._pool.shutdown(wait=False)

    def render_views(self, frame: np.ndarray, which: Sequence[int] | None = None) -> list[np.ndarray]:
        """(size, size, 3) uint8 each: the views ``which`` (indices into ``views``; default all) of the panorama
        (the poles' may be of another size than the rings', ``detection.views.pole_size``)."""
        chosen = range(len(self.views)) if which is None else which
        return [self.renderer.render(frame, self.views[k]) for k in chosen]

    def _infer(self, batch: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Each view's boxes (N, 5) in its own pixels; a model of one fixed input size gets each view fitted to it."""
        if self._pool is None:
            return [self._infer_one(image) for image in batch]
        futures = [self._pool.submit(self._infer_one, image) for image in batch]
        return [f.result() for f in futures]

    def _infer_one(self, image: np.ndarray) -> np.ndarray:
        fixed = self.backend.fixed_input_size
        if fixed is None or (image.shape[1], image.shape[0]) == tuple(fixed):
            return self.backend.infer(image[None], 1)[0]
        fitted, scale = fit_to_input(image, fixed)
        boxes = self.backend.infer(fitted[None], 1)[0].copy()
        boxes[:, :4] /= scale
        return boxes

    def views_to_sphere(
        self, per_view: list[np.ndarray], width: int, height: int, which: Sequence[int] | None = None
    ) -> tuple[np.ndarray, ...]:
        """Boxes (K, 5) per view in view pixels (of the views ``which``, default all) -> panorama hulls (N, 4), scores
        (N,), view index (N,), centre yaw/pitch (N, 2), angular width and height (N, 2) in degrees, and how far
        (degrees) each person lies off upright in a pole's view (N,; 0 elsewhere)."""
        boxes, scores, index, centres, sizes, tilts = [], [], [], [], [], []
        for k, det in zip(range(len(self.views)) if which is None else which, per_view):
            view = self.views[k]
            pole = abs(view.pitch_deg) == 90.0
            for x, y, w, h, score in det:
                tilt = float(self._off_upright_deg(k, np.array(x + w / 2), np.array(y + h / 2))) if pole else 0.0
                if w <= 0 or h <= 0 or (pole and not self._upright_enough(tilt)):
                    continue
                pb = box_to_panorama((x, y, w, h), view, width, height, samples_per_edge=8)
                boxes.append(pb.box)
                scores.append(score)
                index.append(k)
                centres.append((pb.yaw_deg, pb.pitch_deg))
                sizes.append((pb.width_deg, pb.height_deg))
                tilts.append(tilt)
        if not boxes:
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        arrays = (np.array(boxes, float), np.array(scores, float), np.array(index, np.int64), np.array(centres, float))
        return (*arrays, np.array(sizes, float), np.array(tilts, float))

    def _off_upright_deg(self, k: int, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        """Degrees by which a person centred at view pixels (cx, cy) of pole view ``k`` lies off upright: seen from
        above they lie radially, head away from the nadir (up in the image above its centre); from below, head toward the zenith."""
        v = self.views[k]
        dx, dy = np.asarray(cx, dtype=np.float64) - v.width / 2.0, np.asarray(cy, dtype=np.float64) - v.height / 2.0
        return np.abs(np.degrees(np.arctan2(dx, -dy if v.pitch_deg < 0 else dy)))

    def _upright_enough(self, tilt_deg: float) -> bool:
        """A box of a pole's view counts where people stand upright in it (``tilt_deg`` off upright), within half a
        rotation step and a margin: ``detection.views.pole_rotations`` views of each pole, turned in steps, share the people around it."""
        return self.cfg.views.pole_rotations == 1 or tilt_deg <= 180.0 / self.cfg.views.pole_rotations + POLE_SECTOR_MARGIN_DEG

    def _beyond_band_own(self, pitch_deg: np.ndarray) -> np.ndarray:
        """(N,) bool: box centres at ``pitch_deg`` (N,) outside the band's own part (``BAND_INNER``), where views' boxes count."""
        return np.abs(np.asarray(pitch_deg) - self._sources.band_mid) >= BAND_INNER * self._sources.band_half

    # -- TileSelecting: the band's sections, then the views --------------------------------------
    def tile_count(self, width: int, height: int) -> int:
        return self.band.tile_count(width, height) + len(self.views)

    def tiles_of(self, directions: np.ndarray, width: int, height: int) -> np.ndarray:
        """The band's section for a direction in the band's own part or best placed in the band, else the view that
        places it best (the merge's rule: the source that sees a person there whole)."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        _, pitch = directions_to_angles(d)
        off = self._sources.off_centre(d, pitch)
        out = np.asarray(self.band.tiles_of(d, width, height), dtype=np.int64).copy()
        band_own = np.abs(pitch - self._sources.band_mid) < BAND_INNER * self._sources.band_half
        to_view = ~band_own & (np.argmin(off, axis=1) > 0)
        view = np.argmin(off[:, 1:], axis=1)
        if self.cfg.views.pole_rotations > 1:  # a pole's turned views share its axis: the one where the person stands upright
            for i in np.flatnonzero(to_view & (np.abs([self.views[k].pitch_deg for k in view]) == 90.0)):
                same = [k for k, v in enumerate(self.views) if v.pitch_deg == self.views[view[i]].pitch_deg]
                off_up = [self._off_upright_deg(k, *view_vectors_to_pixels(d[i], self.views[k])[:2]) for k in same]
                view[i] = same[int(np.argmin(off_up))]
        out[to_view] = self.band.tile_count(width, height) + view[to_view]
        return out

    def footprint_of(self, directions: np.ndarray, chosen: Sequence[int], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """Seen: in the picture of a chosen band section (within the band's rows) or of a chosen view. Kept: the band
        keeps it (``band.footprint_of``, in the band's part) or its source (``tiles_of``) is chosen."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        nb = self.band.tile_count(width, height)
        chosen = sorted(set(int(k) for k in chosen))
        band_chosen = [k for k in chosen if k < nb]
        _, pitch = directions_to_angles(d)
        in_band = (pitch <= self.cfg.band.pitch_top) & (pitch >= self.cfg.band.pitch_bottom)
        seen = np.zeros(len(d), dtype=bool)
        kept = np.zeros(len(d), dtype=bool)
        if band_chosen:
            seen_b, kept_b = self.band.footprint_of(d, band_chosen, width, height)
            seen |= seen_b & in_band
            kept |= kept_b & in_band
        for k in (k - nb for k in chosen if k >= nb):
            x, y, front = view_vectors_to_pixels(d, self.views[k])
            with np.errstate(invalid="ignore"):  # NaN behind the view
                seen |= front & (x >= 0) & (x < self.views[k].width) & (y >= 0) & (y < self.views[k].height)
        owner = self.tiles_of(d, width, height)
        kept |= np.isin(owner, [k for k in chosen if k >= nb])
        return seen, kept & seen

    def detect(self, frame: np.ndarray, tiles: Sequence[int] | None = None) -> Detections:
        """Persons in ``frame``; ``tiles``: only those (the band's sections, then the views), default all."""
        h, w = frame.shape[:2]
        nb = self.band.tile_count(w, h)
        which: list[int] | None = None
        band_part: list[int] | None = None
        if tiles is not None:
            chosen = sorted(set(int(k) for k in tiles))
            if not chosen or not all(0 <= k < nb + len(self.views) for k in chosen):
                raise ValueError(f"tiles {chosen}: indices must be among the {nb} sections and {len(self.views)} views")
            band_part = [k for k in chosen if k < nb]
            which = [k - nb for k in chosen if k >= nb]
        band = self.band.detect(frame, band_part) if band_part is None or band_part else Detections.empty()
        bt = self.band.timing if band_part is None or band_part else StageTimes()
        t1 = time.perf_counter()
        vb, vs, vi, vc, vsize, vtilt = np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
        near = np.zeros(0, dtype=bool)
        t2 = t3 = t1
        if which is None or which:
            batch = self.render_views(frame, which)
            t2 = time.perf_counter()
            raw = self._infer(batch)
            t3 = time.perf_counter()
            vb, vs, vi, vc, vsize, vtilt = self.views_to_sphere(raw, w, h, which)
            near = np.zeros(len(vs), dtype=bool)
            if self.rules is not None and len(vs):  # before the merge: a ghost must not swallow a person
                verdict = plausible(vc[:, 1], vsize[:, 0], vsize[:, 1], vs, np.ones(len(vs), bool), self.rules)
                if self.near is not None:  # a size the rules cannot judge: the second look does, beyond the band's own part
                    near = near_look(vc[:, 1], vsize[:, 0], vsize[:, 1], verdict, self.rules) & self._beyond_band_own(vc[:, 1])
                for rule, hit in verdict.rejected_by.items():
                    self.rejected[rule] += int((hit & ~near).sum())
                k = verdict.keep | near
                vb, vs, vi, vc, vsize, vtilt, near = vb[k], vs[k], vi[k], vc[k], vsize[k], vtilt[k], near[k]
            for check, name in ((self.near, "near"), (self.zoom, "zoom")):
                # the near ones in a view that holds them whole, then the small ones zoomed in; beyond the band's own part
                if check is None or not len(vs):
                    continue
                tz = time.perf_counter()
                k = np.ones(len(vs), dtype=bool)
                out = np.flatnonzero((near if name == "near" else ~near) & self._beyond_band_own(vc[:, 1]))
                if len(out):
                    ups = np.array([self.views[j].matrix[:, 1] for j in vi[out]]).reshape(-1, 3)
                    dirs = angles_to_directions(vc[out, 0], vc[out, 1]).reshape(-1, 3)
                    k[out], looked = verify(frame, dirs, vsize[out], ups, check, self._zoom_renderer.render, self._infer)
                    self.zoomed += looked
                    self.near_looked += looked if name == "near" else 0
                    self.rejected[name] += int((~k).sum())
                vb, vs, vi, vc, vsize, vtilt, near = vb[k], vs[k], vi[k], vc[k], vsize[k], vtilt[k], near[k]
                t3 += time.perf_counter() - tz  # the second look counts as inference (its renders are small)
        # every box on the sphere (the band's read off the panorama); sources: 0 for the band, 1 + k for view k
        on_sphere = SphereBoxes.concatenate(
            [SphereBoxes.from_panorama(band.boxes, w, h), SphereBoxes(angles_to_directions(vc[:, 0], vc[:, 1]).reshape(-1, 3), vsize)]
        )
        pitch = on_sphere.pitch_deg()
        source = np.concatenate([np.zeros(len(band), np.int64), 1 + vi])
        placement = self._sources.off_centre(on_sphere.centres, pitch)[np.arange(len(source)), source]
        # a pole's turned views share its axis: among them the one where the person stands most upright
        placement = placement + 1e-3 * np.concatenate([np.zeros(len(band)), vtilt])
        # a person within reach, found whole by the near look, before the parts of them that views' edges cut off
        placement = placement - np.concatenate([np.zeros(len(band)), near.astype(np.float64)])
        band_own = np.abs(pitch - self._sources.band_mid) < BAND_INNER * self._sources.band_half
        keep = (source == 0) | ~band_own  # the band's own part is the band's alone
        idx = np.flatnonzero(keep)
        keep[idx] = merge_on_sphere(on_sphere.centres[idx], on_sphere.sizes_deg[idx], placement[idx], source[idx] == 0)
        boxes = np.concatenate([band.boxes, vb])[keep]
        scores = np.concatenate([band.scores, vs])[keep]
        sphere = on_sphere.take(keep)
        secs = np.concatenate([band.tiles, self.band.tiles_per_frame + vi])[keep]
        # a view's box mostly inside a larger box is a part of a person, one around a band's box is that person
        inside = drop_contained(geometry.clip_boxes(boxes, w, h), w, settled=source[keep] == 0)
        dets = finish_boxes(boxes[inside], scores[inside], secs[inside], w, h, self.cfg.band.merge_iou, 0.0, sphere=sphere.take(inside))
        t4 = time.perf_counter()
        self.timing = StageTimes(bt.preprocess_ms + (t2 - t1) * 1e3, bt.inference_ms + (t3 - t2) * 1e3, bt.postprocess_ms + (t4 - t3) * 1e3)
        return dets
