"""Benchmark: messages a recorder killed with SIGKILL loses, before and after ``reindex``.

  python bench/bench_recorder_crash.py [--kills 8] [--rate 50] [--domain 63] [--recorder EXE]
                                       (from the repo root, scripts/env.sh sourced)

Each kill: a recorder process records ``/ucla/states`` (StateMatrix with a sequence number)
that this process publishes at ``--rate`` Hz, while a subscriber of this process notes when it
received each one; after a random 2-4 s the recorder gets SIGKILL. ``reindex`` repairs the bag,
and the bag (rosbags; the mcap reader must agree) is compared with what the subscriber had:
the states lost (received here before the kill, not in the bag) and how long before the kill
the first lost one was received (the loss window; the target is at most 1 s). ``--recorder``
runs another build's recorder executable (an older one, for comparison).
"""

from __future__ import annotations

import argparse
import pathlib
import random
import statistics
import tempfile
import time

from ament_index_python.packages import get_package_prefix
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.node import Node
from swarm_experiments.bag import read_messages
from swarm_experiments.reindex import reindex
from swarm_experiments.supervisor import ProcessSpec, Supervisor
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.qos import STATE_QOS
from swarm_testing.ros import executor_for, ros_context, spin_until


def recorder_exe() -> pathlib.Path:
    """Return the installed recorder executable."""
    return pathlib.Path(get_package_prefix('swarm_experiments')) / 'lib' / \
        'swarm_experiments' / 'recorder'


def mcap_seqs(bag: pathlib.Path) -> list[int]:
    """Return the sequence numbers in the bag, read with the mcap package."""
    (path,) = bag.glob('*.mcap')
    with path.open('rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [msg.seq for _, _, _, msg in reader.iter_decoded_messages()]


def one_kill(work: pathlib.Path, exe: pathlib.Path, domain: int, rate_hz: float,
             seconds: float) -> dict:
    """Record, kill the recorder after ``seconds``, reindex; return what was lost."""
    bag = work / 'bag'
    received: dict[int, float] = {}
    with ros_context(domain) as context, executor_for(context) as executor:
        node = Node('bench_publisher', namespace='/ucla', context=context)
        states = node.create_publisher(StateMatrix, 'states', STATE_QOS)
        node.create_subscription(StateMatrix, 'states',
                                 lambda msg: received.setdefault(msg.seq, time.monotonic()),
                                 STATE_QOS)
        executor.add_node(node)
        with Supervisor(work / 'logs') as supervisor:
            child = supervisor.start(ProcessSpec('ucla/recorder', (
                str(exe), '--ros-args', '-r', '__ns:=/ucla',
                '-p', f'bag_path:={bag}', '-p', 'topics:=[states]'),
                env={'ROS_DOMAIN_ID': str(domain)}))
            spin_until(executor, lambda: supervisor.check_alive() or
                       states.get_subscription_count() >= 2, 30.0, 'the recorder to subscribe')
            sent: list[int] = []

            def publish() -> None:
                states.publish(StateMatrix(site='ucla', seq=len(sent), leader_id=-1))
                sent.append(len(sent))
            node.create_timer(1.0 / rate_hz, publish)
            spin_until(executor, lambda: len(sent) >= seconds * rate_hz, 60.0, 'publishing')
            killed_at = time.monotonic()
            child.process.kill()
            child.process.wait(timeout=10)
        node.destroy_node()
    report = reindex(bag)
    recorded = {m.msg.seq for m in read_messages(bag)}
    if sorted(recorded) != sorted(mcap_seqs(bag)):
        raise SystemExit(f'{bag}: rosbags and the mcap reader disagree')
    lost = sorted(seq for seq in received if seq not in recorded)
    before_kill = [killed_at - received[seq] for seq in lost]
    return {'published': len(sent), 'received': len(received), 'recorded': len(recorded),
            'lost': len(lost), 'window_s': max(before_kill, default=0.0),
            'unreadable_bytes': report.unreadable_bytes}


def main() -> None:
    """Run the kills and print one line each and a summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--kills', type=int, default=8)
    parser.add_argument('--rate', type=float, default=50.0)
    parser.add_argument('--domain', type=int, default=63)
    parser.add_argument('--seed', type=int, default=17)
    parser.add_argument('--recorder', type=pathlib.Path, default=None,
                        help='recorder executable (default: the installed one)')
    args = parser.parse_args()
    rng = random.Random(args.seed)
    runs = []
    with tempfile.TemporaryDirectory(prefix='bench_recorder_crash_') as tmp:
        for k in range(args.kills):
            seconds = rng.uniform(2.0, 4.0)
            work = pathlib.Path(tmp) / f'kill{k}'
            result = one_kill(work, args.recorder or recorder_exe(), args.domain, args.rate,
                              seconds)
            runs.append(result)
            print(f'kill {k + 1}: after {seconds:.2f} s, published {result["published"]}, '
                  f'received here {result["received"]}, in the bag {result["recorded"]}, '
                  f'lost {result["lost"]} (the first lost one received '
                  f'{result["window_s"]:.2f} s before the kill), '
                  f'{result["unreadable_bytes"]} bytes unreadable', flush=True)
    lost = [r['lost'] for r in runs]
    windows = [r['window_s'] for r in runs]
    print(f'{args.kills} kills at {args.rate:g} Hz: lost per kill median {statistics.median(lost)}'
          f', max {max(lost)} states; loss window median {statistics.median(windows):.2f} s, '
          f'max {max(windows):.2f} s (target: at most 1 s)')


if __name__ == '__main__':
    main()
