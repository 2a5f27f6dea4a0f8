"""The recorder executable against publishers in this process: the bag holds what was sent."""

import pathlib
import signal

from ament_index_python.packages import get_package_prefix
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import pytest
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from ros2bag import check_with_mcap_ros2
from swarm_experiments.bag import read_messages, topic_counts, TopicQos
from swarm_experiments.errors import BagError
from swarm_experiments.recorder_node import (message_class, peer_topics, RecorderNode,
                                             subscription_qos)
from swarm_experiments.supervisor import ProcessSpec, stop_processes, Supervisor
from swarm_msgs.msg import StateMatrix, TagDetection, TagDetectionArray
from swarm_msgs_py.errors import ParameterError
from swarm_msgs_py.qos import DETECTION_QOS, LATCHED_QOS, STATE_QOS
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
import yaml

COUNT = 60


def recorder_exe():
    return pathlib.Path(get_package_prefix('swarm_experiments')) / 'lib' / \
        'swarm_experiments' / 'recorder'


def test_recorder_writes_every_message_with_the_offered_qos(tmp_path, ros_domain):
    domain = ros_domain
    bag = tmp_path / 'bag'
    with ros_context(domain) as context, executor_for(context) as executor:
        node = Node('test_publisher', namespace='/ucla', context=context)
        states_pub = node.create_publisher(StateMatrix, 'states', STATE_QOS)
        path_pub = node.create_publisher(Path, 'leader/path', LATCHED_QOS)
        detections_pub = node.create_publisher(TagDetectionArray, 'detections', DETECTION_QOS)
        executor.add_node(node)
        # Latched before the recorder exists: transient local must still deliver it.
        path = Path()
        path.header.frame_id = 'arena'
        for k in range(5):
            pose = PoseStamped()
            pose.pose.position.x = float(k)
            path.poses.append(pose)
        path_pub.publish(path)
        with Supervisor(tmp_path / 'logs') as supervisor:
            child = supervisor.start(ProcessSpec('ucla/recorder', (
                str(recorder_exe()), '--ros-args', '-r', '__ns:=/ucla',
                '-p', f'bag_path:={bag}',
                '-p', 'topics:=[states, leader/path, detections, /ucla/never_published]'),
                env={'ROS_DOMAIN_ID': str(domain)}))
            spin_until(executor, lambda: supervisor.check_alive() or (
                states_pub.get_subscription_count() > 0
                and detections_pub.get_subscription_count() > 0),
                DISCOVERY_TIMEOUT_S, 'the recorder to subscribe')
            sent = []

            def publish():
                if len(sent) < COUNT:
                    msg = StateMatrix(site='ucla', seq=len(sent), leader_id=-1)
                    msg.header.frame_id = 'arena'
                    msg.ids = [1, 2]
                    msg.x = [0.1 * len(sent), 1.0]
                    msg.y, msg.vx, msg.vy, msg.theta = [0.0, 2.0], [0.5, 0.0], [0.0, 0.0], \
                        [0.0, 0.0]
                    states_pub.publish(msg)
                    sent.append(msg)
                    detections = TagDetectionArray()
                    detections.detections = [TagDetection(id=len(sent), camera='top')]
                    detections_pub.publish(detections)
            node.create_timer(0.02, publish)
            spin_until(executor, lambda: len(sent) >= COUNT, 30.0, 'publishing')
            # Give the reliable stream its acknowledgements before stopping the recorder.
            spin_until(executor, lambda: states_pub.wait_for_all_acked(
                timeout=Duration(seconds=0.05)), 10.0, 'the recorder to acknowledge every state')
            used = stop_processes([child.process])
            assert used == [int(signal.SIGINT)], 'the recorder did not stop on SIGINT'
            assert child.process.returncode == 0, child.log_path.read_text()
        node.destroy_node()
    counts = topic_counts(bag)
    assert counts['/ucla/states'] == ('swarm_msgs/msg/StateMatrix', COUNT)
    assert counts['/ucla/leader/path'] == ('nav_msgs/msg/Path', 1)
    assert '/ucla/never_published' not in counts
    states = [m.msg for m in read_messages(bag, ['/ucla/states'])]
    assert [m.seq for m in states] == list(range(COUNT))
    assert [float(m.x[0]) for m in states] == pytest.approx([0.1 * k for k in range(COUNT)])
    (recorded_path,) = [m.msg for m in read_messages(bag, ['/ucla/leader/path'])]
    assert [p.pose.position.x for p in recorded_path.poses] == [0.0, 1.0, 2.0, 3.0, 4.0]
    # Best effort may drop under load; each recorded one is intact and in order.
    ids = [m.msg.detections[0].id for m in read_messages(bag, ['/ucla/detections'])]
    assert ids and ids == sorted(set(ids))
    topics = {t['topic_metadata']['name']: t['topic_metadata'] for t in yaml.safe_load(
        (bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information'][
            'topics_with_message_count']}
    assert topics['/ucla/leader/path']['offered_qos_profiles'][0]['durability'] == \
        'transient_local'
    assert topics['/ucla/detections']['offered_qos_profiles'][0]['reliability'] == \
        'best_effort'
    # An independent reader (mcap + mcap_ros2, as Foxglove) decodes every message.
    decoded = check_with_mcap_ros2(bag)
    assert {t: topics[t]['type'] for t in decoded} == {
        '/ucla/states': 'swarm_msgs/msg/StateMatrix', '/ucla/leader/path': 'nav_msgs/msg/Path',
        '/ucla/detections': 'swarm_msgs/msg/TagDetectionArray'}
    assert [m.seq for m in decoded['/ucla/states']] == list(range(COUNT))
    assert decoded['/ucla/states'][-1].x == pytest.approx([0.1 * (COUNT - 1), 1.0])
    assert [m.detections[0].id for m in decoded['/ucla/detections']] == ids


def test_subscription_qos_matches_every_publisher():
    mixed = subscription_qos([TopicQos(), TopicQos(reliability='best_effort')])
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    latched = subscription_qos([TopicQos(durability='transient_local')] * 2)
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    some_latched = subscription_qos([TopicQos(durability='transient_local'), TopicQos()])
    assert some_latched.durability == DurabilityPolicy.VOLATILE


@pytest.mark.parametrize('msgtype, match', [
    ('swarm_msgs/StateMatrix', 'not of the form'),
    ('nobody_msgs/msg/Thing', 'cannot import message type nobody_msgs/msg/Thing')])
def test_message_class_names_bad_types(msgtype, match):
    with pytest.raises(BagError, match=match):
        message_class(msgtype)


def test_recorder_refuses_missing_bag_path_and_unknown_storage(tmp_path, ros_domain):
    with ros_context(ros_domain) as context:
        with pytest.raises(BagError, match='bag_path is empty'):
            RecorderNode(context=context)
        with pytest.raises(ParameterError,
                           match="parameter storage is 'tape'; expected one of mcap, sqlite3"):
            RecorderNode(context=context, parameter_overrides=[
                Parameter('bag_path', value=str(tmp_path / 'unused-bag')),
                Parameter('storage', value='tape')])
        with pytest.raises(BagError, match="parameter topics: 'bad topic' is not a topic name: "
                                           'Invalid topic name'):
            RecorderNode(context=context, parameter_overrides=[
                Parameter('bag_path', value=str(tmp_path / 'unused-bag')),
                Parameter('topics', value=['states', 'bad topic'])])
    assert not (tmp_path / 'unused-bag').exists()


def test_recorder_executable_names_a_start_up_error_and_exits_1(tmp_path, ros_domain):
    (tmp_path / 'taken').mkdir()
    with Supervisor(tmp_path / 'logs') as supervisor:
        child = supervisor.start(ProcessSpec('ucla/recorder', (
            str(recorder_exe()), '--ros-args', '-p', f'bag_path:={tmp_path / "taken"}'),
            env={'ROS_DOMAIN_ID': str(ros_domain)}))
        assert child.process.wait(timeout=60) == 1
    log = child.log_path.read_text()
    assert 'cannot start: ' in log and 'exists already' in log, log
    assert 'Traceback' not in log


def test_discovery_period_is_validated_and_applied_live(tmp_path, ros_domain):
    with ros_context(ros_domain) as context:
        node = RecorderNode(context=context, parameter_overrides=[
            Parameter('bag_path', value=str(tmp_path / 'bag'))])
        try:
            result = node.set_parameters([Parameter('discovery_period_s', value=0.01)])[0]
            assert not result.successful
            assert 'discovery_period_s out of range' in result.reason
            assert node.set_parameters([Parameter('discovery_period_s', value=2.0)])[0] \
                .successful
            assert node._discovery_timer.timer_period_ns == 2_000_000_000
            assert not node.set_parameters([Parameter('storage', value='sqlite3')])[0] \
                .successful, 'storage is read-only'
        finally:
            node.destroy_node()
    assert (tmp_path / 'bag' / 'metadata.yaml').exists()


def test_recorder_built_while_states_already_stream_in_records_from_its_first(
        tmp_path, ros_domain):
    """Issue 18: a publisher at 500 Hz before the recorder exists; its first callbacks work."""
    sent = []
    with ros_context(ros_domain) as context, executor_for(context) as executor:
        publisher_node = Node('test_fast_states', namespace='/ucla', context=context)
        states = publisher_node.create_publisher(StateMatrix, 'states', STATE_QOS)

        def publish():
            states.publish(StateMatrix(site='ucla', seq=len(sent), leader_id=-1))
            sent.append(len(sent))
        publisher_node.create_timer(0.002, publish)
        executor.add_node(publisher_node)
        spin_until(executor, lambda: len(sent) > 50, 30.0, 'the publisher to stream')
        recorder = RecorderNode(context=context, namespace='/ucla', parameter_overrides=[
            Parameter('bag_path', value=str(tmp_path / 'bag')),
            Parameter('topics', value=['states']),
            Parameter('discovery_period_s', value=0.05)])
        executor.add_node(recorder)
        try:
            spin_until(executor, lambda: recorder.counts.get('/ucla/states', 0) >= 200,
                       DISCOVERY_TIMEOUT_S + 30.0, 'the recorder to write 200 states')
            assert recorder.failed_writes == {}
        finally:
            executor.remove_node(recorder)
            recorder.destroy_node()
            publisher_node.destroy_node()
    seqs = [m.msg.seq for m in read_messages(tmp_path / 'bag', ['/ucla/states'])]
    assert len(seqs) >= 200 and seqs == sorted(set(seqs))
    assert seqs[0] > 50, 'recorded states published before the recorder existed'


def test_with_peer_sites_remote_states_stands_for_each_peers_topic():
    assert peer_topics(['states', 'remote/states', 'commands'], ['uc', 'eth']) == [
        'states', 'remote/uc/states', 'remote/eth/states', 'commands']
    assert peer_topics(['states', 'remote/states'], []) == ['states', 'remote/states']
