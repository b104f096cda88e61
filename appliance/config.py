"""The appliance's one configuration model, loaded from TOML and validated at start-up.

Every value the pipeline uses lives here. Unknown keys, wrong types and
out-of-range values are errors that name the key (``detection.sections: ...``).
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Annotated, Literal, NamedTuple, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError
from .resources import default_config_path

# The standard library reads TOML from 3.11; Ubuntu 22.04 (ROS 2 Humble, JetPack 6) has 3.10 and tomli, its origin.
if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

ModelT = TypeVar("ModelT", bound=BaseModel)
log = logging.getLogger(__name__)


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


#: the floor share per coverage where ``tiles_per_call`` is 0 (0: all): a call takes as many tiles as fit into a frame's
#: time (pipeline.core.TILE_BUDGET_SHARE of it), never fewer than this (tools/sphere_cost_check.py: what a share costs)
DEFAULT_TILES_PER_CALL = {"band": 0, "below": 8, "sphere": 8}

#: detection keys renamed, old name -> new: a file with the old one still loads, with a warning
RENAMED_DETECTION_KEYS = {"sections_per_call": "tiles_per_call"}

#: The key of a field's ``json_schema_extra`` that holds its example as TOML text: config/appliance.toml shows the
#: example, commented out, in place of the key's default (an optional key, a list of tables).
TOML_EXAMPLE = "toml_example"


class ViewAim(NamedTuple):
    """Where one perspective view looks, degrees: its axis (yaw, pitch), its roll about it and its field of view."""

    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    fov_deg: float


class DetectionConfig(_Table):
    """Where people are looked for: the paper's crop / resize / sections scheme (Section III-A), and the views that
    coverage adds."""

    mode: Literal["proposed", "baseline"] = Field(
        "proposed", description='"proposed": the paper\'s sections; "baseline": one detection on the whole band.'
    )
    band_pitch_top: float = Field(
        40.0,
        gt=-90.0,
        le=90.0,
        description="The top of the band kept for detection, in degrees of pitch (40 to -40: rows 200-520 of a 1280x720 frame).",
    )
    band_pitch_bottom: float = Field(
        -40.0, ge=-90.0, lt=90.0, description="The bottom of the band kept for detection, in degrees of pitch."
    )
    resize_width: int = Field(
        2880, ge=32, le=16384, description="The band is resized to this width before it is cut into sections (the paper: 2880x720)."
    )
    resize_height: int = Field(720, ge=32, le=8192, description="The height the band is resized to before it is cut into sections.")
    sections: int = Field(6, ge=1, le=64, description="Number of overlapping sections; the last wraps around the seam.")
    section_width: int = Field(960, ge=32, le=16384, description="A section's width, in resized pixels.")
    section_stride: int = Field(480, ge=1, le=16384, description="The step from one section to the next, in resized pixels.")
    keep_fraction: float = Field(
        0.5, gt=0.0, le=1.0, description="A box is kept only if its center lies in this middle fraction of its section."
    )
    merge_iou: float = Field(
        0.5, gt=0.0, le=1.0, description="IoU above which boxes from different sections are one person (NMS on the cylinder)."
    )
    parallel: Literal["auto", "batch", "threads", "sequential"] = Field(
        "auto",
        description=(
            'How the sections run: "threads" (one single-threaded run per section, on all cores), "batch" (one batched run), '
            '"sequential", or "auto" (the fastest measured: threads).'
        ),
    )
    tiles_per_call: int = Field(
        0,
        ge=0,
        le=64,
        description=(
            "Tiles one detector call takes. A tile is one picture the detector is given: a section of the band or one of "
            'coverage\'s views (the band\'s six, then the views: 20 in all with "below", 34 with "sphere"). Fewer: each call is '
            "cheaper, and the detector's time goes first to the tiles with tracks (vision.schedule); every tile is still "
            "detected at least every scan_period_s, those with tracks every track_period_s where the calls fit. 0: as many "
            "as fit into 0.8 of a frame's time (1 / the source's frame rate, measured from the frames' timestamps) at the "
            "measured cost per tile (a call's wall-clock time, detection, re-id and update, over its tiles; the largest of "
            'the last few calls): every tile on a slow source, never fewer than the coverage\'s share (all six with "band", '
            '8 with "below" and "sphere"), every tile on the first call and for a source that does not say its rate. The '
            "count then depends on the machine, in `appliance track` too: a faster one takes more tiles of the same file. "
            "/stats shows the count (tiles_per_call), the time and cost it follows (tile_budget_ms, tile_cost_ms) and each "
            "tile's detection age (tile_age_s). Formerly sections_per_call, which still loads, with a warning."
        ),
    )
    scan_period_s: float = Field(
        0.5,
        gt=0.0,
        le=60.0,
        description=(
            "With tiles_per_call: every tile is detected at least every this many seconds (sooner when the calls are fast "
            "enough), so a newcomer anywhere is found within that plus one call."
        ),
    )
    track_period_s: float = Field(
        0.2,
        gt=0.0,
        le=60.0,
        description="With tiles_per_call: the tiles with tracks are detected every this many seconds, where the calls fit.",
    )
    coverage: Literal["band", "below", "sphere"] = Field(
        "band",
        description=(
            'Where people are looked for: "band" (the sections above: a camera at chest height), "below" (also a ring of '
            'perspective views looking down and one of the nadir: a drone, a mast, a ceiling), "sphere" (also the mirror ring '
            "looking up and the zenith). Each view costs about as much as two sections."
        ),
    )
    views: int = Field(8, ge=3, le=32, description='The number of views in each ring of "below" and "sphere".')
    view_pitch_deg: float = Field(
        -40.0, ge=-80.0, le=-10.0, description="The pitch of the ring looking down, degrees; the ring looking up is at its negative."
    )
    view_fov_deg: float = Field(70.0, ge=20.0, le=120.0, description="How wide the rings' views are, degrees (horizontal and vertical).")
    pole_fov_deg: float = Field(90.0, ge=20.0, le=150.0, description="How wide the poles' views are (the nadir's, the zenith's), degrees.")
    pole_rotations: int = Field(
        6,
        ge=1,
        le=12,
        description=(
            "Seen from above people lie radially around the nadir (head outward), and the model finds them only within about "
            "25 degrees of upright (tools/pole_rotation_check.py): each pole is looked at in this many views turned in equal "
            "steps, each keeping the people upright in it (1: a single view, for cameras nobody passes under)."
        ),
    )
    view_size: int = Field(416, ge=64, le=1280, multiple_of=32, description="The side of every view, pixels (square; a multiple of 32).")
    pole_view_size: int = Field(
        320,
        ge=0,
        le=1280,
        multiple_of=32,
        description=(
            "The side of the poles' views (the nadir's, the zenith's), pixels (square; a multiple of 32, at least 64; 0: "
            "view_size). People there are near the camera, large in angle: at 320 they are found as at 416, for 0.6 of "
            "the cost of a view (docs/benchmarks.md)."
        ),
    )
    person_rules: bool = Field(
        True,
        description=(
            "Drop the views' boxes that cannot be a person (vision/plausibility.py): larger than a person can look in their "
            "direction (with mount.height_m: at the distance their feet give), or scored below view_min_score. The band's "
            "boxes, the paper's detection, are not judged."
        ),
    )
    view_min_score: float = Field(
        0.4,
        ge=0.0,
        le=1.0,
        description=(
            "With person_rules, the least score of a view's box (detector.score_threshold still applies to the band): "
            "what a view sees from above (chair backs, a floor, a ceiling) scores like a person more often than the band's people do."
        ),
    )
    zoom_below_deg: float = Field(
        12.0,
        ge=0.0,
        le=90.0,
        description=(
            "With person_rules, a view's box less than this many degrees high is looked at again (vision/verify.py): the "
            "view rendered anew centred on it, zoomed in until it fills zoom_fill of the side, and the box kept only where "
            "the detector finds a person there (backs of chairs seen from above are the size of distant seated people; "
            "zoomed in, they are not found again). So is, in a view that holds it whole, a box beyond the size caps that "
            "only a person within reach, or a ghost filling a view, fills (vision/plausibility.py near_look). 0: no second "
            "look at either, and such a box is refused."
        ),
    )
    zoom_fill: float = Field(
        0.4, ge=0.05, le=0.9, description="The share of the zoomed view's side that the box's larger side fills (zoom_below_deg)."
    )
    zoom_size: int = Field(
        256, ge=64, le=1280, multiple_of=32, description="The side of a zoomed view, pixels (square; a multiple of 32): zoom_below_deg."
    )
    zoom_min_score: float = Field(
        0.4, ge=0.0, le=1.0, description="The least score of the person a zoomed view must find where the box is (zoom_below_deg)."
    )
    max_pitch_deg: float = Field(
        90.0,
        ge=-90.0,
        le=90.0,
        description=(
            "Nobody is centred above this pitch in the world frame, degrees (every box, band or view, judged with the camera's "
            "orientation): 90 = anywhere; e.g. 30 for a drone that flies above people, not for a camera below a balcony."
        ),
    )

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        """Keys renamed since: the old name still works, with a warning that names the new one."""
        if isinstance(data, dict):
            for old, new in RENAMED_DETECTION_KEYS.items():
                if old in data:
                    if new in data:
                        raise ValueError(f"{old} is the old name of {new}: give only {new}")
                    log.warning("config: detection.%s is deprecated, it is now detection.%s", old, new)
                    data = {**{k: v for k, v in data.items() if k != old}, new: data[old]}
        return data

    def tiles_per_call_for(self, tiles: int) -> int:
        """How many of a frame's ``tiles`` one detector call takes: ``tiles_per_call``; where it is 0, the fewest (the
        coverage's floor share: the pipeline's scheduler takes as many more as fit into a frame's time)."""
        per_call = self.tiles_per_call or DEFAULT_TILES_PER_CALL[self.coverage] or tiles
        return max(1, min(per_call, tiles))

    def view_aims(self) -> list[ViewAim]:
        """Where the perspective views that the coverage adds to the band look (none for "band"), lowest first:
        the nadir's turned views, the ring(s), the zenith's (sphere)."""
        if self.coverage == "band":
            return []
        pitches = [self.view_pitch_deg] if self.coverage == "below" else [self.view_pitch_deg, -self.view_pitch_deg]
        rolls = [360.0 * r / self.pole_rotations for r in range(self.pole_rotations)]
        aims = [ViewAim(0.0, -90.0, roll, self.pole_fov_deg) for roll in rolls]
        for pitch in pitches:
            # yaw wrapped into [-180, 180), as geometry.wrap_yaw does
            aims.extend(ViewAim((360.0 * k / self.views + 180.0) % 360.0 - 180.0, pitch, 0.0, self.view_fov_deg) for k in range(self.views))
        if self.coverage == "sphere":
            aims.extend(ViewAim(0.0, 90.0, roll, self.pole_fov_deg) for roll in rolls)
        return aims

    @field_validator("pole_view_size")
    @classmethod
    def _pole_view_size(cls, v: int) -> int:
        if 0 < v < 64:
            raise ValueError(f"pole_view_size {v}: 0 (view_size) or at least 64 pixels")
        return v

    @model_validator(mode="after")
    def _check_layout(self):
        views = len(self.view_aims())
        if self.tiles_per_call > self.sections + views:
            raise ValueError(
                f"tiles_per_call ({self.tiles_per_call}) must not exceed the tiles: the sections ({self.sections}) "
                f"and the views ({views}) that coverage {self.coverage!r} has"
            )
        if self.band_pitch_top <= self.band_pitch_bottom:
            raise ValueError("band_pitch_top must be greater than band_pitch_bottom")
        if self.section_width > self.resize_width:
            raise ValueError("section_width must not exceed resize_width")
        if self.sections * self.section_stride < self.resize_width:
            raise ValueError(
                f"sections * section_stride ({self.sections * self.section_stride}) must cover resize_width "
                f"({self.resize_width}), or part of the panorama is never detected"
            )
        if self.keep_fraction * self.section_width < self.section_stride:
            raise ValueError(
                f"the middle parts (keep_fraction * section_width = {self.keep_fraction * self.section_width:g}) "
                f"must be at least section_stride ({self.section_stride}) wide, or gaps are never kept"
            )
        return self


class DetectorConfig(_Table):
    """The person detector run on the sections and views."""

    backend: Literal["auto", "yolox", "ultralytics", "motion"] = Field(
        "auto",
        description=(
            '"yolox", "ultralytics", or "auto", which tells YOLOX and Ultralytics exports apart by their output layout; '
            '"motion" is background subtraction (also the fallback when the model file is missing).'
        ),
    )
    model: str = Field("yolox_nano_416.onnx", description="File name in the models folder, or a path.")
    input_width: int = Field(
        416,
        ge=32,
        le=4096,
        multiple_of=32,
        description="Model input width per section, pixels (a multiple of 32); 416x320 fits a 4:3 section without padding.",
    )
    input_height: int = Field(320, ge=32, le=4096, multiple_of=32, description="Model input height per section, pixels (a multiple of 32).")
    person_class: int = Field(0, ge=0, description='Class index of "person" in the model\'s classes (COCO: 0).')
    score_threshold: float = Field(0.3, ge=0.0, le=1.0, description="Minimum score of a box (YOLOX: objectness x class).")
    nms_iou: float = Field(0.45, gt=0.0, le=1.0, description="IoU of the per-section NMS: boxes overlapping more are one.")
    threads: int = Field(0, ge=0, le=256, description="onnxruntime threads; 0 = all cores available to the process.")
    min_box_height: float = Field(8.0, ge=0.0, description="Boxes shorter than this many input-frame pixels are dropped.")
    provider: Literal["cpu", "openvino", "cuda", "tensorrt", "auto"] = Field(
        "cpu",
        description=(
            'Where inference runs: "cpu" (onnxruntime\'s CPU provider), "openvino" (its OpenVINO execution provider, for '
            'Intel CPUs and GPUs: `pip install onnxruntime-ep-openvino`), "cuda", "tensorrt", or "auto" (the first of '
            "tensorrt, cuda, openvino, cpu that is installed). One that is missing logs one line and uses the CPU."
        ),
    )
    precision: Literal["auto", "fp32", "bf16", "fp16"] = Field(
        "auto",
        description=(
            'OpenVINO\'s inference precision: "auto" (the device\'s default; bf16 where the processor has AMX), "fp32", "bf16", "fp16".'
        ),
    )


class TrackerConfig(_Table):
    """DeepSORT's parameters (Wojke et al. 2017; the values of its reference application)."""

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        """gate_position_only is now gate: the old key still loads (true: "position", false: "box"), with a warning."""
        if isinstance(data, dict) and "gate_position_only" in data:
            if "gate" in data:
                raise ValueError("gate_position_only is the old form of gate: give only gate")
            old = data["gate_position_only"]
            if not isinstance(old, bool):
                raise ValueError(f"gate_position_only must be true or false, got {old!r} (it is now gate)")
            data = {k: v for k, v in data.items() if k != "gate_position_only"}
            data["gate"] = "position" if old else "box"
            log.warning('config: tracker.gate_position_only is deprecated, it is now tracker.gate = "%s"', data["gate"])
        return data

    cylinder: bool = Field(
        True,
        description=(
            "Track on the cylinder: Kalman innovation, gate and IoU take the short way across the seam; false is plain "
            "DeepSORT on the image (the paper's baseline)."
        ),
    )
    max_age: int = Field(30, ge=1, le=10000, description="Frames a confirmed track survives without a detection.")
    n_init: int = Field(3, ge=1, le=100, description="Hits before a track is confirmed.")
    n_init_views: int = Field(
        5,
        ge=0,
        le=100,
        description=(
            "Hits before a track that a perspective view started (beyond the band: detection.coverage below or sphere) is "
            "confirmed, where the model's false boxes are likelier (tools/beyond_band_check.py: on the meeting clip as "
            "filmed, 5 leaves no false track beyond the band, 3 leaves 11 track-frames per 1,000); 0 = n_init."
        ),
    )
    max_iou_distance: float = Field(0.7, gt=0.0, le=1.0, description="IoU stage: pairs with 1 - IoU above this are not matched.")
    max_cosine_distance: float = Field(
        0.2, gt=0.0, le=2.0, description="Appearance stage: pairs with cosine distance above this are not matched."
    )
    nn_budget: int = Field(100, ge=1, le=10000, description="Appearance stage: the gallery size per track (embeddings kept).")
    gate: Literal["either", "box", "position"] = Field(
        "either",
        description=(
            'Which detections may go to a track: "box" within the Kalman gate of its position, aspect and height (4 '
            'degrees of freedom, DeepSORT\'s), "position" within that of its position alone (2), "either" within one of '
            "the two. A detector's box height jitters by more than a steady track's 4-degree gate allows: there a person's "
            "own track, seen the frame before, was gated out and the track of someone else lost for a while, whose gate "
            'had grown, took them over (tests/test_footage.py); "position" alone breaks more tracks where a camera turns '
            "without compensation (docs/benchmarks.md). Formerly gate_position_only (true: position, false: box), which "
            "still loads, with a warning."
        ),
    )
    std_weight_position: float = Field(
        1.0 / 20, gt=0.0, le=10.0, description="Kalman position noise, relative to the box height (DeepSORT's 1/20)."
    )
    std_weight_velocity: float = Field(
        1.0 / 160, gt=0.0, le=10.0, description="Kalman velocity noise, relative to the box height (DeepSORT's 1/160)."
    )
    reid_skip_unambiguous: bool = Field(
        True, description="Skip the re-id embedding of a detection whose match is certain anyway (see reid_refresh_frames)."
    )
    reid_refresh_frames: int = Field(
        10,
        ge=1,
        le=10000,
        description="With reid_skip_unambiguous: each track's gallery is still refreshed at least every this many frames.",
    )
    chart_beyond_deg: float = Field(
        50.0,
        ge=10.0,
        le=90.0,
        description=(
            "Beyond this pitch (degrees, up or down) a track keeps its state in a chart of its own: the sphere turned to put "
            "the track at its centre, where a person walking under the camera moves smoothly instead of crossing every yaw "
            "of the panorama, whose pixels stretch without bound toward a pole (90: never). Back in the panorama 5 degrees "
            "inside."
        ),
    )
    # The reach's defaults, by reach_deg: a person 60 degrees wide (0.43 m away) unseen for 0.5 s reaches 109 degrees, so
    # a near person who swung round is taken up again; one 11 degrees wide (2.6 m away, seated across a table) unseen for
    # 4 s reaches 142, not the far side. At 2.0 m/s the second would reach 186, capped at 180: anywhere, no gate at all;
    # both hold from 1.21 to 1.81 m/s, and 1.5 (a walk) is between. The margin is the reach of a track seen last frame.
    max_speed_mps: float = Field(
        1.5,
        gt=0.0,
        le=20.0,
        description=(
            "The fastest a person is taken to move (metres per second): a track unseen for a while is matched only within "
            "the angle its person could have walked since its last hit, all of it along the circle around the camera, so "
            "however alike the appearance, a lost track is not taken up by someone on the far side. The reach in degrees: "
            "reach_margin_deg + degrees(max_speed_mps * seconds unseen / distance), at most 180, the distance estimated "
            "from the track's angular width (person_width_m). 1.5, a walk, lets a person 60 degrees wide (about 0.45 m "
            "away) be taken up again within 109 degrees after half a second, and keeps one 11 degrees wide (about 2.6 m "
            "away) unseen for 4 s within 142 degrees of where they were; a brisk 2.0 would let that one be taken up "
            "anywhere. On the cylinder only (the plain baseline has no directions)."
        ),
    )
    person_width_m: float = Field(
        0.5,
        gt=0.05,
        le=3.0,
        description=(
            "How wide a person's box is in metres (about the shoulders), to estimate their distance from its angular "
            "width for the reach (max_speed_mps): person_width_m / (2 tan(width / 2)). Smaller makes everyone nearer, "
            "so their reach wider."
        ),
    )
    reach_margin_deg: float = Field(
        10.0,
        ge=0.0,
        le=180.0,
        description=(
            "Degrees added to every track's reach (max_speed_mps) for the jitter of the boxes themselves: the reach of a "
            "track seen in the last frame; 180 turns the reach off."
        ),
    )


class ReidConfig(_Table):
    """The appearance embedder."""

    enabled: bool = Field(True, description="Appearance embeddings for the matching cascade; false tracks on motion and IoU only.")
    model: str = Field(
        "person-reidentification-retail-0288.onnx",
        description="person-reidentification-retail-0288.onnx (fast) or -0287.onnx (larger, more accurate).",
    )
    sessions: int = Field(
        0, ge=0, le=64, description="Parallel onnxruntime sessions for crops (the models take one crop at a time); 0 = one per core."
    )
    max_crops_per_frame: int = Field(
        8, ge=0, le=1000, description="At most this many crops are embedded per frame, the most ambiguous first; 0 = no cap."
    )
    provider: Literal["detector", "cpu", "openvino", "cuda", "tensorrt", "auto"] = Field(
        "detector",
        description=(
            'Where the embedder runs: "detector" (wherever detector.provider puts the detector, at its precision) or a '
            "provider of its own (cpu, openvino, cuda, tensorrt, auto, as detector.provider); a missing one logs one line "
            "and uses the CPU."
        ),
    )
    perspective_beyond_deg: float = Field(
        45.0,
        ge=0.0,
        le=90.0,
        description=(
            "A box centred beyond this pitch (degrees, up or down: below or above the band) is cropped from a perspective "
            "view fitted to it, not from the panorama, which stretches people sideways there (90: never)."
        ),
    )


class SourceConfig(_Table):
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


class StitchConfig(_Table):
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


class PipelineConfig(_Table):
    """The real-time loop."""

    detection: Literal["async", "inline"] = Field(
        "async",
        description=(
            '"async" (default): every camera frame is tracked - the camera\'s rotation, the Kalman prediction, publication '
            "- and detection with re-id runs on a worker of its own on the newest frame it can take. Its result, for a "
            "frame some frames back, is applied to the tracks as they were at that frame and carried forward to the "
            'present (a delayed measurement). "inline": the loop detects itself, within a frame-time budget of 1000 / fps '
            "ms: when detection does not fit, every k-th frame (k up to max_detect_interval), carrying the tracks on the "
            "prediction in between."
        ),
    )
    target_fps: float = Field(
        0.0,
        ge=0.0,
        le=240.0,
        description=(
            "At most this many frames per second (a faster camera's extra frames are skipped and counted); 0 = every frame "
            "the camera gives."
        ),
    )
    max_detect_interval: int = Field(
        6, ge=1, le=120, description="inline: the largest k, detecting every k-th frame when detection does not fit the budget."
    )
    max_detection_lag: int = Field(
        90, ge=1, le=10000, description="async: a result more than this many frames late is dropped (and counted), not replayed."
    )
    stall_s: float = Field(2.0, gt=0.0, le=600.0, description="No new frame for this many seconds: /health reports the camera as stalled.")
    nice: int = Field(
        5,
        ge=0,
        le=19,
        description="Niceness of the processing threads (0-19): API requests are answered first, the pipeline takes the rest of the CPU.",
    )


class MountConfig(_Table):
    """How the camera is mounted. Frames are turned upright before anything else sees them, so that people stand upright
    in the band; yaw_deg, pitch_deg and roll_deg add a tilt on top, e.g. a leaning mast: the camera's orientation in the
    robot's frame."""

    orientation: Literal["upright", "inverted"] = Field(
        "upright", description='"upright", or "inverted" (hung upside down: under a drone or from a ceiling).'
    )
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0, description="The tilt's yaw, degrees.")
    pitch_deg: float = Field(0.0, ge=-90.0, le=90.0, description="The tilt's pitch, degrees.")
    roll_deg: float = Field(0.0, ge=-180.0, le=180.0, description="The tilt's roll, degrees.")
    height_m: float = Field(
        0.0,
        ge=0.0,
        le=500.0,
        description=(
            "The lens centre's height above the floor, metres (a robot 1.0, a table 0.8, a mast 4): with it each track says "
            "where the person stands (its ground). 0 = unknown: no positions, no floor zones."
        ),
    )

    @property
    def is_upright(self) -> bool:
        return self.orientation == "upright" and self.yaw_deg == self.pitch_deg == self.roll_deg == 0.0


class EgoConfig(_Table):
    """The camera's own rotation between frames (a robot or drone that turns), and tracking through it."""

    enabled: bool = Field(
        True,
        description=(
            "Carry every track through the camera's rotation before association, so that the Kalman filter models people's "
            "own motion; false is the static-camera baseline."
        ),
    )
    estimate: bool = Field(
        True,
        description=(
            "Estimate the rotation from the images (sparse features tracked on a downscaled panorama, a robust rotation "
            "fit; unreliable frames count as no rotation)."
        ),
    )
    external_max_age_s: float = Field(
        0.5,
        gt=0.0,
        le=60.0,
        description=(
            "A heading pushed to POST /ego (yaw/pitch/roll) replaces the image estimate while it is at most this many seconds old."
        ),
    )
    max_rate_deg_s: float = Field(
        720.0,
        ge=0.0,
        le=100000.0,
        description=(
            "A pushed heading (POST /ego, ros2.heading_topic) that turns faster than this from the latest accepted one, "
            "degrees a second (the whole 3D rotation over the two timestamps' difference, at least 10 ms), is refused "
            "and counted (/stats external_heading_jumps_refused): a wheeled robot turns at most a few hundred degrees a "
            "second and a camera drone less, so 720 leaves room for a fast turn while a flipped sign or a wrapped angle "
            "(180 degrees within a few samples) is refused. Once the latest accepted is more than external_max_age_s "
            "older, the next is taken whatever its turn (a new start). 0: no limit."
        ),
    )
    work_width: int = Field(
        320, ge=64, le=2048, description="The width of the estimator's grey work image, pixels (cost against accuracy)."
    )
    max_features: int = Field(120, ge=20, le=2000, description="The estimator's corner count (cost against accuracy).")
    pole_limit_deg: float = Field(
        65.0, ge=20.0, le=85.0, description="Points beyond this pitch (degrees) are not used: the panorama stretches them."
    )


class GroundConfig(_Table):
    """Where people stand (mount.height_m set): from the feet, or the head where the feet are hidden."""

    person_height_m: float = Field(
        1.7, gt=0.3, le=3.0, description="A person's nominal height, metres (adults), for the distance from the top of the head."
    )
    person_height_std_m: float = Field(0.12, ge=0.01, le=1.0, description="The spread of people's heights, metres.")
    person_radius_m: float = Field(
        0.15,
        ge=0.0,
        le=1.0,
        description="Half a person's depth, metres: the box's lowest point is the near edge of the feet, not their middle.",
    )
    edge_std_deg: float = Field(
        0.6,
        gt=0.0,
        le=10.0,
        description=(
            "The angular noise of a box edge, degrees (the detector's, after the tracker's smoothing): what each position's "
            "uncertainty_m is computed from."
        ),
    )
    max_distance_m: float = Field(
        30.0,
        gt=0.0,
        le=1000.0,
        description=(
            "No position beyond this distance, metres: toward the horizon a foot point says little (the error grows with "
            "the distance's square)."
        ),
    )
    accel_std: float = Field(
        2.0, gt=0.0, le=50.0, description="How hard a person may accelerate (m/s^2): the floor filter's process noise."
    )


def _check_name(name: str) -> str:
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"name {name!r}: letters, digits, '_' and '-' only (it is part of MQTT topics)")
    return name


def _check_range(r: tuple[float, float] | None, lo: float, hi: float, what: str) -> None:
    if r is not None and not all(lo <= v <= hi for v in r):
        raise ValueError(f"{what} must lie within [{lo:g}, {hi:g}] degrees, got {list(r)}")
    if r is not None and what == "yaw_deg" and r[0] == r[1]:
        raise ValueError(f"yaw_deg [{r[0]:g}, {r[1]:g}] is empty: give [-180, 180] for all round")


class ZoneConfig(_Table):
    """A zone: a sector of the sphere (yaw_deg, optionally pitch_deg) or a polygon on the floor (polygon_m). A person is in
    a sector by the direction of their feet (the box's bottom centre) and in a polygon by where they stand."""

    name: str = Field(
        description="The zone's name: letters, digits, '_' and '-' only (it is part of MQTT topics), unique among zones and tripwires."
    )
    yaw_deg: tuple[float, float] | None = Field(
        None,
        description="A sector: [from, to] degrees, clockwise (yaw grows to the right); may wrap past +-180 (e.g. [170, -170]).",
    )
    pitch_deg: tuple[float, float] | None = Field(
        None, description="With yaw_deg: [low, high] degrees, by the feet's direction; default: every pitch."
    )
    polygon_m: list[tuple[float, float]] | None = Field(
        None, description="A floor polygon instead: its corners [x, y] in metres (x forward at yaw 0, y left); needs mount.height_m."
    )
    frame: Literal["world", "camera"] = Field(
        "world", description='"world" (held still in the world while the camera turns) or "camera" (still in the picture).'
    )
    inertia: int = Field(
        3,
        ge=1,
        le=1000,
        description=(
            "Frames a person must be inside (or outside) before they count as entered (or left): a box's jitter on the "
            "edge is not an event."
        ),
    )
    loiter_s: float = Field(
        0.0, ge=0.0, le=86400.0, description="A loiter event once a person has stayed this many seconds inside (0: none)."
    )

    @model_validator(mode="after")
    def _check(self):
        _check_name(self.name)
        if (self.yaw_deg is None) == (self.polygon_m is None):
            raise ValueError(f"zone {self.name!r}: give either yaw_deg (a sector) or polygon_m (a floor polygon)")
        if self.pitch_deg is not None and self.yaw_deg is None:
            raise ValueError(f"zone {self.name!r}: pitch_deg goes with yaw_deg")
        _check_range(self.yaw_deg, -360.0, 360.0, "yaw_deg")
        _check_range(self.pitch_deg, -90.0, 90.0, "pitch_deg")
        if self.pitch_deg is not None and self.pitch_deg[0] >= self.pitch_deg[1]:
            raise ValueError(f"zone {self.name!r}: pitch_deg is [low, high]")
        if self.polygon_m is not None and len(self.polygon_m) < 3:
            raise ValueError(f"zone {self.name!r}: polygon_m needs at least 3 corners")
        return self


class TripwireConfig(_Table):
    """A tripwire: a line people cross, a segment on the floor (from_m -> to_m) or a bearing (yaw_deg, a ray from the
    camera)."""

    name: str = Field(
        description="The tripwire's name: letters, digits, '_' and '-' only (it is part of MQTT topics), unique among zones and tripwires."
    )
    from_m: tuple[float, float] | None = Field(
        None, description="A floor segment's start [x, y], metres (as a zone's polygon_m); needs mount.height_m."
    )
    to_m: tuple[float, float] | None = Field(None, description="The floor segment's end [x, y], metres.")
    yaw_deg: float | None = Field(None, ge=-360.0, le=360.0, description="A bearing instead, degrees: a ray from the camera.")
    frame: Literal["world", "camera"] = Field(
        "world", description='"world" (held still in the world while the camera turns) or "camera" (still in the picture).'
    )
    direction: Literal["both", "left_to_right", "right_to_left"] = Field(
        "both",
        description=(
            'Which crossings count, looking along the line (from from_m to to_m, or outward along the bearing): "both", '
            '"left_to_right" or "right_to_left". On a bearing, left to right is yaw growing.'
        ),
    )
    inertia: int = Field(3, ge=1, le=1000, description="Frames a person must stay on the new side before the crossing counts.")

    @model_validator(mode="after")
    def _check(self):
        _check_name(self.name)
        segment = self.from_m is not None or self.to_m is not None
        if segment == (self.yaw_deg is not None):
            raise ValueError(f"tripwire {self.name!r}: give either from_m and to_m (a floor segment) or yaw_deg (a bearing)")
        if segment and (self.from_m is None or self.to_m is None or self.from_m == self.to_m):
            raise ValueError(f"tripwire {self.name!r}: from_m and to_m are two different points")
        return self


class PrivacySector(_Table):
    """A sector: a piece of the sphere filled solid in every picture that leaves the appliance."""

    yaw_deg: tuple[float, float] = Field(description="[from, to] clockwise, degrees; may wrap past +-180.")
    pitch_deg: tuple[float, float] = Field((-90.0, 90.0), description="[low, high], degrees (default: top to bottom).")
    frame: Literal["world", "camera"] = Field(
        "world",
        description=(
            '"world" (still in the world while the camera turns, placed by the camera\'s orientation: estimated, or pushed '
            'to POST /ego) or "camera" (still in the picture).'
        ),
    )
    ignore: bool = Field(False, description="Also drop the people inside from tracking (the neighbour's window), not only their pixels.")

    @model_validator(mode="after")
    def _check(self):
        _check_range(self.yaw_deg, -360.0, 360.0, "yaw_deg")
        _check_range(self.pitch_deg, -90.0, 90.0, "pitch_deg")
        if self.pitch_deg[0] >= self.pitch_deg[1]:
            raise ValueError("pitch_deg is [low, high]")
        return self


_SECTORS_EXAMPLE = """\
[[privacy.sectors]]   # a neighbour's window, 30 to 75 degrees right of the heading at start
yaw_deg = [30.0, 75.0]
pitch_deg = [-10.0, 45.0]
[[privacy.sectors]]   # the robot's own body: behind and below the camera, across the seam
yaw_deg = [150.0, -150.0]
pitch_deg = [-90.0, -45.0]
frame = "camera"
ignore = true
"""


class PrivacyConfig(_Table):
    """Masks burnt into every picture that leaves the appliance (/snapshot.jpg, raw too, the views, the thumbnails, both
    MJPEG streams and the command line's drawn outputs): pieces of the sphere filled solid with color, and optionally every
    tracked person pixelated. The tracks themselves are still published (a sector's ignore = true drops them too)."""

    sectors: list[PrivacySector] = Field(
        [],
        description="Pieces of the sphere filled solid with color, each a [[privacy.sectors]] table after the keys of [privacy].",
        json_schema_extra={TOML_EXAMPLE: _SECTORS_EXAMPLE},
    )
    blur_people: bool = Field(False, description="Pixelate every tracked person's box in every picture as well.")
    margin_deg: float = Field(
        2.0,
        ge=0.0,
        le=45.0,
        description="World sectors are widened by this margin plus how unsure the camera's heading is, degrees.",
    )
    max_uncertainty_deg: float = Field(
        15.0,
        gt=0.0,
        le=180.0,
        description=(
            "When the camera's heading is more unsure than this (degrees), the whole picture is filled rather than risk showing a sector."
        ),
    )
    color: tuple[Annotated[int, Field(ge=0, le=255)], Annotated[int, Field(ge=0, le=255)], Annotated[int, Field(ge=0, le=255)]] = Field(
        (0, 0, 0), description="The colour the sectors are filled with, [blue, green, red] (0-255)."
    )


class ServerConfig(_Table):
    """The HTTP API: the dashboard, the REST endpoints and the WebSocket."""

    host: str = Field("127.0.0.1", description='The address served: loopback only by default; "0.0.0.0" serves the network.')
    port: int = Field(8080, ge=0, le=65535, description="The TCP port served.")
    token: str = Field(
        "",
        description=(
            'When a token is set, every data endpoint needs "Authorization: Bearer <token>" (or ?token=; the dashboard page '
            "and its scripts stay public). Keep it out of this file: token_file (a file readable by the service only), a "
            'systemd credential named "token" (LoadCredential=, read from $CREDENTIALS_DIRECTORY/token), or '
            "$APPLIANCE_TOKEN; the first found wins, `token` last."
        ),
    )
    token_file: str = Field("", description="A file with the token in it, readable by the service only (see token).")
    allowed_hosts: list[str] = Field(
        [],
        description=(
            'Host names answered besides the loopback names and `host` (a guard against DNS rebinding); ["*"] answers to '
            "any name (a camera on a LAN reached by several names)."
        ),
    )
    allowed_origins: list[str] = Field(
        [],
        description=(
            'Web origins ("http://host:port") whose pages may open the WebSocket and send requests that change state '
            "(POST /ego), besides the API's own."
        ),
    )
    docs: bool = Field(
        False,
        description=(
            "/docs and /redoc (the OpenAPI pages) load their scripts from a public CDN: off by default (/openapi.json always works)."
        ),
    )
    ws_queue: int = Field(
        8, ge=1, le=1000, description="Updates queued per WebSocket client; a client that falls further behind loses the oldest."
    )
    ws_compression: bool = Field(
        False,
        description=(
            "Offer permessage-deflate on the WebSockets. Each client's stream is compressed on its own (the compressor "
            "keeps a context per connection), so every update is compressed once per client: on for clients behind a "
            "slow link, off by default."
        ),
    )
    snapshot_quality: int = Field(80, ge=10, le=100, description="JPEG quality of /snapshot.jpg.")
    limit_concurrency: int = Field(256, ge=8, le=65536, description="Connections served at once (more get 503).")
    keep_alive_s: float = Field(5.0, gt=0.0, le=300.0, description="How long an idle keep-alive connection is kept, seconds.")
    max_header_bytes: int = Field(
        16384,
        ge=1024,
        le=1048576,
        description="A request's headers: at most this many bytes, or the connection is closed (huge headers cost memory).",
    )
    header_timeout_s: float = Field(
        10.0,
        gt=0.0,
        le=300.0,
        description=(
            "A request's headers must be complete within this many seconds, or the connection is closed (trickled "
            "headers, slowloris, cost sockets)."
        ),
    )
    body_timeout_s: float = Field(
        10.0,
        gt=0.0,
        le=300.0,
        description=(
            "A request's body must have arrived within this many seconds of its headers, or the connection is closed "
            "(a half-sent body holds a connection slot)."
        ),
    )
    max_body_bytes: int = Field(
        65536,
        ge=1024,
        le=64 * 1048576,
        description=(
            "A request's body: at most this many bytes. A larger Content-Length is answered 413 before anything is read; "
            "a chunked body is cut at the cap with 413."
        ),
    )


class ViewsConfig(_Table):
    """Virtual cameras: perspective views of the sphere, GET /view.jpg?yaw=&pitch=&fov=&w=&h= and /tracks/{id}/view.jpg,
    and the MJPEG streams /stream.mjpeg (the annotated panorama) and /tracks/{id}/stream.mjpeg (a follow view)."""

    max_streams: int = Field(
        4, ge=0, le=64, description="Streams open at once (more get 503): each costs a render and a JPEG per frame it sends."
    )
    stream_fps: float = Field(10.0, gt=0.0, le=60.0, description="The frames per second each stream is sent.")
    max_width: int = Field(1920, ge=16, le=4096, description="The widest view asked for, pixels (a wider one is a 422).")
    max_height: int = Field(1080, ge=16, le=4096, description="The tallest view asked for, pixels (a taller one is a 422).")
    jpeg_quality: int = Field(80, ge=10, le=100, description="JPEG quality of the views and the streams.")
    hold_s: float = Field(
        2.0,
        ge=0.0,
        le=60.0,
        description="A follow view holds the last bearing this many seconds after its person is lost, and says so.",
    )
    render_workers: int = Field(
        2,
        ge=1,
        le=16,
        description=(
            "Every picture (views, thumbnails, /snapshot.jpg, stream frames) is made on this many threads; the same "
            "picture of the same frame is made once, however many ask for it."
        ),
    )
    render_queue: int = Field(
        8,
        ge=0,
        le=256,
        description="At most this many more pictures wait for a thread; the rest are answered 503 with Retry-After.",
    )
    render_nice: int = Field(
        10,
        ge=0,
        le=19,
        description="The niceness of the picture threads: below the processing loop's pipeline.nice, so that views never starve it.",
    )


class MavlinkConfig(_Table):
    """A flight controller's attitude over MAVLink (off by default): ATTITUDE and ATTITUDE_QUATERNION are read, their
    time_boot_ms mapped to the frame clock (the offset estimated from arrival times), and the attitude slerped at each
    frame's capture time is the camera's orientation (yaw 0 = north), ahead of a heading pushed to POST /ego and of the
    image estimate. The frames are turned upright by [mount] first, so the vehicle's attitude is the panorama's. When
    the stream goes stale the image estimate takes over; /stats (mavlink_*) and /health (attitude) say so. Only the
    vehicle's attitude is taken (system_id, component_id; with signing_key_file, only signed messages); one refused, or
    not a finite rotation, is counted in /stats (mavlink_refused)."""

    enabled: bool = Field(False, description="Listen for the flight controller's attitude.")
    url: str = Field(
        "udpin:127.0.0.1:14550",
        description=(
            "A pymavlink connection string. The default listens on loopback only, where a router on this computer "
            "(mavlink-router, MAVProxy's \"--out udp:127.0.0.1:14550\") forwards the vehicle's messages; "
            '"udpin:0.0.0.0:14550" listens on every interface (a LAN: set signing_key_file too), "udpout:HOST:PORT", '
            '"tcp:HOST:PORT", or a serial port with its baud rate, "/dev/ttyACM0,57600".'
        ),
    )
    source_system: int = Field(
        1,
        ge=1,
        le=255,
        description="The MAVLink system id of the appliance's heartbeat (once a second; the vehicle's, for a companion computer).",
    )
    source_component: int = Field(
        191, ge=0, le=255, description="The MAVLink component id of the appliance's heartbeat (191: an onboard computer)."
    )
    system_id: int = Field(
        1,
        ge=1,
        le=255,
        description=(
            "Take the attitude of this MAVLink system only, the vehicle's (1 unless its autopilot's SYSID_THISMAV or "
            "MAV_SYS_ID says otherwise); another's is refused and counted (mavlink_refused). Formerly target_system, which "
            "still loads, with a warning; its 0 (any system) loads as 1."
        ),
    )
    component_id: int = Field(
        1,
        ge=0,
        le=255,
        description="And of this component of it only (1: the autopilot, MAV_COMP_ID_AUTOPILOT1; 0: any of its components).",
    )
    signing_key_file: str = Field(
        "",
        description=(
            "MAVLink 2 signing: a file, readable by the service only, with the key the vehicle signs with: 64 hex digits "
            '(the 32 bytes), or else a passphrase whose SHA-256 is the key (as MAVProxy\'s "signing setup PASSPHRASE" '
            "makes it). With a key, a message unsigned or badly signed is refused and counted, and the heartbeat is signed. "
            "Empty: the systemd credential mavlink_key ($CREDENTIALS_DIRECTORY/mavlink_key) when there is one, else no "
            "signing, and whoever reaches url can send an attitude."
        ),
    )
    max_age_s: float = Field(
        0.5,
        gt=0.0,
        le=10.0,
        description="The stream is stale when its last attitude arrived longer ago than this, seconds: the image estimate takes over.",
    )
    max_extrapolation_s: float = Field(
        0.1,
        ge=0.0,
        le=2.0,
        description=(
            "A frame captured after the newest attitude (or before the oldest kept) gets one extrapolated at the last rate up to "
            "this many seconds; further out none (the next source is used)."
        ),
    )
    clock_window_s: float = Field(
        10.0,
        ge=1.0,
        le=600.0,
        description="The clock offset is the lower envelope of (arrival - time_boot_ms) over this many seconds (it follows drift).",
    )
    reconnect_initial_s: float = Field(
        1.0, gt=0.0, le=60.0, description="After a failed open or a lost port, the first wait before trying again, seconds."
    )
    reconnect_max_s: float = Field(30.0, gt=0.0, le=600.0, description="The longest wait between tries (it doubles up to this).")

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data):
        """target_system is now system_id: the old name still works, with a warning; its 0 (any system) is not offered
        any more, since any sender on the link could then turn the camera, and loads as the autopilot's 1."""
        if isinstance(data, dict) and "target_system" in data:
            if "system_id" in data:
                raise ValueError("target_system is the old name of system_id: give only system_id")
            old = data["target_system"]
            data = {k: v for k, v in data.items() if k != "target_system"}
            if old == 0:
                log.warning(
                    "config: mavlink.target_system is deprecated, it is now mavlink.system_id; its 0 (any system) is no "
                    "longer taken: mavlink.system_id = 1 (the autopilot) is used, give another if the vehicle has one"
                )
            else:
                log.warning("config: mavlink.target_system is deprecated, it is now mavlink.system_id")
                data["system_id"] = old
        return data

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str) -> str:
        return check_mavlink_url(url)


class Ros2Config(_Table):
    """ROS 2 over DDS (off by default): Eclipse Cyclone DDS, ROS 2's own middleware, publishes the tracks
    (``appliance_msgs/msg/PersonTrackArray``), the masked panorama (``sensor_msgs/msg/CompressedImage``) and the camera's
    orientation (``geometry_msgs/msg/QuaternionStamped``) under ROS 2's topic and type names, with mount.height_m the
    people on the floor (``people_msgs/msg/People``, as a social costmap layer reads them), the camera's pose on /tf and
    optionally ``vision_msgs/msg/Detection3DArray``, and takes the robot's orientation from ``nav_msgs/msg/Odometry`` or
    ``sensor_msgs/msg/Imu`` as the pushed heading. No ROS installation is needed. DDS has no authentication of its own,
    so by default it runs on the loopback interface only (network); /stats (ros2_*) counts what was sent."""

    enabled: bool = Field(False, description="Publish over DDS (and subscribe to heading_topic).")
    domain_id: int = Field(0, ge=0, le=232, description="The DDS domain: ROS 2's ROS_DOMAIN_ID.")
    namespace: str = Field(
        "/appliance",
        description='The topics\' namespace: "/appliance" gives /appliance/tracks, /appliance/image/compressed, /appliance/camera_orientation.',
    )
    frame_id: str = Field("appliance_camera", description="The header.frame_id of what is published: the camera's frame (REP-103 axes).")
    world_frame_id: str = Field(
        "appliance_world", description="The frame_id of the world the camera's orientation is given in; /tf's parent of frame_id."
    )
    odom_frame: str = Field(
        "",
        description=(
            'The robot\'s odometry frame, e.g. "odom": /tf then places frame_id in it from the latest Odometry on heading_topic '
            "(which must carry nav_msgs/msg/Odometry) instead of in world_frame_id; empty: world_frame_id."
        ),
    )
    people_frame: str = Field(
        "",
        description="The header.frame_id of people_topic and detections_topic (their positions); empty: odom_frame, else world_frame_id.",
    )
    image_hz: float = Field(
        1.0, ge=0.0, le=30.0, description="Panoramas published per second at most (JPEG of the privacy-masked picture); 0: none."
    )
    image_quality: int = Field(80, ge=1, le=100, description="The published panorama's JPEG quality.")
    people_topic: str = Field(
        "/people",
        description=(
            "people_msgs/msg/People of the people on the floor (needs mount.height_m), best effort, as "
            "nav2_social_costmap_plugin subscribes; a name without a leading / is taken from the root; empty: none."
        ),
    )
    tf_topic: str = Field(
        "/tf", description="tf2_msgs/msg/TFMessage of the camera's pose (frame_id in world_frame_id or odom_frame); empty: none."
    )
    detections_topic: str = Field(
        "", description="vision_msgs/msg/Detection3DArray of the people on the floor (needs mount.height_m); empty: none."
    )
    queue: int = Field(
        32, ge=1, le=1024, description="Updates waiting for the publisher thread; beyond it the oldest is dropped and counted."
    )
    heading_topic: str = Field(
        "", description='The robot\'s orientation to follow, e.g. "/odom" (a name without a leading / is taken from the root); empty: none.'
    )
    heading_type: Literal["odometry", "imu"] = Field(
        "odometry",
        description="What heading_topic carries: nav_msgs/msg/Odometry (orientation and position) or sensor_msgs/msg/Imu (orientation).",
    )
    network: Literal["loopback", "lan"] = Field(
        "loopback",
        description=(
            'Where DDS is reachable: "loopback" (this computer only: a ROS 2 node or bridge here, on loopback as well, '
            'relays to the robot) or "lan" (Cyclone DDS\'s own choice of interface: any participant on the network '
            "reads the tracks and pictures and can push a heading, with no authentication). Not used when dds_config or "
            "the CYCLONEDDS_URI environment variable gives a Cyclone DDS configuration."
        ),
    )
    dds_config: str = Field(
        "",
        description=(
            "A Cyclone DDS configuration file (XML) of your own, e.g. with interfaces, peers or DDS Security "
            '(SROS 2); it is used instead of network and of CYCLONEDDS_URI. "": none.'
        ),
    )

    @field_validator("namespace", "heading_topic", "people_topic", "tf_topic", "detections_topic")
    @classmethod
    def _check_topic(cls, name: str) -> str:
        return check_ros2_name(name)

    @field_validator("frame_id", "world_frame_id", "odom_frame", "people_frame")
    @classmethod
    def _check_frame(cls, name: str) -> str:
        name = name.strip()
        # tf2 refuses a frame id with a leading /
        if name.startswith("/") or any(c.isspace() for c in name):
            raise ValueError(f"{name!r}: a tf2 frame id has no leading / and no spaces, e.g. odom or appliance_camera")
        return name

    @model_validator(mode="after")
    def _check_frames(self) -> Ros2Config:
        if not self.frame_id or not self.world_frame_id:
            raise ValueError("frame_id and world_frame_id need a name (the camera's frame and the world's)")
        if self.odom_frame and (not self.heading_topic or self.heading_type != "odometry"):
            raise ValueError("odom_frame places the camera from the robot's Odometry: it needs heading_topic with heading_type odometry")
        if self.frame_id in (self.world_frame_id, self.odom_frame):
            raise ValueError(f"frame_id {self.frame_id!r} must differ from world_frame_id and odom_frame (/tf's parent)")
        return self


def check_ros2_name(name: str) -> str:
    """``name`` if it is a ROS 2 topic name or namespace (letters, digits, _ and /, no empty level); a ValueError else."""
    name = name.strip()
    if not name:
        return name
    body = name.strip("/")
    if not body or any(not part or not (part[0].isalpha() or part[0] == "_") for part in body.split("/")):
        raise ValueError(f"{name!r}: expected a ROS 2 name such as /appliance or /odom (levels start with a letter or _)")
    if any(not (c.isalnum() or c in "_/") for c in body) or not body.isascii():
        raise ValueError(f"{name!r}: a ROS 2 name holds letters, digits, _ and / only")
    return "/" + body


_MAVLINK_NETWORK = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")


def check_mavlink_url(url: str) -> str:
    """``url`` if it is a pymavlink connection string the listener opens; a ValueError that says why otherwise."""
    url = url.strip()
    for prefix in _MAVLINK_NETWORK:
        if url.startswith(prefix):
            host, sep, port = url[len(prefix) :].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"url {url!r}: expected {prefix}HOST:PORT with a port 1-65535")
            return url
    device, sep, baud = url.partition(",")
    if device.startswith("/dev/") or device.upper().startswith("COM"):
        if sep and not baud.isdigit():
            raise ValueError(f"url {url!r}: expected DEVICE,BAUD with a number, e.g. /dev/ttyACM0,57600")
        return url
    raise ValueError(
        f"url {url!r}: not a MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device (/dev/ttyACM0,57600)"
    )


class MqttConfig(_Table):
    """Publishing to an MQTT broker (off by default). Topics: <topic_prefix>/<device>/tracks (every update, the /tracks
    JSON, tracks_qos), events (every track event: new, lost, crossed_seam, zone_enter, zone_leave, loiter, tripwire, each once, with an event_id; events_qos), stats (every stats_s
    seconds), occupancy (the number of people, retained, on change) and available ("online"; "offline" retained, also as
    the last will); and Home Assistant discovery. Publishing never waits on the broker: while it is away the loop goes on,
    events are kept (at most max_pending_events, the oldest dropped and counted) and sent after reconnecting."""

    enabled: bool = Field(False, description="Publish to the broker.")
    host: str = Field("127.0.0.1", min_length=1, description="The broker's host name or address.")
    port: int = Field(1883, ge=1, le=65535, description="The broker's port.")
    protocol: Literal["5", "3.1.1"] = Field("5", description='The MQTT version: "5" or "3.1.1".')
    client_id: str = Field("", description='The client id at the broker; "" = "appliance-<device>".')
    topic_prefix: str = Field(
        "appliance", pattern=r"^[^#+]+$", description="The first level of every topic, <topic_prefix>/<device>/... (no # or +)."
    )
    device: str = Field(
        "",
        pattern=r"^[A-Za-z0-9_-]*$",
        description="The second level of every topic (letters, digits, '_' and '-'); \"\" = this host's name.",
    )
    username: str = Field("", description='The user name at the broker; "" = none.')
    password: str = Field(
        "", description="The password, better in password_file (readable by the service only) or $APPLIANCE_MQTT_PASSWORD than here."
    )
    password_file: str = Field("", description="A file with the password in it, readable by the service only.")
    tls: bool = Field(False, description="Connect with TLS, with the broker's CA (ca_file) and an optional client certificate.")
    ca_file: str = Field("", description="TLS: the broker's CA; \"\" = the system's.")
    cert_file: str = Field("", description="TLS: an optional client certificate, with its key in key_file.")
    key_file: str = Field("", description="TLS: the client certificate's key (with cert_file).")
    tracks_qos: int = Field(0, ge=0, le=2, description="The QoS of the tracks messages.")
    events_qos: int = Field(1, ge=0, le=2, description="The QoS of the events messages.")
    tracks_max_hz: float = Field(0.0, ge=0.0, le=240.0, description="Tracks at most this many times per second (0: every update).")
    stats_s: float = Field(5.0, gt=0.0, le=3600.0, description="Stats every this many seconds.")
    keepalive_s: int = Field(30, ge=5, le=3600, description="The MQTT keep-alive interval, seconds.")
    reconnect_min_s: float = Field(1.0, gt=0.0, le=600.0, description="Reconnect after this many seconds, doubling up to reconnect_max_s.")
    reconnect_max_s: float = Field(60.0, gt=0.0, le=3600.0, description="The longest wait between two reconnection attempts, seconds.")
    max_pending_events: int = Field(
        10000,
        ge=1,
        le=1_000_000,
        description="Events kept while the broker is away; beyond this the oldest are dropped and counted.",
    )
    homeassistant: bool = Field(
        True,
        description=(
            "Home Assistant MQTT discovery (retained): a sensor with the number of people, an occupancy binary sensor, both "
            "unavailable while the appliance is offline."
        ),
    )
    discovery_prefix: str = Field(
        "homeassistant", pattern=r"^[^#+]+$", description="The topic root of Home Assistant's discovery (no # or +)."
    )

    @model_validator(mode="after")
    def _check(self):
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        if (self.cert_file == "") != (self.key_file == ""):
            raise ValueError("cert_file and key_file go together (a client certificate and its key)")
        if (self.ca_file or self.cert_file) and not self.tls:
            raise ValueError("ca_file / cert_file are for TLS: set tls = true")
        return self


class HistoryConfig(_Table):
    """The track history in SQLite, kept across restarts: one row per track (first and last seen, seam crossings, the
    bearings covered) and one per event, for GET /events, /history/tracks and `appliance history`."""

    path: str = Field(
        "",
        description='The database file; "" = no history; as a systemd service, "/var/lib/appliance/history.db" (its StateDirectory).',
    )
    retention_days: float = Field(30.0, gt=0.0, le=3650.0, description="Rows older than this many days are removed.")
    max_mb: float = Field(
        512.0, ge=1.0, le=1_000_000.0, description="While the file is larger than this (megabytes), the oldest rows are removed."
    )
    batch_s: float = Field(
        1.0,
        ge=0.01,
        le=60.0,
        description="Rows are written in one transaction this often, seconds: a power cut or SIGKILL loses at most one batch.",
    )


class FoxgloveConfig(_Table):
    """The Foxglove WebSocket protocol (foxglove-sdk), for Foxglove's app: the panorama (JPEG) with the boxes, the
    people around the camera as a 3-D scene, the tracks and the stats (docs/deploy.md, "Foxglove and MCAP")."""

    enabled: bool = Field(False, description="Serve the Foxglove WebSocket protocol.")
    host: str = Field(
        "127.0.0.1",
        description=(
            'The address it listens on: loopback only by default; "0.0.0.0" serves the network. Each client\'s handshake '
            "is checked as the API's WebSocket is: server.allowed_origins (and server.allowed_hosts) and server.token."
        ),
    )
    port: int = Field(8765, ge=1, le=65535, description="Its TCP port (Foxglove's default is 8765).")
    image_hz: float = Field(5.0, ge=0.0, le=120.0, description="Panoramas sent per second of frame time (0: every frame).")
    jpeg_quality: int = Field(80, ge=1, le=100, description="JPEG quality of the panoramas sent.")
    max_clients: int = Field(8, ge=1, le=1000, description="Clients connected at once; one more is refused (HTTP 503).")
    message_backlog: int = Field(
        256,
        ge=16,
        le=100_000,
        description=(
            "Messages queued per client (the SDK's message_backlog_size; about 125 a second with every channel "
            "subscribed): a client that falls further behind loses the oldest."
        ),
    )


class RecordConfig(_Table):
    """The daemon's MCAP recording: the same channels as [foxglove], written to a file (`appliance record` does it
    offline); `--source run.mcap` replays one through the pipeline."""

    path: str = Field("", description='The MCAP file to write; "" = no recording. An existing file is kept as NAME.1.mcap (record.keep).')
    image_hz: float = Field(5.0, ge=0.0, le=120.0, description="Panoramas recorded per second of frame time (0: every frame).")
    image_format: Literal["jpeg", "png"] = Field(
        "jpeg",
        description=(
            'How the panoramas are compressed: "jpeg" (small; its pixels differ a little, so where a replay detects '
            "again (--redetect, or without record.detections) a box near detector.score_threshold may come and go) or "
            '"png" (lossless: a replay that detects again gives the same tracks; about 5x larger than JPEG 90).'
        ),
    )
    jpeg_quality: int = Field(90, ge=1, le=100, description="JPEG quality of the panoramas recorded.")
    detections: bool = Field(
        True,
        description=(
            "Record, for every processed frame, what the tracker was given (the detections, their re-id embeddings, "
            "the camera's rotation) on /appliance/detections, so that `appliance track --source run.mcap` replays the "
            "live run's tracks exactly, whatever image_format and image_hz (--redetect: detect on the pictures instead). "
            "`appliance record` and the daemon's [record] write it. "
            "About 2.5 MB a minute more on the meeting clip at 30 fps, 6 % on top of its 5 Hz JPEG 90 pictures (docs/benchmarks.md)."
        ),
    )
    max_mb: float = Field(
        1024.0,
        ge=1.0,
        le=1_000_000.0,
        description=(
            "A file is closed, complete, when it reaches this many megabytes: the next one starts (record.keep > 0) or "
            "the recording stops (record.keep = 0)."
        ),
    )
    keep: int = Field(
        4,
        ge=0,
        le=1000,
        description=(
            "Earlier recordings kept beside path: at start-up and when the file reaches max_mb it is moved to NAME.1.mcap "
            "(NAME.1 to NAME.2, and so on; the one beyond keep is deleted), so a restart never overwrites a recording and "
            "the disk holds at most (keep + 1) x max_mb. 0: an existing file is replaced and the recording stops at max_mb."
        ),
    )


_ZONES_EXAMPLE = """\
[[zones]]
name = "door"
yaw_deg = [170.0, -170.0]
inertia = 3            # frames inside (outside) before someone counts as entered (left)
loiter_s = 30.0        # a loiter event after 30 s inside (0: none)
[[zones]]
name = "desk"
polygon_m = [[1.0, -1.0], [3.0, -1.0], [3.0, 1.0], [1.0, 1.0]]
frame = "camera"
"""

_TRIPWIRES_EXAMPLE = """\
[[tripwires]]
name = "gate"
yaw_deg = 90.0
direction = "both"
"""


class ApplianceConfig(_Table):
    """Every value the pipeline uses, section by section; unknown keys, wrong types and out-of-range values are rejected
    at start-up with the key's name."""

    models_dir: str | None = Field(
        None,
        description="Folder with the ONNX model files. Unset: $APPLIANCE_MODELS, then ../shared/models.",
        json_schema_extra={TOML_EXAMPLE: 'models_dir = "/var/lib/appliance/models"\n'},
    )
    source: SourceConfig = SourceConfig()
    stitch: StitchConfig = StitchConfig()
    mount: MountConfig = MountConfig()
    ego: EgoConfig = EgoConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    ros2: Ros2Config = Ros2Config()
    pipeline: PipelineConfig = PipelineConfig()
    server: ServerConfig = ServerConfig()
    views: ViewsConfig = ViewsConfig()
    privacy: PrivacyConfig = PrivacyConfig()
    mqtt: MqttConfig = MqttConfig()
    history: HistoryConfig = HistoryConfig()
    foxglove: FoxgloveConfig = FoxgloveConfig()
    record: RecordConfig = RecordConfig()
    detection: DetectionConfig = DetectionConfig()
    detector: DetectorConfig = DetectorConfig()
    tracker: TrackerConfig = TrackerConfig()
    reid: ReidConfig = ReidConfig()
    ground: GroundConfig = GroundConfig()
    zones: list[ZoneConfig] = Field(
        [],
        description='Zones (docs/deploy.md, "Places"): each [[zones]] table goes at the end of this file.',
        json_schema_extra={TOML_EXAMPLE: _ZONES_EXAMPLE},
    )
    tripwires: list[TripwireConfig] = Field(
        [],
        description='Tripwires (docs/deploy.md, "Places"): each [[tripwires]] table goes at the end of this file.',
        json_schema_extra={TOML_EXAMPLE: _TRIPWIRES_EXAMPLE},
    )

    @model_validator(mode="after")
    def _check_places(self):
        names = [z.name for z in self.zones] + [t.name for t in self.tripwires]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"zone and tripwire names must be unique: {', '.join(dup)}")
        needs_height = [z.name for z in self.zones if z.polygon_m is not None]
        needs_height += [t.name for t in self.tripwires if t.from_m is not None]
        if needs_height and not self.mount.height_m:
            raise ValueError(f"floor zones and tripwires ({', '.join(needs_height)}) need mount.height_m (the lens centre above the floor)")
        return self


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{key}: {msg}")
    return f"invalid {source}:\n  " + "\n  ".join(lines)


def validate_model(model: type[ModelT], data: dict, source: str) -> ModelT:
    """``model`` validated from ``data``; errors become one ConfigError that names each key."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_toml_model(model: type[ModelT], path: Path, what: str) -> ModelT:
    """Read a TOML file into ``model``: an unreadable, non-UTF-8, malformed or invalid file is one clear ConfigError."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path} is not UTF-8 text (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from None
    return validate_model(model, data, f"{what} {path}")


def parse_config(data: dict, source: str = "<dict>") -> ApplianceConfig:
    return validate_model(ApplianceConfig, data, f"config {source}")


def load_config(path: str | os.PathLike | None = None) -> ApplianceConfig:
    """Load and validate a TOML file; ``None``: ``$APPLIANCE_CONFIG``, else the shipped default if present."""
    if path is None:
        path = os.environ.get("APPLIANCE_CONFIG") or None
    if path is None:
        default = default_config_path()
        if not default.is_file():
            return ApplianceConfig()
        path = default
    return load_toml_model(ApplianceConfig, Path(path), "config")


def with_overrides(cfg: ApplianceConfig, **sections: dict) -> ApplianceConfig:
    """A copy of ``cfg`` with some keys of some sections replaced, validated again."""
    data = cfg.model_dump()
    for name, values in sections.items():
        if isinstance(data.get(name), dict):
            data[name].update(values)
        else:
            data[name] = values
    return parse_config(data, "(overrides)")
