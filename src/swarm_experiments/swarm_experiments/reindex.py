"""Repair a rosbag2 MCAP bag a crash left without footer, summary or metadata.yaml.

Pure module, and the ``reindex`` command (as ``ros2 bag reindex``). A recorder killed with
SIGKILL leaves an MCAP file that ends after its last flushed chunk (or inside the chunk it was
writing) and no metadata.yaml; neither rosbags nor the ``mcap`` reader opens it. ``reindex``
reads every complete record from the start (the ``mcap`` package's stream reader, which needs no
summary), writes them into a new MCAP file with its summary and footer and a metadata.yaml
(rosbags' writer, as the recorder does), and says what it recovered (messages per topic, time
span) and what it could not (the bytes after the last complete record: a chunk cut short).

The original file is deleted when every byte of it was read; otherwise it is kept beside the
new one as ``<name>.mcap.damaged``.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from dataclasses import dataclass
import datetime
import pathlib
import shutil
import struct
import sys
from typing import BinaryIO

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import get_types_from_idl, get_types_from_msg, get_typestore, Stores
from rosbags.typesys import TypesysError
from rosbags.typesys.store import Typestore
from swarm_experiments.bag import BAG_VERSION, is_bag_dir
from swarm_experiments.errors import BagError
from swarm_msgs_py.fault_log import FaultLog

MCAP_MAGIC = b'\x89MCAP0\r\n'
_CHUNK_OPCODE = 0x06
# A temporary bag folder inside the bag being repaired (removed when done).
_WORK_DIR = '.reindex'


@dataclass(frozen=True)
class TopicRecovered:
    """The messages of one topic found in a damaged bag.

    Attributes:
        topic: Topic name.
        msgtype: Its type, e.g. ``swarm_msgs/msg/StateMatrix``.
        count: Messages recovered.
        first_ns: Log time of the first one, ns (0 when none).
        last_ns: Log time of the last one, ns (0 when none).

    """

    topic: str
    msgtype: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0


@dataclass(frozen=True)
class ReindexReport:
    """What ``reindex`` recovered from a bag and what it could not.

    Attributes:
        path: The bag folder.
        reason: Why it needed repair (``needs_reindex``), or ``forced``.
        topics: Per topic, the messages recovered, in the order the bag declared them.
        file_bytes: Size of the damaged MCAP file.
        unreadable_bytes: Bytes after the last complete record (0: nothing lost on disk).
        unreadable_what: What those bytes began with (``a chunk cut short``...).
        skipped: Messages of channels without a usable schema (not copied).
        damaged_file: Where the original file was kept (None: deleted, all of it was read).
        problems: Channels that could not be copied, and why.

    """

    path: pathlib.Path
    reason: str
    topics: tuple[TopicRecovered, ...]
    file_bytes: int
    unreadable_bytes: int = 0
    unreadable_what: str = ''
    skipped: int = 0
    damaged_file: pathlib.Path | None = None
    problems: tuple[str, ...] = ()

    @property
    def message_count(self) -> int:
        """Messages recovered, all topics."""
        return sum(t.count for t in self.topics)

    @property
    def empty(self) -> bool:
        """Whether no message at all was recovered."""
        return self.message_count == 0

    @property
    def span_ns(self) -> tuple[int, int]:
        """Log times of the first and last message recovered, ns ((0, 0) when empty)."""
        times = [t for t in self.topics if t.count]
        if not times:
            return (0, 0)
        return (min(t.first_ns for t in times), max(t.last_ns for t in times))

    def summary(self) -> str:
        """Return a few lines saying what was recovered and what was not."""
        first, last = self.span_ns
        if self.empty:
            head = (f'{self.path}: reindexed ({self.reason}): EMPTY, no message recovered from '
                    f'{self.file_bytes} bytes (the writer stopped before it flushed any); the '
                    'bag now opens with no messages')
        else:
            head = (f'{self.path}: reindexed ({self.reason}): {self.message_count} messages, '
                    f'{(last - first) / 1e9:.1f} s from {_utc(first)} to {_utc(last)} UTC')
        lines = [head]
        lines += [f'  {t.topic} ({t.msgtype}): {t.count}' for t in self.topics]
        if self.unreadable_bytes:
            lines.append(f'  NOT recovered: the last {self.unreadable_bytes} bytes '
                         f'({self.unreadable_what}; the messages of at most the last flush '
                         'period)')
        if self.skipped:
            lines.append(f'  NOT recovered: {self.skipped} messages of channels without a '
                         'usable schema')
        lines += [f'  {problem}' for problem in self.problems]
        if self.damaged_file is not None:
            lines.append(f'  the damaged original is kept as {self.damaged_file}')
        return '\n'.join(lines)


def _utc(ns: int) -> str:
    return datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc).strftime(
        '%Y-%m-%d %H:%M:%S.%f')[:-3]


def _mcap_files(path: pathlib.Path) -> list[pathlib.Path]:
    return sorted(p for p in path.glob('*.mcap') if p.is_file())


def _has_footer(mcap: pathlib.Path) -> bool:
    try:
        with mcap.open('rb') as stream:
            size = stream.seek(0, 2)
            if size < 2 * len(MCAP_MAGIC):
                return False
            stream.seek(-len(MCAP_MAGIC), 2)
            return stream.read() == MCAP_MAGIC
    except OSError as error:
        raise BagError(f'cannot read {mcap}: {error}') from None


def needs_reindex(path: pathlib.Path) -> str | None:
    """Return why the MCAP bag folder ``path`` needs ``reindex``, or None if it does not.

    None too for a folder that holds no ``.mcap`` file (not an MCAP bag: a reader says why).
    """
    files = _mcap_files(path) if path.is_dir() else []
    if not files:
        return None
    no_footer = [f.name for f in files if not _has_footer(f)]
    if not (path / 'metadata.yaml').is_file():
        return 'metadata.yaml is missing' + (f', {no_footer[0]} has no footer'
                                             if no_footer else '')
    if no_footer:
        return f'{no_footer[0]} has no footer'
    return None


class _Scan:
    """Complete records of a damaged MCAP file, copied into a rosbags writer as they come."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.store: Typestore = get_typestore(Stores.ROS2_JAZZY)
        self.schemas: dict[int, Schema] = {}
        self.connections: dict[int, Connection] = {}
        self.topics: dict[int, TopicRecovered] = {}
        self.skipped = 0
        # Per channel, why it was not copied and how many of its messages were lost with it.
        self.faults = FaultLog()
        self._refused: dict[int, str] = {}

    def _hash(self, schema: Schema) -> str:
        text = schema.data.decode()
        if schema.encoding == 'ros2idl':
            types = get_types_from_idl(text)
        else:
            types = get_types_from_msg(text, schema.name)
        self.store.register({k: v for k, v in types.items() if k not in self.store.fielddefs})
        return self.store.hash_rihs01(schema.name)

    def channel(self, channel: Channel) -> None:
        if channel.id in self.topics:
            return  # the summary section repeats the channels
        schema = self.schemas.get(channel.schema_id)
        if schema is None or schema.encoding not in ('ros2msg', 'ros2idl'):
            self._refuse(channel, f'channel {channel.topic} has no ROS 2 schema: not copied')
            return
        try:
            rihs01 = self._hash(schema)
            connection = self.writer.add_connection(
                channel.topic, schema.name, msgdef=schema.data.decode(), rihs01=rihs01,
                serialization_format=channel.message_encoding,
                offered_qos_profiles=parse_qos(channel.metadata.get('offered_qos_profiles', '')))
        except (TypesysError, WriterError, UnicodeDecodeError, ValueError, KeyError) as error:
            self._refuse(channel, f'channel {channel.topic} ({schema.name}) not copied: {error}')
            return
        self.connections[channel.id] = connection
        self.topics[channel.id] = TopicRecovered(channel.topic, schema.name)

    def _refuse(self, channel: Channel, why: str) -> None:
        self._refused[channel.id] = channel.topic
        self.faults.occurred(channel.topic, 'not copied', why, 0.0)

    def message(self, message: Message) -> None:
        connection = self.connections.get(message.channel_id)
        if connection is None:
            self.skipped += 1
            lost = self._refused.get(message.channel_id, f'channel id {message.channel_id}')
            self.faults.occurred(lost, 'messages not copied',
                                 f'{lost}: messages not copied (no usable channel)', 0.0)
            return
        self.writer.write(connection, message.log_time, message.data)
        topic = self.topics[message.channel_id]
        self.topics[message.channel_id] = TopicRecovered(
            topic.topic, topic.msgtype, topic.count + 1,
            message.log_time if not topic.count else min(topic.first_ns, message.log_time),
            max(topic.last_ns, message.log_time))

    def problems(self) -> tuple[str, ...]:
        """Return one line per refused channel (and per channel id never declared)."""
        return tuple(event.detail if event.cause == 'not copied'
                     else f'{event.detail}: {event.count}' for event in self.faults.current())


def _copy_records(source: BinaryIO, scan: _Scan) -> int:
    """Copy every complete record into ``scan``; return the offset after the last one."""
    reader = StreamReader(source, record_size_limit=None)
    good_end = 0
    try:
        for record in reader.records:
            if isinstance(record, Schema):
                scan.schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                scan.channel(record)
            elif isinstance(record, Message):
                scan.message(record)
            elif isinstance(record, DataEnd):
                return source.seek(0, 2)  # the summary that follows repeats what was read
            good_end = source.tell()
    except (EndOfFile, McapError, struct.error, ValueError):
        # The end of what a killed writer had flushed: whatever follows is cut short.
        pass
    return good_end


def reindex(path: pathlib.Path, reason: str | None = None) -> ReindexReport:
    """Rewrite the MCAP bag ``path`` from its complete records, with summary and metadata.yaml.

    Args:
        path: Bag folder holding one ``.mcap`` file (with or without metadata.yaml).
        reason: Why (default: ``needs_reindex``'s answer, or ``forced``).

    Raises:
        BagError: No bag folder, not exactly one MCAP file, not an MCAP file, or the new
            bag cannot be written.

    """
    try:
        return _reindex(path, reason)
    except OSError as error:
        raise BagError(f'cannot reindex {path}: {error}') from None


def _reindex(path: pathlib.Path, reason: str | None) -> ReindexReport:
    if not path.is_dir():
        raise BagError(f'cannot reindex {path}: no such bag folder')
    files = _mcap_files(path)
    if len(files) != 1:
        raise BagError(f'cannot reindex {path}: expected one .mcap file, found '
                       f'{[f.name for f in files] or "none"}')
    (source_path,) = files
    reason = reason or needs_reindex(path) or 'forced'
    size = source_path.stat().st_size
    with source_path.open('rb') as source:
        magic = source.read(len(MCAP_MAGIC))
        source.seek(0)
        if size and magic != MCAP_MAGIC[:len(magic)]:
            raise BagError(f'cannot reindex {path}: {source_path.name} is not an MCAP file')
        work = path / _WORK_DIR
        shutil.rmtree(work, ignore_errors=True)  # left by an interrupted reindex
        writer = Writer(work / path.name, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        try:
            writer.open()
            scan = _Scan(writer)
            good_end = _copy_records(source, scan) if size >= len(MCAP_MAGIC) else 0
            writer.close()
        except (WriterError, OSError) as error:
            shutil.rmtree(work, ignore_errors=True)
            raise BagError(f'cannot reindex {path}: {error}') from None
    unreadable = size - good_end if good_end else size
    what = ''
    if unreadable:
        with source_path.open('rb') as source:
            source.seek(good_end)
            opcode = source.read(1)
        what = ('a chunk cut short' if opcode == bytes([_CHUNK_OPCODE])
                else 'no complete record' if not good_end else 'a record cut short')
    kept = None
    if unreadable and good_end:
        kept = source_path.with_name(source_path.name + '.damaged')
        number = 1
        while kept.exists():  # an earlier repair's
            kept = source_path.with_name(f'{source_path.name}.damaged.{number}')
            number += 1
        source_path.rename(kept)
    else:
        source_path.unlink()
    new_dir = work / path.name
    (new_dir / f'{path.name}.mcap').rename(path / f'{path.name}.mcap')
    (new_dir / 'metadata.yaml').replace(path / 'metadata.yaml')  # last: the bag is whole
    shutil.rmtree(work)
    return ReindexReport(path, reason, tuple(scan.topics.values()), size, unreadable, what,
                         scan.skipped, kept, scan.problems())


def repair_if_needed(path: pathlib.Path) -> ReindexReport | None:
    """Reindex ``path`` if it needs it (``needs_reindex``); return the report or None."""
    reason = needs_reindex(path)
    return None if reason is None else reindex(path, reason)


def main(argv: Iterable[str] | None = None) -> int:
    """Command-line entry point of ``reindex``: 0 repaired or intact, 1 error or nothing saved."""
    parser = argparse.ArgumentParser(
        prog='reindex',
        description='Repair rosbag2 MCAP bags a crash left without footer or metadata.yaml.')
    parser.add_argument('bags', nargs='+', type=pathlib.Path, metavar='BAG',
                        help='bag folder (holding one .mcap file)')
    parser.add_argument('--force', action='store_true',
                        help='rewrite a bag even if it looks intact')
    args = parser.parse_args(None if argv is None else list(argv))
    status = 0
    for bag in args.bags:
        try:
            reason = needs_reindex(bag)
            if reason is None and not args.force:
                if not is_bag_dir(bag):
                    raise BagError(f'{bag}: no .mcap file or metadata.yaml: not a bag folder')
                print(f'{bag}: intact (footer and metadata.yaml present); nothing to do')
                continue
            report = reindex(bag, reason or 'forced')
        except BagError as error:
            print(f'reindex: {error}', file=sys.stderr)
            status = 1
            continue
        print(report.summary())
        if report.empty:
            status = 1
    return status


if __name__ == '__main__':
    sys.exit(main())
