"""ROS 2 on DDS for the bridge: topic names and time stamps, where DDS is reachable, and the bridge's DDS entities.

A ROS 2 topic is the DDS topic ``rt/`` and its fully qualified name; a stamp is
builtin_interfaces/Time. Where DDS is reachable (``dds_settings``): ``ros2.dds_config``
(a Cyclone DDS XML file of the user's own), else the ``CYCLONEDDS_URI`` environment
variable, else ``ros2.network`` (``loopback``: ``LOOPBACK_CONFIG``; ``lan``: Cyclone's
default interface). The configuration goes to this process's ``Domain`` of
``domain_id``, never to the environment. ``DdsEndpoints`` opens the domain, one
participant, a writer per topic with its QoS and the heading's reader, and lets them
go on ``close``; ``cyclonedds`` is imported only in ``open``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import Ros2Config

#: keep-last depths: ROS 2's default profile, its sensor-data profile, tf2's broadcaster
DEPTH, IMAGE_DEPTH, TF_DEPTH = 10, 5, 100

#: Cyclone DDS on the loopback interface only (ros2.network "loopback"). Discovery is multicast on loopback where the
#: kernel loops it back (a participant configured with just the loopback interface finds it) and unicast to
#: 127.0.0.1 besides, at the well-known port of each participant index (ParticipantIndex auto), which finds a
#: participant that has multicast off (as a localhost-only ROS 2 node); data goes by unicast. A participant on
#: another interface is neither announced to nor answered: the locators announced are 127.0.0.1's.
LOOPBACK_CONFIG = (
    '<CycloneDDS><Domain id="any">'
    '<General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces><AllowMulticast>spdp</AllowMulticast></General>'
    '<Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
    "</Domain></CycloneDDS>"
)


# -- names and stamps -------------------------------------------------------------------------------------------------
def to_stamp(t: float) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a wall-clock time in seconds."""
    ns = round(t * 1e9)
    return ns // 1_000_000_000, ns % 1_000_000_000


def from_stamp(sec: int, nanosec: int) -> float:
    return sec + nanosec * 1e-9


def dds_topic(namespace: str, name: str) -> str:
    """The DDS topic of a ROS 2 topic: ``rt`` and the fully qualified name (``rt/appliance/tracks``)."""
    full = f"{namespace.rstrip('/')}/{name.strip('/')}" if name else namespace
    return "rt/" + full.strip("/")


# -- where DDS is reachable ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DdsSettings:
    """How the bridge's DDS domain is configured."""

    network: str  # /stats ros2_network: loopback, lan, dds_config, CYCLONEDDS_URI
    xml: str | None  # the Cyclone DDS configuration given to the domain; None: Cyclone's own (CYCLONEDDS_URI, defaults)
    description: str  # for the log


def dds_network(cfg: Ros2Config, environ: Mapping[str, str] | None = None) -> str:
    """Which configuration the bridge's domain gets: dds_config (ros2.dds_config), else CYCLONEDDS_URI (the
    environment's), else ros2.network (loopback, lan). /stats shows it as ros2_network."""
    env = os.environ if environ is None else environ
    if cfg.dds_config:
        return "dds_config"
    if env.get("CYCLONEDDS_URI", "").strip():
        return "CYCLONEDDS_URI"
    return cfg.network


def dds_settings(cfg: Ros2Config, environ: Mapping[str, str] | None = None) -> DdsSettings:
    """The configuration the bridge's domain gets (``dds_network``), ros2.dds_config's file read."""
    network = dds_network(cfg, environ)
    if network == "dds_config":
        path = Path(cfg.dds_config).expanduser()
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"ros2.dds_config {path}: {getattr(exc, 'strerror', None) or exc}") from None
        # the configuration crosses into Cyclone as ASCII: anything else as XML character references
        return DdsSettings(network, text.encode("ascii", "xmlcharrefreplace").decode("ascii"), f"ros2.dds_config {path}")
    if network == "CYCLONEDDS_URI":
        return DdsSettings(network, None, "the configuration in CYCLONEDDS_URI")
    if network == "lan":
        return DdsSettings(network, None, "Cyclone DDS's default interface (the LAN, no authentication)")
    return DdsSettings(network, LOOPBACK_CONFIG, "the loopback interface only")


# -- the bridge's DDS entities ------------------------------------------------------------------------------------------
class DdsEndpoints:
    """The domain (with the chosen configuration), one participant, a writer per topic and the heading's reader."""

    def __init__(self, cfg: Ros2Config):
        self.cfg = cfg
        self.network = dds_network(cfg)
        self.where = self.network  # for the log: the configuration's description once opened
        self.msgs: Any = None  # the ros2_msgs module, given to open
        self._domain: Any = None  # this process's domain with the chosen configuration; None: Cyclone's own
        self.participant: Any = None
        self.writers: dict[str, Any] = {}
        self.reader: Any = None

    def open(self, msgs: Any, topics: Mapping[str, str], on_heading: Callable[[list[Any]], None] | None = None) -> None:
        """A writer on each of ``topics`` (key: its DDS topic) for the ``msgs`` module's types; with heading_topic and
        ``on_heading``, a reader handing it each batch of valid samples on Cyclone's listener thread."""
        from cyclonedds.core import Listener, Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        self.msgs = msgs
        xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
        reliable = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(DEPTH), xcdr1)
        best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(IMAGE_DEPTH), xcdr1)
        # /people as a social costmap layer subscribes (SensorDataQoS), /tf as tf2 broadcasts
        volatile = Policy.Durability.Volatile
        people = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(IMAGE_DEPTH), volatile, xcdr1)
        tf = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(TF_DEPTH), volatile, xcdr1)
        self._open_domain()
        dp = self.participant = DomainParticipant(self.cfg.domain_id)
        kinds = {
            "tracks": (msgs.PersonTrackArray, reliable),
            "image/compressed": (msgs.CompressedImage, best_effort),
            "camera_orientation": (msgs.QuaternionStamped, reliable),
            "people": (msgs.People, people),
            "tf": (msgs.TFMessage, tf),
            "detections": (msgs.Detection3DArray, reliable),
        }
        for key, name in topics.items():
            cls, qos = kinds[key]
            self.writers[key] = DataWriter(dp, Topic(dp, name, cls), qos=qos)
        if self.cfg.heading_topic and on_heading is not None:
            cls = self.heading_type
            topic = Topic(dp, dds_topic(self.cfg.heading_topic, ""), cls)
            qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(DEPTH))

            def taken(reader: Any) -> None:
                on_heading([msg for msg in reader.take(N=DEPTH) if isinstance(msg, cls)])  # an invalid sample carries no data

            self.reader = DataReader(dp, topic, qos=qos, listener=Listener(on_data_available=taken))

    @property
    def heading_type(self) -> Any:
        """The message type heading_topic carries (once open): Odometry or Imu."""
        return self.msgs.Odometry if self.cfg.heading_type == "odometry" else self.msgs.Imu

    def _open_domain(self) -> None:
        """This process's domain with the configuration ``dds_settings`` chooses; never another one, which could be the LAN."""
        from cyclonedds.core import DDSException
        from cyclonedds.domain import Domain

        settings = dds_settings(self.cfg)
        self.network, self.where = settings.network, settings.description
        if settings.xml is None:
            return
        try:
            self._domain = Domain(self.cfg.domain_id, config=settings.xml)
        except DDSException as exc:
            if exc.code == DDSException.DDS_RETCODE_PRECONDITION_NOT_MET:
                why = "the domain is already open in this process, with a configuration of its own"
            else:
                why = f"Cyclone DDS refused the configuration (its log says why): {exc}"
            raise RuntimeError(f"cannot open DDS domain {self.cfg.domain_id} with {settings.description}: {why}") from None

    def close(self) -> None:
        self.reader = None
        self.writers.clear()
        self.participant = None  # the DDS entities are deleted with their last reference
        self._domain = None  # and the domain after them (with anything else of this process still in it)
