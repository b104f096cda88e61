"""Camera profiles: how a camera's frame is laid out, as package data (``camera/profiles/NAME.toml``).

``equirect`` needs nothing done; ``dual_fisheye`` is two equidistant fisheye
lenses (r = f * theta) side by side, each with its image circle's center and
radius (as fractions of the frame height), field of view and orientation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..config import load_toml_model
from ..errors import ConfigError
from ..resources import profiles_dir


class Lens(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    center_x: float = Field(..., description="image circle center x, as a fraction of the frame height")
    center_y: float = Field(..., description="image circle center y, as a fraction of the frame height")
    radius: float = Field(..., gt=0.0, le=2.0, description="image circle radius, as a fraction of the frame height")
    fov_deg: float = Field(195.0, gt=90.0, le=280.0)
    yaw_deg: float = Field(0.0, ge=-360.0, le=360.0)
    pitch_deg: float = Field(0.0, ge=-90.0, le=90.0)
    roll_deg: float = Field(0.0, ge=-180.0, le=180.0)
    #: vignetting: brightness at the image circle's edge relative to its center (1 = none)
    edge_brightness: float = Field(1.0, gt=0.1, le=1.0)


class Profile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str = ""
    layout: Literal["equirect", "dual_fisheye"]
    #: width / height of the frames this profile is for (2 for side-by-side square lenses)
    aspect: float = Field(2.0, gt=0.2, le=8.0)
    lenses: list[Lens] = []
    blend_deg: float = Field(5.0, ge=0.0, le=45.0)
    compensate_falloff: bool = False
    #: USB ids of cameras that use this profile, "vvvv:pppp"
    usb_ids: list[str] = []

    @model_validator(mode="after")
    def _check(self):
        if self.layout == "dual_fisheye" and len(self.lenses) != 2:
            raise ValueError("a dual_fisheye profile needs exactly two lenses")
        if self.layout == "equirect" and self.lenses:
            raise ValueError("an equirect profile has no lenses")
        return self


def load_profile(name_or_path: str, directory: Path | None = None) -> Profile:
    """A profile by name (a shipped profile) or by path to a .toml file; errors name the file and the key."""
    folder = directory or profiles_dir()
    p = Path(name_or_path)
    if p.suffix != ".toml":
        p = folder / f"{name_or_path}.toml"
    if not p.is_file():
        known = ", ".join(sorted(x.stem for x in folder.glob("*.toml")))
        raise ConfigError(f"camera profile {name_or_path!r} not found ({p}); known profiles: {known}")
    return load_toml_model(Profile, p, "profile")


def list_profiles(directory: Path | None = None) -> list[Profile]:
    return [load_profile(str(p)) for p in sorted((directory or profiles_dir()).glob("*.toml"))]
