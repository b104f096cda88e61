"""``[source]``: where frames come from (a camera, a file, a stream) and how a lost one is retried."""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from .base import Table


class SourceConfig(Table):
    """Where frames come from."""

    uri: str = Field(
        "auto",
        description=(
            '"auto": $APPLIANCE_MEDIA or ../shared/media/app360_meeting.mp4 if present, else the built-in synthetic '
            '360-degree scene; or a video file, an image folder, a recording (run.mcap), "synthetic"; a camera: '
            '"/dev/video0[?size=WxH&fps=F&fourcc=MJPG|YUYV|H264|HEVC]", an MJPEG "http://..." or "osc://HOST", a '
            'network stream "rtsp://[user:password@]HOST[:PORT]/PATH", "rtmp://...", "srt://HOST:PORT", '
            '"udp://HOST:PORT" or "tcp://HOST:PORT" (MPEG-TS); see docs/deploy.md, "Network cameras".'
        ),
    )
    paced: bool = Field(True, description="Files: deliver frames at the file's frame rate, as a camera would.")
    loop: bool = Field(True, description="Files: start over at the end.")
    # A backoff too small to sleep on spins the CPU and floods the log: at least 10 ms.
    reconnect_initial_s: float = Field(
        0.5,
        ge=0.01,
        le=60.0,
        description="When the source fails: first retry after this many seconds (at least 0.01), doubling up to reconnect_max_s.",
    )
    reconnect_max_s: float = Field(10.0, ge=0.01, le=600.0, description="The longest wait between two retries, seconds.")

    @field_validator("uri")
    @classmethod
    def _check_stream_uri(cls, uri: str) -> str:
        """A malformed network stream is a start-up error, not a reconnect loop (the message leaves out the URI: it
        may hold a password)."""
        from urllib.parse import urlsplit

        scheme = uri.partition("://")[0].lower() if "://" in uri else ""
        if scheme not in ("rtsp", "rtmp", "srt", "udp", "tcp"):
            return uri
        try:
            parts = urlsplit(uri)
            port = parts.port
        except ValueError:
            raise ValueError(f"{scheme}://: the port is not a number from 0 to 65535") from None
        if not parts.hostname and scheme not in ("udp", "srt"):  # those two listen on every interface without one
            raise ValueError(f"{scheme}:// needs a host")
        if port is None and scheme in ("udp", "tcp", "srt"):
            raise ValueError(f"{scheme}:// needs a port ({scheme}://HOST:PORT)")
        return uri

    @model_validator(mode="after")
    def _check_backoff(self):
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(f"reconnect_max_s ({self.reconnect_max_s}) must not be below reconnect_initial_s ({self.reconnect_initial_s})")
        return self
