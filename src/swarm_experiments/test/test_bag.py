"""The bag module: QoS records, writing MCAP bags with metadata.yaml, reading them back."""

import pathlib

from bagtools import state_matrix, TYPESTORE
import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosReliability
from swarm_experiments.bag import (BagError, BagWriter, build_typestore, read_messages,
                                   topic_counts, TopicQos)
import yaml

STATE = 'swarm_msgs/msg/StateMatrix'


def test_topic_qos_converts_policies_and_infinite_durations():
    qos = TopicQos(reliability='best_effort', durability='transient_local', depth=3,
                   deadline_ns=1_500_000_000).to_rosbags()
    assert qos.reliability is QosReliability.BEST_EFFORT
    assert qos.durability is QosDurability.TRANSIENT_LOCAL
    assert qos.depth == 3
    assert (qos.deadline.sec, qos.deadline.nsec) == (1, 500_000_000)
    assert (qos.lifespan.sec, qos.lifespan.nsec) == (9223372036, 854775807)


@pytest.mark.parametrize('field', ['reliability', 'durability', 'history', 'liveliness'])
def test_topic_qos_rejects_unknown_policy(field):
    with pytest.raises(BagError, match='unknown QoS policy value'):
        TopicQos(**{field: 'sometimes'}).to_rosbags()


def test_written_bag_reads_back_message_for_message(tmp_path):
    path = tmp_path / 'bag'
    sent = [state_matrix('ucla', seq, 1000 + seq, [0, 1, 2], np.arange(6.0) + seq,
                         np.ones(6) * seq, leader_id=0) for seq in range(20)]
    with BagWriter(path, TYPESTORE) as bag:
        bag.add_topic('/ucla/states', STATE, [TopicQos(depth=10)])
        for seq, msg in enumerate(sent):
            bag.write('/ucla/states', 5000 + seq, TYPESTORE.serialize_cdr(msg, STATE))
        assert bag.counts == {'/ucla/states': 20}
    metadata = yaml.safe_load((path / 'metadata.yaml').read_text())
    info = metadata['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 20
    assert list(path.glob('*.mcap'))
    assert topic_counts(path) == {'/ucla/states': (STATE, 20)}
    received = list(read_messages(path))
    assert [m.log_time_ns for m in received] == [5000 + s for s in range(20)]
    for original, back in zip(sent, received):
        assert back.msg.seq == original.seq
        assert back.msg.leader_id == 0
        np.testing.assert_array_equal(back.msg.x, original.x)
        np.testing.assert_array_equal(back.msg.vy, original.vy)


def test_reading_uses_the_bags_own_definitions(tmp_path):
    # A reader without swarm_msgs installed still decodes the bag (definitions are inside).
    path = tmp_path / 'bag'
    with BagWriter(path, TYPESTORE) as bag:
        bag.add_topic('/uc/states', STATE)
        bag.write('/uc/states', 1, TYPESTORE.serialize_cdr(
            state_matrix('uc', 7, 1, [101], [[0.5, 0.25]], [[0.0, 0.0]]), STATE))
    (message,) = read_messages(path)
    assert (message.msg.site, message.msg.seq, float(message.msg.y[0])) == ('uc', 7, 0.25)


def test_writer_refuses_an_existing_bag_and_unknown_types(tmp_path):
    (tmp_path / 'exists').mkdir()
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'exists', TYPESTORE)
    with BagWriter(tmp_path / 'bag', TYPESTORE) as bag:
        with pytest.raises(BagError, match='not in the typestore'):
            bag.add_topic('/x', 'nobody_msgs/msg/Nothing')
        bag.add_topic('/ucla/states', STATE)
        with pytest.raises(BagError, match='added twice'):
            bag.add_topic('/ucla/states', STATE)
        with pytest.raises(BagError, match='was not added'):
            bag.write('/other', 0, b'')
    with pytest.raises(BagError, match="unknown storage 'zip'"):
        BagWriter(tmp_path / 'bag2', TYPESTORE, storage='zip')


def test_reading_a_missing_bag_names_it(tmp_path):
    with pytest.raises(BagError, match='cannot read bag .*missing'):
        list(read_messages(tmp_path / 'missing'))


def test_typestore_needs_msg_files(tmp_path):
    with pytest.raises(BagError, match='no .msg files for empty_msgs'):
        build_typestore({'empty_msgs': tmp_path})
    (tmp_path / 'Bad.msg').write_text('@@@\n')
    with pytest.raises(BagError, match='cannot read message definition .*Bad.msg'):
        build_typestore({'bad_msgs': tmp_path})
    (tmp_path / 'Bad.msg').unlink()
    (tmp_path / 'Pair.msg').write_text('float64 a\nint32 b\n')
    store = build_typestore({'pair_msgs': pathlib.Path(tmp_path)})
    assert 'pair_msgs/msg/Pair' in store.fielddefs


def test_flush_hands_messages_to_the_file_on_schedule(tmp_path):
    now = [0.0]
    data = TYPESTORE.serialize_cdr(state_matrix('uc', 1, 1, [101], [[0.5, 0.25]], [[0, 0]]),
                                   STATE)
    with BagWriter(tmp_path / 'bag', TYPESTORE, flush_period_s=0.5,
                   clock=lambda: now[0]) as bag:
        mcap = tmp_path / 'bag' / 'bag.mcap'
        header = mcap.stat().st_size
        assert header > 0, 'the MCAP header is written as the bag opens'
        bag.add_topic('/uc/states', STATE)
        assert not bag.flush_if_due(), 'nothing written yet'
        bag.write('/uc/states', 1, data)
        now[0] = 0.49
        assert not bag.flush_if_due() and mcap.stat().st_size == header
        now[0] = 0.5
        assert bag.flush_if_due() and mcap.stat().st_size > header
        assert not bag.flush_if_due(), 'flushed: nothing pending'
        assert bag.flush_check_period_s == pytest.approx(0.125)


def test_flush_commits_a_sqlite3_bag(tmp_path):
    import sqlite3
    now = [0.0]
    with BagWriter(tmp_path / 'bag', TYPESTORE, storage='sqlite3',
                   clock=lambda: now[0]) as bag:
        bag.add_topic('/uc/states', STATE)
        bag.write('/uc/states', 1, TYPESTORE.serialize_cdr(
            state_matrix('uc', 1, 1, [101], [[0.5, 0.25]], [[0, 0]]), STATE))
        now[0] = 1.0
        assert bag.flush_if_due()
        (db,) = (tmp_path / 'bag').glob('*.db3')
        with sqlite3.connect(db) as other:
            assert other.execute('select count(*) from messages').fetchone() == (1,)
