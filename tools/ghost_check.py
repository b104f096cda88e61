#!/usr/bin/env python3
"""Ghosts beyond the band: what each rule of ``vision.plausibility`` removes, and the recall it costs.

    python tools/ghost_check.py [--frames 48] [--negative-frames 150] [--overhead-frames 60] [--json out.json]

The rules are applied to the published output of the coverage detector (``detection.coverage =
"sphere"``, built without ``detection.rules`` so that it applies none itself), post hoc, one at
a time and all together; "all, before the merge" also drops the views' boxes that fail them before the
detector merges its boxes on the sphere (a ghost that fills a view can swallow the person inside it
there), by wrapping the detector's ``views_to_sphere``. A published box came from a view when its centre
is one that ``views_to_sphere`` gave (the band's are read off the panorama). "the detector's own" rows are
a second detector as configured: its rules (the camera's frame) before the merge, then the second look at
the views' small boxes (``detection.zoom.below_deg``, ``vision/verify.py``), and "... no zoom" the same
without the second look.

(a) The turned meeting clip, as ``tools/coverage_check.py`` builds it (frame i turned ``--tilt``
    degrees about the horizontal axis at yaw 45 * (i mod 8); reference: the upright band's people,
    carried through the turn; its matching): recall / precision by where the person (the detection)
    lies, below pitch -40, level, above +40. The rules judge pitch in a level world frame: "camera"
    takes the turned frame as level (the room below and above the camera, as coverage_check means
    it; an orientation nobody measured), "world" undoes the known turn first (what the appliance does
    with the camera's orientation: then everyone is at the band's height).
(b) ``camera.synthetic.OverheadScene`` 3, 6 and 10 m above the floor (``--heights``), the test suite's
    red stand-in model (``appliance/devkit/blobs.py``), as ``tools/overhead_check.py`` measures it
    (a detection matches a person within half their larger angular size): the size rule with the
    mount height known, and without it.
(c) The meeting clip as filmed (upright, static, everyone within the band): view boxes centred
    beyond the band's own part (|pitch| > ``coverage.BAND_INNER`` of its half-height) per 1,000 frames.
    Nobody is there, so each is a false box.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from coverage_check import centres_and_widths, match, place

from appliance.camera.stills import sample_frames
from appliance.camera.synthetic import OverheadScene
from appliance.charts import SphereBoxes, angles_to_directions, directions_to_angles
from appliance.config import ApplianceConfig, with_overrides
from appliance.devkit.blobs import red_detector
from appliance.resources import default_media, shared_dir
from appliance.rotation import EquirectRotator, ypr_to_matrix
from appliance.vision.coverage import BAND_INNER, CoverageDetector
from appliance.vision.factory import build_detector
from appliance.vision.plausibility import RULES, PlausibilityRules, plausible

PLACES = ("below", "level", "above")
#: the detector as configured (its own rules, camera frame), with and without the second look at small boxes
OWN = {"the detector's own: rules, zoom": {}, "the detector's own: rules, no zoom": {"zoom": {"below_deg": 0.0}}}


class ViewBoxes:
    """Stands in for a coverage detector's ``views_to_sphere`` (set on the instance): notes the centres of the
    views' boxes and, with ``rules`` set, whether the rules reject any of them before the detector merges
    them with the band's (``would_drop``; pitch in the world frame, the frame's directions turned by
    ``to_world``); with ``filtering`` also, it drops those."""

    def __init__(self, detector: CoverageDetector):
        self.inner = detector.views_to_sphere
        detector.views_to_sphere = self  # the instance's attribute: the detector calls this
        self.rules: PlausibilityRules | None = None
        self.filtering = False
        self.would_drop = False
        self.to_world = np.eye(3)
        self.centres = np.zeros((0, 3))

    def __call__(self, per_view, width, height, which=None):
        out = self.inner(per_view, width, height, which)
        _, scores, _, centres, sizes, _ = out
        dirs = angles_to_directions(centres[:, 0], centres[:, 1]).reshape(-1, 3)
        self.would_drop = False
        if self.rules is not None and len(scores):
            _, pitch = directions_to_angles(dirs @ self.to_world.T)
            keep = plausible(pitch, sizes[:, 0], sizes[:, 1], scores, np.ones(len(scores), bool), self.rules).keep
            self.would_drop = bool((~keep).any())
            if self.filtering:
                out, dirs = tuple(a[keep] for a in out), dirs[keep]
        self.centres = dirs
        return out

    def detect_before_merge(self, detector: CoverageDetector, image: np.ndarray, unfiltered, w: int, h: int):
        """The published boxes (``published``) of ``image`` with the views' rejected boxes dropped before the merge;
        ``unfiltered`` (the last call's, on the same image) where the rules rejected none of them."""
        if not self.would_drop:
            return unfiltered
        self.filtering = True
        try:
            return published(detector.detect(image), w, h, self, self.to_world)
        finally:
            self.filtering = False

    def from_view(self, centres: np.ndarray) -> np.ndarray:
        """(N,) bool: which published centres (N, 3) are the views' (the band's come off the panorama)."""
        if not len(centres) or not len(self.centres):
            return np.zeros(len(centres), dtype=bool)
        return (np.abs(centres[:, None, :] - self.centres[None, :, :]).max(axis=2) < 1e-9).any(axis=1)


def published(d, w: int, h: int, boxes: ViewBoxes, to_world: np.ndarray) -> dict[str, np.ndarray]:
    """The published boxes as the rules see them: centres (N, 3) in the frame, world pitch, sizes, score, from a view."""
    sphere = d.sphere if d.sphere is not None else SphereBoxes.from_panorama(d.boxes, w, h)
    _, world_pitch = directions_to_angles(sphere.centres @ to_world.T)
    _, pitch = directions_to_angles(sphere.centres)
    return {
        "centres": sphere.centres,
        "pitch": pitch,
        "world_pitch": world_pitch,
        "width": sphere.sizes_deg[:, 0],
        "height": sphere.sizes_deg[:, 1],
        "score": np.asarray(d.scores, dtype=np.float64),
        "view": boxes.from_view(sphere.centres),
    }


def only(rules: PlausibilityRules, rule: str) -> PlausibilityRules:
    """``rules`` with the max-pitch and score rules passing every box unless ``rule`` names them (the size rule always
    judges: where it is not wanted, ``verdict`` reads the one rule's mask)."""
    return replace(
        rules,
        max_pitch_deg=rules.max_pitch_deg if rule == "max_pitch" else None,
        view_min_score=rules.view_min_score if rule == "view_score" else 0.0,
    )


def verdict(p: dict[str, np.ndarray], rules: PlausibilityRules, rule: str, frame: str) -> np.ndarray:
    """(N,) bool kept by ``rule`` ("all" or one of ``RULES``), pitch read in the ``frame`` ("camera" or "world")."""
    pitch = p["world_pitch"] if frame == "world" else p["pitch"]
    v = plausible(pitch, p["width"], p["height"], p["score"], p["view"], rules if rule == "all" else only(rules, rule))
    return v.keep if rule == "all" else ~v.rejected_by[rule]


class Tally:
    """Per row and place: [reference people found, reference people, detections matched, detections]; and per
    row and place the published detections it removed, [matched before, not matched before]."""

    def __init__(self):
        self.rows: dict[str, dict[str, list[int]]] = {}
        self.removed: dict[str, dict[str, list[int]]] = {}

    def add(self, row: str, ref: np.ndarray, ref_w: np.ndarray, dirs: np.ndarray, keep: np.ndarray, before: set[int] | None = None):
        t = self.rows.setdefault(row, {q: [0, 0, 0, 0] for q in PLACES})
        kept = np.flatnonzero(keep)
        got_r, got_d = match(ref, ref_w, dirs[kept])
        for j, v in enumerate(ref):
            q = place(pitch_of(v))
            t[q][0] += j in got_r
            t[q][1] += 1
        for k, i in enumerate(kept):
            q = place(pitch_of(dirs[i]))
            t[q][2] += k in got_d
            t[q][3] += 1
        if before is not None:
            r = self.removed.setdefault(row, {q: [0, 0] for q in PLACES})
            for i in np.flatnonzero(~keep):
                r[place(pitch_of(dirs[i]))][0 if i in before else 1] += 1

    def table(self, title: str) -> list[str]:
        lines = [title, f"{'rules':38s}" + "".join(f"{q + ' R / P (dets)':>22s}" for q in PLACES) + "   removed: true / false"]
        for row, t in self.rows.items():
            cells = ""
            for q in PLACES:
                found, people, hit, dets = t[q]
                rec = f"{found / people:.2f}" if people else "  - "
                prec = f"{hit / dets:.2f}" if dets else "  - "
                cells += f"{rec:>10s} / {prec:>4s} ({dets:3d})"
            r = self.removed.get(row)
            gone = "  ".join(f"{q[:2]} {r[q][0]}/{r[q][1]}" for q in PLACES) if r else ""
            lines.append(f"{row:38s}{cells}   {gone}")
        return lines

    def as_json(self) -> dict:
        return {"rows": self.rows, "removed": self.removed}


def pitch_of(direction: np.ndarray) -> float:
    return float(np.degrees(np.arcsin(np.clip(direction[1], -1.0, 1.0))))


def turned_clip(clip: Path, frames: int, tilt: float, rules: PlausibilityRules, scores: list[float]) -> tuple[Tally, Tally, list[str]]:
    """(a): the rules on the turned meeting clip; and the view score's trade-off. Returns (rules, score sweep, notes)."""
    base = with_overrides(ApplianceConfig(), models_dir=str(shared_dir() / "models"))
    band = build_detector(with_overrides(base, detection={"coverage": "band"}))
    det = build_detector(with_overrides(base, detection={"coverage": "sphere", "rules": {"enabled": False}}))
    if not isinstance(det, CoverageDetector):
        raise SystemExit("error: the shared detector model is missing")
    own = {name: build_detector(with_overrides(base, detection={"coverage": "sphere", **extra})) for name, extra in OWN.items()}
    boxes = ViewBoxes(det)
    rotator = EquirectRotator(cache_size=8)
    tally, sweep = Tally(), Tally()
    people = dict.fromkeys(PLACES, 0)
    for i, frame in enumerate(sample_frames(clip, frames)):
        h, w = frame.shape[:2]
        yaw = 45.0 * (i % 8)
        R = ypr_to_matrix(yaw, 0.0, 0.0) @ ypr_to_matrix(0.0, -tilt, 0.0) @ ypr_to_matrix(yaw, 0.0, 0.0).T
        turned = rotator.apply(frame, R)
        ref = band.detect(frame)
        ref_dirs, ref_w = centres_and_widths(ref.boxes, w, h)
        ref_dirs = ref_dirs @ R.T  # content at v appears at R v
        for v in ref_dirs:
            people[place(pitch_of(v))] += 1
        boxes.rules, boxes.to_world = rules, R.T
        p = published(det.detect(turned), w, h, boxes, R.T)
        every = np.ones(len(p["score"]), dtype=bool)
        _, before = match(ref_dirs, ref_w, p["centres"])
        tally.add("none (as published)", ref_dirs, ref_w, p["centres"], every, before)
        for frame_name in ("camera", "world"):
            for rule in (*RULES, "all"):
                tally.add(f"{frame_name}: {rule}", ref_dirs, ref_w, p["centres"], verdict(p, rules, rule, frame_name), before)
        for s in scores:
            alone = ~p["view"] | (p["score"] >= s)
            sweep.add(f"views' score >= {s:.2f} alone", ref_dirs, ref_w, p["centres"], alone, before)
            with_rest = verdict(p, replace(rules, view_min_score=s), "all", "world")
            sweep.add(f"world: size, max_pitch, score >= {s:.2f}", ref_dirs, ref_w, p["centres"], with_rest, before)
        q = boxes.detect_before_merge(det, turned, p, w, h)
        tally.add("world: all, before the merge", ref_dirs, ref_w, q["centres"], verdict(q, rules, "all", "world"))
        for name, d in own.items():
            c = d.detect(turned).sphere.centres
            tally.add(name, ref_dirs, ref_w, c, np.ones(len(c), dtype=bool))
    notes = [f"reference people: {people}"]
    notes += [
        f"{name}: {d.zoomed} zoomed views (small boxes looked at again), {d.rejected['zoom']} view boxes dropped" for name, d in own.items()
    ]
    for d in (band, det, *own.values()):
        d.close()
    return tally, sweep, notes


def overhead(heights: list[float], frames: int, rules: PlausibilityRules) -> tuple[dict, list[str]]:
    """(b): the size rule with the mount height known and unknown, the rest as set, on the overhead scene."""
    out: dict = {}
    lines = [
        f"(b) overhead scene, {frames} frames, three red people, one passing under the camera; the red stand-in model",
        f"{'height':>7s} {'rules':36s} {'recall':>7s} {'precision':>10s} {'dets':>6s} {'removed true/false':>19s}",
    ]
    for hm in heights:
        cfg = with_overrides(ApplianceConfig(), detection={"coverage": "sphere", "rules": {"enabled": False}})
        det = red_detector(cfg)
        own = {name: red_detector(with_overrides(cfg, detection={"rules": {"enabled": True}, **extra})) for name, extra in OWN.items()}
        assert isinstance(det, CoverageDetector)
        boxes = ViewBoxes(det)
        scene = OverheadScene(camera_height_m=hm, frames=frames)
        w, h = scene.size
        known = replace(rules, mount_height_m=hm)
        variants = {
            "none": None,
            "size, height unknown": only(rules, "size"),
            f"size, mount height {hm:g} m": only(known, "size"),
            "all, height unknown": rules,
            f"all, mount height {hm:g} m": known,
        }
        tally = {k: [0, 0, 0, 0, 0, 0] for k in (*variants, *own)}  # found, people, matched, dets, removed true, removed false
        for frame in scene:
            p = published(det.detect(frame.image), w, h, boxes, np.eye(3))
            truth = scene.truth(frame.timestamp)
            ref = np.array([angles_to_directions(y, pt) for y, pt, _, _ in truth])
            reach = np.array([0.5 * max(a, b) for _, _, a, b in truth])
            _, before = match(ref, reach / 0.6, p["centres"])  # coverage_check's match: within 0.6 of the width given
            for name, r in variants.items():
                if r is None:
                    keep = np.ones(len(p["score"]), dtype=bool)
                else:
                    keep = plausible(p["pitch"], p["width"], p["height"], p["score"], p["view"], r).keep
                kept = np.flatnonzero(keep)
                got_r, got_d = match(ref, reach / 0.6, p["centres"][kept])
                gone = np.flatnonzero(~keep)
                t = tally[name]
                t[0] += len(got_r)
                t[1] += len(ref)
                t[2] += len(got_d)
                t[3] += len(kept)
                t[4] += sum(int(i in before) for i in gone)
                t[5] += sum(int(i not in before) for i in gone)
            for name, d in own.items():
                c = published(d.detect(frame.image), w, h, boxes, np.eye(3))["centres"]
                got_r, got_d = match(ref, reach / 0.6, c)
                t = tally[name]
                t[0], t[1], t[2], t[3] = t[0] + len(got_r), t[1] + len(ref), t[2] + len(got_d), t[3] + len(c)
        for d in (det, *own.values()):
            d.close()
        out[f"{hm:g}"] = tally
        for name, t in tally.items():
            lines.append(f"{hm:6.0f}m {name:36s} {t[0] / max(1, t[1]):7.2f} {t[2] / max(1, t[3]):10.2f} {t[3]:6d} {t[4]:>11d}/{t[5]}")
    return out, lines


def negative(clip: Path, frames: int, rules: PlausibilityRules, scores: list[float]) -> tuple[dict, list[str]]:
    """(c): view boxes beyond the band's own part on the clip as filmed, per 1,000 frames, before and after."""
    base = with_overrides(
        ApplianceConfig(), models_dir=str(shared_dir() / "models"), detection={"coverage": "sphere", "rules": {"enabled": False}}
    )
    det = build_detector(base)
    if not isinstance(det, CoverageDetector):
        raise SystemExit("error: the shared detector model is missing")
    own = {name: build_detector(with_overrides(base, detection={"rules": {"enabled": True}, **extra})) for name, extra in OWN.items()}
    boxes = ViewBoxes(det)
    dc = base.detection
    mid, half = (dc.band.pitch_top + dc.band.pitch_bottom) / 2.0, (dc.band.pitch_top - dc.band.pitch_bottom) / 2.0
    names = ["none", *RULES, "all", "all, before the merge", *OWN]
    names += [f"views' score >= {s:.2f} alone" for s in scores] + [f"size, max_pitch, score >= {s:.2f}" for s in scores]
    beyond = dict.fromkeys(names, 0)
    band_lost = dict.fromkeys(names, 0)
    seen: list[dict] = []
    n = 0
    for frame in sample_frames(clip, frames):
        n += 1
        h, w = frame.shape[:2]
        boxes.rules = rules
        p = published(det.detect(frame), w, h, boxes, np.eye(3))
        far = p["view"] & (np.abs(p["pitch"] - mid) > BAND_INNER * half)
        keeps = {"none": np.ones(len(far), dtype=bool)}
        for rule in (*RULES, "all"):
            keeps[rule] = verdict(p, rules, rule, "camera")
        for s in scores:
            keeps[f"views' score >= {s:.2f} alone"] = ~p["view"] | (p["score"] >= s)
            keeps[f"size, max_pitch, score >= {s:.2f}"] = verdict(p, replace(rules, view_min_score=s), "all", "camera")
        q = boxes.detect_before_merge(det, frame, p, w, h)
        q_keep = verdict(q, rules, "all", "camera")
        seen.extend(
            {
                "sample": n - 1,
                "pitch": round(float(p["pitch"][i]), 1),
                "width": round(float(p["width"][i]), 1),
                "height": round(float(p["height"][i]), 1),
                "score": round(float(p["score"][i]), 2),
            }
            for i in np.flatnonzero(far)
        )
        for name, keep in keeps.items():
            beyond[name] += int((far & keep).sum())
            band_lost[name] += int((~p["view"] & ~keep).sum())
        beyond["all, before the merge"] += int((q["view"] & (np.abs(q["pitch"] - mid) > BAND_INNER * half) & q_keep).sum())
        band_lost["all, before the merge"] += max(0, int((~p["view"]).sum() - (~q["view"] & q_keep).sum()))
        for name, d in own.items():
            o = d.detect(frame)
            pitch = directions_to_angles(o.sphere.centres)[1] if len(o) else np.zeros(0)
            beyond[name] += int(((o.tiles >= d.band.tiles_per_frame) & (np.abs(pitch - mid) > BAND_INNER * half)).sum())
    for d in (det, *own.values()):
        d.close()
    lines = [
        f"(c) the meeting clip as filmed (everyone within the band), {n} frames: view boxes centred beyond |pitch| {BAND_INNER * half:g}",
        f"{'rules':38s} {'boxes':>6s} {'per 1,000 frames':>17s} {'band boxes removed':>19s}",
    ]
    for name in names:
        lines.append(f"{name:38s} {beyond[name]:6d} {1000.0 * beyond[name] / max(1, n):17.1f} {band_lost[name]:19d}")
    lines += [f"    the boxes, before (sample index in the {n} frames, pitch, size in degrees, score): {seen}"]
    return {"frames": n, "beyond": beyond, "band_boxes_removed": band_lost, "boxes": seen}, lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=48, help="frames of the turned clip (a)")
    ap.add_argument("--negative-frames", type=int, default=150, help="frames of the clip as filmed (c)")
    ap.add_argument("--overhead-frames", type=int, default=60, help="frames of the overhead scene at each height (b); 0: skip")
    ap.add_argument("--heights", default="3,6,10")
    ap.add_argument("--tilt", type=float, default=55.0)
    ap.add_argument("--max-pitch", type=float, default=30.0, help="rules.max_pitch_deg for the runs (the dataclass's default is None)")
    ap.add_argument("--view-score", type=float, default=PlausibilityRules().view_min_score)
    ap.add_argument(
        "--scores", default="0.30,0.40,0.45,0.50,0.55", help="views' score thresholds to compare, alone and with the other rules"
    )
    ap.add_argument("--json", type=Path, default=None, help="also write the tallies here")
    args = ap.parse_args()
    clip = default_media()
    if clip is None:
        print("error: the meeting clip is not in ../shared/media", file=sys.stderr)
        return 2
    rules = PlausibilityRules(max_pitch_deg=args.max_pitch, view_min_score=args.view_score)
    scores = [float(s) for s in args.scores.split(",") if s]
    print(f"rules: {rules}", flush=True)
    report: dict = {"rules": repr(rules)}
    t0 = time.perf_counter()
    if args.frames > 0:
        tally, sweep, notes = turned_clip(clip, args.frames, args.tilt, rules, scores)
        title = f"(a) turned meeting clip, {args.frames} frames, the sphere turned {args.tilt:g} deg; {notes[0]}"
        print("\n".join([*tally.table(title), *notes[1:]]), flush=True)
        print("\n".join(sweep.table("    the views' score threshold, alone and with the other rules (post hoc):")), flush=True)
        report["turned"] = {"rules": tally.as_json(), "scores": sweep.as_json()}
    if args.overhead_frames > 0:
        report["overhead"], lines = overhead([float(v) for v in args.heights.split(",")], args.overhead_frames, rules)
        print("\n".join(lines), flush=True)
    if args.negative_frames > 0:
        report["negative"], lines = negative(clip, args.negative_frames, rules, scores)
        print("\n".join(lines), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
