"""Input checks: a frame that cannot be what the profile's camera gives is refused with one clear line.

``check_frame`` (an image against its profile) raises ``FrameProblem``, a SourceError whose ``kind``
says what is wrong: ``aspect`` (the frame's shape is not the profile's: a wrong profile, a permanent
problem), ``blank`` (one grey level: a lens cap, a dead sensor, a grey test frame) or ``truncated``
(a JPEG cut short: its decoder fills the missing rows with one grey). ``check_image_file`` finds the
cut JPEG from its bytes, before decoding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import SourceError
from .profiles import Profile

#: how far (as a fraction) a frame's width / height may be from the profile's aspect
ASPECT_TOLERANCE = 0.02
#: grey levels between the 1st and the 99th percentile below which a frame is blank
BLANK_RANGE = 8.0


class FrameProblem(SourceError):
    """A frame refused by ``check_frame``; ``kind`` is ``aspect``, ``blank`` or ``truncated``."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


def check_frame(image: np.ndarray, profile: Profile) -> None:
    """Raise ``FrameProblem`` unless ``image`` (H, W[, 3]) uint8 can be a frame of ``profile``'s camera."""
    if image is None or image.ndim not in (2, 3) or image.size == 0:
        raise FrameProblem("blank", "the frame is empty (nothing was decoded)")
    h, w = image.shape[:2]
    if abs(w / h - profile.aspect) > ASPECT_TOLERANCE * profile.aspect:
        raise FrameProblem(
            "aspect",
            f"the frame is {w}x{h} (aspect {w / h:.3f}) but profile {profile.name} is for aspect {profile.aspect:g}: wrong profile or camera mode",
        )
    # a sparse grid is enough to tell one grey level from a picture, and keeps the check cheap per frame
    step = max(1, min(h, w) // 160)
    grey = image[::step, ::step]
    grey = grey.mean(axis=2) if grey.ndim == 3 else grey.astype(np.float64)
    lo, hi = np.percentile(grey, [1, 99])
    if hi - lo < BLANK_RANGE:
        raise FrameProblem(
            "blank", f"the frame is blank (one grey level, about {float(np.median(grey)):.0f}): lens cap, dead sensor or a test frame"
        )
    filled = _uniform_bottom_rows(image)
    if filled >= max(4, 0.02 * h):
        raise FrameProblem("truncated", f"the frame's last {filled} of {h} rows are one flat grey: a truncated image (cut JPEG)")


def _uniform_bottom_rows(image: np.ndarray) -> int:
    """How many rows at the bottom are one and the same non-black value (what a cut JPEG decodes to)."""
    last = image[-1]
    value = last.reshape(-1)[0]
    if value <= 4 or np.any(last != value):  # a black strip below the image circles is a real frame's
        return 0
    flat = np.all(image.reshape(image.shape[0], -1) == value, axis=1)
    rows = 0
    for ok in flat[::-1]:
        if not ok:
            break
        rows += 1
    return rows


def check_image_file(path: str | Path) -> None:
    """Raise SourceError if ``path`` is a JPEG without its end marker (cut short) or an empty file."""
    p = Path(path)
    data = p.read_bytes()
    if not data:
        raise SourceError(f"image {p}: the file is empty")
    if data[:2] == b"\xff\xd8" and b"\xff\xd9" not in data[-64:]:
        raise SourceError(f"image {p}: truncated JPEG (no end-of-image marker; {len(data)} bytes)")
