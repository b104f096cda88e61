"""The pictures the API may send of a published frame: its panorama with the privacy masks burnt in.

Every picture that leaves the appliance (the snapshot, raw or annotated, views, thumbnails, stream
frames) is made from ``Pictures.panorama``: the frame's panorama with people pixelated
(``privacy.blur_people``) and the privacy sectors filled (``appliance.places.privacy``), world sectors
placed by the frame's own camera orientation. It is made once per published frame, on the first
request for it (on the render pool, not the processing loop), and the last few are kept. Several render
threads may ask for the same frame at once: one makes it and the others wait for it.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable

import numpy as np

from .. import draw
from ..config import PrivacyConfig
from ..places.privacy import PrivacyMask, uncertainty_of
from .loop import Published


def frame_uncertainty_deg(pub: Published) -> float:
    """How far the frame's world orientation may be off (degrees); 0 where the pipeline does not say."""
    return uncertainty_of(pub.result.ego)


class Pictures:
    """Masked panoramas of published frames, the last ``keep`` kept."""

    def __init__(self, cfg: PrivacyConfig, keep: int = 4):
        self.privacy = PrivacyMask(cfg)
        self.keep = max(1, keep)
        self.made = 0  # masked panoramas made (for tests)
        self._lock = threading.Lock()
        self._done: OrderedDict[Hashable, np.ndarray] = OrderedDict()
        self._making: dict[Hashable, threading.Event] = {}

    @staticmethod
    def _key(pub: Published) -> tuple:
        return (pub.seq, pub.captured_at, id(pub.image))

    def panorama(self, pub: Published) -> np.ndarray:
        """The frame's panorama as it may be shown (read-only; ``pub.image`` itself when privacy is off)."""
        if not self.privacy.active:
            return pub.image
        key = self._key(pub)
        while True:
            with self._lock:
                found = self._done.get(key)
                if found is not None:
                    self._done.move_to_end(key)
                    return found
                waiting = self._making.get(key)
                if waiting is None:
                    mine = self._making[key] = threading.Event()
                    break
            waiting.wait()  # another thread makes it; if that failed, the loop makes it here
        try:
            out = self._make(pub)
            with self._lock:
                self._done[key] = out
                while len(self._done) > self.keep:
                    self._done.popitem(last=False)
            return out
        finally:
            with self._lock:
                self._making.pop(key, None)
            mine.set()

    def _make(self, pub: Published) -> np.ndarray:
        boxes = [t.box for t in pub.result.tracks]
        out = self.privacy.apply(pub.image, pub.result.ego.orientation, frame_uncertainty_deg(pub), boxes)
        if out is not pub.image:
            out.setflags(write=False)
        with self._lock:
            self.made += 1
        return out

    def annotated(self, pub: Published) -> np.ndarray:
        """A new array: the masked panorama with the frame's tracks drawn, the sectors filled again over the
        drawing (a box or label drawn in a sector would tell who is there)."""
        img = self.panorama(pub).copy()
        draw.draw_tracks(img, [t.id for t in pub.result.tracks], [t.box for t in pub.result.tracks])
        self.refill(pub, img)
        return img

    def refill(self, pub: Published, img: np.ndarray) -> None:
        """Fill the frame's sectors again on ``img`` (a panorama-sized picture drawn on), in place."""
        self.privacy.fill(img, pub.result.ego.orientation, frame_uncertainty_deg(pub))

    def sectors_now(self, pub: Published) -> list[dict]:
        """The masked sectors in the frame's camera frame (``PrivacyMask.sectors_now``)."""
        return self.privacy.sectors_now(pub.result.ego.orientation, frame_uncertainty_deg(pub))
