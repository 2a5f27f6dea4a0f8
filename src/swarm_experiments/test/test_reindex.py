"""reindex: bags a crash left without footer or metadata.yaml, repaired for both readers."""

import shutil

from bagtools import state_matrix, TYPESTORE
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
import pytest
from swarm_experiments.analysis import load_run
from swarm_experiments.bag import (BagError, BagWriter, is_bag_dir, read_messages,
                                   topic_counts, TopicQos)
from swarm_experiments.reindex import main, needs_reindex, reindex
import yaml

STATE = 'swarm_msgs/msg/StateMatrix'
TOPIC = '/ucla/states'


class Clock:
    """Monotonic seconds the test moves by hand."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def cdr(seq):
    return TYPESTORE.serialize_cdr(
        state_matrix('ucla', seq, seq, [1, 2], [[0.1 * seq, 0.0], [1.0, 1.0]], [[0.0, 0.0]] * 2),
        STATE)


def write_50hz(bag, clock, seqs):
    for seq in seqs:
        bag.write(TOPIC, 1_000_000_000 + seq * 20_000_000, cdr(seq))
        clock.now += 0.02
        bag.flush_if_due()


def killed_copy(bag_dir, name):
    """Copy the folder as a SIGKILL leaves it: what the operating system holds, nothing closed."""
    copy = bag_dir.parent / name
    shutil.copytree(bag_dir, copy)
    return copy


def mcap_seqs(bag_dir):
    (path,) = bag_dir.glob('*.mcap')
    with path.open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [msg.seq for _, _, _, msg in reader.iter_decoded_messages()]


@pytest.fixture
def writing(tmp_path):
    clock = Clock()
    bag = BagWriter(tmp_path / 'bag', TYPESTORE, flush_period_s=0.5, clock=clock).open()
    bag.add_topic(TOPIC, STATE, [TopicQos(depth=10)])
    yield bag, clock
    bag.close()


def test_a_killed_writer_loses_at_most_one_flush_period(writing, tmp_path):
    bag, clock = writing
    write_50hz(bag, clock, range(60))  # 1.2 s: flushed at 0.5 s and 1.0 s
    killed = killed_copy(bag.path, 'killed')
    assert needs_reindex(killed) == 'metadata.yaml is missing, bag.mcap has no footer'
    report = reindex(killed)
    assert report.message_count == 50 and report.unreadable_bytes == 0
    assert report.span_ns == (1_000_000_000, 1_980_000_000)
    assert report.damaged_file is None
    text = report.summary()
    assert '50 messages, 1.0 s' in text and f'{TOPIC} ({STATE}): 50' in text
    assert needs_reindex(killed) is None
    assert sorted(p.name for p in killed.iterdir()) == ['killed.mcap', 'metadata.yaml']
    assert [m.msg.seq for m in read_messages(killed)] == list(range(50))
    assert mcap_seqs(killed) == list(range(50))
    # The same topic record (QoS, type hash) as a bag closed normally.
    bag.close()
    topics = [yaml.safe_load((p / 'metadata.yaml').read_text())['rosbag2_bagfile_information'][
        'topics_with_message_count'][0]['topic_metadata'] for p in (bag.path, killed)]
    assert topics[0] == topics[1]


def test_a_chunk_cut_short_is_reported_and_the_original_kept(writing):
    bag, clock = writing
    write_50hz(bag, clock, range(25))  # flushed at 0.5 s
    complete = bag.path.stat().st_size, (bag.path / 'bag.mcap').stat().st_size
    write_50hz(bag, clock, range(25, 50))
    killed = killed_copy(bag.path, 'killed')
    mcap = killed / 'bag.mcap'
    with mcap.open('r+b') as stream:  # the second chunk half written
        stream.truncate(complete[1] + (mcap.stat().st_size - complete[1]) // 2)
    report = reindex(killed)
    assert report.message_count == 25
    assert report.unreadable_bytes > 0 and report.unreadable_what == 'a chunk cut short'
    assert report.damaged_file == killed / 'bag.mcap.damaged' and report.damaged_file.exists()
    assert 'NOT recovered: the last' in report.summary()
    assert [m.msg.seq for m in read_messages(killed)] == list(range(25))
    assert mcap_seqs(killed) == list(range(25))


def test_a_stale_metadata_yaml_beside_a_footerless_file_is_replaced(writing, tmp_path):
    bag, clock = writing
    write_50hz(bag, clock, range(30))
    killed = killed_copy(bag.path, 'killed')
    (killed / 'metadata.yaml').write_text('rosbag2_bagfile_information: {message_count: 0}\n')
    assert needs_reindex(killed) == 'bag.mcap has no footer'
    assert reindex(killed).message_count == 25
    assert topic_counts(killed) == {TOPIC: (STATE, 25)}


def test_reading_a_crashed_bag_repairs_it_first(writing, caplog):
    bag, clock = writing
    write_50hz(bag, clock, range(30))
    killed = killed_copy(bag.path, 'killed')
    assert is_bag_dir(killed)
    assert topic_counts(killed) == {TOPIC: (STATE, 25)}
    assert 'reindexed (metadata.yaml is missing' in caplog.text
    assert len(list(read_messages(killed))) == 25


def test_analysis_finds_a_bag_without_metadata(writing, tmp_path):
    bag, clock = writing
    write_50hz(bag, clock, range(30))
    run = tmp_path / 'run'
    shutil.copytree(bag.path, run / 'bags' / 'ucla')
    loaded = load_run(run)
    assert list(loaded.sites) == ['ucla']
    assert (run / 'bags' / 'ucla' / 'metadata.yaml').exists()


@pytest.mark.parametrize('content', [b'', b'\x89MCAP0\r\n', b'\x89MC'])
def test_an_empty_bag_is_named_empty_and_left_readable(tmp_path, content, capsys):
    bag = tmp_path / 'ucla'
    bag.mkdir()
    (bag / 'ucla.mcap').write_bytes(content)
    assert main([str(bag)]) == 1
    out = capsys.readouterr().out
    assert f'{bag}: reindexed' in out and 'EMPTY, no message recovered' in out
    assert list(read_messages(bag)) == [] and mcap_seqs(bag) == []
    assert not (bag / 'ucla.mcap.damaged').exists()


def test_command_leaves_an_intact_bag_alone_and_names_what_is_not_a_bag(
        writing, tmp_path, capsys):
    bag, clock = writing
    write_50hz(bag, clock, range(5))
    bag.close()
    assert main([str(bag.path)]) == 0
    assert 'intact' in capsys.readouterr().out
    assert main([str(bag.path), '--force']) == 0
    assert '5 messages' in capsys.readouterr().out
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'notmcap').mkdir()
    (tmp_path / 'notmcap' / 'x.mcap').write_bytes(b'SQLite format 3\x00')
    assert main([str(tmp_path / 'empty'), str(tmp_path / 'notmcap'),
                 str(tmp_path / 'missing')]) == 1
    err = capsys.readouterr().err
    assert f'reindex: {tmp_path / "empty"}: no .mcap file or metadata.yaml' in err
    assert 'x.mcap is not an MCAP file' in err
    assert f'{tmp_path / "missing"}: no .mcap file' in err
    with pytest.raises(BagError, match='expected one .mcap file, found none'):
        reindex(tmp_path / 'empty')


def test_a_channel_without_a_ros_schema_is_reported_once_with_its_lost_messages(tmp_path):
    bag = tmp_path / 'json'
    bag.mkdir()
    with (bag / 'json.mcap').open('wb') as stream:
        writer = Writer(stream)
        writer.start()
        schema = writer.register_schema('point', 'jsonschema', b'{}')
        channel = writer.register_channel('/points', 'json', schema)
        for k in range(5):
            writer.add_message(channel, log_time=k, data=b'{}', publish_time=k)
        writer.finish()
    report = reindex(bag, 'forced')
    assert report.skipped == 5
    assert report.problems == (
        '/points: messages not copied (no usable channel): 5',
        'channel /points has no ROS 2 schema: not copied')
