"""Credentials in a source URI (``http://user:secret@host/x.mjpg``, ``rtsp://user:secret@cam/``, an SRT
``?passphrase=``): masked wherever the URI is shown, and taken out of the URL for the request itself (HTTP Basic, as
FFmpeg and OpenCV do with them)."""

from __future__ import annotations

import re
from urllib.parse import unquote, urlsplit, urlunsplit

#: scheme://userinfo@ where userinfo is user:password or a bare user (often a token)
_USERINFO = re.compile(r"(?P<scheme>\b[a-zA-Z][a-zA-Z0-9+.-]*://)(?P<user>[^/@\s:?#]*)(?P<password>:[^/@\s?#]*)?@")
#: query parameters that hold a secret: SRT's passphrase (srt://host:port?passphrase=...)
_SECRET_PARAM = re.compile(r"([?&]passphrase=)[^&\s\"'#]*", re.IGNORECASE)


def mask_credentials(text: str) -> str:
    """``text`` with every URI's password (or a bare user, which may be a token) and SRT passphrase as ``***``: for
    /config, /health, /stats and the log."""

    def masked(m: re.Match[str]) -> str:
        if m.group("password") is None:
            return f"{m.group('scheme')}***@" if m.group("user") else m.group(0)
        return f"{m.group('scheme')}{m.group('user')}:***@"

    return _SECRET_PARAM.sub(r"\1***", _USERINFO.sub(masked, text))


def split_credentials(url: str) -> tuple[str, tuple[str, str] | None]:
    """The URL without its userinfo, and (user, password) percent-decoded, or None when it has none."""
    parts = urlsplit(url)
    if parts.username is None and parts.password is None:
        return url, None
    host = parts.hostname or ""
    if ":" in host:  # an IPv6 literal keeps its brackets
        host = f"[{host}]"
    netloc = host if parts.port is None else f"{host}:{parts.port}"
    return urlunsplit(parts._replace(netloc=netloc)), (unquote(parts.username or ""), unquote(parts.password or ""))
