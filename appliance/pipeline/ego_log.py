"""The camera's motion per frame as CSV (``appliance track --ego-out``): one row per frame, angles in degrees."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from ..rotation import matrix_to_ypr
from .ego import EgoMotion

#: the CSV's columns: the rotation since the previous frame (d_*), the orientation in the world, the rate and the cost
EGO_CSV_COLUMNS = (
    "frame",
    "source",
    "reliable",
    "d_yaw",
    "d_pitch",
    "d_roll",
    "yaw",
    "pitch",
    "roll",
    "rate_dps",
    "estimate_ms",
    "reason",
)
EGO_CSV_HEADER = ",".join(EGO_CSV_COLUMNS) + "\n"

#: writes one frame's row: (frame number from 1, that frame's motion)
EgoWriter = Callable[[int, EgoMotion], None]


def ego_csv_row(frame: int, ego: EgoMotion) -> str:
    """One frame's line of the CSV (with its newline); a comma in the reason becomes a semicolon."""
    dy, dp, dr = matrix_to_ypr(ego.rotation)
    y, p, r = matrix_to_ypr(ego.orientation)
    return (
        f"{frame},{ego.source},{int(ego.reliable)},{dy:.4f},{dp:.4f},{dr:.4f},{y:.3f},{p:.3f},{r:.3f},"
        f"{ego.rate_dps:.2f},{ego.estimate_ms:.2f},{ego.reason.replace(',', ';')}\n"
    )


@contextlib.contextmanager
def ego_csv_log(path: str | os.PathLike[str] | None) -> Iterator[EgoWriter]:
    """A writer of the CSV at ``path`` (header first, its folder made), closed on leaving; a no-op without a path."""
    if not path:
        yield lambda frame, ego: None
        return
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        f.write(EGO_CSV_HEADER)

        def write(frame: int, ego: EgoMotion) -> None:
            f.write(ego_csv_row(frame, ego))

        yield write
