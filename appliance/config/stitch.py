"""``[stitch]``: the lens profile and stitching of dual-fisheye frames into an equirectangular panorama."""

from __future__ import annotations

from pydantic import Field

from .base import Table


class StitchConfig(Table):
    """Dual-fisheye cameras: how the two lenses become one equirectangular panorama."""

    profile: str = Field(
        "",
        description=(
            "Camera profile of a dual-fisheye source (a shipped name: generic-dfe, theta-s, gear360, see `appliance "
            'cameras`; or a path to a .toml); "" or an equirect profile (theta-v) for equirectangular input.'
        ),
    )
    equirect_size: str = Field("", pattern=r"^(\d+x\d+)?$", description='Stitched size "WxH"; "" = 2H x H of the input.')
    blend: bool = Field(True, description="Feather the band both lenses see (false: nearest lens only, faster).")
    place_seams: bool = Field(True, description="Move each seam, within the lenses' overlap, away from the people being tracked.")
    seam_check_s: float = Field(
        60.0,
        ge=0.0,
        le=86400.0,
        description="Measure how well the two lenses agree at the seams every this many seconds (0: never).",
    )
    seam_alarm_deg: float = Field(
        1.5,
        gt=0.0,
        le=45.0,
        description=(
            "With both seams off by more than this many degrees, /health says the camera needs calibrating (a near object "
            "alone spoils one seam's figure, not both)."
        ),
    )
    recalibrate: bool = Field(
        False,
        description=(
            "When both seams are off by more than seam_alarm_deg, recalibrate in the background: fit the profile again on "
            "recalibrate_frames live frames (a second apart, as `appliance calibrate` does, on the seams' thread: some "
            "seconds of one core) and stitch with the fit when its seams agree within seam_alarm_deg. A fit that does not "
            "help waits 10 checks."
        ),
    )
    recalibrate_frames: int = Field(3, ge=1, le=30, description="The live frames a recalibration fits the profile on, a second apart.")
    calibrated_profile: str = Field(
        "",
        pattern=r"^$|\.toml$",
        description=(
            "A .toml path the recalibrated fit is written to (e.g. in the unit's StateDirectory; point stitch.profile at it "
            'to start from it after a restart); "" = not written.'
        ),
    )
