"""Log hygiene for a daemon: no token in any line, and a line repeated in a burst is written once with a count."""

from __future__ import annotations

import logging
import time

from .api.security import RedactTokens


class RateLimit(logging.Filter):
    """Each message template at most once per ``interval_s`` per logger; the next one says how many were left out.

    A failure that repeats at loop speed (a socket error, a camera that cannot be reopened) then costs a line
    every few seconds instead of filling the disk.
    """

    def __init__(self, interval_s: float = 10.0, clock=time.monotonic):
        super().__init__()
        self.interval_s = interval_s
        self.clock = clock
        self._last: dict[tuple[str, int, str], float] = {}
        self._suppressed: dict[tuple[str, int, str], int] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, record.levelno, str(record.msg))
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        self._last[key] = now
        left_out = self._suppressed.pop(key, 0)
        if left_out:
            record.msg, record.args = f"{record.getMessage()} ({left_out} more like this in the last {self.interval_s:g} s)", None
        if len(self._last) > 4096:  # templates are few; keep the table bounded anyway
            self._last.clear()
        return True


def install(interval_s: float = 10.0) -> None:
    """Put both filters on every handler of the root logger (what basicConfig and uvicorn log through)."""
    redact, limit = RedactTokens(), RateLimit(interval_s)
    for handler in logging.getLogger().handlers:
        handler.addFilter(redact)
        handler.addFilter(limit)
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "asyncio"):
        logger = logging.getLogger(name)
        for handler in logger.handlers:
            handler.addFilter(redact)
            handler.addFilter(limit)
        logger.addFilter(redact)  # records of loggers with their own handlers and no propagation


#: what a client did wrong, which uvicorn logs as an error with a traceback: one warning line is enough
CLIENT_ERRORS = ("Invalid UTF-8 sequence received from client.",)


class ClientErrorsAsWarnings(logging.Filter):
    """A bad frame from a client is the client's fault and is answered (close code 1007): a warning, no traceback."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg in CLIENT_ERRORS:
            record.exc_info, record.exc_text, record.levelno, record.levelname = None, None, logging.WARNING, "WARNING"
        return True


def quiet_client_errors() -> None:
    """Once per process, on uvicorn's error logger."""
    logger = logging.getLogger("uvicorn.error")
    if not any(isinstance(f, ClientErrorsAsWarnings) for f in logger.filters):
        logger.addFilter(ClientErrorsAsWarnings())
