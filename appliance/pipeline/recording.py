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
* ``/stats`` (JSON, ``GET /stats``; the daemon only).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ..camera.mcap_source import IMAGE_TOPIC
from ..rotation import camera_to_ros, ypr_to_matrix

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
    """The shared channels on one ``foxglove.Context``; :meth:`log` writes one frame's messages to its sinks."""

    def __init__(self, context, camera_height_m: float | None = None, stats: bool = False):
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
        self.messages = 0
        self.images = 0

    def log(
        self, message: dict, timestamp: float, picture: bytes | None = None, message_json: bytes | None = None, fmt: str = "jpeg"
    ) -> None:
        """One frame: ``message`` the WebSocket's (``/tracks`` with ``events``; ``message_json`` the same serialised),
        ``timestamp`` its capture time (seconds), ``picture`` its panorama (``fmt``: jpeg or png) when one is due."""
        import foxglove.messages as fm

        t = ns(timestamp)
        stamp = fm.Timestamp(sec=t // 1_000_000_000, nsec=t % 1_000_000_000)
        if picture is not None:
            self.image.log(fm.CompressedImage(timestamp=stamp, frame_id=CAMERA_FRAME, data=picture, format=fmt), log_time=t)
            self.images += 1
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
def open_recording(path: str | os.PathLike[str], camera_height_m: float | None = None, stats: bool = False) -> Iterator[FoxgloveChannels]:
    """The channels on a context of their own whose one sink is an MCAP file at ``path`` (replaced; its folder made),
    written with foxglove-sdk's writer (:func:`open_mcap`; a summary with counts) and finished on leaving."""
    import foxglove

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    context = foxglove.Context()
    writer = open_mcap(path, context)
    try:
        yield FoxgloveChannels(context, camera_height_m, stats=stats)
    finally:
        writer.close()
