"""swarmnet's shared library beside its interfaces: the contract every package meets through.

Pure modules (numpy and PyYAML at most; no rclpy, no generated messages):

- ``state_matrix``: StateMatrix to and from ``SiteStates`` arrays, validated;
- ``commands``: CommandArray to and from ``SiteCommands``;
- ``cdr``: the StateMatrix CDR codec (check, parse, serialize, restamp) without rclpy;
- ``link_log``: the bridge's per-link delay CSV (writer and reader);
- ``kinematics``: robot kinematics, limits and command conversions;
- ``fault_log``: ``FaultLog``, every fault logged once when it starts and once when it ends,
  per cause (repeats throttled per cause), with counts for status messages;
- ``frame_map``: ``FrameMap``, a site's arena frame to the shared swarm frame and back;
- ``angles``: ``wrap_angle``, the one wrapping convention, (-pi, pi];
- ``yaml_file``: ``read_yaml``, the one reader of hand-written YAML files (arenas, scenarios);
- ``errors``: ``SwarmnetError``, the root of every swarmnet error, and this package's errors.

Node-side modules (import rclpy): ``qos`` (the named QoS profiles) and ``node_kit`` (the
parameter table, ``declare`` and ``run``: every node's ``main``).
"""

from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.commands import SiteCommands
from swarm_msgs_py.errors import (FrameMapError, KinematicsError, LinkLogError,
                                  MalformedCommandArray, MalformedStateMatrix, ParameterError,
                                  SwarmnetError)
from swarm_msgs_py.fault_log import FaultEvent, FaultLog, log_events
from swarm_msgs_py.frame_map import FrameMap
from swarm_msgs_py.link_log import DelayRecord, LinkCsvLog, read_link_log
from swarm_msgs_py.state_matrix import NO_LEADER, SiteStates
from swarm_msgs_py.yaml_file import read_yaml

__all__ = [
    'DelayRecord', 'FaultEvent', 'FaultLog', 'FrameMap', 'FrameMapError', 'KinematicsError',
    'LinkCsvLog', 'LinkLogError', 'MalformedCommandArray', 'MalformedStateMatrix', 'NO_LEADER',
    'ParameterError', 'SiteCommands', 'SiteStates', 'SwarmnetError', 'log_events',
    'read_link_log', 'read_yaml', 'wrap_angle',
]
