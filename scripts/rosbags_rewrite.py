#!/usr/bin/env python3
"""Rewrites the lab bag (tests/data/rosbag2/ex1_lab) with an independent
rosbag2 implementation, the Python `rosbags` package, for tests/mapping.rs
(mapping::a_bag_written_by_rosbags_replays_to_the_same_tables).

rosbags reads the bag, deserializes every message with its own CDR code and
writes a new rosbag2 MCAP bag (its own metadata.yaml, schemas and message
definitions) in which the same data travels in other message types:

  /sim/X/odom  nav_msgs/Odometry   -> /sim/X/pose  PoseWithCovarianceStamped
  /masvN/task_state  String        -> /masvN/state lab_msgs/msg/RobotState,
                                      the task in status.task (uint8)
  /simN/task_state   String        -> /simN/task   std_msgs/msg/UInt8
  /tf and the camera frames           re-serialized as they are

Task names become indices in alphabetical order (forage 0, monitor 1,
patrol 2). Log times are kept. With `--zstd-file` the bag is written with
rosbag2's whole-file compression (each .mcap file zstd-compressed).

    pip install rosbags
    python3 scripts/rosbags_rewrite.py SOURCE_BAG OUT_BAG [--zstd-file]
"""

import sys

from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

NAMES = {"forage": 0, "monitor": 1, "patrol": 2}

STATUS = """\
# Constants and comments are part of the definition the bag carries.
uint8 IDLE=255
uint8 task
bool ok
"""

ROBOT_STATE = """\
std_msgs/Header header
string robot
float64[] battery
lab_msgs/Status status
"""


def main(src, out, zstd_file):
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(STATUS, "lab_msgs/msg/Status"))
    types.update(get_types_from_msg(ROBOT_STATE, "lab_msgs/msg/RobotState"))
    store.register(types)
    Header = store.types["std_msgs/msg/Header"]
    PoseCov = store.types["geometry_msgs/msg/PoseWithCovarianceStamped"]
    PoseWithCov = store.types["geometry_msgs/msg/PoseWithCovariance"]
    UInt8 = store.types["std_msgs/msg/UInt8"]
    Status = store.types["lab_msgs/msg/Status"]
    RobotState = store.types["lab_msgs/msg/RobotState"]
    Time = store.types["builtin_interfaces/msg/Time"]
    import numpy as np

    written = 0
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    if zstd_file:
        writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with Reader(src) as reader, writer:
        conns = {}

        def conn(topic, msgtype):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            return conns[topic]

        for c, t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, c.msgtype)
            topic = c.topic
            if c.msgtype == "nav_msgs/msg/Odometry":
                agent = topic.split("/")[2]
                cov = PoseWithCov(pose=msg.pose.pose, covariance=np.zeros(36, dtype=np.float64))
                new = PoseCov(header=msg.header, pose=cov)
                dest, kind = f"/sim/{agent}/pose", "geometry_msgs/msg/PoseWithCovarianceStamped"
            elif c.msgtype == "std_msgs/msg/String" and topic.endswith("/task_state"):
                agent = topic.split("/")[1]
                task = NAMES[msg.data]
                if agent.startswith("masv"):
                    sec, ns = divmod(t, 1_000_000_000)
                    new = RobotState(
                        header=Header(stamp=Time(sec=sec, nanosec=ns), frame_id="base_link"),
                        robot=agent,
                        battery=np.array([12.1, 11.9], dtype=np.float64),
                        status=Status(task=task, ok=True),
                    )
                    dest, kind = f"/{agent}/state", "lab_msgs/msg/RobotState"
                else:
                    new = UInt8(data=task)
                    dest, kind = f"/{agent}/task", "std_msgs/msg/UInt8"
            else:
                new, dest, kind = msg, topic, c.msgtype
            writer.write(conn(dest, kind), t, bytes(store.serialize_cdr(new, kind)))
            written += 1
    print(f"{written} messages written to {out}")


if __name__ == "__main__":
    args = sys.argv[1:]
    zstd = "--zstd-file" in args
    args = [a for a in args if a != "--zstd-file"]
    if len(args) != 2:
        sys.exit(__doc__)
    main(args[0], args[1], zstd)
