"""Bags any ROS tool reads: ours decode with mcap_ros2; ``ros2 bag record``'s load in analyze."""

import sqlite3

from bagtools import link_stats, path_msg, state_matrix, T, TYPES, TYPESTORE, write_bag
import numpy as np
import pytest
from ros2bag import check_with_mcap_ros2, write_ros2_bag
from swarm_experiments.analysis import load_run, read_site_bag, summarize
from swarm_experiments.bag import read_messages, topic_counts
from swarm_experiments.errors import AnalysisError

S = 1_000_000_000


def site_topics(site):
    return {f'/{site}/{topic}': msgtype for topic, msgtype in TYPES.items()}


def ucla_messages(count=30):
    """Leader 0 of UCLA moving along +x; UC's two robots as its bridge delivered them."""
    messages = [('/ucla/leader/path', 1, path_msg([(0.0, 0.0), (3.0, 0.0)]))]
    for k in range(count):
        messages.append(('/ucla/states', k * S // 10, state_matrix(
            'ucla', k, k * S // 10, [0, 1], [[0.01 * k, 0.0], [0.0, 1.0]],
            [[0.1, 0.0], [0.0, 0.0]], leader_id=0)))
        messages.append(('/ucla/remote/states', k * S // 10 + S // 100, state_matrix(
            'uc', k, k * S // 10, [101, 102], [[1.0, 1.0], [1.0, 1.5]],
            [[0.0, 0.0], [0.0, 0.0]])))
    messages.append(('/ucla/bridge/link_stats', 2 * S, link_stats('ucla', 'uc', 30, 29)))
    return sorted(messages, key=lambda item: item[1])


def test_our_bag_decodes_with_mcap_ros2_and_matches_metadata(tmp_path):
    bag = tmp_path / 'ucla'
    write_bag(bag, 'ucla', [(topic.removeprefix('/ucla/'), ns, msg)
                            for topic, ns, msg in ucla_messages()])
    decoded = check_with_mcap_ros2(bag)
    assert [m.seq for m in decoded['/ucla/states']] == list(range(30))
    assert decoded['/ucla/states'][3].x == pytest.approx([0.03, 0.0])
    assert decoded['/ucla/leader/path'][0].poses[1].pose.position.x == 3.0
    assert decoded['/ucla/bridge/link_stats'][0].peer == 'uc'


@pytest.mark.parametrize('storage, compression', [
    ('mcap', 'none'), ('mcap', 'zstd'), ('mcap', 'lz4'), ('mcap', 'file'), ('sqlite3', 'none'),
    ('sqlite3', 'file'), ('sqlite3', 'message')])
def test_ros2_bag_record_bags_read_message_for_message(tmp_path, storage, compression):
    bag = tmp_path / 'ucla'
    sent = ucla_messages()
    write_ros2_bag(bag, storage, TYPESTORE, site_topics('ucla'), sent, compression)
    files = sorted(p.name for p in bag.iterdir())
    stored = f'ucla_0.{"mcap" if storage == "mcap" else "db3"}' + \
        ('.zstd' if compression == 'file' else '')
    assert files == ['metadata.yaml', stored]
    counts = topic_counts(bag)
    assert counts['/ucla/states'] == ('swarm_msgs/msg/StateMatrix', 30)
    assert counts['/ucla/leader/path'] == ('nav_msgs/msg/Path', 1)
    received = list(read_messages(bag))
    assert [(m.topic, m.log_time_ns) for m in received] == [(t, ns) for t, ns, _ in sent]
    assert [m.msg.seq for m in received if m.topic == '/ucla/states'] == list(range(30))
    assert sorted(p.name for p in bag.iterdir()) == files, 'reading changed the bag'
    if storage == 'mcap' and compression != 'file':
        check_with_mcap_ros2(bag)  # the helper's bag is what mcap_ros2 expects too


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_analyze_accepts_ros2_bag_record_bags(tmp_path, storage):
    run = tmp_path / 'run'
    write_ros2_bag(run / 'bags' / 'ucla', storage, TYPESTORE, site_topics('ucla'),
                   ucla_messages())
    uc = [('/uc/states', k * S // 10, state_matrix('uc', k, k * S // 10, [101, 102],
                                                   [[1.0, 1.0], [1.0, 1.5]], [[0, 0], [0, 0]]))
          for k in range(30)]
    write_ros2_bag(run / 'bags' / 'uc', storage, TYPESTORE, {'/uc/states': TYPES['states']}, uc)
    loaded = load_run(run)
    assert loaded.view == 'ucla', 'the site whose matrices name a leader'
    assert len(loaded.frames) == 30
    assert loaded.frames[-1].ids.tolist() == [0, 1, 101, 102]
    np.testing.assert_allclose(loaded.sites['ucla'].leader_path, [[0.0, 0.0], [3.0, 0.0]])
    assert loaded.sites['ucla'].link_stats['uc']['received'] == 29
    summary = summarize(loaded)
    assert summary['sites'] == ['uc', 'ucla']
    assert summary['robots_per_site'] == {'uc': 2, 'ucla': 2}
    assert summary['messages_in_bags']['ucla'] == {'states': 30, 'remote_states': 30,
                                                   'remote_states_by_site': {'uc': 30}}


def test_a_bag_without_the_sites_topics_is_named(tmp_path):
    bag = tmp_path / 'rosbag2_2026_12_17-09_00_00'
    write_ros2_bag(bag, 'mcap', TYPESTORE, {'/chatter': 'std_msgs/msg/String'},
                   [('/chatter', 1, T['std_msgs/msg/String'](data='hi'))])
    with pytest.raises(AnalysisError, match=r'no /<site>/states topic.*/chatter'):
        read_site_bag(bag)


def test_a_bag_ros2_bag_record_named_itself_is_read_as_its_site(tmp_path):
    run = tmp_path / 'run'
    write_ros2_bag(run / 'bags' / 'rosbag2_2026_12_17-09_00_00', 'mcap', TYPESTORE,
                   site_topics('ucla'), ucla_messages(5))
    loaded = load_run(run)
    assert list(loaded.sites) == ['ucla'] and len(loaded.frames) == 5
    write_ros2_bag(run / 'bags' / 'ucla', 'sqlite3', TYPESTORE, site_topics('ucla'),
                   ucla_messages(5))
    with pytest.raises(AnalysisError, match="two bags of site 'ucla'"):
        load_run(run)


def test_a_bag_of_several_sites_under_another_name_is_refused(tmp_path):
    bag = tmp_path / 'everything'
    topics = {'/ucla/states': TYPES['states'], '/uc/states': TYPES['states']}
    write_ros2_bag(bag, 'sqlite3', TYPESTORE, topics, [])
    with pytest.raises(AnalysisError, match=r'several sites \(uc, ucla\).*name the bag folder'):
        read_site_bag(bag)


def _lose_the_file(bag):
    (bag / 'ucla_0.db3').unlink()


def _spoil_the_database(bag):
    (bag / 'ucla_0.db3').write_bytes(b'not sqlite' * 100)


def _spoil_the_compression(bag):
    (bag / 'ucla_0.db3.zstd').write_bytes(b'not zstd' * 100)


def _lose_the_metadata(bag):
    (bag / 'metadata.yaml').unlink()


def _from_the_future(bag):
    text = (bag / 'metadata.yaml').read_text()
    (bag / 'metadata.yaml').write_text(text.replace('version: 9', 'version: 99'))


def _lose_the_definitions(bag):
    with sqlite3.connect(bag / 'ucla_0.db3') as db:
        db.execute('DELETE FROM message_definitions')


def _spoil_a_definition(bag):
    with sqlite3.connect(bag / 'ucla_0.db3') as db:
        db.execute("UPDATE message_definitions SET encoded_message_definition = 'int32 ?!' "
                   "WHERE topic_type = 'swarm_msgs/msg/StateMatrix'")


@pytest.mark.parametrize('compression, damage, match', [
    ('none', _lose_the_file, r'database files are missing: .*ucla_0.db3'),
    ('none', _spoil_the_database, r'ucla_0.db3: file is not a database'),
    ('file', _spoil_the_compression, r'its zstd compression is corrupt'),
    ('none', _lose_the_metadata, r'ucla_0.db3 has no metadata.yaml .*ros2 bag reindex'),
    ('none', _from_the_future, r'version 99 not supported'),
    ('none', _lose_the_definitions, r'/ucla/states \(swarm_msgs/msg/StateMatrix\): the bag '
                                    'holds no definition'),
    ('none', _spoil_a_definition, r'the definition of swarm_msgs/msg/StateMatrix '
                                  r'\(/ucla/states\) in the bag cannot be read')])
def test_a_bag_that_cannot_be_read_is_named_with_the_problem(tmp_path, compression, damage,
                                                             match):
    run = tmp_path / 'run'
    write_ros2_bag(run / 'bags' / 'ucla', 'sqlite3', TYPESTORE, site_topics('ucla'),
                   ucla_messages(3), compression)
    damage(run / 'bags' / 'ucla')
    with pytest.raises(AnalysisError, match=rf'(cannot read bag )?.*run/bags/ucla: .*{match}'):
        load_run(run)
