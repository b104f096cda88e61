"""Where the appliance finds its files: models, footage, the shared folder and its own package data.

A model name is looked up, in order, as: an absolute or existing path; in the
config's ``models_dir``; in ``$APPLIANCE_MODELS``; in ``$APPLIANCE_SHARED/models``
(default ``../shared/models`` beside the project: development and CI).
Package data (camera profiles, the dashboard) is found through
``importlib.resources``, so an installed wheel works from any directory.
"""

from __future__ import annotations

import logging
import os
from importlib import resources
from pathlib import Path

from .errors import ModelError

log = logging.getLogger(__name__)

#: The checkout's root when the package runs from a source tree (editable install, tests).
PROJECT_ROOT = Path(__file__).resolve().parent.parent
SHARED_DIR_ENV = "APPLIANCE_SHARED"
MEDIA_ENV = "APPLIANCE_MEDIA"
MODELS_ENV = "APPLIANCE_MODELS"
DEFAULT_MEDIA = "app360_meeting.mp4"


def shared_dir() -> Path:
    """``$APPLIANCE_SHARED`` or ``../shared`` beside the project root."""
    env = os.environ.get(SHARED_DIR_ENV)
    return Path(env) if env else PROJECT_ROOT.parent / "shared"


def default_media() -> Path | None:
    """``$APPLIANCE_MEDIA`` or the shared meeting clip, if either exists."""
    env = os.environ.get(MEDIA_ENV)
    p = Path(env) if env else shared_dir() / "media" / DEFAULT_MEDIA
    return p if p.is_file() else None


def default_config_path() -> Path:
    """The checkout's config/appliance.toml (absent in an installed wheel: the model's defaults apply)."""
    return PROJECT_ROOT / "config" / "appliance.toml"


def package_dir(subpackage: str, name: str) -> Path:
    """A data folder shipped inside the package, e.g. ``package_dir("appliance.camera", "profiles")``."""
    return Path(str(resources.files(subpackage).joinpath(name)))


def profiles_dir() -> Path:
    return package_dir("appliance.camera", "profiles")


def static_dir() -> Path:
    return package_dir("appliance.service", "static")


def model_search_dirs(models_dir: str | None = None) -> list[Path]:
    dirs = []
    if models_dir:
        dirs.append(Path(models_dir))
    env = os.environ.get(MODELS_ENV)
    if env:
        dirs.append(Path(env))
    dirs.append(shared_dir() / "models")
    return dirs


def find_model(name: str, models_dir: str | None = None) -> Path | None:
    """Path of model ``name``, or None when it is in none of the search places."""
    direct = Path(name)
    if direct.is_absolute() or direct.parent != Path("."):
        return direct if direct.is_file() else None
    for d in model_search_dirs(models_dir):
        p = d / name
        if p.is_file():
            return p
    return None


def _searched(name: str, models_dir: str | None) -> str:
    if Path(name).parent != Path("."):
        return name
    return ", ".join(str(d / name) for d in model_search_dirs(models_dir))


def require_model(name: str, models_dir: str | None, expected: str) -> Path:
    """Like find_model, but a missing file is a ModelError naming where it was looked for."""
    path = find_model(name, models_dir)
    if path is None:
        raise ModelError(f"model {name!r} not found (looked in: {_searched(name, models_dir)}); expected {expected}")
    return path


def optional_model(name: str, models_dir: str | None, what: str, consequence: str) -> Path | None:
    """find_model, with one warning naming the places searched and what the appliance does without it."""
    path = find_model(name, models_dir)
    if path is None:
        log.warning("no %s %r found (looked in: %s); %s", what, name, _searched(name, models_dir), consequence)
    return path
