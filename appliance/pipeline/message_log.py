"""The daemon's WebSocket message per frame as JSON lines (``appliance track --jsonl``), for recorded footage."""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import ApplianceConfig
from .core import TrackedFrame
from .messages import FrameMessages

if TYPE_CHECKING:
    from .core import Pipeline

#: writes one frame's line: (that frame's result, the pipeline that made it)
MessageWriter = Callable[[TrackedFrame, "Pipeline"], None]


def alive_ids(pipe: Pipeline) -> set[int]:
    """The ids the pipeline's tracker still holds (none without a tracker)."""
    return {t.track_id for t in pipe.tracker.tracks} if pipe.tracker is not None else set()


def frame_message(messages: FrameMessages, result: TrackedFrame, alive: set[int]) -> dict:
    """What the WebSocket sends for ``result`` (numbered from 1 by frame), its events in it, each with its frame index."""
    body, events = messages.build(result, alive, result.index + 1, result.timestamp)
    body["events"] = [{**e, "frame": result.index} for e in events]
    return body


@contextlib.contextmanager
def message_log(cfg: ApplianceConfig, path: str | os.PathLike[str] | None) -> Iterator[MessageWriter]:
    """A writer of one JSON object per frame to ``path`` (its folder made), closed on leaving; a no-op without a path.

    The messages are the daemon's (tracks with ground and zones, the events), built by a
    :class:`~appliance.pipeline.messages.FrameMessages` of ``cfg`` that sees every frame in order.
    """
    if not path:
        yield lambda result, pipe: None
        return
    messages = FrameMessages(cfg)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:

        def write(result: TrackedFrame, pipe: Pipeline) -> None:
            f.write(json.dumps(frame_message(messages, result, alive_ids(pipe))) + "\n")

        yield write
