"""A recorder killed with SIGKILL: after reindex both readers open its bag, at most 1 s lost."""

import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.node import Node
from swarm_experiments.bag import read_messages
from swarm_experiments.plan import RECORDER_READY
from swarm_experiments.reindex import main, needs_reindex, reindex
from swarm_experiments.supervisor import ProcessSpec, Supervisor
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.qos import STATE_QOS
from swarm_testing.ros import DISCOVERY_TIMEOUT_S, executor_for, ros_context, spin_until
from swarm_testing.waiting import wait_for
from test_recorder_node import recorder_exe

RATE_HZ = 50
PUBLISH_S = 2.5
# What a SIGKILL may cost: the recorder's flush period (0.5 s) and its check (0.125 s), with
# room for a loaded machine.
MAX_LOST_S = 1.0


def recorder_spec(bag, domain):
    return ProcessSpec('ucla/recorder', (
        str(recorder_exe()), '--ros-args', '-r', '__ns:=/ucla', '-p', f'bag_path:={bag}',
        '-p', 'topics:=[states]'), env={'ROS_DOMAIN_ID': str(domain)})


def mcap_seqs(bag):
    (path,) = bag.glob('*.mcap')
    with path.open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [msg.seq for _, _, _, msg in reader.iter_decoded_messages()]


def test_a_recorder_killed_while_recording_loses_at_most_the_last_second(tmp_path, ros_domain):
    bag = tmp_path / 'bag'
    received = {}  # seq -> when the test's own subscriber had it (monotonic s)
    with ros_context(ros_domain) as context, executor_for(context) as executor:
        node = Node('test_publisher', namespace='/ucla', context=context)
        states = node.create_publisher(StateMatrix, 'states', STATE_QOS)
        node.create_subscription(StateMatrix, 'states',
                                 lambda msg: received.setdefault(msg.seq, time.monotonic()),
                                 STATE_QOS)
        executor.add_node(node)
        with Supervisor(tmp_path / 'logs') as supervisor:
            child = supervisor.start(recorder_spec(bag, ros_domain))
            spin_until(executor, lambda: supervisor.check_alive() or
                       states.get_subscription_count() >= 2,
                       DISCOVERY_TIMEOUT_S, 'the recorder to subscribe')
            sent = []

            def publish():
                states.publish(StateMatrix(site='ucla', seq=len(sent), leader_id=-1))
                sent.append(len(sent))
            node.create_timer(1.0 / RATE_HZ, publish)
            spin_until(executor, lambda: len(sent) >= PUBLISH_S * RATE_HZ, 30.0, 'publishing')
            killed_at = time.monotonic()
            child.process.kill()
            child.process.wait(timeout=10)
        node.destroy_node()
    assert needs_reindex(bag) is not None, 'a killed recorder left a complete bag?'
    report = reindex(bag)
    print(report.summary())
    recorded = [m.msg.seq for m in read_messages(bag)]
    assert mcap_seqs(bag) == recorded
    assert recorded == sorted(set(recorded))
    due = sorted(seq for seq, at in received.items() if at <= killed_at - MAX_LOST_S)
    assert len(due) >= (PUBLISH_S - MAX_LOST_S) * RATE_HZ * 0.8, 'too few states to judge'
    missing = sorted(set(due) - set(recorded))
    assert not missing, (f'{len(missing)} states received more than {MAX_LOST_S} s before the '
                         f'kill are not in the bag: {missing[:10]}...; {report.summary()}')


def test_a_recorder_killed_before_its_first_chunk_leaves_a_bag_reindex_names_empty(
        tmp_path, ros_domain, capsys):
    bag = tmp_path / 'bag'
    with Supervisor(tmp_path / 'logs') as supervisor:
        child = supervisor.start(recorder_spec(bag, ros_domain))
        wait_for(lambda: supervisor.check_alive() or RECORDER_READY in child.log_path.read_text(),
                 DISCOVERY_TIMEOUT_S, 'the recorder to open its bag')
        child.process.kill()
        child.process.wait(timeout=10)
    (mcap,) = bag.glob('*.mcap')
    assert mcap.stat().st_size > 0, 'the MCAP header is flushed as the bag opens'
    assert needs_reindex(bag) == 'metadata.yaml is missing, bag.mcap has no footer'
    assert main([str(bag)]) == 1
    out = capsys.readouterr().out
    assert f'{bag}: reindexed' in out and 'EMPTY, no message recovered' in out, out
    assert list(read_messages(bag)) == [] and mcap_seqs(bag) == []
