"""Test helpers: bags shaped as ``ros2 bag record`` (Jazzy) writes them; an independent check.

``write_ros2_bag`` does not use rosbags' writer (the one the recorder uses): it writes the files
the way rosbag2 Jazzy does (rosbag2_storage_mcap / rosbag2_storage_sqlite3 and
rosbag2_storage/yaml.hpp on the ``jazzy`` branch), so ``analyze`` is checked against that format,
not against itself:

* folder ``<bag>/`` with ``<bag>_0.mcap`` or ``<bag>_0.db3`` and ``metadata.yaml`` version 9
  (``offered_qos_profiles`` a YAML list of maps with policy names, ``type_description_hash``,
  ``files``, ``custom_data``, ``ros_distro: jazzy``);
* MCAP: profile ``ros2``, schemas ``ros2msg`` (the ``.msg`` text plus its dependencies), channels
  ``cdr`` with ``offered_qos_profiles`` (a YAML string) and ``topic_type_hash`` metadata, a
  ``rosbag2`` metadata record holding the serialized metadata; chunks uncompressed (rosbag2's
  default), zstd (``--storage-preset-profile zstd_fast``) or lz4;
* or file compression (``--compression-mode file --compression-format zstd``): the storage file
  compressed whole as ``<bag>_0.<ext>.zstd``; or message compression (``--compression-mode
  message``, sqlite3): each message's data compressed;
* sqlite3: schema version 4 (tables ``schema``, ``metadata``, ``topics``,
  ``message_definitions``, ``messages``).

``check_with_mcap_ros2`` reads an MCAP bag with the ``mcap`` package and mcap_ros2's decoder
(what Foxglove uses), not with rosbags.
"""

from __future__ import annotations

import pathlib
import sqlite3
from typing import Any

from backports import zstd
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer as McapFileWriter
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys.store import Typestore
import yaml

INFINITE = {'sec': 9223372036, 'nsec': 854775807}


def qos_profile(reliability: str = 'reliable', durability: str = 'volatile',
                depth: int = 10) -> dict[str, Any]:
    """One offered QoS profile as rosbag2 Jazzy (metadata version 9) writes it."""
    return {'history': 'keep_last', 'depth': depth, 'reliability': reliability,
            'durability': durability, 'deadline': dict(INFINITE), 'lifespan': dict(INFINITE),
            'liveliness': 'automatic', 'liveliness_lease_duration': dict(INFINITE),
            'avoid_ros_namespace_conventions': False}


def write_ros2_bag(path: pathlib.Path, storage: str, typestore: Typestore,
                   topics: dict[str, str], messages: list[tuple[str, int, Any]],
                   compression: str = 'none') -> None:
    """Write ``(topic, receive time ns, message)`` as ``ros2 bag record -o <path>`` would.

    Args:
        path: The bag folder to create (its name names the storage file).
        storage: ``mcap`` or ``sqlite3``.
        typestore: Knows every type of ``topics``.
        topics: Absolute topic name to type, in the order the recorder discovered them.
        messages: In receive order.
        compression: ``none``; ``zstd`` or ``lz4`` (MCAP chunks); ``file`` (the whole file,
            zstd); ``message`` (each message, zstd: sqlite3 only, as in rosbag2).

    """
    path.mkdir(parents=True)
    suffix = {'mcap': 'mcap', 'sqlite3': 'db3'}[storage]
    file_name = f'{path.name}_0.{suffix}'
    stored_name = file_name + ('.zstd' if compression == 'file' else '')
    counts = dict.fromkeys(topics, 0)
    for topic, _, _ in messages:
        counts[topic] += 1
    qos = {topic: [qos_profile(durability='transient_local', depth=1)]
           if topic.endswith('/leader/path') else [qos_profile()] for topic in topics}
    hashes = {topic: typestore.hash_rihs01(msgtype) for topic, msgtype in topics.items()}
    times = [ns for _, ns, _ in messages] or [0]
    start, duration = min(times), max(times) - min(times)
    topic_metadata = [
        {'topic_metadata': {'name': topic, 'type': msgtype, 'serialization_format': 'cdr',
                            'offered_qos_profiles': qos[topic],
                            'type_description_hash': hashes[topic]},
         'message_count': counts[topic]}
        for topic, msgtype in topics.items()]
    metadata = {'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': storage,
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': len(messages),
        'topics_with_message_count': topic_metadata,
        'compression_format': 'zstd' if compression in ('file', 'message') else '',
        'compression_mode': compression.upper() if compression in ('file', 'message') else '',
        'relative_file_paths': [stored_name],
        'files': [{'path': stored_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': len(messages)}],
        'custom_data': None, 'ros_distro': 'jazzy'}}
    rows = [(topic, ns, typestore.serialize_cdr(msg, topics[topic]).tobytes())
            for topic, ns, msg in messages]
    if compression == 'message':
        rows = [(topic, ns, zstd.compress(data)) for topic, ns, data in rows]
    text = yaml.safe_dump(metadata, sort_keys=False)
    if storage == 'mcap':
        _write_mcap(path / file_name, typestore, topics, qos, hashes, rows, text,
                    CompressionType[compression.upper()] if compression in ('zstd', 'lz4')
                    else CompressionType.NONE)
    else:
        _write_db3(path / file_name, typestore, topics, qos, hashes, rows, text)
    if compression == 'file':
        uncompressed = path / file_name
        (path / stored_name).write_bytes(zstd.compress(uncompressed.read_bytes()))
        uncompressed.unlink()
    (path / 'metadata.yaml').write_text(text)


def _write_mcap(file: pathlib.Path, typestore: Typestore, topics: dict[str, str],
                qos: dict[str, list[dict[str, Any]]], hashes: dict[str, str],
                rows: list[tuple[str, int, bytes]], metadata_text: str,
                compression: CompressionType) -> None:
    with file.open('wb') as stream:
        writer = McapFileWriter(stream, compression=compression)
        writer.start(profile='ros2', library='libmcap 1.4.0')
        schemas: dict[str, int] = {}
        channels = {}
        for topic, msgtype in topics.items():
            if msgtype not in schemas:
                text = typestore.generate_msgdef(msgtype, ros_version=2)[0]
                schemas[msgtype] = writer.register_schema(msgtype, 'ros2msg', text.encode())
            channels[topic] = writer.register_channel(
                topic, 'cdr', schemas[msgtype],
                {'offered_qos_profiles': yaml.safe_dump(qos[topic], sort_keys=False),
                 'topic_type_hash': hashes[topic]})
        for topic, ns, data in rows:
            writer.add_message(channels[topic], log_time=ns, data=data, publish_time=ns)
        writer.add_metadata('rosbag2', {'serialized_metadata': metadata_text})
        writer.finish()


def _write_db3(file: pathlib.Path, typestore: Typestore, topics: dict[str, str],
               qos: dict[str, list[dict[str, Any]]], hashes: dict[str, str],
               rows: list[tuple[str, int, bytes]], metadata_text: str) -> None:
    with sqlite3.connect(file) as db:
        db.executescript("""
            CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
            CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL,
                                  metadata TEXT NOT NULL);
            CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                                serialization_format TEXT NOT NULL,
                                offered_qos_profiles TEXT NOT NULL,
                                type_description_hash TEXT NOT NULL);
            CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
                                             encoding TEXT NOT NULL,
                                             encoded_message_definition TEXT NOT NULL,
                                             type_description_hash TEXT NOT NULL);
            CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                                  timestamp INTEGER NOT NULL, data BLOB NOT NULL);
            CREATE INDEX timestamp_idx ON messages (timestamp ASC);
            INSERT INTO schema (schema_version, ros_distro) VALUES (4, 'jazzy');
        """)
        db.execute('INSERT INTO metadata (metadata_version, metadata) VALUES (9, ?)',
                   (metadata_text,))
        ids = {}
        for number, (topic, msgtype) in enumerate(topics.items(), start=1):
            db.execute('INSERT INTO topics VALUES (?, ?, ?, ?, ?, ?)',
                       (number, topic, msgtype, 'cdr',
                        yaml.safe_dump(qos[topic], sort_keys=False), hashes[topic]))
            ids[topic] = number
        for msgtype in dict.fromkeys(topics.values()):
            text = typestore.generate_msgdef(msgtype, ros_version=2)[0]
            db.execute('INSERT INTO message_definitions (topic_type, encoding, '
                       'encoded_message_definition, type_description_hash) VALUES (?, ?, ?, ?)',
                       (msgtype, 'ros2msg', text, typestore.hash_rihs01(msgtype)))
        db.executemany('INSERT INTO messages (timestamp, topic_id, data) VALUES (?, ?, ?)',
                       [(ns, ids[topic], data) for topic, ns, data in rows])


def check_with_mcap_ros2(bag: pathlib.Path) -> dict[str, list[Any]]:
    """Decode every message of the MCAP bag ``bag`` with mcap_ros2; return them per topic.

    Checks what a ROS tool relies on: profile ``ros2``, ``ros2msg`` schemas named as ROS names
    types, ``cdr`` channels, and the counts per topic of metadata.yaml equal to the file's.
    """
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap'
    (file_name,) = info['relative_file_paths']
    expected = {t['topic_metadata']['name']: (t['topic_metadata']['type'], t['message_count'])
                for t in info['topics_with_message_count']}
    decoded: dict[str, list[Any]] = {topic: [] for topic in expected}
    with (bag / pathlib.Path(file_name).name).open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None, 'no MCAP summary'
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == 'cdr', channel
            assert schema.encoding == 'ros2msg', schema.name
            assert expected[channel.topic][0] == schema.name, channel.topic
            assert schema.name.split('/')[1] == 'msg', schema.name  # pkg/msg/Type
        for _, channel, _, message in reader.iter_decoded_messages(log_time_order=True):
            decoded[channel.topic].append(message)
    assert {topic: len(messages) for topic, messages in decoded.items()} == \
        {topic: count for topic, (_, count) in expected.items()}
    assert sum(len(m) for m in decoded.values()) == info['message_count']
    return decoded
