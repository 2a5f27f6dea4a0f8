"""rosbag2 bags (MCAP storage plus metadata.yaml) written and read with ``rosbags``.

(About 400 lines: the writer and the reader share the typestore, the topics' QoS and the
crash repair: one format, one module.)

Pure module: no rclpy, no generated message classes. The recorder node hands it the raw CDR
bytes of ``raw=True`` subscriptions (``serialize_message`` can append bytes past the CDR end,
which rosbags rejects); the analysis reads the bags back into rosbags message objects, which
have the same attribute names as the ROS messages.

Custom types (``swarm_msgs``) are registered from the ``.msg`` text installed in
``share/swarm_msgs/msg``; the standard ROS 2 Jazzy types come with rosbags' Jazzy store. A bag
written here is readable by ``ros2 bag info`` / ``ros2 bag play`` on a full install and by the
``mcap`` tools (Foxglove); ``read_messages`` reads what ``ros2 bag record`` writes as well (MCAP
or sqlite3, compressed or not), with the type definitions the bag holds.

Crash safety: ``BagWriter.flush_if_due`` closes the pending MCAP chunk (or commits the sqlite3
transaction) once its oldest message is ``flush_period_s`` old (``flush.FlushSchedule``), so a
writer killed with SIGKILL leaves every message but the last period's in the file. Such a bag
has no MCAP summary, footer or metadata.yaml; ``reindex`` repairs it, and ``read_messages`` and
``topic_counts`` call it on a bag that needs it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
import logging
import pathlib
import sys
import time
from types import TracebackType
from typing import Any, Callable, Literal

from rosbags.interfaces import (Connection, MessageDefinitionFormat, Qos, QosDurability,
                                QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import (get_types_from_idl, get_types_from_msg, get_typestore, Stores,
                             TypesysError)
from rosbags.typesys.store import Typestore
from swarm_experiments.errors import BagError
from swarm_experiments.flush import FlushSchedule

if sys.version_info >= (3, 14):
    from compression.zstd import ZstdError
else:
    from backports.zstd import ZstdError  # what rosbags decompresses with

_log = logging.getLogger(__name__)

# rosbag2 metadata version written by Jazzy's rosbag2 (rosbags writes 8 or 9).
BAG_VERSION: Literal[9] = 9

# rosbag2 writes an infinite duration as this many seconds and nanoseconds.
_INFINITE_NS = 2**63 - 1


def _duration(nanoseconds: int) -> QosTime:
    if nanoseconds <= 0 or nanoseconds >= _INFINITE_NS:
        # 0 is rclpy's "default" (infinite) for deadline, lifespan and lease duration.
        return QosTime(sec=9223372036, nsec=854775807)
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return QosTime(sec=sec, nsec=nsec)


@dataclass(frozen=True)
class TopicQos:
    """The QoS a topic was offered with, as rosbag2 stores it in metadata.yaml.

    Attributes:
        reliability: ``reliable`` or ``best_effort``.
        durability: ``volatile`` or ``transient_local``.
        history: ``keep_last`` or ``keep_all``.
        depth: History depth (messages).
        deadline_ns: Deadline, ns (0 = infinite).
        lifespan_ns: Lifespan, ns (0 = infinite).
        liveliness: ``automatic`` or ``manual_by_topic``.
        liveliness_lease_ns: Liveliness lease duration, ns (0 = infinite).

    """

    reliability: str = 'reliable'
    durability: str = 'volatile'
    history: str = 'keep_last'
    depth: int = 10
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: str = 'automatic'
    liveliness_lease_ns: int = 0

    def to_rosbags(self) -> Qos:
        """Return the rosbags ``Qos`` record; raise BagError for an unknown policy name."""
        try:
            return Qos(
                history=QosHistory[self.history.upper()],
                depth=self.depth,
                reliability=QosReliability[self.reliability.upper()],
                durability=QosDurability[self.durability.upper()],
                deadline=_duration(self.deadline_ns),
                lifespan=_duration(self.lifespan_ns),
                liveliness=QosLiveliness[self.liveliness.upper()],
                liveliness_lease_duration=_duration(self.liveliness_lease_ns),
                avoid_ros_namespace_conventions=False)
        except KeyError as error:
            raise BagError(f'unknown QoS policy value {error.args[0]!r} in {self}') from None


def build_typestore(msg_dirs: Mapping[str, pathlib.Path]) -> Typestore:
    """Return the ROS 2 Jazzy typestore plus every ``.msg`` of the given packages.

    Args:
        msg_dirs: Package name to the directory holding its ``.msg`` files
            (e.g. ``{'swarm_msgs': <share>/swarm_msgs/msg}``).

    Raises:
        BagError: A directory is missing or holds no ``.msg`` file.

    """
    typestore = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for package, directory in msg_dirs.items():
        files = sorted(directory.glob('*.msg')) if directory.is_dir() else []
        if not files:
            raise BagError(f'no .msg files for {package} in {directory}')
        for path in files:
            try:
                types.update(get_types_from_msg(path.read_text(), f'{package}/msg/{path.stem}'))
            except (OSError, TypesysError) as error:
                raise BagError(f'cannot read message definition {path}: {error}') from None
    typestore.register(types)
    return typestore


def installed_msg_dirs(packages: Iterable[str] = ('swarm_msgs',)) -> dict[str, pathlib.Path]:
    """Return the installed ``share/<pkg>/msg`` directory of each package (ament index)."""
    from ament_index_python.packages import (get_package_share_directory,
                                             PackageNotFoundError)
    dirs = {}
    for package in packages:
        try:
            dirs[package] = pathlib.Path(get_package_share_directory(package)) / 'msg'
        except PackageNotFoundError:
            raise BagError(f'package {package} is not installed (source install/setup.bash)') \
                from None
    return dirs


class BagWriter:
    """A rosbag2 bag being written: topics added as they are discovered, raw CDR messages.

    Use as a context manager, or call ``open`` and ``close``; ``close`` writes metadata.yaml.
    Call ``flush_if_due`` every ``flush_check_period_s`` so that a crash loses at most the last
    ``flush_period_s`` (plus that check period) of messages.
    """

    def __init__(self, path: pathlib.Path, typestore: Typestore, storage: str = 'mcap',
                 flush_period_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """Prepare a new bag at ``path`` (a directory that must not exist yet).

        Args:
            path: Bag directory to create.
            typestore: Types known to the bag (see ``build_typestore``).
            storage: ``mcap`` (default) or ``sqlite3``.
            flush_period_s: Longest a written message waits in memory, s.
            clock: Monotonic seconds (for the flush schedule).

        Raises:
            BagError: The path exists, the storage is unknown or the period not positive.

        """
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise BagError(f'unknown storage {storage!r}; expected one of {sorted(plugins)}')
        self.path = path
        self._typestore = typestore
        try:
            self._writer = Writer(path, version=BAG_VERSION, storage_plugin=plugins[storage])
        except WriterError as error:
            raise BagError(f'cannot create bag {path}: {error}') from None
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._open = False
        self._schedule = FlushSchedule(flush_period_s)
        self._clock = clock

    def open(self) -> BagWriter:  # noqa: A003 (the file-like name)
        """Create the bag directory and its storage file."""
        try:
            self._writer.open()
        except WriterError as error:
            raise BagError(f'cannot create bag {self.path}: {error}') from None
        self._open = True
        self.flush()  # the MCAP header: a bag killed now is recognisable, not 0 bytes
        return self

    def knows_type(self, msgtype: str) -> bool:
        """Whether the typestore can describe ``msgtype`` (e.g. ``swarm_msgs/msg/StateMatrix``)."""
        return msgtype in self._typestore.fielddefs

    def add_topic(self, topic: str, msgtype: str, qos: Iterable[TopicQos] = ()) -> None:
        """Register ``topic`` with its type and the QoS profiles its publishers offered.

        Raises:
            BagError: Unknown type, topic already added or bag not open.

        """
        if not self.knows_type(msgtype):
            raise BagError(f'{self.path}: type {msgtype} of {topic} is not in the typestore')
        if topic in self._connections:
            raise BagError(f'{self.path}: topic {topic} added twice')
        try:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=self._typestore,
                offered_qos_profiles=[q.to_rosbags() for q in qos])
        except WriterError as error:
            raise BagError(f'{self.path}: cannot add {topic}: {error}') from None
        self._counts[topic] = 0

    @property
    def topics(self) -> list[str]:
        """Topics added so far."""
        return list(self._connections)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return dict(self._counts)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message received at ``timestamp_ns`` (ns, node clock)."""
        connection = self._connections.get(topic)
        if connection is None:
            raise BagError(f'{self.path}: topic {topic} was not added')
        self._writer.write(connection, timestamp_ns, data)
        self._counts[topic] += 1
        self._schedule.written(self._clock())

    @property
    def flush_check_period_s(self) -> float:
        """How often to call ``flush_if_due``, s."""
        return self._schedule.check_period_s

    def flush_if_due(self) -> bool:
        """Flush if the oldest unflushed message is one period old; return whether it did.

        Raises:
            OSError: The file cannot be written (the messages stay pending).

        """
        if not self._schedule.due(self._clock()):
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Hand every message written so far to the operating system (a complete MCAP chunk).

        This reaches into rosbags' storage writers (pinned version): rosbags closes an MCAP
        chunk only when it holds 1 MiB, and commits sqlite3 only on close.
        """
        storage = self._writer.storage
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:  # schemas and channels alone stay with the next message
                storage.close_chunk()
            storage.bio.flush()
        elif isinstance(storage, Sqlite3Writer):
            storage.conn.commit()
        self._schedule.flushed()

    @property
    def closed(self) -> bool:
        """Whether the bag is not open (not yet, or closed)."""
        return not self._open

    def close(self) -> None:
        """Finish the storage file and write metadata.yaml (idempotent)."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> BagWriter:
        """Open the bag."""
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Close the bag, keeping what was written."""
        self.close()


@dataclass(frozen=True)
class BagMessage:
    """One message read back from a bag.

    Attributes:
        topic: Fully qualified topic name.
        msgtype: Type name, e.g. ``swarm_msgs/msg/StateMatrix``.
        log_time_ns: When the recorder received it, ns (recorder clock).
        msg: The deserialized message (attributes as in the ROS message).

    """

    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any


def _bag_typestore(path: pathlib.Path, connections: Iterable[Connection],
                   base: Typestore | None) -> Typestore:
    """Types from the bag's own definitions, so any recorded run can be read back.

    Raises:
        BagError: A type neither known nor defined in the bag, or its definition unreadable.

    """
    typestore = base if base is not None else get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for connection in connections:
        msgtype, definition = connection.msgtype, connection.msgdef
        if msgtype in typestore.fielddefs or msgtype in types:
            continue
        try:
            if definition.format is MessageDefinitionFormat.IDL:
                types.update(get_types_from_idl(definition.data))
            elif definition.format is MessageDefinitionFormat.MSG and definition.data:
                types.update(get_types_from_msg(definition.data, msgtype))
            else:
                raise BagError(
                    f'{path}: {connection.topic} ({msgtype}): the bag holds no definition of '
                    'the type (rosbag2 before Iron stored none) and it is not a standard type')
        except TypesysError as error:
            raise BagError(f'{path}: the definition of {msgtype} ({connection.topic}) in the '
                           f'bag cannot be read: {error}') from None
    typestore.register(types)
    return typestore


def is_bag_dir(path: pathlib.Path) -> bool:
    """Whether ``path`` is a bag folder: metadata.yaml, or an MCAP file a crash left alone."""
    return (path / 'metadata.yaml').is_file() or (path.is_dir() and any(path.glob('*.mcap')))


def _repair_if_needed(path: pathlib.Path) -> None:
    """Reindex a bag a crash left unreadable, and say so (stderr by default).

    Raises:
        BagError: A sqlite3 bag without metadata.yaml (only MCAP bags are repaired here).

    """
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        databases = sorted(p.name for p in path.glob('*.db3'))
        if databases:
            raise BagError(
                f'cannot read bag {path}: {databases[0]} has no metadata.yaml beside it (the '
                'recorder was killed before it closed the bag); only MCAP bags are repaired '
                f'here: run `ros2 bag reindex {path} -s sqlite3` on a full ROS install')
    from swarm_experiments.reindex import repair_if_needed  # reindex imports this module
    report = repair_if_needed(path)
    if report is not None:
        _log.warning('%s', report.summary())


def topic_counts(path: pathlib.Path) -> dict[str, tuple[str, int]]:
    """Return ``{topic: (msgtype, message count)}`` from a bag's metadata (reindexed if needed)."""
    _repair_if_needed(path)
    try:
        with Reader(path) as reader:
            return {name: (info.msgtype or '', info.msgcount)
                    for name, info in reader.topics.items()}
    except (ReaderError, FileNotFoundError) as error:
        raise BagError(f'cannot read bag {path}: {error}') from None
    except ZstdError as error:
        raise BagError(f'cannot read bag {path}: its zstd compression is corrupt: {error}') \
            from None


def read_messages(path: pathlib.Path, topics: Iterable[str] | None = None,
                  typestore: Typestore | None = None) -> Iterator[BagMessage]:
    """Yield the messages of ``topics`` (all when None) in log-time order.

    A bag a crash left without footer or metadata.yaml is first repaired (``reindex``).

    Raises:
        BagError: The bag is missing, unreadable or holds a malformed message.

    """
    wanted = None if topics is None else set(topics)
    _repair_if_needed(path)
    try:
        with Reader(path) as reader:
            connections = [c for c in reader.connections
                           if wanted is None or c.topic in wanted]
            if not connections:
                return  # rosbags reads an empty selection as "every topic"
            store = _bag_typestore(path, connections, typestore)
            for connection, timestamp, raw in reader.messages(connections=connections):
                try:
                    msg = store.deserialize_cdr(raw, connection.msgtype)
                except (ValueError, AssertionError, IndexError) as error:
                    raise BagError(
                        f'{path}: malformed {connection.msgtype} on {connection.topic} '
                        f'at {timestamp} ns: {error}') from None
                yield BagMessage(connection.topic, connection.msgtype, timestamp, msg)
    except (ReaderError, FileNotFoundError) as error:
        raise BagError(f'cannot read bag {path}: {error}') from None
    except ZstdError as error:
        raise BagError(f'cannot read bag {path}: its zstd compression is corrupt: {error}') \
            from None
