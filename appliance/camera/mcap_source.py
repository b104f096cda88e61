"""A recording as a source: the JPEG panoramas of an MCAP file's ``/panorama`` channel, at their recorded times.

``appliance record`` (and the daemon with ``record.path``) write ``foxglove.CompressedImage``
messages stamped with each frame's capture time; this source decodes them in log-time order. A
frame's timestamp is its recorded capture time less the first one's, so a recording replays like
a file (from 0, paced when asked).

A recording with the tracker's inputs (``/appliance/detections``, one record per processed frame)
can be replayed by them instead (``replay_inputs``): one :class:`RecordedFrame` per record, in the
order they were written, with the live run's own frame index and timestamp, the record itself (its
JSON) and the latest picture before it (pictures are at ``record.image_hz``; black before the first).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import SourceError
from .frames import Frame, pace

log = logging.getLogger(__name__)

#: the topic of the panorama's pictures (``appliance.pipeline.recording`` writes it)
IMAGE_TOPIC = "/panorama"
#: the topic of what the tracker was given, per processed frame (``appliance.pipeline.recording.frame_record``)
DETECTIONS_TOPIC = "/appliance/detections"
MCAP_SUFFIX = ".mcap"


@dataclass
class RecordedFrame(Frame):
    """A frame replayed by its recorded inputs: ``record`` the detections channel's JSON for it (decoded by
    ``appliance.pipeline.recording.decode_record``)."""

    record: dict | None = None


def is_recording(uri: str) -> bool:
    return uri.lower().endswith(MCAP_SUFFIX)


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def compressed_image_data(message: bytes) -> tuple[bytes, str]:
    """``data`` and ``format`` of an encoded ``foxglove.CompressedImage`` (protobuf: timestamp 1, data 2, format 3,
    frame_id 4)."""
    i, data, fmt = 0, b"", ""
    while i < len(message):
        key, i = _varint(message, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            _, i = _varint(message, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        elif wire == 2:
            n, i = _varint(message, i)
            if field == 2:
                data = message[i : i + n]
            elif field == 3:
                fmt = message[i : i + n].decode("utf-8", "replace")
            i += n
        else:
            raise ValueError(f"unexpected protobuf wire type {wire}")
    return data, fmt


class McapSource:
    """The recorded panoramas of an MCAP file (``appliance record``'s output); with ``replay_inputs`` and a
    detections channel in the file, its records instead (``has_inputs``; see the module's notes)."""

    def __init__(self, path: str | os.PathLike, paced: bool = False, replay_inputs: bool = False):
        from mcap.reader import make_reader

        self.path = Path(path)
        self.paced = paced
        self.replay_inputs = replay_inputs
        self.skipped = 0
        if not self.path.is_file():
            raise SourceError(f"recording {self.path}: no such file")
        try:
            with self.path.open("rb") as f:
                summary = make_reader(f).get_summary()
        except Exception as exc:  # the mcap library raises its own errors for a bad file
            raise SourceError(f"recording {self.path}: not a readable MCAP file ({exc})") from exc
        channels = [] if summary is None else [c for c in summary.channels.values() if c.topic == IMAGE_TOPIC]
        if not channels:
            raise SourceError(f"recording {self.path}: no {IMAGE_TOPIC} channel (recorded without pictures?)")
        stats = summary.statistics if summary is not None else None
        self.picture_count = sum(stats.channel_message_counts.get(c.id, 0) for c in channels) if stats else 0
        span = (stats.message_end_time - stats.message_start_time) / 1e9 if stats else 0.0
        self.picture_fps = (self.picture_count - 1) / span if self.picture_count > 1 and span > 0 else 30.0
        inputs = [] if summary is None else [c for c in summary.channels.values() if c.topic == DETECTIONS_TOPIC]
        #: records of the tracker's inputs in the file (0: a recording without them, replayed by detecting)
        self.input_count = sum(stats.channel_message_counts.get(c.id, 0) for c in inputs) if stats else 0
        #: the live pipeline's nominal rate, from the detections channel's metadata
        self.recorded_fps = float(inputs[0].metadata.get("fps", "0")) if inputs else 0.0

    @property
    def has_inputs(self) -> bool:
        return self.input_count > 0

    @property
    def replaying_inputs(self) -> bool:
        """Whether iterating yields the records (``replay_inputs`` and a file that has them)."""
        return self.replay_inputs and self.has_inputs

    @property
    def frame_count(self) -> int:
        return self.input_count if self.replaying_inputs else self.picture_count

    @property
    def fps(self) -> float:
        return self.recorded_fps if self.replaying_inputs else self.picture_fps

    def close(self) -> None:
        pass  # the file is opened per iteration

    def _decode(self, message) -> np.ndarray | None:
        try:
            data, _fmt = compressed_image_data(message.data)
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if data else None
        except (ValueError, IndexError):
            img = None
        if img is None:
            self.skipped += 1
            log.warning("recording %s: a picture at %d ns cannot be decoded: skipped", self.path, message.log_time)
        return img

    def __iter__(self) -> Iterator[Frame]:
        if self.replaying_inputs:
            yield from self._records()
            return
        from mcap.reader import make_reader

        start, first, index = time.monotonic(), None, 0
        with self.path.open("rb") as f:
            for _schema, _channel, message in make_reader(f).iter_messages(topics=[IMAGE_TOPIC], log_time_order=True):
                img = self._decode(message)
                if img is None:
                    continue
                first = message.log_time if first is None else first
                ts = (message.log_time - first) / 1e9
                if self.paced:
                    pace(start, ts)
                yield Frame(index, ts, img)
                index += 1
        if index == 0 and self.skipped:
            raise SourceError(f"recording {self.path}: none of its {self.skipped} pictures could be decoded")
        if index == 0:
            raise SourceError(f"recording {self.path}: its {IMAGE_TOPIC} channel holds no picture")

    def _records(self) -> Iterator[RecordedFrame]:
        from mcap.reader import make_reader

        start, first, held = time.monotonic(), None, None
        with self.path.open("rb") as f:
            # in the order written, which is the order processed (the log times may go back: a clock step, a loop)
            for _schema, channel, message in make_reader(f).iter_messages(topics=[IMAGE_TOPIC, DETECTIONS_TOPIC], log_time_order=False):
                if channel.topic == IMAGE_TOPIC:
                    img = self._decode(message)
                    held = held if img is None else img
                    continue
                try:
                    record = json.loads(message.data)
                    index, ts, (w, h) = int(record["frame"]), float(record["timestamp"]), record["size"]
                except (ValueError, KeyError, TypeError) as exc:
                    raise SourceError(
                        f"recording {self.path}: a {DETECTIONS_TOPIC} record at {message.log_time} ns is unreadable ({exc})"
                    ) from exc
                image = held if held is not None and held.shape[:2] == (h, w) else np.zeros((h, w, 3), np.uint8)
                first = ts if first is None else first
                if self.paced:
                    pace(start, ts - first)
                yield RecordedFrame(index, ts, image, record)
