"""One way to open any source: ``open_source(uri, ...)``.

A URI is a V4L2 device (``/dev/videoN[?size=WxH&fps=F&fourcc=MJPG]``; ``fourcc=H264``
or ``HEVC`` for a compressed one), an MJPEG stream (``http://...``, ``osc://HOST``), a
network stream (``rtsp://``, ``rtmp://``, ``srt://``, ``udp://`` or ``tcp://`` MPEG-TS:
camera.stream), a folder of images, a video file, a recording (``run.mcap``: its
``/panorama`` pictures at their recorded times), ``synthetic`` (the built-in scene) or
``auto`` (the default footage if present, else the synthetic scene). Dual-fisheye input
is stitched when a camera profile is given.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from ..resources import default_media
from .frames import FrameSource
from .mount import MountedSource
from .profiles import Profile, load_profile
from .stitch import StitchedSource, parse_size
from .uris import mask_credentials

log = logging.getLogger(__name__)

AUTO = "auto"
SYNTHETIC = "synthetic"


def resolve_uri(uri: str | os.PathLike | None) -> str:
    """``auto`` (or None) -> the default footage if present, else ``synthetic``; anything else unchanged."""
    if uri is None or str(uri) == AUTO:
        media = default_media()
        if media is None:
            log.info("no footage found: using the built-in synthetic scene")
            return SYNTHETIC
        return str(media)
    return str(uri)


def describe_source(uri: str) -> str:
    """What /health, /stats and the log call the source: its URI with any password (an SRT passphrase too) masked."""
    return "built-in synthetic scene" if uri == SYNTHETIC else mask_credentials(uri)


def open_raw(uri: str, paced: bool = False, synthetic_frames: int | None = None) -> FrameSource:
    """The source for an already resolved URI, as it comes from the camera (not stitched)."""
    from .files import ImageFolderSource, VideoFileSource
    from .live import MjpegHttpSource, V4L2Source, parse_camera_uri
    from .mcap_source import McapSource, is_recording
    from .stream import StreamSource, is_compressed_device, is_stream_uri
    from .synthetic import SyntheticSource

    if uri == SYNTHETIC:
        return SyntheticSource(frames=synthetic_frames, paced=paced)
    if is_stream_uri(uri) or is_compressed_device(uri):
        return StreamSource(uri)
    if uri.startswith(("/dev/video", "v4l2://")):
        device, kw = parse_camera_uri(uri)
        return V4L2Source(device, **kw)
    if uri.startswith(("http://", "https://", "osc://")):
        return MjpegHttpSource(uri)
    path = Path(uri)
    if is_recording(uri):
        return McapSource(path, paced=paced)
    if path.is_dir():
        return ImageFolderSource(path, paced=paced)
    return VideoFileSource(path, paced=paced)


def with_profile(source: FrameSource, profile: Profile | None, size: tuple[int, int] | None = None, blend: bool = True) -> FrameSource:
    """``source`` itself for equirect input (no profile, or an equirect profile), else stitched."""
    if profile is None or profile.layout == "equirect":
        return source
    return StitchedSource(source, profile, size, blend)


def open_source(
    uri: str | os.PathLike | None,
    *,
    paced: bool = False,
    profile: str | Profile | None = None,
    equirect_size: str | tuple[int, int] | None = None,
    blend: bool = True,
    synthetic_frames: int | None = None,
    mount: np.ndarray | None = None,
) -> FrameSource:
    """Open ``uri`` (see the module docstring); with a dual-fisheye ``profile`` its frames come out equirectangular.

    ``profile`` is a name, a path or an already loaded Profile (what a reconnecting
    service passes, so the file is read once). ``synthetic_frames``: how many
    frames the synthetic scene gives (None: endless). ``mount``: the camera's
    orientation on the robot (camera.mount.mount_matrix): frames are turned upright.
    """
    prof = load_profile(profile) if isinstance(profile, str) and profile else (profile or None)
    size = parse_size(equirect_size) if isinstance(equirect_size, str) and equirect_size else (equirect_size or None)
    src = open_raw(resolve_uri(uri), paced=paced, synthetic_frames=synthetic_frames)
    src = with_profile(src, prof if isinstance(prof, Profile) else None, size if isinstance(size, tuple) else None, blend)
    return src if mount is None else MountedSource(src, mount)
