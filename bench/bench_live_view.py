"""Benchmark of swarm_viz's live_view: its CPU share, and the delay it adds to the control path.

Run from the repository root with the environment sourced (and the workspace built):

    python bench/bench_live_view.py [--seconds 20] [--rounds 2]

One run, two sites on two ROS domains (leased like the tests' domains), 50 Hz:
- ``sources`` (a process): UCLA's ``states`` (11 robots, the leader among them) on domain A,
  UC's (10 robots) on domain B, each site's ``remote/states`` (the peer's matrix, as a bridge
  republishes it), the leader's path (latched), ``bridge/link_stats`` and
  ``controller/status`` at 1 Hz; and the control path's round trip: every UCLA matrix goes to
  ``standin`` (a process standing in for the controller: it answers each ``states`` with a
  ``commands`` carrying the matrix's stamp), and ``sources`` times stamp to answer.
- ``--rounds`` rounds of phases of ``--seconds`` each: the control path alone; a process
  that subscribes to the same state topics and never reads them (what any one more
  subscriber costs the publishers); live_view
  running (sites ucla and uc, domains A and B, in its own process on domain A, default
  parameters: niceness 10) with no client (half a phase); live_view with a Foxglove client
  (a process at niceness 10, standing in for the Foxglove app) subscribed to every channel;
  then live_view stops. The control path alone once more at the end.
- printed: live_view's CPU share (utime + stime from /proc/<pid>/stat over the phase, in % of
  one core, and of the machine), the messages the client received per channel, and the round
  trip of the control path (p50 / p95 / p99 / max) of each kind of phase, all rounds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'src' / 'swarm_viz'
RATE_HZ = 50.0
UCLA_IDS = list(range(11))
UC_IDS = list(range(101, 111))


def matrix(site, ids, seq, t, leader_id=-1):
    """Return a StateMatrix of robots circling the arena's middle, stamped now."""
    from swarm_msgs.msg import StateMatrix
    k = np.arange(len(ids), dtype=np.float64)
    angle = 0.2 * t + k * (2 * math.pi / len(ids))
    msg = StateMatrix(site=site, seq=seq, leader_id=leader_id, ids=ids,
                      x=(1.5 + np.cos(angle)).tolist(), y=(1.5 + np.sin(angle)).tolist(),
                      vx=(-0.2 * np.sin(angle)).tolist(), vy=(0.2 * np.cos(angle)).tolist(),
                      theta=((angle + math.pi / 2 + math.pi) % (2 * math.pi) - math.pi).tolist())
    now = time.time_ns()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
    msg.header.frame_id = 'arena'
    return msg


def run_sources(domain_a, domain_b, samples_path):
    """Publish both sites at 50 Hz; record the control path's round trips (role ``sources``)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from swarm_msgs.msg import CommandArray, ControllerStatus, LinkStats, StateMatrix
    from swarm_msgs_py import qos

    contexts = {}
    for name, domain in (('a', domain_a), ('b', domain_b)):
        contexts[name] = Context()
        rclpy.init(context=contexts[name], domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
    node_a = rclpy.create_node('bench_sources_ucla', context=contexts['a'])
    node_b = rclpy.create_node('bench_sources_uc', context=contexts['b'])
    pubs = {}
    for site, node in (('ucla', node_a), ('uc', node_b)):
        pubs[site] = {
            'states': node.create_publisher(StateMatrix, f'/{site}/states', qos.STATE_QOS),
            'remote': node.create_publisher(StateMatrix, f'/{site}/remote/states',
                                            qos.STATE_QOS),
            'link': node.create_publisher(LinkStats, f'/{site}/bridge/link_stats',
                                          qos.STATUS_QOS),
            'status': node.create_publisher(ControllerStatus, f'/{site}/controller/status',
                                            qos.STATUS_QOS),
            'path': node.create_publisher(Path, f'/{site}/leader/path', qos.LATCHED_QOS)}
    path = Path()
    path.header.frame_id = 'arena'
    for i in range(200):
        pose = PoseStamped()
        pose.pose.position.x = 1.5 + math.cos(i * 2 * math.pi / 200)
        pose.pose.position.y = 1.5 + math.sin(i * 2 * math.pi / 200)
        path.poses.append(pose)
    pubs['ucla']['path'].publish(path)
    samples = open(samples_path, 'w', buffering=1)

    def on_commands(msg):
        now = time.time_ns()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        samples.write(f'{now} {now - stamp}\n')

    node_a.create_subscription(CommandArray, '/ucla/commands', on_commands, qos.COMMAND_QOS)
    stop = threading.Event()

    def publish():
        start = time.monotonic()
        seq = 0
        while not stop.is_set():
            t = seq / RATE_HZ
            ucla = matrix('ucla', UCLA_IDS, seq, t, leader_id=0)
            uc = matrix('uc', UC_IDS, seq, t)
            pubs['ucla']['states'].publish(ucla)
            pubs['uc']['states'].publish(uc)
            pubs['ucla']['remote'].publish(uc)
            pubs['uc']['remote'].publish(ucla)
            if seq % int(RATE_HZ) == 0:
                for site, peer in (('ucla', 'uc'), ('uc', 'ucla')):
                    link = LinkStats(site=site, peer=peer, connected=True, sent=seq,
                                     received=seq, delay_last=0.02, delay_mean=0.02,
                                     delay_p50=0.02, delay_p95=0.03, delay_max=0.04, rtt=0.04)
                    link.header.stamp = ucla.header.stamp
                    pubs[site]['link'].publish(link)
                    status = ControllerStatus(site=site, local_robots=10, remote_robots=10,
                                              leader_known=True, steps=seq)
                    status.header.stamp = ucla.header.stamp
                    pubs[site]['status'].publish(status)
            seq += 1
            stop.wait(max(0.0, start + seq / RATE_HZ - time.monotonic()))

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    executor = SingleThreadedExecutor(context=contexts['a'])
    executor.add_node(node_a)
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    finally:
        stop.set()
        publisher.join()
        samples.close()
        for context in contexts.values():
            context.try_shutdown()


def run_standin(domain_a):
    """Answer every /ucla/states with /ucla/commands at once, stamp kept (role ``standin``)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from swarm_msgs.msg import CommandArray, RobotCommand, StateMatrix
    from swarm_msgs_py import qos

    rclpy.init(domain_id=domain_a)
    node = rclpy.create_node('bench_standin')
    commands = node.create_publisher(CommandArray, '/ucla/commands', qos.COMMAND_QOS)

    def on_states(msg):
        out = CommandArray(site='ucla', commands=[
            RobotCommand(id=i, vx=0.1, vy=0.0, speed=0.1, heading=0.0) for i in msg.ids[1:]])
        out.header = msg.header
        commands.publish(out)

    node.create_subscription(StateMatrix, '/ucla/states', on_states, qos.STATE_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()


def run_null_subscriber(domain_a, domain_b):
    """Subscribe to live_view's topics and never read them (role ``null``).

    What any extra subscriber (a recorder, a second viewer) costs the control path: the
    publishers deliver every sample to one more reader.
    """
    import rclpy
    from rclpy.context import Context
    from swarm_msgs.msg import StateMatrix

    sys.path.insert(0, str(PACKAGE))
    from swarm_viz.live_view_node import VIEWER_QOS
    nodes = []
    for domain, site in ((domain_a, 'ucla'), (domain_b, 'uc')):
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node(f'bench_null_{site}', context=context)
        for topic in ('states', 'remote/states'):
            node.create_subscription(StateMatrix, f'/{site}/{topic}', lambda msg: None,
                                     VIEWER_QOS, raw=True)
        nodes.append(node)
    signal.sigwait([signal.SIGINT, signal.SIGTERM])


class CountingClient:
    """A Foxglove client that subscribes to every channel and counts messages (no decoding)."""

    def __init__(self, url, wanted=lambda topic: True):
        from websockets.sync.client import connect
        self._wanted = wanted
        self._ws = connect(url, subprotocols=['foxglove.sdk.v1'], proxy=None, max_size=None,
                           compression=None, legacy=True)
        self.counts = {}
        self.bytes = 0
        self._topics = {}
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        from websockets.exceptions import ConnectionClosed
        try:
            for frame in self._ws:
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message['op'] == 'advertise':
                        subscriptions = []
                        for channel in filter(lambda c: self._wanted(c['topic']),
                                              message['channels']):
                            subscription = len(self._topics)
                            self._topics[subscription] = channel['topic']
                            subscriptions.append({'id': subscription,
                                                  'channelId': channel['id']})
                        self._ws.send(json.dumps({'op': 'subscribe',
                                                  'subscriptions': subscriptions}))
                elif frame[0] == 1:
                    topic = self._topics[int.from_bytes(frame[1:5], 'little')]
                    self.counts[topic] = self.counts.get(topic, 0) + 1
                    self.bytes += len(frame)
        except ConnectionClosed:
            pass

    def close(self):
        """Disconnect."""
        self._ws.close()
        self._thread.join(timeout=10)


def cpu_seconds(pid):
    """Return the user + system CPU time of process ``pid`` so far, s."""
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def spawn(args, domain, log):
    """Start a bench role or program in its own process group."""
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
           'PYTHONPATH': os.pathsep.join([str(PACKAGE), os.environ.get('PYTHONPATH', '')])}
    return subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, text=True)


def stop(process):
    """SIGINT, then SIGKILL after 10 s."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def live_view_command():
    """Return the installed live_view program, or the module from the source tree."""
    installed = ROOT / 'install' / 'swarm_viz' / 'lib' / 'swarm_viz' / 'live_view'
    if installed.exists():
        return [sys.executable, str(installed)]
    return [sys.executable, '-m', 'swarm_viz.live_view_node']


def wait_for_port(log_path, process, timeout_s=60.0):
    """Return the port live_view logs once it serves."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = re.search(r'ws://[\d.]+:(\d+)', pathlib.Path(log_path).read_text())
        if found:
            return int(found.group(1))
        if process.poll() is not None:
            break
        time.sleep(0.1)
    raise RuntimeError(f'live_view did not start: {pathlib.Path(log_path).read_text()}')


def round_trips(samples_path, start_ns, end_ns):
    """Return the control path's round trips (ms) received within [start, end)."""
    values = []
    for line in pathlib.Path(samples_path).read_text().splitlines():
        received, rtt = map(int, line.split())
        if start_ns <= received < end_ns:
            values.append(rtt / 1e6)
    return np.asarray(values)


def describe(values):
    """Format p50 / p95 / p99 / max of round trips in ms."""
    if values.size == 0:
        return 'no samples'
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return (f'p50 {p50:6.2f}  p95 {p95:6.2f}  p99 {p99:6.2f}  max {values.max():7.2f} ms  '
            f'(n={values.size})')


def run_client(port, seconds_path):
    """Count what a subscribed client receives until SIGINT; write the counts (role ``client``).

    The client stands in for the Foxglove app, which normally runs on the viewer's computer:
    it runs at niceness 10, so its own CPU use does not count against the control path.
    """
    os.nice(10)
    stop_event = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop_event.set())
    client = CountingClient(f'ws://127.0.0.1:{port}')
    started = time.monotonic()
    stop_event.wait()
    elapsed = time.monotonic() - started
    client.close()
    pathlib.Path(seconds_path).write_text(json.dumps({'seconds': elapsed, 'counts': client.counts,
                                                      'bytes': client.bytes}))


def main():
    """Run the benchmark and print its figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=20.0, help='length of a phase')
    parser.add_argument('--rounds', type=int, default=2,
                        help='rounds of (alone, live_view without and with a client)')
    parser.add_argument('--role', choices=('sources', 'standin', 'client', 'null'),
                        help=argparse.SUPPRESS)
    parser.add_argument('--domains', type=int, nargs=2, help=argparse.SUPPRESS)
    parser.add_argument('--samples', help=argparse.SUPPRESS)
    parser.add_argument('--port', type=int, help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.role == 'sources':
        run_sources(*options.domains, options.samples)
        return 0
    if options.role == 'standin':
        run_standin(options.domains[0])
        return 0
    if options.role == 'client':
        run_client(options.port, options.samples)
        return 0
    if options.role == 'null':
        run_null_subscriber(*options.domains)
        return 0

    sys.path.insert(0, str(ROOT / 'src' / 'swarm_testing'))
    from swarm_testing.domains import DomainLease
    run_dir = pathlib.Path(os.environ.get('TMPDIR', '/tmp')) / f'bench_live_view_{os.getpid()}'
    run_dir.mkdir(parents=True, exist_ok=True)
    samples = run_dir / 'round_trips.txt'
    seconds = options.seconds
    phases = {'control path alone': [], 'a do-nothing subscriber': [],
              'live_view, no client': [], 'live_view, client subscribed': []}
    cpu = {'live_view, no client': [], 'live_view, client subscribed': []}
    received = []
    me = [sys.executable, str(pathlib.Path(__file__).resolve())]

    def phase(name, process=None, length=seconds):
        cpu0, wall0, start = (cpu_seconds(process.pid) if process else 0.0, time.monotonic(),
                              time.time_ns())
        time.sleep(length)
        phases[name].append((start, time.time_ns()))
        if process is not None:
            cpu[name].append((cpu_seconds(process.pid) - cpu0) / (time.monotonic() - wall0))

    with DomainLease(2) as lease:
        domain_a, domain_b = lease.ids
        logs = {name: open(run_dir / f'{name}.log', 'w')
                for name in ('standin', 'sources', 'live_view', 'client', 'null')}
        standin = spawn([*me, '--role', 'standin', '--domains', str(domain_a), str(domain_b)],
                        domain_a, logs['standin'])
        sources = spawn([*me, '--role', 'sources', '--domains', str(domain_a), str(domain_b),
                         '--samples', str(samples)], domain_a, logs['sources'])
        live_view = client = null = None
        try:
            deadline = time.monotonic() + 60
            while not (samples.exists() and samples.stat().st_size > 1000):
                if time.monotonic() > deadline:
                    raise RuntimeError(f'no round trips; see {run_dir}')
                time.sleep(0.2)
            time.sleep(2.0)
            for round_index in range(options.rounds):
                phase('control path alone')
                null = spawn([*me, '--role', 'null', '--domains', str(domain_a),
                              str(domain_b)], domain_a, logs['null'])
                time.sleep(3.0)
                phase('a do-nothing subscriber')
                stop(null)
                null = None
                time.sleep(1.0)
                pathlib.Path(run_dir / 'live_view.log').write_text('')
                live_view = spawn(
                    [*live_view_command(), '--ros-args', '-p', 'sites:=[ucla, uc]',
                     '-p', f'domains:=[{domain_a}, {domain_b}]', '-p', 'port:=0'],
                    domain_a, logs['live_view'])
                port = wait_for_port(run_dir / 'live_view.log', live_view)
                time.sleep(3.0)  # discovery, the first matrices
                phase('live_view, no client', live_view, seconds / 2)
                counts_path = run_dir / f'client_{round_index}.json'
                client = spawn([*me, '--role', 'client', '--port', str(port),
                                '--samples', str(counts_path)], domain_a, logs['client'])
                time.sleep(2.0)
                phase('live_view, client subscribed', live_view)
                stop(client)
                client = None
                received.append(json.loads(counts_path.read_text()))
                stop(live_view)
                live_view = None
                time.sleep(2.0)
            phase('control path alone')
        finally:
            for process in (client, live_view, null, sources, standin):
                if process is not None:
                    stop(process)
            for log in logs.values():
                log.close()

    cores = os.cpu_count() or 1
    load = os.getloadavg()
    print(f'live_view benchmark: 50 Hz, 21 robots (ucla 11 incl. the leader, uc 10), states '
          f'and remote/states of both sites on two domains; {options.rounds} rounds, phases '
          f'of {seconds:.0f} s; {cores} cores, load average {load[0]:.1f} / {load[1]:.1f} / '
          f'{load[2]:.1f}')
    for name, shares in cpu.items():
        share = float(np.mean(shares))
        print(f'live_view CPU, {name[11:]:18s} {100 * share:5.2f} % of one core '
              f'({100 * share / cores:4.2f} % of the machine; rounds: '
              f'{", ".join(f"{100 * s:.2f}" for s in shares)})')
    print('messages the client received per second (first round):')
    first = received[0]
    for topic, count in sorted(first['counts'].items()):
        print(f'  {topic:34s} {count / first["seconds"]:6.1f}')
    print('control path round trip (states -> stand-in controller -> commands), all rounds:')
    for name, windows in phases.items():
        each = [round_trips(samples, start, end) for start, end in windows]
        medians = ', '.join(f'{np.median(v):.2f}' for v in each if v.size)
        print(f'  {name:30s} {describe(np.concatenate(each))}; p50 per phase: {medians}')
    print(f'(logs and samples in {run_dir})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
