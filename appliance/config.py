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

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .errors import ConfigError
from .resources import default_config_path

# The standard library reads TOML from 3.11; Ubuntu 22.04 (ROS 2 Humble, JetPack 6) has 3.10 and tomli, its origin.
if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

ModelT = TypeVar("ModelT", bound=BaseModel)
log = logging.getLogger(__name__)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


#: detection keys renamed, old name -> new: a file with the old one still loads, with a warning
RENAMED_DETECTION_KEYS = {"sections_per_call": "tiles_per_call"}


class ViewAim(NamedTuple):
    """Where one perspective view looks, degrees: its axis (yaw, pitch), its roll about it and its field of view."""

    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    fov_deg: float


class DetectionConfig(_Section):
    """The paper's crop / resize / sections scheme (Section III-A)."""

    mode: Literal["proposed", "baseline"] = "proposed"
    band_pitch_top: float = Field(40.0, gt=-90.0, le=90.0)
    band_pitch_bottom: float = Field(-40.0, ge=-90.0, lt=90.0)
    resize_width: int = Field(2880, ge=32, le=16384)
    resize_height: int = Field(720, ge=32, le=8192)
    sections: int = Field(6, ge=1, le=64)
    section_width: int = Field(960, ge=32, le=16384)
    section_stride: int = Field(480, ge=1, le=16384)
    keep_fraction: float = Field(0.5, gt=0.0, le=1.0)
    merge_iou: float = Field(0.5, gt=0.0, le=1.0)
    parallel: Literal["auto", "batch", "threads", "sequential"] = "auto"
    # Tiles one detector call takes (0: all): a tile is one picture the detector is given, a section of the
    # band or one of coverage's perspective views. Fewer: the detector's time goes first to the tiles with
    # people (vision.schedule), and every tile is still detected at least every scan_period_s (sooner when
    # the calls are fast enough), those with tracks every track_period_s where they fit. (Formerly
    # sections_per_call, which still loads, with a warning.)
    tiles_per_call: int = Field(0, ge=0, le=64)
    scan_period_s: float = Field(0.5, gt=0.0, le=60.0)
    track_period_s: float = Field(0.2, gt=0.0, le=60.0)
    # Where people are looked for: "band" (the sections above), "below" (also a ring of perspective
    # views looking down and one of the nadir: drones, masts, ceilings), "sphere" (also the mirror ring
    # looking up and the zenith). The rings: `views` views at view_pitch_deg (below; its negative above),
    # view_fov_deg wide, view_size pixels square; the poles' views pole_fov_deg wide. Seen from above people
    # lie radially around the nadir, and the model finds them only within about 25 degrees of upright
    # (tools/pole_rotation_check.py), so each pole is looked at in pole_rotations views turned in equal
    # steps, each keeping the people who stand upright in it (1: one view, for cameras nobody passes under).
    coverage: Literal["band", "below", "sphere"] = "band"
    views: int = Field(8, ge=3, le=32)
    view_pitch_deg: float = Field(-40.0, ge=-80.0, le=-10.0)
    view_fov_deg: float = Field(70.0, ge=20.0, le=120.0)
    pole_fov_deg: float = Field(90.0, ge=20.0, le=150.0)
    pole_rotations: int = Field(6, ge=1, le=12)
    view_size: int = Field(416, ge=64, le=1280, multiple_of=32)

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


class DetectorConfig(_Section):
    """The person detector behind the sections."""

    backend: Literal["auto", "yolox", "ultralytics", "motion"] = "auto"
    model: str = "yolox_nano_416.onnx"
    input_width: int = Field(416, ge=32, le=4096, multiple_of=32)
    input_height: int = Field(320, ge=32, le=4096, multiple_of=32)
    person_class: int = Field(0, ge=0)
    score_threshold: float = Field(0.3, ge=0.0, le=1.0)
    nms_iou: float = Field(0.45, gt=0.0, le=1.0)
    threads: int = Field(0, ge=0, le=256)
    min_box_height: float = Field(8.0, ge=0.0)
    # Where inference runs: onnxruntime's CPU provider, its OpenVINO execution provider (Intel CPUs and
    # GPUs; the onnxruntime-ep-openvino plugin), CUDA or TensorRT where installed; "auto" takes the
    # first available of tensorrt, cuda, openvino, cpu. One that is missing logs one line and uses the CPU.
    provider: Literal["cpu", "openvino", "cuda", "tensorrt", "auto"] = "cpu"
    # OpenVINO's inference precision ("auto": the device's default; bf16 where the processor has AMX).
    precision: Literal["auto", "fp32", "bf16", "fp16"] = "auto"


class TrackerConfig(_Section):
    """DeepSORT's parameters (Wojke et al. 2017; the values of its reference application)."""

    cylinder: bool = True
    max_age: int = Field(30, ge=1, le=10000)
    n_init: int = Field(3, ge=1, le=100)
    max_iou_distance: float = Field(0.7, gt=0.0, le=1.0)
    max_cosine_distance: float = Field(0.2, gt=0.0, le=2.0)
    nn_budget: int = Field(100, ge=1, le=10000)
    gate_position_only: bool = False
    std_weight_position: float = Field(1.0 / 20, gt=0.0, le=10.0)
    std_weight_velocity: float = Field(1.0 / 160, gt=0.0, le=10.0)
    reid_skip_unambiguous: bool = True
    reid_refresh_frames: int = Field(10, ge=1, le=10000)
    # Beyond this pitch (degrees, up or down) a track keeps its state in a chart of its own, the sphere turned
    # to put it at the centre, instead of in panorama pixels that stretch without bound toward a pole (90: never).
    chart_beyond_deg: float = Field(50.0, ge=10.0, le=90.0)


class ReidConfig(_Section):
    """The appearance embedder."""

    enabled: bool = True
    model: str = "person-reidentification-retail-0288.onnx"
    sessions: int = Field(0, ge=0, le=64)
    max_crops_per_frame: int = Field(8, ge=0, le=1000)
    # Where the embedder runs: "detector" (wherever detector.provider puts the detector, at its precision)
    # or a provider of its own, as detector.provider; one that is missing logs one line and uses the CPU.
    provider: Literal["detector", "cpu", "openvino", "cuda", "tensorrt", "auto"] = "detector"
    # A box centred beyond this pitch (degrees, up or down) is cropped from a perspective view fitted to
    # it rather than from the panorama, which stretches people sideways there (90: never).
    perspective_beyond_deg: float = Field(45.0, ge=0.0, le=90.0)


class SourceConfig(_Section):
    """Where frames come from."""

    # "auto": $APPLIANCE_MEDIA or the shared meeting clip if present, else the built-in synthetic scene;
    # a video file or image folder; "synthetic".
    uri: str = "auto"
    paced: bool = True
    loop: bool = True
    # A backoff too small to sleep on spins the CPU and floods the log: at least 10 ms.
    reconnect_initial_s: float = Field(0.5, ge=0.01, le=60.0)
    reconnect_max_s: float = Field(10.0, ge=0.01, le=600.0)

    @model_validator(mode="after")
    def _check_backoff(self):
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError(f"reconnect_max_s ({self.reconnect_max_s}) must not be below reconnect_initial_s ({self.reconnect_initial_s})")
        return self


class StitchConfig(_Section):
    """Dual-fisheye cameras: the profile (a shipped name, see `appliance cameras`, or a .toml path) and the equirect size."""

    profile: str = ""
    equirect_size: str = Field("", pattern=r"^(\d+x\d+)?$")
    blend: bool = True
    # Move each seam, within the lenses' overlap, away from the people being tracked.
    place_seams: bool = True
    # How often the daemon measures the seams' agreement (seconds; 0: never), and the misalignment at
    # both seams (degrees) that marks the camera as knocked out of calibration in /health.
    seam_check_s: float = Field(60.0, ge=0.0, le=86400.0)
    seam_alarm_deg: float = Field(1.5, gt=0.0, le=45.0)
    # When both seams are misaligned, recalibrate in the background from recalibrate_frames live frames
    # (a second apart; as `appliance calibrate` does, on the seams' low-priority thread) and stitch with the
    # result when its seams agree within the alarm; it is also written to calibrated_profile (a .toml path)
    # when one is given, so that a restart can start from it. A fit that does not help waits 10 checks.
    recalibrate: bool = False
    recalibrate_frames: int = Field(3, ge=1, le=30)
    calibrated_profile: str = Field("", pattern=r"^$|\.toml$")


class PipelineConfig(_Section):
    """The real-time loop."""

    # At most this many frames per second; 0: every frame the camera gives.
    target_fps: float = Field(0.0, ge=0.0, le=240.0)
    # "async": every frame is tracked (camera rotation, Kalman prediction, publication) and the
    # detector and re-id run on a worker of their own on the newest frame they can take; each result
    # is applied to the tracks as they were at its frame and carried forward (a delayed measurement).
    # "inline": the loop detects itself, every k-th frame when detection does not fit the budget.
    detection: Literal["async", "inline"] = "async"
    max_detect_interval: int = Field(6, ge=1, le=120)
    # async: a result more than this many frames late is dropped (and counted) rather than replayed.
    max_detection_lag: int = Field(90, ge=1, le=10000)
    # A new frame is waited for this long before the loop reports the camera as stalled.
    stall_s: float = Field(2.0, gt=0.0, le=600.0)
    # Niceness of the processing threads: the API answers first, the pipeline takes the rest.
    nice: int = Field(5, ge=0, le=19)


class MountConfig(_Section):
    """How the camera is mounted; frames are turned upright before anything else sees them.

    ``inverted``: hung upside down (under a drone, from a ceiling). yaw/pitch/roll (degrees) add a
    tilt on top, e.g. a mast that leans: the camera's orientation in the robot's frame.
    """

    orientation: Literal["upright", "inverted"] = "upright"
    yaw_deg: float = Field(0.0, ge=-180.0, le=180.0)
    pitch_deg: float = Field(0.0, ge=-90.0, le=90.0)
    roll_deg: float = Field(0.0, ge=-180.0, le=180.0)
    # The lens centre's height above the floor, metres: where each person stands is found from it
    # (``ground`` on each track). 0: unknown, no positions.
    height_m: float = Field(0.0, ge=0.0, le=500.0)

    @property
    def is_upright(self) -> bool:
        return self.orientation == "upright" and self.yaw_deg == self.pitch_deg == self.roll_deg == 0.0


class EgoConfig(_Section):
    """The camera's own rotation between frames (a robot or drone that turns), and tracking through it."""

    # Carry every track through the camera's rotation before association (false: the static-camera baseline).
    enabled: bool = True
    # Estimate the rotation from the images (sparse features on a downscaled panorama, a robust fit).
    estimate: bool = True
    # A heading pushed to POST /ego is used instead of the image estimate while it is at most this old.
    external_max_age_s: float = Field(0.5, gt=0.0, le=60.0)
    # The estimator's grey work image width and corner count: cost against accuracy.
    work_width: int = Field(320, ge=64, le=2048)
    max_features: int = Field(120, ge=20, le=2000)
    # Points beyond this pitch are not used (the panorama stretches them).
    pole_limit_deg: float = Field(65.0, ge=20.0, le=85.0)


class GroundConfig(_Section):
    """Where each person stands on the floor (mount.height_m set): from the feet, or the head where the feet are hidden."""

    # A person's nominal height and its spread (adults), for the distance from the top of the head.
    person_height_m: float = Field(1.7, gt=0.3, le=3.0)
    person_height_std_m: float = Field(0.12, ge=0.01, le=1.0)
    # Half a person's depth: the box's lowest direction is the near edge of the feet, not their middle.
    person_radius_m: float = Field(0.15, ge=0.0, le=1.0)
    # The standard deviation of a box edge's direction, degrees (the detector's noise, after the tracker's smoothing).
    edge_std_deg: float = Field(0.6, gt=0.0, le=10.0)
    # No position beyond this distance (metres): near the horizon a foot point says little.
    max_distance_m: float = Field(30.0, gt=0.0, le=1000.0)
    # The floor filter's process noise: how hard a person may accelerate (m/s^2).
    accel_std: float = Field(2.0, gt=0.0, le=50.0)


def _check_name(name: str) -> str:
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise ValueError(f"name {name!r}: letters, digits, '_' and '-' only (it is part of MQTT topics)")
    return name


def _check_range(r: tuple[float, float] | None, lo: float, hi: float, what: str) -> None:
    if r is not None and not all(lo <= v <= hi for v in r):
        raise ValueError(f"{what} must lie within [{lo:g}, {hi:g}] degrees, got {list(r)}")
    if r is not None and what == "yaw_deg" and r[0] == r[1]:
        raise ValueError(f"yaw_deg [{r[0]:g}, {r[1]:g}] is empty: give [-180, 180] for all round")


class ZoneConfig(_Section):
    """A place: a sector on the sphere (yaw_deg, optionally pitch_deg) or a polygon on the floor (polygon_m).

    A person is in a sector by the direction of their feet (the box's bottom centre) and in a polygon by
    where they stand. ``frame = "world"`` holds the zone still in the world while the camera turns.
    """

    name: str
    # [from, to], clockwise (yaw grows to the right) from `from` to `to`; may wrap past +-180 (e.g. [170, -170]).
    yaw_deg: tuple[float, float] | None = None
    # [low, high]; default: every pitch.
    pitch_deg: tuple[float, float] | None = None
    # Corners [x, y] in metres (x forward at yaw 0, y left); needs mount.height_m.
    polygon_m: list[tuple[float, float]] | None = None
    frame: Literal["world", "camera"] = "world"
    # Frames a person must be in (or out) before they count as entered (or left): a box's jitter on the edge is not an event.
    inertia: int = Field(3, ge=1, le=1000)
    # A loiter event once a person has stayed this long (seconds; 0: none).
    loiter_s: float = Field(0.0, ge=0.0, le=86400.0)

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


class TripwireConfig(_Section):
    """A line people cross: a segment on the floor (from_m -> to_m) or a bearing (yaw_deg, a ray from the camera).

    ``direction``: which crossings count, as seen looking along the line (from from_m to to_m, or outward
    along the bearing): "left_to_right", "right_to_left" or "both". On a bearing, left to right is yaw growing.
    """

    name: str
    from_m: tuple[float, float] | None = None
    to_m: tuple[float, float] | None = None
    yaw_deg: float | None = Field(None, ge=-360.0, le=360.0)
    frame: Literal["world", "camera"] = "world"
    direction: Literal["both", "left_to_right", "right_to_left"] = "both"
    # Frames a person must stay on the new side before the crossing counts.
    inertia: int = Field(3, ge=1, le=1000)

    @model_validator(mode="after")
    def _check(self):
        _check_name(self.name)
        segment = self.from_m is not None or self.to_m is not None
        if segment == (self.yaw_deg is not None):
            raise ValueError(f"tripwire {self.name!r}: give either from_m and to_m (a floor segment) or yaw_deg (a bearing)")
        if segment and (self.from_m is None or self.to_m is None or self.from_m == self.to_m):
            raise ValueError(f"tripwire {self.name!r}: from_m and to_m are two different points")
        return self


class PrivacySector(_Section):
    """A piece of the sphere filled solid in every picture that leaves the appliance."""

    # [from, to] clockwise, may wrap past +-180; pitch_deg [low, high] (default: top to bottom).
    yaw_deg: tuple[float, float]
    pitch_deg: tuple[float, float] = (-90.0, 90.0)
    frame: Literal["world", "camera"] = "world"
    # Also drop the people inside from tracking (the neighbour's window), not only their pixels.
    ignore: bool = False

    @model_validator(mode="after")
    def _check(self):
        _check_range(self.yaw_deg, -360.0, 360.0, "yaw_deg")
        _check_range(self.pitch_deg, -90.0, 90.0, "pitch_deg")
        if self.pitch_deg[0] >= self.pitch_deg[1]:
            raise ValueError("pitch_deg is [low, high]")
        return self


class PrivacyConfig(_Section):
    """Masks burnt into every picture: sectors of the sphere, and optionally every tracked person."""

    sectors: list[PrivacySector] = []
    # Pixelate every tracked person in every picture (the tracks are still published).
    blur_people: bool = False
    # World sectors are widened by this margin plus the heading's uncertainty; when the heading is
    # less sure than max_uncertainty_deg, the whole picture is masked rather than risk showing a sector.
    margin_deg: float = Field(2.0, ge=0.0, le=45.0)
    max_uncertainty_deg: float = Field(15.0, gt=0.0, le=180.0)
    color: tuple[Annotated[int, Field(ge=0, le=255)], Annotated[int, Field(ge=0, le=255)], Annotated[int, Field(ge=0, le=255)]] = (
        0,
        0,
        0,
    )  # BGR


class ServerConfig(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    # Bearer token required on every data endpoint when set. Better kept out of this file:
    # token_file (readable by the service only), a systemd credential named "token"
    # ($CREDENTIALS_DIRECTORY/token), or $APPLIANCE_TOKEN; the first found wins, this key last.
    token: str = ""
    token_file: str = ""
    # Host names the API answers to besides the loopback names and `host` (DNS rebinding);
    # "*" answers to any (a camera on a LAN reached by several names).
    allowed_hosts: list[str] = []
    # Web origins (scheme://host:port) whose pages may open the WebSocket besides the API's own.
    allowed_origins: list[str] = []
    # The OpenAPI pages /docs and /redoc load their scripts from a public CDN: off unless asked for.
    docs: bool = False
    ws_queue: int = Field(8, ge=1, le=1000)
    snapshot_quality: int = Field(80, ge=10, le=100)
    # Connections served at once (more get 503) and how long an idle keep-alive connection is kept.
    limit_concurrency: int = Field(256, ge=8, le=65536)
    keep_alive_s: float = Field(5.0, gt=0.0, le=300.0)
    # A request's header block: at most this many bytes, complete within this many seconds (slowloris).
    max_header_bytes: int = Field(16384, ge=1024, le=1048576)
    header_timeout_s: float = Field(10.0, gt=0.0, le=300.0)


class ViewsConfig(_Section):
    """Virtual cameras: perspective views of the sphere (/view.jpg, /tracks/{id}/view.jpg) and MJPEG streams."""

    # Streams open at once (more get 503): each costs a render and a JPEG per frame it sends.
    max_streams: int = Field(4, ge=0, le=64)
    stream_fps: float = Field(10.0, gt=0.0, le=60.0)
    max_width: int = Field(1920, ge=16, le=4096)
    max_height: int = Field(1080, ge=16, le=4096)
    jpeg_quality: int = Field(80, ge=10, le=100)
    # A follow view keeps the last bearing this long after its person was lost, and says so.
    hold_s: float = Field(2.0, ge=0.0, le=60.0)
    # Pictures (views, thumbnails, snapshots, stream frames) are made on this many threads at this nice
    # value, below the processing loop's; at most render_queue more wait, the rest get 503 + Retry-After.
    render_workers: int = Field(2, ge=1, le=16)
    render_queue: int = Field(8, ge=0, le=256)
    render_nice: int = Field(10, ge=0, le=19)


class MqttConfig(_Section):
    """Publishing to an MQTT broker: tracks, events, stats, availability, Home Assistant discovery."""

    enabled: bool = False
    host: str = Field("127.0.0.1", min_length=1)
    port: int = Field(1883, ge=1, le=65535)
    protocol: Literal["5", "3.1.1"] = "5"
    # "" = "appliance-<device>"
    client_id: str = ""
    # Topics are <topic_prefix>/<device>/{tracks,events,stats,available,occupancy}; device "" = the host name.
    topic_prefix: str = Field("appliance", pattern=r"^[^#+]+$")
    device: str = Field("", pattern=r"^[A-Za-z0-9_-]*$")
    # The password is better kept in password_file (or $APPLIANCE_MQTT_PASSWORD) than here.
    username: str = ""
    password: str = ""
    password_file: str = ""
    tls: bool = False
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""
    tracks_qos: int = Field(0, ge=0, le=2)
    events_qos: int = Field(1, ge=0, le=2)
    # Tracks are sent at most this often (0: every update).
    tracks_max_hz: float = Field(0.0, ge=0.0, le=240.0)
    stats_s: float = Field(5.0, gt=0.0, le=3600.0)
    keepalive_s: int = Field(30, ge=5, le=3600)
    reconnect_min_s: float = Field(1.0, gt=0.0, le=600.0)
    reconnect_max_s: float = Field(60.0, gt=0.0, le=3600.0)
    # Events kept while the broker is away (the oldest dropped and counted beyond this).
    max_pending_events: int = Field(10000, ge=1, le=1_000_000)
    homeassistant: bool = True
    discovery_prefix: str = Field("homeassistant", pattern=r"^[^#+]+$")

    @model_validator(mode="after")
    def _check(self):
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be at least reconnect_min_s")
        if (self.cert_file == "") != (self.key_file == ""):
            raise ValueError("cert_file and key_file go together (a client certificate and its key)")
        if (self.ca_file or self.cert_file) and not self.tls:
            raise ValueError("ca_file / cert_file are for TLS: set tls = true")
        return self


class HistoryConfig(_Section):
    """The track history: one row per track and per event in SQLite, kept across restarts."""

    # The database file; "" = no history.
    path: str = ""
    retention_days: float = Field(30.0, gt=0.0, le=3650.0)
    max_mb: float = Field(512.0, ge=1.0, le=1_000_000.0)
    # Rows are written in one transaction per batch this often (a SIGKILL loses at most one batch).
    batch_s: float = Field(1.0, ge=0.01, le=60.0)


class ApplianceConfig(_Section):
    models_dir: str | None = None
    source: SourceConfig = SourceConfig()
    stitch: StitchConfig = StitchConfig()
    mount: MountConfig = MountConfig()
    ego: EgoConfig = EgoConfig()
    pipeline: PipelineConfig = PipelineConfig()
    server: ServerConfig = ServerConfig()
    views: ViewsConfig = ViewsConfig()
    mqtt: MqttConfig = MqttConfig()
    history: HistoryConfig = HistoryConfig()
    detection: DetectionConfig = DetectionConfig()
    detector: DetectorConfig = DetectorConfig()
    tracker: TrackerConfig = TrackerConfig()
    reid: ReidConfig = ReidConfig()
    ground: GroundConfig = GroundConfig()
    zones: list[ZoneConfig] = []
    tripwires: list[TripwireConfig] = []
    privacy: PrivacyConfig = PrivacyConfig()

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
