"""Subscribe to the appliance's ROS 2 topics with Cyclone DDS in a process of its own; one JSON line per message.

    python tools/ros2_listen.py --domain 0 --topic rt/appliance/tracks --seconds 10

Each line: ``{"topic", "seq", "stamp", "received", "tracks", "bytes"}`` (``stamp``: the header's time, ``received``:
this process's wall clock). It prints ``{"ready": true}`` once its readers exist, and
``{"done": true, "received": N, "cpu_s": S}`` at the end (S: this process's CPU time). The reader's QoS is the publisher's (reliable for the tracks and the
orientation, best effort for the picture). What a ROS 2 node does with ``ros2 topic echo``, without ROS.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from cyclonedds.core import InstanceState, Policy, Qos, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from appliance.service import ros2_msgs

TYPES = {
    "tracks": ros2_msgs.PersonTrackArray,
    "image/compressed": ros2_msgs.CompressedImage,
    "camera_orientation": ros2_msgs.QuaternionStamped,
}


def type_of(topic: str) -> type:
    for suffix, cls in TYPES.items():
        if topic.endswith("/" + suffix):
            return cls
    raise SystemExit(f"{topic}: expected a topic ending in one of {', '.join(TYPES)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--topic", action="append", required=True, help="a DDS topic, e.g. rt/appliance/tracks (repeatable)")
    ap.add_argument("--seconds", type=float, default=10.0, help="how long to listen")
    ap.add_argument("--count", type=int, default=0, help="stop after this many messages (0: listen for --seconds)")
    args = ap.parse_args(argv)
    dp = DomainParticipant(args.domain)
    ws = WaitSet(dp)
    readers, conditions = [], []
    for name in args.topic:
        cls = type_of(name)
        if cls is ros2_msgs.CompressedImage:
            qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
        else:
            qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(100))
        reader = DataReader(dp, Topic(dp, name, cls), qos=qos)
        # data not yet read wakes the wait (a reader's own status condition would fire on every status change too)
        condition = ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        ws.attach(condition)
        conditions.append(condition)  # kept alive while waited on
        readers.append((name, reader))
    print(json.dumps({"ready": True}), flush=True)
    received = 0
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and not (args.count and received >= args.count):
        ws.wait(duration(milliseconds=100))
        for name, reader in readers:
            for msg in reader.take(N=100):
                if not hasattr(msg, "header"):
                    continue  # an invalid sample (the writer gone)
                now = time.time()
                stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                line = {"topic": name, "stamp": stamp, "received": now, "frame_id": msg.header.frame_id}
                if isinstance(msg, ros2_msgs.PersonTrackArray):
                    line.update(seq=msg.seq, tracks=len(msg.tracks), ids=[t.id for t in msg.tracks])
                elif isinstance(msg, ros2_msgs.CompressedImage):
                    line.update(format=msg.format, bytes=len(msg.data))
                else:
                    q = msg.quaternion
                    line.update(quaternion=[q.x, q.y, q.z, q.w])
                print(json.dumps(line), flush=True)
                received += 1
    print(json.dumps({"done": True, "received": received, "cpu_s": time.process_time()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
