"""Scripted 360-degree scenes without images: ground truth on the sphere and a simulated detector.

A person is a trajectory of (yaw, pitch) of the box center and an angular box
size per frame. ``ground_truth`` turns a scenario into MOT rows in pixels of a
W x H equirectangular frame (x in [0, W), x + w > W across the seam);
``SimulatedDetector`` turns ground truth into detections with misses, box jitter,
false positives, occlusion, and appearance embeddings (one per identity plus
noise), deterministically for a seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import geometry


@dataclass(frozen=True)
class Person:
    """Center yaw (degrees, unwrapped: may go past +-180), pitch, angular size; each an array over frames."""

    yaw: np.ndarray
    pitch: np.ndarray
    width_deg: np.ndarray
    height_deg: np.ndarray
    #: distance order: smaller is nearer the camera (a nearer person hides one behind)
    depth: np.ndarray | None = None
    visible: np.ndarray | None = None


@dataclass(frozen=True)
class Scenario:
    name: str
    people: list[Person]
    frames: int
    width: int = 1280
    height: int = 720
    fps: float = 30.0
    description: str = ""
    crosses_seam: bool = False


def linear(start: float, end: float, frames: int) -> np.ndarray:
    return np.linspace(start, end, frames)


def person(yaw, pitch=-5.0, width_deg=9.0, height_deg=28.0, frames=None, depth=1.0, visible=None) -> Person:
    yaw = np.asarray(yaw, dtype=np.float64)
    n = len(yaw) if frames is None else frames

    def full(v):
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)).copy()

    vis = None if visible is None else np.broadcast_to(np.asarray(visible, dtype=bool), (n,)).copy()
    return Person(full(yaw), full(pitch), full(width_deg), full(height_deg), full(depth), vis)


def ground_truth(sc: Scenario) -> np.ndarray:
    """(K, 6) rows frame (from 1), id (from 1), x, y, w, h of every visible person."""
    rows = []
    for pid, p in enumerate(sc.people, start=1):
        x, y = geometry.angles_to_pixel(p.yaw, p.pitch, sc.width, sc.height)
        w = p.width_deg * sc.width / 360.0
        h = p.height_deg * sc.height / 180.0
        for f in range(sc.frames):
            if p.visible is not None and not p.visible[f]:
                continue
            rows.append((f + 1, pid, float(np.mod(x[f] - w[f] / 2, sc.width)), float(y[f] - h[f] / 2), float(w[f]), float(h[f])))
    return np.array(rows, dtype=np.float64).reshape(-1, 6)


@dataclass
class FrameDetections:
    boxes: np.ndarray  # (N, 4)
    scores: np.ndarray  # (N,)
    features: np.ndarray  # (N, D) unit rows
    gt_ids: np.ndarray  # (N,) ground-truth id, 0 for a false positive


@dataclass
class SimulatedDetector:
    miss_rate: float = 0.05
    jitter: float = 0.04  # box noise, fraction of the box size (std)
    false_positives: float = 0.05  # expected false boxes per frame
    embedding_noise: float = 0.15  # noise std relative to a unit identity embedding
    occlusion_iou: float = 0.3  # hidden when a nearer person overlaps it more than this
    # Small people are missed: a box of h pixels is seen at h * input_scale pixels by the model,
    # never below min_pixels, always above full_pixels, linearly in between.
    input_scale: float = 1.0
    min_pixels: float = 0.0
    full_pixels: float = 1.0
    # A plain detector (no wrap-around): a person across the seam is seen as its two cut parts.
    plain: bool = False
    dim: int = 64
    seed: int = 0
    _identity: dict = field(default_factory=dict, repr=False)

    def identity_embedding(self, pid: int) -> np.ndarray:
        if pid not in self._identity:
            v = np.random.default_rng((self.seed, pid, 99)).normal(size=self.dim)
            self._identity[pid] = v / np.linalg.norm(v)
        return self._identity[pid]

    def run(self, sc: Scenario, gt: np.ndarray | None = None) -> list[FrameDetections]:
        """Detections for every frame of the scenario (index 0 is frame 1)."""
        gt = ground_truth(sc) if gt is None else gt
        rng = np.random.default_rng((self.seed, 1))
        depth = {pid: np.ones(sc.frames) if p.depth is None else p.depth for pid, p in enumerate(sc.people, start=1)}
        out = []
        for f in range(1, sc.frames + 1):
            rows = gt[gt[:, 0] == f]
            boxes, ids = rows[:, 2:6], rows[:, 1].astype(int)
            keep = np.ones(len(rows), dtype=bool)
            if len(rows) > 1:  # occlusion: a person behind a nearer one is not seen
                iou = geometry.cylinder_iou(boxes, boxes, sc.width)
                for i in range(len(rows)):
                    for j in range(len(rows)):
                        if i != j and iou[i, j] > self.occlusion_iou and depth[ids[j]][f - 1] < depth[ids[i]][f - 1]:
                            keep[i] = False
            seen_px = boxes[:, 3] * self.input_scale
            p_size = np.clip((seen_px - self.min_pixels) / max(1e-9, self.full_pixels - self.min_pixels), 0.0, 1.0)
            keep &= rng.random(len(rows)) < (1.0 - self.miss_rate) * p_size
            b = boxes[keep].copy()
            ids = ids[keep]
            if self.plain and len(b):
                b, ids = _cut_at_seam(b, ids, sc.width)
            if len(b):
                noise = rng.normal(scale=self.jitter, size=b.shape) * np.concatenate([b[:, 2:4], b[:, 2:4]], axis=1)
                b += noise
                b[:, 2:4] = np.maximum(b[:, 2:4], 2.0)
            n_fp = rng.poisson(self.false_positives)
            if n_fp:
                h = rng.uniform(0.05, 0.15, n_fp) * sc.height
                fp = np.stack([rng.uniform(0, sc.width, n_fp), rng.uniform(0.3, 0.6, n_fp) * sc.height, h * 0.4, h], axis=1)
                b = np.concatenate([b, fp])
                ids = np.concatenate([ids, np.zeros(n_fp, dtype=int)])
            if self.plain:  # a plain image ends at its edges
                b = geometry.clip_boxes(b, sc.width, np.inf, cylinder=False)
                b[:, 2] = np.maximum(b[:, 2], 1.0)
            else:
                b[:, 0] = np.mod(b[:, 0], sc.width)
            feats = np.zeros((len(b), self.dim))
            for k, pid in enumerate(ids):
                base = self.identity_embedding(pid) if pid else rng.normal(size=self.dim) / np.sqrt(self.dim)
                feats[k] = base + rng.normal(scale=self.embedding_noise / np.sqrt(self.dim), size=self.dim)
            feats /= np.maximum(np.linalg.norm(feats, axis=1, keepdims=True), 1e-12)
            scores = np.where(ids > 0, rng.uniform(0.6, 0.95, len(ids)), rng.uniform(0.3, 0.5, len(ids)))
            out.append(FrameDetections(b, scores, feats.astype(np.float32), ids))
        return out


def _cut_at_seam(boxes: np.ndarray, ids: np.ndarray, width: float, min_part: float = 0.25):
    """Boxes across the seam become their two parts; a part narrower than min_part of the box is not seen."""
    out_b, out_i = [], []
    for b, i in zip(boxes, ids):
        parts = geometry.split_at_seam(b, width)
        for p in parts:
            if len(parts) == 1 or p[2] >= min_part * b[2]:
                out_b.append(p)
                out_i.append(i)
    return np.array(out_b, dtype=np.float64).reshape(-1, 4), np.array(out_i, dtype=int)


# -- the scenarios of the paper's Basic360 dataset, rebuilt ---------------------------------------


def basic360(frames: int = 240, width: int = 1280, height: int = 720, speed: float = 1.0, people: int = 2, seed: int = 0) -> list[Scenario]:
    """Scenarios like the paper's Table I, parameterised; ``speed`` scales every motion."""
    rng = np.random.default_rng(seed)
    n = frames
    t = np.arange(n) / 30.0
    s = speed
    kw: dict[str, Any] = dict(frames=n, width=width, height=height)

    def extra(k: int) -> list[Person]:  # people beyond the scenario's own, standing or strolling
        return [person(float(rng.uniform(-120, 120)) + 3 * s * t * rng.choice([-1, 1]), frames=n, depth=2.0) for _ in range(k)]

    more = max(0, people - 2)
    sc = [
        Scenario(
            "boundary",
            [person(150 + 25 * s * t, frames=n), person(-150 - 20 * s * t, pitch=-6, frames=n)] + extra(more),
            description="two people walk across the seam, in opposite directions",
            crosses_seam=True,
            **kw,
        ),
        Scenario(
            "back",
            [person(60 + 8 * s * np.sin(t), frames=n), person(-150 - 15 * s * t, frames=n, pitch=-4)] + extra(more),
            description="one turns away from the camera; the other walks across the seam behind it",
            crosses_seam=True,
            **kw,
        ),
        Scenario(
            "distance",
            [person(-30 + 5 * s * t, pitch=-15, width_deg=24, height_deg=70, frames=n), person(100 - 6 * s * t, frames=n)] + extra(more),
            description="one stands close to the camera (a large box)",
            **kw,
        ),
        Scenario(
            "jump",
            [person(0 + 2 * s * t, pitch=-5 + 6 * np.abs(np.sin(4 * s * t)), frames=n), person(-90, frames=n)] + extra(more),
            description="one jumps in front of the camera",
            **kw,
        ),
        Scenario(
            "overlap",
            [
                person(-20 + 30 * s * np.sin(0.5 * t), frames=n, depth=1.0),
                person(0, pitch=-3, width_deg=7, height_deg=22, frames=n, depth=2.0),
            ]
            + extra(more),
            description="one walks in front of the other, hiding them",
            **kw,
        ),
        Scenario(
            "run",
            [person(-180 + 90 * s * t, frames=n), person(90 - 70 * s * t, pitch=-7, frames=n)] + extra(more),
            description="two run around the camera, across the seam",
            crosses_seam=True,
            **kw,
        ),
        Scenario(
            "sit",
            [
                person(-120 + 2 * s * t, pitch=-2, width_deg=4, height_deg=11, frames=n),
                person(140 + 1 * s * t, pitch=-1, width_deg=4, height_deg=12, frames=n),
            ]
            + extra(more),
            description="people sit far away (small boxes)",
            **kw,
        ),
    ]
    return sc


def crowd_scenario(people: int, frames: int, width: int = 1280, height: int = 720, seed: int = 0):
    """``people`` walkers spread around the camera at random speeds, some across the seam."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 30.0
    walkers = [
        person(float(y0) + float(v) * t, pitch=float(p), width_deg=6.0, height_deg=20.0, frames=frames, depth=float(d))
        for y0, v, p, d in zip(
            np.linspace(-180, 180, people, endpoint=False) + rng.uniform(-3, 3, people),
            rng.uniform(-25, 25, people),
            rng.uniform(-12, 0, people),
            rng.uniform(1, 10, people),
        )
    ]
    return Scenario(f"crowd-{people}", walkers, frames, width, height)
