"""The QoS of a control loop's state inputs: only the newest matrix is worth reading.

Node-side module (imports rclpy's QoS, no node). ``swarm_msgs_py.qos.STATE_QOS`` keeps ten
matrices for a slow subscriber, which suits the bridge and the recorder (every matrix counts)
but not a control loop: a loaded node that reads one matrix per publication never drains a
backlog, and acts on states half a second old (measured in experiment 3: 0.50 s at the safety
filter against 0.12 s at the recorder, /work/notes/cars12-results.md). Subscribing with a
history of one gives the newest matrix at every read, with the same reliability and
durability (compatible with every STATE_QOS publisher).
"""

from __future__ import annotations

from rclpy.qos import HistoryPolicy, QoSProfile
from swarm_msgs_py.qos import STATE_QOS

LATEST_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=STATE_QOS.reliability,
    durability=STATE_QOS.durability)
"""STATE_QOS with a history of one: for the controller, the safety filter, the leader."""
