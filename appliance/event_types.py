"""The one list of track event types: the tracks' own (``pipeline.events``) and the places' (``places.zones``).

The history, the API's ``type`` filter, MQTT's ``events`` topic, the command line and the docs
all name these; a module of its own so that the command line reads it without the pipeline.
"""

from __future__ import annotations

from typing import Literal, get_args

EventType = Literal["new", "lost", "crossed_seam", "zone_enter", "zone_leave", "loiter", "tripwire"]
EVENT_TYPES: tuple[str, ...] = get_args(EventType)
