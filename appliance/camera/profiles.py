"""Camera profiles: how a camera's frame is laid out, as package data (``camera/profiles/NAME.toml``).

``equirect`` needs nothing done; ``fisheye`` is one lens (a ceiling or drone camera
looking down, or one looking up), stitched to its hemisphere of the panorama;
``dual_fisheye`` is two fisheye lenses side by side, each with its image circle's center and radius (as fractions of the frame
height), field of view, radial polynomial (r = f * theta * (1 + k1 theta^2 + k2 theta^4),
equidistant when k1 = k2 = 0; f is what puts the field of view's edge on the
circle), orientation (yaw, pitch, roll at any angle) and exposure gain. Fields
added over time are optional, so older profile files keep loading.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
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
    #: radial polynomial of the angle from the axis (radians): r = f * theta * (1 + k1 theta^2 + k2 theta^4)
    k1: float = Field(0.0, ge=-0.5, le=0.5)
    k2: float = Field(0.0, ge=-0.5, le=0.5)
    #: exposure gain per channel (B, G, R) that makes this lens agree with the other where both see
    gain_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    #: brightness gain at the east and the west seam on top of gain_bgr, mixed across the lens by how far east a
    #: direction lies (flare and fall-off differ from one side of a lens to the other)
    seam_gains: tuple[float, float] = (1.0, 1.0)

    @model_validator(mode="after")
    def _check_lens(self):
        # r(theta) must grow up to the field of view's edge, or one pixel would see two directions
        th = np.linspace(0.0, math.radians(self.fov_deg / 2), 64)
        slope = 1.0 + 3.0 * self.k1 * th**2 + 5.0 * self.k2 * th**4
        if float(slope.min()) <= 0.05:
            raise ValueError(f"k1 = {self.k1}, k2 = {self.k2}: the radius stops growing inside the field of view")
        if not all(0.2 <= g <= 5.0 for g in (*self.gain_bgr, *self.seam_gains)):
            raise ValueError(f"gain_bgr {self.gain_bgr}, seam_gains {self.seam_gains}: each gain must be within 0.2..5")
        return self


class Profile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str = ""
    layout: Literal["equirect", "dual_fisheye", "fisheye"]
    #: width / height of the frames this profile is for (2 for side-by-side square lenses)
    aspect: float = Field(2.0, gt=0.2, le=8.0)
    lenses: list[Lens] = []
    blend_deg: float = Field(5.0, ge=0.0, le=45.0)
    compensate_falloff: bool = False
    #: USB ids of cameras that use this profile, "vvvv:pppp"
    usb_ids: list[str] = []
    #: seam misalignment (degrees, east seam then west seam) measured when the profile was calibrated
    seam_residual_deg: list[float] = []

    @model_validator(mode="after")
    def _check(self):
        if self.layout == "dual_fisheye" and len(self.lenses) != 2:
            raise ValueError("a dual_fisheye profile needs exactly two lenses")
        if self.layout == "fisheye" and len(self.lenses) != 1:
            raise ValueError("a fisheye profile has exactly one lens")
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
