"""Thread priorities: the processing loop and the detector below the API, the render pool below them."""

from __future__ import annotations

import logging
import os
import threading

log = logging.getLogger(__name__)


def lower_thread_priority(nice: int) -> None:
    """Nice the calling thread (threads it starts inherit it); a thread that may not is left at normal priority."""
    if nice <= 0 or not hasattr(os, "setpriority"):
        return
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except OSError as exc:
        log.info("cannot lower the priority of thread %s: %s", threading.current_thread().name, exc)
