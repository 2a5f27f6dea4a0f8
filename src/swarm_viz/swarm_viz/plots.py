"""The JSON channels behind live_view's plots: their schemas and records.

Pure module: no rclpy, no messages. A ``Stream`` names the fields of one message type
(``swarm_msgs/LinkStats``, ``swarm_msgs/ControllerStatus``) with their JSON types; the node
reads those fields off a message and ``Stream.record`` makes the JSON object: numbers that are
not finite (a delay before any matrix arrived) become ``null``, since JSON has no NaN.
``delay_record`` is the age of one received matrix (its stamp against the receive time);
``delay_batch`` carries the records of every matrix of one topic received since the last
batch (one message per scene tick instead of one per matrix: at 50 Hz of four topics the
per-message cost of the WebSocket path was as large as the scenes').
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import math
from typing import Any


_SCALAR = {'string': str, 'boolean': bool, 'integer': int}


def stamp(stamp_ns: int) -> dict[str, int]:
    """Return a header stamp as JSON: seconds and nanoseconds."""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


@dataclass(frozen=True)
class Stream:
    """The fields of one plotted message type.

    Attributes:
        title: Schema name shown by Foxglove.
        fields: (name, JSON type) pairs; types ``string``, ``boolean``, ``integer``,
            ``number``, or an array of one (``number[]``).

    """

    title: str
    fields: tuple[tuple[str, str], ...]

    @property
    def names(self) -> tuple[str, ...]:
        """The field names, in order."""
        return tuple(name for name, _ in self.fields)

    def schema(self) -> dict[str, Any]:
        """Return the JSON schema of a record (with its header stamp)."""
        properties: dict[str, Any] = {'stamp': _STAMP_SCHEMA}
        for name, kind in self.fields:
            if kind.endswith('[]'):
                properties[name] = {'type': 'array', 'items': {'type': kind[:-2]}}
            else:
                properties[name] = {'type': [kind, 'null'] if kind == 'number' else kind}
        return {'title': self.title, 'type': 'object', 'properties': properties}

    def batch_schema(self, title: str, field: str) -> dict[str, Any]:
        """Return the JSON schema of a batch: ``field`` holds a list of records."""
        item = {key: value for key, value in self.schema().items() if key != 'title'}
        return {'title': title, 'type': 'object',
                'properties': {field: {'type': 'array', 'items': item}}}

    def record(self, values: Mapping[str, Any], stamp_ns: int) -> dict[str, Any]:
        """Return the JSON object of one message from its field values."""
        out: dict[str, Any] = {'stamp': stamp(stamp_ns)}
        for name, kind in self.fields:
            value = values[name]
            if kind.endswith('[]'):
                out[name] = [_scalar(kind[:-2], item) for item in value]
            else:
                out[name] = _scalar(kind, value)
        return out


def _scalar(kind: str, value: Any) -> Any:
    if kind == 'number':
        number = float(value)
        return number if math.isfinite(number) else None
    return _SCALAR[kind](value)


_STAMP_SCHEMA = {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                                  'nsec': {'type': 'integer'}}}

LINK_STATS = Stream('swarmnet.LinkStats', (
    ('site', 'string'), ('peer', 'string'), ('connected', 'boolean'),
    ('sent', 'integer'), ('received', 'integer'), ('lost', 'integer'),
    ('duplicates', 'integer'), ('reordered', 'integer'), ('dropped_overflow', 'integer'),
    ('connects', 'integer'), ('delay_last', 'number'), ('delay_mean', 'number'),
    ('delay_p50', 'number'), ('delay_p95', 'number'), ('delay_max', 'number'),
    ('rtt', 'number'), ('clock_offset', 'number')))

CONTROLLER_STATUS = Stream('swarmnet.ControllerStatus', (
    ('site', 'string'), ('local_robots', 'integer'), ('remote_robots', 'integer'),
    ('leader_known', 'boolean'), ('stale_sites', 'string[]'), ('stale_ages', 'number[]'),
    ('steps', 'integer'), ('skipped_steps', 'integer')))

# The age of a received matrix: receive time minus its stamp, s. The stamp of remote/states
# is already in the local clock (the bridge moves it), so both topics compare alike.
MATRIX_DELAY = Stream('swarmnet.MatrixDelay', (
    ('topic', 'string'), ('site', 'string'), ('seq', 'integer'), ('delay_s', 'number')))


DELAY_BATCH_FIELD = 'matrices'
DELAY_BATCH_SCHEMA = MATRIX_DELAY.batch_schema('swarmnet.MatrixDelays', DELAY_BATCH_FIELD)


def delay_record(topic: str, site: str, seq: int, stamp_ns: int, receive_ns: int
                 ) -> dict[str, Any]:
    """Return the ``MATRIX_DELAY`` record of one matrix received at ``receive_ns``."""
    return {'stamp': stamp(stamp_ns), 'topic': topic, 'site': site, 'seq': int(seq),
            'delay_s': (receive_ns - stamp_ns) * 1e-9}


def delay_batch(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Return the message of a batch of delay records (``DELAY_BATCH_SCHEMA``)."""
    return {DELAY_BATCH_FIELD: records}
