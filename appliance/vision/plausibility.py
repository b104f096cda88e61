"""Whether a box on the sphere can be a person: the physical rules that drop the views' ghosts.

A person is a physical thing. Seen from a lens ``h`` metres above the floor they stand on, at
horizontal distance ``d``, they subtend a bounded angle; their feet are below the horizon; nobody
stands on a ceiling (a level world frame: callers turn directions by the camera's orientation, so an
inverted or tilted camera is level here). The rules, each a pure function giving an (N,) bool mask,
True where a box passes:

* ``angular_size_ok``: with ``mount_height_m`` known (``size_fits_mount``), the box's bottom is the
  near edge of the feet, which fixes the distance (``d = h / tan(depression)``, for a person of zero
  width; ``person_extent_deg`` models them as an upright cylinder); the box's angular height must lie
  within what a person of ``person_height_m`` subtends there, and its width within what ``person_width_m``
  does at the closest point of their body, each up to ``size_tolerance`` times and ``size_margin_deg``
  (boxes are loose; a view's edge or a table cuts a part off). Without it (``size_within_bounds``),
  ``SizeBounds``: caps on angular width and height and bounds on the width / height aspect,
  interpolated in |pitch|: at the horizon a person is taller than wide, near the nadir people seen
  from above are round blobs, so the aspect is loose there.
* ``below_max_pitch``: a box centred above ``max_pitch_deg`` is nobody.
* ``view_score_ok``: a view's box needs ``view_min_score``.

``plausible`` combines them, with the reasons. ``near_look`` picks the boxes whose size says too little: a person
within arm's reach fills more of a view than the caps allow, their feet below its edge or hidden (so the box's
bottom is not their feet), and only such a person fills a box beyond the caps; those are looked at again rather
than judged by size (``vision/verify.py``). The band's boxes are the paper's detection: only the
rule that is plainly physical for any box (``max_pitch_deg``, which a caller sets only where nobody
can be) applies to them; the size and score rules apply to the views' boxes. Pure numpy; degrees and
metres; no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: the names of the rules, as ``Verdict.rejected_by`` keys them
RULES = ("size", "max_pitch", "view_score")
#: a view's box at least this high (degrees) may be a person within reach whose size the box does not tell
NEAR_MIN_HEIGHT_DEG = 20.0
#: and at most this wide: a person at arm's length, arms out, is about 140 degrees wide
NEAR_MAX_WIDTH_DEG = 150.0


def _pair(name: str, value: tuple[float, float], low: float, high: float) -> None:
    if len(value) != 2 or not all(math.isfinite(v) for v in value):
        raise ValueError(f"{name} must be a pair of finite (least, most) values, got {value!r}")
    a, b = value
    if not low <= a <= b <= high:
        raise ValueError(f"{name} must be (least, most) with {low:g} <= least <= most <= {high:g}, got {value!r}")


@dataclass(frozen=True)
class SizeBounds:
    """What a person's box may look like where the lens's height is unknown, as functions of |pitch|.

    ``pitch_deg`` (K,): knots in |pitch| of the box's centre, increasing from 0 (the horizon) to 90 (a pole);
    at each, ``max_width_deg`` and ``max_height_deg`` (K,) cap the box's angular width and height and
    ``min_aspect``, ``max_aspect`` (K,) bound its width / height; between knots, linear.

    The defaults hold every person box measured (``tools/ghost_check.py``; the meeting clip's band boxes, the
    turned clip's view boxes of real people, the overhead scene's): widths up to 42 deg, heights up to 58,
    aspects 0.28 to 1.19 in the views (1.72 once in the band), and 0.70 to 1.08 within 20 deg of the nadir;
    the views' ghosts fill the view (62 to 69 wide, 69 to 70 high). The aspect's loosening toward the
    nadir (people seen from above, shoulders across) is from the geometry, not measured on real people.
    """

    pitch_deg: tuple[float, ...] = (0.0, 60.0, 90.0)
    max_width_deg: tuple[float, ...] = (50.0, 50.0, 50.0)
    max_height_deg: tuple[float, ...] = (62.0, 62.0, 62.0)
    min_aspect: tuple[float, ...] = (0.15, 0.15, 0.4)
    max_aspect: tuple[float, ...] = (1.5, 1.5, 2.5)

    def __post_init__(self):
        knots = self.pitch_deg
        if len(knots) < 2 or knots[0] != 0.0 or knots[-1] != 90.0 or any(b <= a for a, b in zip(knots, knots[1:])):
            raise ValueError(f"size bounds: pitch_deg must increase strictly from 0 to 90, got {knots!r}")
        for name in ("max_width_deg", "max_height_deg", "min_aspect", "max_aspect"):
            values = getattr(self, name)
            if len(values) != len(knots):
                raise ValueError(f"size bounds: {name} needs one value per pitch knot ({len(knots)}), got {len(values)}")
            if not all(math.isfinite(v) and v > 0 for v in values):
                raise ValueError(f"size bounds: {name} must be positive and finite, got {values!r}")
        if any(lo >= hi for lo, hi in zip(self.min_aspect, self.max_aspect)):
            raise ValueError(f"size bounds: min_aspect {self.min_aspect!r} must be below max_aspect {self.max_aspect!r} at every knot")

    def at(self, pitch_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(max width, max height, min aspect, max aspect), each (N,), at the pitches (N,) of box centres."""
        p = np.abs(np.asarray(pitch_deg, dtype=np.float64))
        knots = self.pitch_deg
        return (
            np.interp(p, knots, self.max_width_deg),
            np.interp(p, knots, self.max_height_deg),
            np.interp(p, knots, self.min_aspect),
            np.interp(p, knots, self.max_aspect),
        )


@dataclass(frozen=True)
class PlausibilityRules:
    """The rules' parameters (module docstring)."""

    #: the lens's height above the floor people stand on (metres); None: unknown, ``bounds`` apply
    mount_height_m: float | None = None
    #: a person's height, seated to standing tall (metres): with ``mount_height_m``
    person_height_m: tuple[float, float] = (1.0, 2.1)
    #: a person's width across as the lens sees it, body depth to elbows out (metres): with ``mount_height_m``
    person_width_m: tuple[float, float] = (0.25, 0.8)
    #: a box may be this many times larger, or smaller, than the person it holds (loose boxes, a part cut off)
    size_tolerance: float = 1.3
    #: and this much (degrees) besides
    size_margin_deg: float = 3.0
    #: the sizes a person's box may have where the lens's height is unknown
    bounds: SizeBounds = field(default_factory=SizeBounds)
    #: nobody is centred above this pitch (degrees, level world frame); None: anywhere
    max_pitch_deg: float | None = None
    #: a view's box needs at least this score (the band's keep the detector's threshold); 0.4: on the turned
    #: meeting clip, with the size rule, precision below the band 0.80 -> 0.88 for 2 of 32 people found there
    view_min_score: float = 0.4

    def __post_init__(self):
        h = self.mount_height_m
        if h is not None and not (math.isfinite(h) and 0.0 < h <= 1000.0):
            raise ValueError(f"mount_height_m must be a height above the floor in metres (0 < h <= 1000) or None, got {h!r}")
        _pair("person_height_m", self.person_height_m, 0.0, 3.0)
        if self.person_height_m[1] <= 0.0:
            raise ValueError(f"person_height_m: the tallest must be above 0, got {self.person_height_m!r}")
        _pair("person_width_m", self.person_width_m, 0.0, 3.0)
        if self.person_width_m[0] <= 0.0:
            raise ValueError(f"person_width_m: the narrowest must be above 0 (a person has a body), got {self.person_width_m!r}")
        if not (math.isfinite(self.size_tolerance) and self.size_tolerance >= 1.0):
            raise ValueError(f"size_tolerance must be a factor >= 1, got {self.size_tolerance!r}")
        if not (math.isfinite(self.size_margin_deg) and 0.0 <= self.size_margin_deg <= 45.0):
            raise ValueError(f"size_margin_deg must be within [0, 45] degrees, got {self.size_margin_deg!r}")
        p = self.max_pitch_deg
        if p is not None and not (math.isfinite(p) and -90.0 < p <= 90.0):
            raise ValueError(f"max_pitch_deg must be within (-90, 90] degrees or None, got {p!r}")
        if not (math.isfinite(self.view_min_score) and 0.0 <= self.view_min_score <= 1.0):
            raise ValueError(f"view_min_score must be within [0, 1], got {self.view_min_score!r}")


@dataclass(frozen=True)
class Verdict:
    """``keep`` (N,) bool: the boxes that pass every rule; ``rejected_by``: per rule (``RULES``), (N,) bool where it fails."""

    keep: np.ndarray
    rejected_by: dict[str, np.ndarray]


def _arrays(*values) -> list[np.ndarray]:
    out = [np.asarray(v, dtype=np.float64).reshape(-1) for v in values]
    if len({len(v) for v in out}) > 1:
        raise ValueError(f"per-box arrays must share one length N, got {[len(v) for v in out]}")
    return out


def person_extent_deg(distance_m, mount_height_m: float, person_height_m, width_m) -> tuple[np.ndarray, np.ndarray]:
    """The angles from the nadir (degrees, (N,) each, broadcast) of the lowest and highest points of a person.

    The person is an upright cylinder ``width_m`` across and ``person_height_m`` tall standing on the floor
    at horizontal ``distance_m`` (from the point below the lens to their axis) from a lens ``mount_height_m``
    above the floor; the angles are taken in the vertical plane through the lens and their axis, from
    straight down (0) through the horizon (90) to straight up (180), negative past the nadir. Exact (no
    small-angle approximation): the extremes of the cylinder's outline in that plane are its four corners.
    """
    x, hp, r = (np.asarray(v, dtype=np.float64) for v in (distance_m, person_height_m, np.asarray(width_m) / 2.0))
    h = float(mount_height_m)
    corners = [np.degrees(np.arctan2(x + s * r, h - y)) for s in (-1.0, 1.0) for y in (np.zeros_like(hp), hp)]
    return np.minimum.reduce(corners), np.maximum.reduce(corners)


def _distance_from_bottom(lo_deg: np.ndarray, h: float, person_height_m: float, width_m: float) -> np.ndarray:
    """(N,) horizontal distance (metres) at which a person's lowest point (``person_extent_deg``) lies ``lo_deg``
    (N,) from the nadir; inf at or above the horizon. The lowest point is the near edge of the feet, or,
    for someone under a lens above their head, the near edge of the head."""
    r = width_m / 2.0
    with np.errstate(invalid="ignore", over="ignore"):
        t = np.tan(np.radians(np.clip(lo_deg, -89.999, 89.999)))
        x = r + h * t
        if h > person_height_m:
            x = np.maximum(x, r + (h - person_height_m) * t)
        # the lens cannot be inside a person: at their side they are at least their radius away
        x = np.maximum(x, 0.0 if h > person_height_m else r * 1.001)
    return np.where(lo_deg >= 90.0, np.inf, x)


def size_fits_mount(pitch_deg, width_deg, height_deg, rules: PlausibilityRules) -> np.ndarray:
    """(N,) bool: boxes centred at ``pitch_deg`` (N,), ``width_deg`` x ``height_deg`` (N,) of arc, that a person
    standing on the floor ``rules.mount_height_m`` below the lens can fill.

    The box's bottom, ``pitch - height / 2``, is the person's lowest point: at or above the horizon, nobody
    (feet on a floor below the lens are below it). Below, it fixes their distance for each height and width
    of ``rules.person_height_m`` x ``rules.person_width_m``, and so the angular height they subtend; the box's
    must lie between the least and the most of those, divided and multiplied by ``size_tolerance``, with
    ``size_margin_deg`` either way. Its width must not exceed the widest person's at their closest point
    to the lens (``2 asin(r / range)``) as much.
    """
    if rules.mount_height_m is None:
        raise ValueError("size_fits_mount needs rules.mount_height_m; without it use size_within_bounds")
    pitch, width, height = _arrays(pitch_deg, width_deg, height_deg)
    h = float(rules.mount_height_m)
    lo = 90.0 + pitch - height / 2.0  # the box's bottom, from the nadir
    least = np.full(len(pitch), np.inf)
    most = np.zeros(len(pitch))
    widest = np.zeros(len(pitch))
    for hp in rules.person_height_m:
        for wm in rules.person_width_m:
            x = _distance_from_bottom(lo, h, hp, wm)
            far = ~np.isfinite(x)
            low, high = person_extent_deg(np.where(far, 0.0, x), h, hp, wm)
            span = np.where(far, 0.0, high - low)
            least, most = np.minimum(least, span), np.maximum(most, span)
            closest = np.hypot(np.where(far, np.inf, x), h - min(h, hp))
            with np.errstate(divide="ignore"):
                widest = np.maximum(widest, np.degrees(2.0 * np.arcsin(np.clip(wm / 2.0 / closest, 0.0, 1.0))))
    tol, margin = rules.size_tolerance, rules.size_margin_deg
    below = lo < 90.0
    fits = (height <= most * tol + margin) & (height >= least / tol - margin)
    return below & fits & (width <= widest * tol + margin)


def size_within_bounds(pitch_deg, width_deg, height_deg, bounds: SizeBounds) -> np.ndarray:
    """(N,) bool: boxes centred at ``pitch_deg`` (N,), ``width_deg`` x ``height_deg`` (N,) of arc, within
    ``bounds`` at their pitch (width and height caps, width / height aspect between its bounds)."""
    pitch, width, height = _arrays(pitch_deg, width_deg, height_deg)
    max_w, max_h, min_a, max_a = bounds.at(pitch)
    aspect = width / np.maximum(height, 1e-9)
    return (width <= max_w) & (height <= max_h) & (aspect >= min_a) & (aspect <= max_a)


def angular_size_ok(pitch_deg, width_deg, height_deg, rules: PlausibilityRules) -> np.ndarray:
    """(N,) bool: ``size_fits_mount`` where the lens's height is known, else ``size_within_bounds``."""
    if rules.mount_height_m is not None:
        return size_fits_mount(pitch_deg, width_deg, height_deg, rules)
    return size_within_bounds(pitch_deg, width_deg, height_deg, rules.bounds)


def below_max_pitch(pitch_deg, rules: PlausibilityRules) -> np.ndarray:
    """(N,) bool: box centres (pitch (N,), degrees, level world frame) not above ``rules.max_pitch_deg``."""
    (pitch,) = _arrays(pitch_deg)
    return np.ones(len(pitch), dtype=bool) if rules.max_pitch_deg is None else pitch <= rules.max_pitch_deg


def view_score_ok(score, from_view, rules: PlausibilityRules) -> np.ndarray:
    """(N,) bool: the band's boxes (``from_view`` (N,) False), and the views' with ``score`` (N,) >= ``view_min_score``."""
    (s,) = _arrays(score)
    v = np.asarray(from_view, dtype=bool).reshape(-1)
    if len(v) != len(s):
        raise ValueError(f"score ({len(s)}) and from_view ({len(v)}) must share one length N")
    return ~v | (s >= rules.view_min_score)


def plausible(pitch_deg, width_deg, height_deg, score, from_view, rules: PlausibilityRules | None = None) -> Verdict:
    """Every rule on boxes centred at ``pitch_deg`` (N,; degrees, level world frame), ``width_deg`` x ``height_deg``
    (N,) of arc, with ``score`` (N,), ``from_view`` (N,) bool (found in a perspective view, not the band):
    the size and score rules judge the views' boxes, ``max_pitch`` all boxes."""
    rules = PlausibilityRules() if rules is None else rules
    pitch, width, height, s = _arrays(pitch_deg, width_deg, height_deg, score)
    v = np.asarray(from_view, dtype=bool).reshape(-1)
    if len(v) != len(pitch):
        raise ValueError(f"from_view ({len(v)}) must have one value per box ({len(pitch)})")
    rejected = {
        "size": v & ~angular_size_ok(pitch, width, height, rules),
        "max_pitch": ~below_max_pitch(pitch, rules),
        "view_score": ~view_score_ok(s, v, rules),
    }
    keep = ~np.logical_or.reduce([rejected[k] for k in RULES]) if len(pitch) else np.zeros(0, dtype=bool)
    return Verdict(keep, rejected)


def beyond_caps(pitch_deg, width_deg, height_deg, bounds: SizeBounds) -> np.ndarray:
    """(N,) bool: boxes centred at ``pitch_deg`` (N,), ``width_deg`` x ``height_deg`` (N,) of arc, wider or taller than
    ``bounds`` allow at their pitch, or wider for their height than its ``max_aspect``."""
    pitch, width, height = _arrays(pitch_deg, width_deg, height_deg)
    max_w, max_h, _, max_a = bounds.at(pitch)
    return (width > max_w) | (height > max_h) | (width > max_a * np.maximum(height, 1e-9))


def near_look(pitch_deg, width_deg, height_deg, verdict: Verdict, rules: PlausibilityRules) -> np.ndarray:
    """(N,) bool: the views' boxes (centred at ``pitch_deg`` (N,), ``width_deg`` x ``height_deg`` (N,) of arc, judged
    by ``verdict``) larger than ``rules.bounds``' caps allow at their pitch, at least ``NEAR_MIN_HEIGHT_DEG`` high and at
    most ``NEAR_MAX_WIDTH_DEG`` wide, that no rule but size refuses: only a person within reach fills such a box, and
    so does a ghost filling the view, which size cannot tell apart. Without the mount's height the caps refuse both;
    with it, near the nadir the mount's rule allows any width, so a box of floor passes (the feet it gives are within
    reach) while a person beside a camera at head height, feet below the picture, may not. Such a box is kept only
    where a second look finds a person in it, whatever the size rule said.

    A box within the caps that the mount's rule refuses stays refused: feet hidden by a desk and a chair's seat give
    the same box, and a second look finds a person in both (the Theta S frame, tests/test_theta_s_live.py)."""
    pitch, width, height = _arrays(pitch_deg, width_deg, height_deg)
    sized = (height >= NEAR_MIN_HEIGHT_DEG) & (width <= NEAR_MAX_WIDTH_DEG)
    only_size = verdict.rejected_by["size"] & ~verdict.rejected_by["max_pitch"] & ~verdict.rejected_by["view_score"]
    return sized & beyond_caps(pitch, width, height, rules.bounds) & (only_size | verdict.keep)
