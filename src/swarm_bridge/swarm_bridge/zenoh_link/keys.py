"""Key expressions and the small records that travel beside a matrix on Zenoh.

Pure module (no zenoh, no rclpy). Keys follow zenoh-bridge-ros2dds's mapping of ROS names
(``ros2_name_to_key_expr``: the leading ``/`` dropped, a bridge namespace prefixed): the
states of site ``ucla``, the ROS topic ``/ucla/states``, are the key ``ucla/states``, and the
payload is the StateMatrix exactly as DDS carries it (CDR with its 4-byte encapsulation
header), so a lab running that bridge, or any plain Zenoh subscriber, reads them directly.

What the accounting needs travels in the sample's attachment, never in the payload:
``Stamps`` (the publisher's session, the matrix's sequence number, its send time and its
local publish time). The clock echoes are queries to ``<site>/bridge/clock`` (the key the same
mapping gives a service ``/<site>/bridge/clock``): the query carries t1, the reply t1, t2, t3.
"""

from __future__ import annotations

from dataclasses import dataclass
import struct

from swarm_bridge.errors import ProtocolError

STAMPS_VERSION = 1
_STAMPS = struct.Struct('<BQQqq')  # version, session id, link seq, send ns, source ns.
_ECHO_QUERY = struct.Struct('<q')  # t1: the asker's clock when it asked.
_ECHO_REPLY = struct.Struct('<qqq')  # t1 echoed, t2 received, t3 replied (answerer's clock).


def ros_name_to_key(ros_name: str, namespace: str = '/') -> str:
    """Map a full ROS name to its key as zenoh-bridge-ros2dds does (``namespace`` prefixed).

    Raises:
        ProtocolError: ``ros_name`` or ``namespace`` does not start with ``/``.

    """
    for name in (ros_name, namespace):
        if not name.startswith('/'):
            raise ProtocolError(f'ROS name {name!r} does not start with "/"')
    key = ros_name[1:]
    return key if namespace == '/' else f'{namespace[1:].rstrip("/")}/{key}'


def states_key(site: str) -> str:
    """Key of site ``site``'s matrices: its ROS topic ``/<site>/states``."""
    return ros_name_to_key(f'/{site}/states')


def clock_key(site: str) -> str:
    """Key of site ``site``'s clock echo queryable."""
    return ros_name_to_key(f'/{site}/bridge/clock')


def own_keys(site: str) -> str:
    """Every key site ``site`` may publish or answer on (the access control's unit)."""
    return f'{site}/**'


@dataclass(frozen=True)
class Stamps:
    """What travels beside a matrix in its attachment (ns: the publisher's wall clock)."""

    session_id: int
    link_seq: int
    send_ns: int
    source_ns: int

    def encode(self) -> bytes:
        """Pack into the attachment's bytes."""
        return _STAMPS.pack(STAMPS_VERSION, self.session_id, self.link_seq, self.send_ns,
                            self.source_ns)

    @classmethod
    def decode(cls, data: bytes | None) -> Stamps:
        """Unpack an attachment; raise ProtocolError if absent, of another size or version."""
        if data is None:
            raise ProtocolError('matrix without its stamps attachment')
        if len(data) != _STAMPS.size:
            raise ProtocolError(f'stamps attachment of {len(data)} bytes, expected '
                                f'{_STAMPS.size}')
        version, session_id, link_seq, send_ns, source_ns = _STAMPS.unpack(data)
        if version != STAMPS_VERSION:
            raise ProtocolError(f'stamps attachment version {version}, expected '
                                f'{STAMPS_VERSION}')
        return cls(session_id, link_seq, send_ns, source_ns)


def encode_echo_query(t1_ns: int) -> bytes:
    """Pack a clock echo query."""
    return _ECHO_QUERY.pack(t1_ns)


def decode_echo_query(data: bytes | None) -> int:
    """Unpack a clock echo query's t1; raise ProtocolError if malformed."""
    if data is None or len(data) != _ECHO_QUERY.size:
        raise ProtocolError('clock echo query is not one 8-byte time')
    return int(_ECHO_QUERY.unpack(data)[0])


def encode_echo_reply(t1_ns: int, t2_ns: int, t3_ns: int) -> bytes:
    """Pack a clock echo reply."""
    return _ECHO_REPLY.pack(t1_ns, t2_ns, t3_ns)


def decode_echo_reply(data: bytes) -> tuple[int, int, int]:
    """Unpack a clock echo reply's t1, t2, t3; raise ProtocolError if malformed."""
    if len(data) != _ECHO_REPLY.size:
        raise ProtocolError(f'clock echo reply of {len(data)} bytes, expected '
                            f'{_ECHO_REPLY.size}')
    t1_ns, t2_ns, t3_ns = _ECHO_REPLY.unpack(data)
    return int(t1_ns), int(t2_ns), int(t3_ns)
