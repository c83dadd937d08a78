"""The QoS profiles of exo_ros's topics, and who publishes on a topic.

One home for each profile, so that every publisher and subscription of a topic agrees (a
mismatch is silent in DDS: no match, no data).
"""

from __future__ import annotations

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Joint states and commands: reliable, shallow (a late sample is worse than none at 500 Hz).
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST)
#: The controller's subscription to /master/joint_states: best effort (it matches the reliable
#: publishers). A reference is only worth its newest sample: over a lossy link a reliable reader
#: holds every later sample back until the lost one is resent (head-of-line blocking), and
#: that gap trips the master watchdog. With the master on another host, 20 ± 5 ms and 1 %
#: loss, reliable fell back 20 times a minute, best effort never (bench/README.md, two hosts).
MASTER_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                        history=HistoryPolicy.KEEP_LAST)
#: The e-stop is latched for late joiners: transient-local, reliable, depth 1. Publishers
#: use it (exo_estop); a subscription with it alone would hear no volatile publisher (`ros2
#: topic pub /estop ...`), so listeners use `EstopInput` (this and `ESTOP_VOLATILE_QOS`).
ESTOP_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       history=HistoryPolicy.KEEP_LAST)
#: The e-stop subscription every publisher is compatible with (volatile or transient-local).
ESTOP_VOLATILE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE,
                                history=HistoryPolicy.KEEP_LAST)


def publisher_names(node: Node, topic: str) -> list[str]:
    """The nodes publishing `topic` (namespace/name), sorted; for the one-source checks of the
    driver's commands and the controller's inputs.
    """
    return sorted("/".join(p for p in (i.node_namespace.strip("/"), i.node_name) if p)
                  for i in node.get_publishers_info_by_topic(topic))
