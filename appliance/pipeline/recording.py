"""The channels Foxglove and MCAP share: the panorama, its boxes, the people around the camera, the messages.

One :class:`FoxgloveChannels` per sink (an MCAP file, the WebSocket server), each on a
``foxglove.Context`` of its own so that every sink gets only its own channels. Every message is stamped
with its frame's capture time (the log time and the schema's ``timestamp``), so a recording replays
at the times it was taken:

* ``/panorama`` (``foxglove.CompressedImage``, JPEG or PNG): the frame's panorama (privacy masked by the caller),
  at ``image_hz``;
* ``/panorama/annotations`` (``foxglove.ImageAnnotations``): each track's box (split at the seam) and id;
* ``/people`` (``foxglove.SceneUpdate``): each person as a box on the floor where their position is
  known, else at :data:`UNPLACED_RANGE_M` in their direction, in the ``camera`` frame (x forward,
  y left, z up);
* ``/tf`` (``foxglove.FrameTransforms``): the ``camera`` frame in the ``world`` frame (REP-103 axes, both): the
  camera's orientation, at its pushed position (0, 0 without one) and ``mount.height_m`` up, so that a 3-D panel
  in the world frame shows people staying put while the camera turns;
* ``/tracks`` (JSON, the WebSocket's message: the ``/tracks`` body with its ``events``);
* ``/stats`` (JSON, ``GET /stats``; the daemon only);
* ``/appliance/detections`` (JSON, :data:`DETECTIONS_SCHEMA`; with ``record.detections``): per processed frame
  what the tracker was given (:func:`frame_record`), at every frame whatever ``image_hz``, so that a replay
  (:class:`Replayer`) makes the live run's updates again instead of detecting on the decoded pictures.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera.mcap_source import DETECTIONS_TOPIC, IMAGE_TOPIC
from ..charts import SphereBoxes
from ..config import ApplianceConfig
from ..rotation import camera_to_ros, ypr_to_matrix
from ..tracking import Footprint
from ..vision.detections import Detections, StageTimes
from .core import DetectionJob, Pipeline, TrackedFrame, TrackerInputs
from .ego import EgoMotion

log = logging.getLogger(__name__)

ANNOTATIONS_TOPIC = "/panorama/annotations"
SCENE_TOPIC = "/people"
TRACKS_TOPIC = "/tracks"
STATS_TOPIC = "/stats"
TF_TOPIC = "/tf"
#: the coordinate frame of the images and the scene
CAMERA_FRAME = "camera"
#: the frame the camera turns in (the appliance's world: yaw 0 where the camera first looked, or north with MAVLink)
WORLD_FRAME = "world"
#: metres at which a person without a floor position is drawn, in their direction
UNPLACED_RANGE_M = 3.0
#: a person's box in the scene: across, across, tall (metres)
PERSON_SIZE_M = (0.5, 0.5, 1.7)

#: the JSON schema of ``/tracks``: GET /tracks' body plus its events (docs/api.md has every field)
TRACKS_SCHEMA: dict = {
    "title": "appliance.Tracks",
    "description": "One frame's tracks and events: GET /tracks' body with the WebSocket's events",
    "type": "object",
    "properties": {
        "frame": {"type": "integer"},
        "seq": {"type": "integer"},
        "run": {"type": "integer"},
        "timestamp": {"type": "number"},
        "size": {"type": "array", "items": {"type": "integer"}},
        "tracks": {"type": "array", "items": {"type": "object"}},
        "events": {"type": "array", "items": {"type": "object"}},
    },
}
STATS_SCHEMA: dict = {"title": "appliance.Stats", "description": "GET /stats", "type": "object"}

_MATRIX = {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9, "description": "3 x 3, row by row"}
#: the JSON schema of ``/appliance/detections`` (:func:`frame_record`). Numbers are JSON's shortest round trip of
#: float64, so a replay is given the very values; embeddings are float32 bytes, base64 (a third of the digits).
DETECTIONS_SCHEMA: dict = {
    "title": "appliance.TrackerInputs",
    "description": "One processed frame: what the pipeline did and what its tracker was given",
    "type": "object",
    "properties": {
        "frame": {"type": "integer", "description": "the source frame index (from 0)"},
        "timestamp": {"type": "number", "description": "the frame's time as the pipeline took it, seconds"},
        "size": {"type": "array", "items": {"type": "integer"}, "description": "panorama width, height"},
        "step": {
            "enum": ["detect", "job", "coast"],
            "description": "detect: updated on its own detections; job: tracked and handed to the detection worker; coast",
        },
        "ego": {
            "type": "object",
            "description": "the camera's motion (pipeline.EgoMotion)",
            "properties": {"rotation": _MATRIX, "orientation": _MATRIX, "source": {"type": "string"}},
        },
        "position": {"type": "array", "items": {"type": "number"}, "description": "the camera's, metres (x, y)"},
        "update": {
            "type": ["object", "null"],
            "description": "the update applied before tracking this frame, made on frame `frame` (this one for detect)",
            "properties": {
                "frame": {"type": "integer"},
                "boxes": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
                "scores": {"type": "array", "items": {"type": "number"}},
                "tiles": {"type": "array", "items": {"type": "integer"}},
                "sphere": {"type": ["object", "null"], "description": "centres (N, 3) and sizes_deg (N, 2)"},
                "features": {
                    "type": ["object", "null"],
                    "description": "dim, rows (the detections embedded; the others NaN), float32: base64 little-endian rows x dim",
                },
                "footprint": {"type": ["object", "null"], "description": "seen, expected: 0/1 per track"},
            },
        },
    },
}


def ns(seconds: float) -> int:
    """Seconds -> integer nanoseconds (the MCAP log time)."""
    return int(round(seconds * 1e9))


def encode_picture(image: np.ndarray, quality: int, fmt: str = "jpeg") -> bytes:
    """A BGR frame as JPEG (``quality`` 1-100) or PNG (lossless)."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", image, params)
    if not ok:
        raise ValueError(f"the frame could not be encoded as {fmt}")
    return buf.tobytes()


class ImageRate:
    """Whether a frame's picture is due: at most ``hz`` per second of frame time (0: every frame)."""

    def __init__(self, hz: float):
        self.period = 1.0 / hz if hz > 0 else 0.0
        self._next = -math.inf

    def due(self, timestamp: float) -> bool:
        if timestamp < self._next - self.period:  # time went back (a new run): start again
            self._next = -math.inf
        if timestamp + 1e-9 < self._next:
            return False
        self._next = max(self._next + self.period, timestamp) if self._next > -math.inf else timestamp + self.period
        return True


def direction(yaw_deg: float, pitch_deg: float) -> tuple[float, float, float]:
    """The unit vector of a panorama direction in the camera frame (x forward, y left, z up; yaw positive right)."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    return (math.cos(p) * math.cos(y), -math.cos(p) * math.sin(y), math.sin(p))


def person_position(track: dict, camera_height_m: float | None) -> tuple[float, float, float]:
    """Where a track's box goes in the scene: its centre above the floor position, else along its direction."""
    g = track.get("ground")
    h = PERSON_SIZE_M[2]
    if g is not None:
        floor = -(camera_height_m or 0.0)
        return (float(g["x_m"]), float(g["y_m"]), floor + h / 2)
    d = direction(track["yaw"], track["pitch"])
    return (d[0] * UNPLACED_RANGE_M, d[1] * UNPLACED_RANGE_M, d[2] * UNPLACED_RANGE_M)


def camera_pose(camera: dict, camera_height_m: float | None) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The ``camera`` frame in the ``world`` frame (REP-103 axes) from a message's ``camera`` block (yaw, pitch, roll
    in degrees; ``x_m``, ``y_m`` where pushed): translation (x, y, z) metres and rotation quaternion (x, y, z, w)."""
    q = camera_to_ros(ypr_to_matrix(float(camera["yaw"]), float(camera["pitch"]), float(camera["roll"])))
    return (float(camera.get("x_m") or 0.0), float(camera.get("y_m") or 0.0), float(camera_height_m or 0.0)), q


def camera_transform(camera: dict, camera_height_m: float | None, stamp):
    """:func:`camera_pose` as a ``foxglove.FrameTransform`` stamped ``stamp``."""
    import foxglove.messages as fm

    (tx, ty, tz), (x, y, z, w) = camera_pose(camera, camera_height_m)
    return fm.FrameTransform(
        timestamp=stamp,
        parent_frame_id=WORLD_FRAME,
        child_frame_id=CAMERA_FRAME,
        translation=fm.Vector3(x=tx, y=ty, z=tz),
        rotation=fm.Quaternion(x=x, y=y, z=z, w=w),
    )


def _colour(track_id: int):
    import foxglove.messages as fm

    hue = (track_id * 0.61803398875) % 1.0  # golden-ratio hues: neighbouring ids differ
    r, g, b = (abs(((hue * 6 + k) % 6) - 3) - 1 for k in (0, 4, 2))
    return fm.Color(r=min(max(r, 0.0), 1.0), g=min(max(g, 0.0), 1.0), b=min(max(b, 0.0), 1.0), a=1.0)


def box_outlines(box: list[float], width: int) -> list[list[tuple[float, float]]]:
    """A panorama box (x, y, w, h) as closed outlines, two where it crosses the seam."""
    x, y, w, h = box
    x = x % width if width else x
    parts = [(x, min(x + w, width) if width else x + w)]
    if width and x + w > width:
        parts.append((0.0, x + w - width))
    return [[(a, y), (b, y), (b, y + h), (a, y + h)] for a, b in parts]


class FoxgloveChannels:
    """The shared channels on one ``foxglove.Context``; :meth:`log` writes one frame's messages to its sinks.

    ``detections``: with the tracker's inputs (:data:`DETECTIONS_TOPIC`) too, the pipeline's ``fps`` in its
    channel's metadata (the replay's pipeline is made with it)."""

    def __init__(self, context, camera_height_m: float | None = None, stats: bool = False, detections: bool = False, fps: float = 0.0):
        import foxglove
        import foxglove.channels as fc

        self.context = context
        self.camera_height_m = camera_height_m
        self.image = fc.CompressedImageChannel(IMAGE_TOPIC, context=context)
        self.annotations = fc.ImageAnnotationsChannel(ANNOTATIONS_TOPIC, context=context)
        self.scene = fc.SceneUpdateChannel(SCENE_TOPIC, context=context)
        self.tf = fc.FrameTransformsChannel(TF_TOPIC, context=context)
        self.tracks = foxglove.Channel(TRACKS_TOPIC, schema=TRACKS_SCHEMA, context=context)
        self.stats = foxglove.Channel(STATS_TOPIC, schema=STATS_SCHEMA, context=context) if stats else None
        self.detections = (
            foxglove.Channel(DETECTIONS_TOPIC, schema=DETECTIONS_SCHEMA, context=context, metadata={"fps": repr(float(fps))})
            if detections
            else None
        )
        self.messages = 0
        self.images = 0
        self.records = 0
        self.record_bytes = 0  # of the detections channel, before the file's compression

    def log(
        self,
        message: dict,
        timestamp: float,
        picture: bytes | None = None,
        message_json: bytes | None = None,
        fmt: str = "jpeg",
        frame: TrackedFrame | None = None,
    ) -> None:
        """One frame: ``message`` the WebSocket's (``/tracks`` with ``events``; ``message_json`` the same serialised),
        ``timestamp`` its capture time (seconds), ``picture`` its panorama (``fmt``: jpeg or png) when one is due,
        ``frame`` the pipeline's result (the detections channel's record of it, where there is one)."""
        import foxglove.messages as fm

        t = ns(timestamp)
        stamp = fm.Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)
        if picture is not None:
            self.image.log(fm.CompressedImage(timestamp=stamp, frame_id=CAMERA_FRAME, data=picture, format=fmt), log_time=t)
            self.images += 1
        if self.detections is not None and frame is not None:
            # after the picture: a replay reads the file in order, each record with the picture before it
            record = json.dumps(frame_record(frame), allow_nan=False, separators=(",", ":")).encode()
            self.detections.log(record, log_time=t)
            self.records += 1
            self.record_bytes += len(record)
        width = int(message["size"][0]) if message.get("size") else 0
        points, texts, entities = [], [], []
        for tr in message["tracks"]:
            colour = _colour(int(tr["id"]))
            for outline in box_outlines(tr["box"], width):
                points.append(
                    fm.PointsAnnotation(
                        timestamp=stamp,
                        type=fm.PointsAnnotationType.LineLoop,
                        points=[fm.Point2(x=float(px), y=float(py)) for px, py in outline],
                        outline_color=colour,
                        thickness=2.0,
                    )
                )
            x, y = tr["box"][0] % width if width else tr["box"][0], tr["box"][1]
            texts.append(
                fm.TextAnnotation(
                    timestamp=stamp, position=fm.Point2(x=float(x), y=float(y)), text=str(tr["id"]), font_size=14.0, text_color=colour
                )
            )
            px, py, pz = person_position(tr, self.camera_height_m)
            w, d, h = PERSON_SIZE_M
            tall = h if tr.get("ground") is not None else w  # without a floor position: a cube in their direction
            size = fm.Vector3(x=w, y=d, z=tall)
            pose = fm.Pose(position=fm.Vector3(x=px, y=py, z=pz), orientation=fm.Quaternion(w=1.0))
            label = fm.Pose(position=fm.Vector3(x=px, y=py, z=pz + tall / 2 + 0.15), orientation=fm.Quaternion(w=1.0))
            entities.append(
                fm.SceneEntity(
                    timestamp=stamp,
                    frame_id=CAMERA_FRAME,
                    id=str(tr["id"]),
                    lifetime=fm.Duration(sec=1, nsec=0),
                    cubes=[fm.CubePrimitive(pose=pose, size=size, color=colour)],
                    texts=[
                        fm.TextPrimitive(pose=label, billboard=True, font_size=14.0, scale_invariant=True, color=colour, text=str(tr["id"]))
                    ],
                )
            )
        gone = [str(e["id"]) for e in message.get("events", []) if e.get("type") == "lost"]
        deletions = [fm.SceneEntityDeletion(timestamp=stamp, type=fm.SceneEntityDeletionType.MatchingId, id=i) for i in gone]
        self.annotations.log(fm.ImageAnnotations(points=points, texts=texts), log_time=t)
        self.scene.log(fm.SceneUpdate(deletions=deletions, entities=entities), log_time=t)
        if message.get("camera") is not None:
            self.tf.log(fm.FrameTransforms(transforms=[camera_transform(message["camera"], self.camera_height_m, stamp)]), log_time=t)
        self.tracks.log(message_json if message_json is not None else json.dumps(message).encode(), log_time=t)
        self.messages += 1

    def log_stats(self, stats: dict, timestamp: float) -> None:
        if self.stats is not None:
            self.stats.log(json.dumps(stats).encode(), log_time=ns(timestamp))


def open_mcap(path: str | os.PathLike[str], context):
    """foxglove-sdk's MCAP writer at ``path`` (replaced) as ``context``'s sink: lz4 chunks, compressed on the
    logging thread. zstd made the meeting clip's JPEG 90 recording a fifth smaller (9.3 MB against 11.9 MB for
    100 frames), but its threads (one per core by default) took the detector's time: the daemon's p95 was
    39 ms with a recording against 21 ms without (tools/foxglove_check.py, one turn)."""
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    options = MCAPWriteOptions(compression=MCAPCompression.Lz4, compression_threads=0)
    return foxglove.open_mcap(str(path), allow_overwrite=True, context=context, writer_options=options)


@contextlib.contextmanager
def open_recording(
    path: str | os.PathLike[str], camera_height_m: float | None = None, stats: bool = False, detections: bool = False, fps: float = 0.0
) -> Iterator[FoxgloveChannels]:
    """The channels on a context of their own whose one sink is an MCAP file at ``path`` (replaced; its folder made),
    written with foxglove-sdk's writer (:func:`open_mcap`; a summary with counts) and finished on leaving.
    ``detections``, ``fps``: as :class:`FoxgloveChannels`."""
    import foxglove

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    context = foxglove.Context()
    writer = open_mcap(path, context)
    try:
        yield FoxgloveChannels(context, camera_height_m, stats=stats, detections=detections, fps=fps)
    finally:
        writer.close()


# -- the tracker's inputs: recorded per frame, replayed instead of detecting ------------------------------------------


def frame_record(frame: TrackedFrame) -> dict:
    """What a replay needs of one processed frame (:data:`DETECTIONS_SCHEMA`): its index, time and size, what the
    pipeline did (``step``), the camera's motion, the camera's position, and the update applied at it."""
    ego = frame.ego
    if frame.inputs is not None and frame.inputs_frame == frame.index:
        step = "detect"  # inline: a job's result is always for an earlier frame
    else:
        step = "job" if frame.job_started else "coast"
    update = None
    if frame.inputs is not None and frame.inputs_frame is not None:
        update = {"frame": int(frame.inputs_frame), **_inputs_record(frame.inputs)}
    return {
        "frame": int(frame.index),
        "timestamp": float(frame.timestamp),
        "size": [int(frame.size[0]), int(frame.size[1])],
        "step": step,
        "ego": {
            "rotation": np.asarray(ego.rotation, dtype=np.float64).ravel().tolist(),
            "orientation": np.asarray(ego.orientation, dtype=np.float64).ravel().tolist(),
            "source": ego.source,
            "reliable": bool(ego.reliable),
            "reason": ego.reason,
            "rate_dps": float(ego.rate_dps),
            "estimate_ms": float(ego.estimate_ms),
            "uncertainty_deg": float(ego.uncertainty_deg),
        },
        "position": [float(frame.position[0]), float(frame.position[1])],
        "update": update,
    }


def _inputs_record(inputs: TrackerInputs) -> dict:
    d = inputs.detections
    features = None
    if inputs.features is not None:
        f = np.asarray(inputs.features, dtype=np.float32)
        rows = np.flatnonzero(~np.isnan(f).any(axis=1))
        data = base64.b64encode(np.ascontiguousarray(f[rows], dtype="<f4").tobytes()).decode("ascii")
        features = {"dim": int(f.shape[1]), "rows": rows.tolist(), "float32": data}
    fp = inputs.footprint
    return {
        "boxes": np.asarray(d.boxes, dtype=np.float64).reshape(-1, 4).tolist(),
        "scores": np.asarray(d.scores, dtype=np.float64).ravel().tolist(),
        "tiles": np.asarray(d.tiles, dtype=np.int64).ravel().tolist(),
        "sphere": None
        if d.sphere is None
        else {"centres": d.sphere.centres.astype(np.float64).tolist(), "sizes_deg": d.sphere.sizes_deg.astype(np.float64).tolist()},
        "features": features,
        "footprint": None if fp is None else {"seen": fp.seen.astype(int).tolist(), "expected": fp.expected.astype(int).tolist()},
    }


@dataclass
class FrameRecord:
    """One record of the detections channel, decoded (:func:`decode_record`)."""

    index: int
    timestamp: float
    size: tuple[int, int]
    step: str  # "detect", "job" or "coast"
    ego: EgoMotion
    position: tuple[float, float]
    update: TrackerInputs | None = None
    update_frame: int | None = None  # the frame ``update`` was made on


def decode_record(record: dict) -> FrameRecord:
    """The JSON of :func:`frame_record` as the pipeline's own types (arrays float64; embeddings float32)."""
    e = record["ego"]
    ego = EgoMotion(
        np.array(e["rotation"], dtype=np.float64).reshape(3, 3),
        np.array(e["orientation"], dtype=np.float64).reshape(3, 3),
        e["source"],
        bool(e["reliable"]),
        e["reason"],
        float(e["rate_dps"]),
        float(e["estimate_ms"]),
        float(e["uncertainty_deg"]),
    )
    u = record.get("update")
    update = None
    if u is not None:
        boxes = np.array(u["boxes"], dtype=np.float64).reshape(-1, 4)
        sphere = None
        if u["sphere"] is not None:
            centres = np.array(u["sphere"]["centres"], dtype=np.float64).reshape(-1, 3)
            sphere = SphereBoxes(centres, np.array(u["sphere"]["sizes_deg"], dtype=np.float64).reshape(-1, 2))
        dets = Detections(boxes, np.array(u["scores"], dtype=np.float64), np.array(u["tiles"], dtype=np.int64), sphere)
        features = None
        if u["features"] is not None:
            f = u["features"]
            features = np.full((len(boxes), int(f["dim"])), np.nan, np.float32)
            rows = np.array(f["rows"], dtype=np.int64)
            features[rows] = np.frombuffer(base64.b64decode(f["float32"]), dtype="<f4").reshape(len(rows), int(f["dim"]))
        footprint = None
        if u["footprint"] is not None:
            fp = u["footprint"]
            footprint = Footprint(np.array(fp["seen"], dtype=bool), np.array(fp["expected"], dtype=bool))
        update = TrackerInputs(dets, features, footprint)
    w, h = record["size"]
    x, y = record["position"]
    return FrameRecord(
        int(record["frame"]),
        float(record["timestamp"]),
        (int(w), int(h)),
        record["step"],
        ego,
        (float(x), float(y)),
        update,
        None if u is None else int(u["frame"]),
    )


class RecordedDetections:
    """The detector of a replay of recorded inputs: never called (the records are the detections), built in no time."""

    timing = StageTimes()
    tiles_per_frame = 0
    is_fallback = False
    description = "the recording's detections"

    def __init__(self, mode: str):
        self.mode = mode

    def detect(self, frame: np.ndarray) -> Detections:
        raise RuntimeError("a replay of recorded detections does not detect")

    def close(self) -> None:
        pass


def replay_pipeline(cfg: ApplianceConfig, fps: float) -> Pipeline:
    """A pipeline for :class:`Replayer`: neither detector nor embedder (the records hold what they gave)."""
    return Pipeline(cfg, detector=RecordedDetections(cfg.detection.mode), embedder=None, fps=fps)


class Replayer:
    """Makes a pipeline take a recording's frames as the live one did (:func:`frame_record`).

    A ``detect`` frame is processed with its recorded update; otherwise the frame is
    tracked on the prediction (a job kept where the live run started one), after
    the recorded result of an earlier job is made on that job's copy of the tracks and
    applied, as the daemon's loop did. The camera's motion is the recorded one. With the
    live run's ``[tracker]``, ``[ground]`` and ``[zones]`` config the tracks are its own.
    """

    def __init__(self, pipeline: Pipeline):
        self.pipeline = pipeline
        self._job: DetectionJob | None = None
        #: recorded results whose job this replay did not start (a recording that begins mid-run): left out
        self.unmatched = 0

    def step(self, image: np.ndarray, record: FrameRecord) -> TrackedFrame:
        """One frame: ``image`` (H, W, 3) the picture shown for it (its size is the record's)."""
        pipe = self.pipeline
        if record.position != (float(pipe.position[0]), float(pipe.position[1])):
            pipe.set_position(np.array(record.position))  # a first push of exactly the origin shows as no push
        if record.step == "detect":
            return pipe.process(image, record.index, record.timestamp, ego=record.ego, inputs=record.update)
        applied = None
        if record.update is not None:
            job, self._job = self._job, None
            if job is None or job.index != record.update_frame:
                self.unmatched += 1
                log.warning(
                    "replay: frame %d applies a detection of frame %s that this replay did not start", record.index, record.update_frame
                )
            else:
                result = pipe.run_detection(job, record.update)
                applied = result if pipe.apply_detection(result) is not None else None
        frame, job = pipe.track(image, record.index, record.timestamp, start_detection=record.step == "job", ego=record.ego)
        if job is not None:
            self._job = job
        if applied is not None:  # as the daemon's loop reports an applied result
            frame.detected, frame.detections = True, applied.detections
        return frame
