"""``[history]``: the track and event history in SQLite."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class HistoryConfig(Table):
    """The track history in SQLite, kept across restarts: one row per track (first and last seen, seam crossings, the
    bearings covered) and one per event, for GET /events, /history/tracks and `appliance history`."""

    path: str = Field(
        "",
        description='The database file; "" = no history; as a systemd service, "/var/lib/appliance/history.db" (its StateDirectory).',
    )
    retention_days: float = Field(30.0, gt=0.0, le=3650.0, description="Rows older than this many days are removed.")
    max_mb: float = Field(
        512.0, ge=1.0, le=1_000_000.0, description="While the file is larger than this (megabytes), the oldest rows are removed."
    )
    batch_s: float = Field(
        1.0,
        ge=0.01,
        le=60.0,
        description="Rows are written in one transaction this often, seconds: a power cut or SIGKILL loses at most one batch.",
    )
