"""The project's QoS profiles, one per kind of stream, named so every node agrees.

Publishers and subscribers of one topic must use the same profile; docs/architecture.md lists
which topic uses which.
"""

from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

# Robot states (tracker, fleet simulator, bridge republishing): every matrix matters to the
# bridge's loss accounting, so reliable; a short history absorbs a slow subscriber.
STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# A control loop's state inputs (controller, safety filter, leader): only the newest matrix
# is worth reading. With STATE_QOS's history a loaded node that reads one matrix per
# publication never drains the backlog and acts on states half a second old (experiment 3:
# 0.50 s at the safety filter against 0.12 s at the recorder; bench/RESULTS.md, stop 14).
# Same reliability and durability: compatible with every STATE_QOS publisher.
LATEST_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Commands to drivers: reliable, and only the newest few are worth delivering.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Raw detections at camera rate: sensor data, the newest frame wins.
DETECTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)

# Status and statistics at about 1 Hz.
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Things a late joiner needs at once (the leader's path, the arena outline): latched.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
