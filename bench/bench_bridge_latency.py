"""Benchmark of swarm_bridge against eclipse-zenoh: added latency, sustained rate, 30 ms path.

Run from the repository root with the environment sourced (root needed for the emulated path):

    python bench/bench_bridge_latency.py [--seconds 10] [--domain-base 44] [--parts 1,2,3]

Prints, in one run:
1. Loopback, 50 Hz, 2 x 10 robots (both sites publishing), two bridge processes over TLS:
   local publish to remote publish, from the receiving bridge's CSV (`publish_delay_s`: the
   DDS source timestamp of the local sample to the return of the remote bridge's publish;
   the DDS hop into the sending bridge is included); the raw TCP one-way delay of the same
   frame measured in the same run; the difference, the bridge's added latency (the issue's
   target). Then, for the whole picture, local publish to a remote subscriber's callback (one
   more DDS hop, the one every remote subscriber pays). Zenoh (peer mode, TCP on loopback)
   carrying the same CDR payload between two processes, 50 Hz. The sites' clocks independent
   (as two labs' are; the phases sweep every offset) or in phase (the worst case), each with
   the bridges as configured by default and with their host settings (root only):
   `cpu_wakeup_latency_us: 0`, `realtime_priority: 50`, both. A summary against the targets
   ends the part.
2. Sustained rate: offered rates through the full ROS path, and the link engine alone.
3. Namespaces joined by the TUN relay at 30 ms one-way (+-2 ms), then with 1 % loss too: the
   median / p99 delay and the states lost, from the bridges' CSV logs.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import pathlib
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'src' / 'swarm_bridge'
sys.path[:0] = [str(PACKAGE), str(PACKAGE / 'test')]

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from swarm_bridge import protocol  # noqa: E402
from swarm_bridge.certs import make_certs  # noqa: E402
from swarm_bridge.host_tuning import CpuLatencyRequest  # noqa: E402
from swarm_bridge.link import LinkConfig, LinkEngine, PeerSpec  # noqa: E402
from swarm_msgs.msg import StateMatrix  # noqa: E402
from swarm_msgs_py.qos import STATE_QOS  # noqa: E402
from swarm_msgs_py.state_matrix import fill_msg, SiteStates  # noqa: E402
from swarm_testing.impair import Impairment  # noqa: E402

ROBOTS = 10


def states(site: str, seq: int, count: int = ROBOTS) -> SiteStates:
    """Return a matrix of ``count`` robots stamped now."""
    k = np.arange(count, dtype=np.float64)
    return SiteStates(site=site, seq=seq, stamp_ns=time.time_ns(), frame_id='arena',
                      leader_id=-1, ids=np.arange(count, dtype=np.int32),
                      positions=np.column_stack((k, k + 0.5)),
                      velocities=np.column_stack((k * 0.1, k * 0.2)), theta=k * 0.01)


def percentiles(values_s: list[float]) -> str:
    """Format p50 / p99 / max in ms."""
    if not values_s:
        return 'no samples'
    array = np.asarray(values_s) * 1000.0
    p50, p99 = np.percentile(array, [50, 99])
    return f'p50 {p50:7.3f} ms  p99 {p99:7.3f} ms  max {array.max():7.3f} ms  (n={len(array)})'


def free_port() -> int:
    """Return a TCP port free right now on loopback."""
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


def raw_tcp_one_way(frame: bytes, count: int = 2000) -> list[float]:
    """One-way delay of ``frame`` over loopback TCP (NODELAY, blocking), RTT/2 per echo."""
    server = socket.socket()
    server.bind(('127.0.0.1', 0))
    server.listen(1)

    def echo() -> None:
        connection, _ = server.accept()
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with connection:
            while data := connection.recv(65536):
                connection.sendall(data)

    thread = threading.Thread(target=echo, daemon=True)
    thread.start()
    client = socket.create_connection(server.getsockname())
    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    samples = []
    for _ in range(count):
        start = time.perf_counter()
        client.sendall(frame)
        received = 0
        while received < len(frame):
            received += len(client.recv(65536))
        samples.append((time.perf_counter() - start) / 2)
    client.close()
    thread.join(5)
    server.close()
    return samples


class LoopbackBridges:
    """Two bridge processes (ucla client, uc server) on loopback with TLS, own domains."""

    def __init__(self, workdir: pathlib.Path, domains: tuple[int, int],
                 cpu_wakeup_latency_us: int = -1, realtime_priority: int = 0) -> None:
        """Write certificates and parameter files, start both bridges."""
        files = make_certs(workdir / 'certs', ['ucla', 'uc'])
        port = free_port()
        self.processes = []
        for site, domain, role, peers in (('uc', domains[1], 'server', "['ucla']"),
                                          ('ucla', domains[0], 'client',
                                           f"['uc@127.0.0.1:{port}']")):
            params = workdir / f'{site}.yaml'
            params.write_text(
                'bridge:\n  ros__parameters:\n'
                f'    site: {site}\n    role: {role}\n    peers: {peers}\n'
                f'    listen_host: 127.0.0.1\n    listen_port: {port}\n'
                f'    tls:\n      ca: {files[site].ca}\n      cert: {files[site].cert}\n'
                f'      key: {files[site].key}\n    log_dir: {workdir / ("logs_" + site)}\n'
                '    send_queue_size: 1000\n    receive_queue_size: 1000\n'
                f'    cpu_wakeup_latency_us: {cpu_wakeup_latency_us}\n'
                f'    realtime_priority: {realtime_priority}\n')
            env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
                       PYTHONPATH=f'{PACKAGE}:{os.environ.get("PYTHONPATH", "")}')
            self.processes.append(subprocess.Popen(
                [sys.executable, '-m', 'swarm_bridge.bridge_node', '--ros-args',
                 '--params-file', str(params)], env=env, stdout=subprocess.DEVNULL,
                stderr=open(workdir / f'{site}_bridge.log', 'wb')))

    def stop(self) -> None:
        """Stop both bridges."""
        for process in self.processes:
            process.send_signal(signal.SIGINT)
        for process in self.processes:
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()


class Sites:
    """The bench's two ROS sides: a publisher of ``states`` and a ``remote/states`` reader."""

    def __init__(self, domains: tuple[int, int]) -> None:
        """Create one context, node and spinning executor thread per site."""
        self.sides = {}
        self.threads = []
        for site, domain in zip(('ucla', 'uc'), domains):
            context = rclpy.Context()
            rclpy.init(context=context, domain_id=domain)
            node = rclpy.create_node(f'bench_{site}', context=context)
            side = {'context': context, 'node': node, 'sent': {}, 'latency': [],
                    'received': 0, 'seq': 0,
                    'pub': node.create_publisher(StateMatrix, 'states', STATE_QOS)}
            node.create_subscription(StateMatrix, 'remote/states',
                                     lambda msg, s=side: self._on_remote(s, msg), STATE_QOS)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            side['executor'] = executor
            thread = threading.Thread(target=executor.spin, daemon=True)
            thread.start()
            self.threads.append(thread)
            self.sides[site] = side
        self.sides['ucla']['peer'] = self.sides['uc']
        self.sides['uc']['peer'] = self.sides['ucla']

    @staticmethod
    def _on_remote(side: dict, msg: StateMatrix) -> None:
        now = time.time_ns()
        sent = side['peer']['sent'].pop(msg.seq, None)
        side['received'] += 1
        if sent is not None:
            side['latency'].append((now - sent) * 1e-9)

    def publish(self, site: str, count: int = ROBOTS) -> None:
        """Publish one matrix of ``site``."""
        side = self.sides[site]
        msg = fill_msg(states(site, side['seq'], count), StateMatrix())
        side['sent'][side['seq']] = time.time_ns()
        side['seq'] += 1
        side['pub'].publish(msg)

    def reset(self) -> None:
        """Forget samples."""
        for side in self.sides.values():
            side['latency'] = []
            side['received'] = 0
            side['sent'].clear()

    def shutdown(self) -> None:
        """Stop executors and contexts."""
        for side in self.sides.values():
            side['executor'].shutdown()
            side['node'].destroy_node()
            side['context'].try_shutdown()


def run_paced(function, rate_hz: float, seconds: float) -> float:
    """Call ``function`` at ``rate_hz`` for ``seconds``; return the achieved rate."""
    period = 1.0 / rate_hz
    start = time.perf_counter()
    calls = 0
    while (now := time.perf_counter()) - start < seconds:
        target = start + calls * period
        if now < target:
            time.sleep(target - now)
        function()
        calls += 1
    return calls / (time.perf_counter() - start)


ZENOH_CHILD = r"""
import json, sys, time, zenoh
config = zenoh.Config.from_json5(json.dumps({
    'mode': 'peer', 'connect': {'endpoints': [sys.argv[1]]},
    'scouting': {'multicast': {'enabled': False}}}))
latencies = []
def on_sample(sample):
    now = time.time_ns()
    payload = sample.payload.to_bytes()
    latencies.append((now - int.from_bytes(payload[:8], 'little')) * 1e-9)
session = zenoh.open(config)
subscriber = session.declare_subscriber('swarm/ucla/states', on_sample)
print('ready', flush=True)
sys.stdin.readline()
print(json.dumps(latencies), flush=True)
session.close()
"""


def bench_zenoh(payload: bytes, seconds: float) -> list[float]:
    """Zenoh peer to peer on loopback TCP, 50 Hz, the same payload with a send stamp."""
    import json

    import zenoh
    endpoint = f'tcp/127.0.0.1:{free_port()}'
    config = zenoh.Config.from_json5(json.dumps({
        'mode': 'peer', 'listen': {'endpoints': [endpoint]},
        'scouting': {'multicast': {'enabled': False}}}))
    session = zenoh.open(config)
    publisher = session.declare_publisher('swarm/ucla/states')
    child = subprocess.Popen([sys.executable, '-c', ZENOH_CHILD, endpoint],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdin is not None
        child.stdout.readline()
        time.sleep(1.0)  # Let the session link up before measuring.
        run_paced(lambda: publisher.put(time.time_ns().to_bytes(8, 'little') + payload[8:]),
                  50.0, seconds)
        time.sleep(0.2)
        child.stdin.write('\n')
        child.stdin.flush()
        latencies = json.loads(child.stdout.readline())
    finally:
        child.kill()
        child.wait(10)
        session.close()
    return latencies


SOURCE_CHILD = r"""
import sys, time
import numpy as np
import rclpy
sys.path.insert(0, sys.argv[4])
from bench_bridge_latency import states
from swarm_msgs.msg import StateMatrix
from swarm_msgs_py.qos import STATE_QOS
from swarm_msgs_py.state_matrix import fill_msg
rclpy.init()
node = rclpy.create_node('bench_source')
publisher = node.create_publisher(StateMatrix, 'states', STATE_QOS)
rate, seconds = float(sys.argv[1]), float(sys.argv[2])
time.sleep(float(sys.argv[3]))  # Discovery.
period, seq, start = 1.0 / rate, 0, time.perf_counter()
while (now := time.perf_counter()) - start < seconds:
    if now < start + seq * period:
        time.sleep(start + seq * period - now)
    publisher.publish(fill_msg(states('ucla', seq), StateMatrix()))
    seq += 1
print(seq / (time.perf_counter() - start), flush=True)
rclpy.try_shutdown()
"""


def bench_rate(workdir: pathlib.Path, domains: tuple[int, int], rate_hz: float,
               seconds: float) -> None:
    """Offer ``rate_hz`` matrices from a separate source process; count what uc republished."""
    from swarm_msgs_py.link_log import read_link_log
    bridges = LoopbackBridges(workdir, domains)
    log = workdir / 'logs_uc' / 'link_uc_from_ucla.csv'
    source = subprocess.run(
        [sys.executable, '-c', SOURCE_CHILD, str(rate_hz), str(seconds), '4',
         str(ROOT / 'bench')], env=dict(os.environ, ROS_DOMAIN_ID=str(domains[0])),
        capture_output=True, text=True, timeout=120)
    time.sleep(1.5)  # The CSV is flushed once a second.
    bridges.stop()
    rows = read_link_log(log) if log.exists() else []
    if source.returncode != 0 or not rows:
        print(f'  offered {rate_hz:6.0f}/s: nothing arrived {source.stderr[-500:]}')
        return
    published = float(source.stdout.strip())
    span = rows[-1].seq - rows[0].seq + 1
    elapsed = (rows[-1].recv_ns - rows[0].recv_ns) * 1e-9
    counts = re.findall(r'local states: (\d+) never reached the bridge',
                        (workdir / 'ucla_bridge.log').read_text())
    missed = int(counts[-1]) if counts else 0  # Its total, logged at shutdown.
    print(f'  offered {rate_hz:6.0f}/s: source published {published:6.0f}/s, bridge uc '
          f'republished {len(rows) / elapsed:6.0f}/s ({len(rows)} matrices), lost on the link '
          f'{span - len(rows)}, local states bridge ucla never saw (DDS history overflow) '
          f'{missed}, publish-to-publish '
          f'{percentiles([r.publish_delay_s for r in rows])}')


def bench_engine_rate(seconds: float, rate_hz: float) -> None:
    """Offer ``rate_hz`` matrices to two link engines (TLS, loopback, one process)."""
    with tempfile.TemporaryDirectory() as workdir:
        files = make_certs(workdir, ['ucla', 'uc'])
        received = []
        server = LinkEngine(LinkConfig(site='uc', peers=(PeerSpec('ucla'),), tls=files['uc'],
                                       listen_host='127.0.0.1', listen_port=0,
                                       receive_queue_size=100000),
                            on_receive=lambda: None)
        server.on_receive = lambda: received.append(len(server.inbound.drain()))
        server.start()
        client = LinkEngine(LinkConfig(site='ucla', peers=(PeerSpec(
            'uc', '127.0.0.1', server.bound_port),), tls=files['ucla'],
            send_queue_size=1000), on_receive=lambda: None)
        client.start()
        deadline = time.monotonic() + 10
        while not client.snapshot()[0].connected and time.monotonic() < deadline:
            time.sleep(0.01)
        matrix = states('ucla', 0)
        burst = max(1, int(rate_hz / 100))  # 100 bursts a second.
        achieved = run_paced(lambda: [client.submit(matrix, time.time_ns())
                                      for _ in range(burst)], 100.0, seconds) * burst
        offered = client.snapshot()[0].dropped_overflow + client.snapshot()[0].sent
        deadline = time.monotonic() + 10
        while sum(received) < client.snapshot()[0].sent and time.monotonic() < deadline:
            time.sleep(0.01)
        dropped = client.snapshot()[0].dropped_overflow
        lost = server.snapshot()[0].lost
        client.stop()
        server.stop()
    print(f'  link engine alone (TLS, both ends in one process): offered {achieved:6.0f}/s, '
          f'delivered {sum(received) / seconds:6.0f}/s; of {offered} matrices {dropped} '
          f'dropped oldest from the full send queue, {lost} lost in all')


def bench_emulated(seconds: float, domains: tuple[int, int]) -> None:
    """30 ms one-way (+-2 ms) between two namespaces, then 1 % loss as well."""
    from netns_sites import NetnsSites
    from swarm_testing.waiting import wait_for
    if os.geteuid() != 0:
        print('  skipped: the emulated path needs root (network namespaces, /dev/net/tun)')
        return
    with tempfile.TemporaryDirectory() as workdir:
        sites = NetnsSites(pathlib.Path(workdir), domains,
                           Impairment(delay_s=0.030, jitter_s=0.002))
        try:
            sites.start()
            wait_for(lambda: len(sites.records('uc', 'ucla')) > 20, 60, 'states flowing')
            for label, loss in (('30 ms +-2 ms', 0.0), ('30 ms +-2 ms, 1 % loss', 0.01)):
                sites.relay.configure(loss=loss)
                start_ns = time.time_ns()
                time.sleep(seconds)
                end_ns = time.time_ns()
                time.sleep(1.5)  # The CSV is flushed once a second.
                for site, peer in (('uc', 'ucla'), ('ucla', 'uc')):
                    rows = [r for r in sites.records(site, peer)
                            if start_ns <= r.recv_ns < end_ns]
                    seqs = [r.seq for r in rows]
                    lost = (seqs[-1] - seqs[0] + 1 - len(set(seqs))) if seqs else 0
                    delays = [r.delay_s for r in rows]
                    print(f'  {label}, {peer}->{site}: delay {percentiles(delays)}; median '
                          f'{statistics.median(delays) * 1000 - 30:+.2f} ms from 30 ms; '
                          f'{lost} states lost; publish-to-publish '
                          f'{percentiles([r.publish_delay_s for r in rows])}')
        finally:
            sites.stop()


# (label, cpu_wakeup_latency_us, realtime_priority) of the bridges.
HOSTS = [('host as it is', -1, 0), ('cpu_wakeup_latency_us 0', 0, 0),
         ('realtime_priority 50', -1, 50), ('both', 0, 50)]


def publish_clocks(sites: Sites, phasing: str, seconds: float) -> None:
    """Publish both sites' matrices at 50 Hz for ``seconds``.

    ``in phase``: both in the same instant, every period (the worst case: every matrix
    reaches a bridge while it sends its own). ``independent``: each site on its own clock, as
    two labs' trackers are; uc's period is longer by 1/N of a period (N matrices in the run),
    so that the two phases sweep every offset once, collisions included.
    """
    if phasing == 'in phase':
        run_paced(lambda: (sites.publish('ucla'), sites.publish('uc')), 50.0, seconds)
        return
    count = 50.0 * seconds
    threads = [threading.Thread(target=run_paced, args=(
        lambda site=site: sites.publish(site), rate, seconds))
        for site, rate in (('ucla', 50.0), ('uc', 50.0 * count / (count + 1)))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()


def bench_loopback(workdir: pathlib.Path, domains: tuple[int, int], seconds: float,
                   phasing: str, latency_us: int, priority: int,
                   raw_p50: float) -> dict[str, tuple[float, float]]:
    """Two bridges on loopback; print the delays; return the added p50, p99 per direction."""
    from swarm_msgs_py.link_log import read_link_log
    bridges = LoopbackBridges(workdir, domains, latency_us, priority)
    sites = Sites(domains)
    added = {}
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                sites.sides['ucla']['received'] and sites.sides['uc']['received']):
            sites.publish('ucla')
            sites.publish('uc')
            time.sleep(0.05)
        sites.reset()
        window_start_ns = time.time_ns()
        publish_clocks(sites, phasing, seconds)
        window_end_ns = time.time_ns()
        time.sleep(1.5)  # The bridges flush their CSV logs once a second.
        for site, peer in (('uc', 'ucla'), ('ucla', 'uc')):
            rows = [r for r in read_link_log(workdir / f'logs_{site}' /
                                             f'link_{site}_from_{peer}.csv')
                    if window_start_ns <= r.recv_ns < window_end_ns]
            publish_to_publish = [r.publish_delay_s for r in rows]
            extra = [value - raw_p50 for value in publish_to_publish]
            print(f'  bridge {peer}->{site}, local publish to remote publish : '
                  f'{percentiles(publish_to_publish)}')
            print(f'  bridge {peer}->{site}, ADDED (minus raw TCP p50)        : '
                  f'{percentiles(extra)}')
            print(f'  bridge {peer}->{site}, link alone (send -> recv)         : '
                  f'{percentiles([(r.recv_ns - r.send_ns) * 1e-9 for r in rows])}')
            print(f'  bridge {peer}->{site}, to a remote subscriber (+1 hop)   : '
                  f'{percentiles(sites.sides[site]["latency"])}')
            if extra:
                p50, p99 = np.percentile(extra, [50, 99])
                added[f'{peer}->{site}'] = (float(p50), float(p99))
        lost = sum(len(side['sent']) for side in sites.sides.values())
        print(f'  states published but never received: {lost}')
    finally:
        sites.shutdown()
        bridges.stop()
    return added


def bench_part_loopback(seconds: float, domains: tuple[int, int], payload: bytes,
                        frame: bytes) -> None:
    """Part 1: both phasings, with the bridges as configured by default and with host settings."""
    print('\n1. loopback, 50 Hz, 2 x 10 robots')
    raw = raw_tcp_one_way(frame)
    raw_p50 = float(np.median(raw))
    print(f'  raw TCP one-way (the network alone)        : {percentiles(raw)}')
    hosts = HOSTS
    if os.geteuid() != 0:
        print('  (not root: no runs with the CPU wake-up latency request or SCHED_FIFO)')
        hosts = HOSTS[:1]
    added = {}
    for host, latency_us, priority in hosts:
        for phasing in ('independent', 'in phase'):
            print(f'\n  {phasing} clocks, bridges with {host}:')
            with tempfile.TemporaryDirectory() as workdir:
                added[phasing, host] = bench_loopback(
                    pathlib.Path(workdir), domains, seconds, phasing, latency_us, priority,
                    raw_p50)
        with contextlib.ExitStack() as stack:
            if latency_us >= 0:
                stack.enter_context(CpuLatencyRequest(latency_us))
            print(f'  zenoh peer, same payload, one way (normal scheduling, '
                  f'cpu_wakeup_latency_us {latency_us}): '
                  f'{percentiles(bench_zenoh(payload, seconds))}')
    print('\n  ADDED latency (local publish to remote publish minus raw TCP), targets p50 <= 1 '
          'ms, p99 <= 3 ms:')
    for (phasing, host), figures in added.items():
        for direction, (p50, p99) in figures.items():
            verdict = 'met' if p50 <= 1e-3 and p99 <= 3e-3 else 'NOT met'
            print(f'    {phasing:11s} {host:24s} {direction:9s} p50 {p50 * 1000:6.3f} ms  '
                  f'p99 {p99 * 1000:6.3f} ms  {verdict}')


def main() -> None:
    """Run every part and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--domain-base', type=int, default=44)
    parser.add_argument('--parts', default='1,2,3', help='which parts to run, e.g. 1 or 1,3')
    args = parser.parse_args()
    parts = set(args.parts.split(','))
    domains = (args.domain_base, args.domain_base + 1)
    payload = serialize_message(fill_msg(states('ucla', 0), StateMatrix()))
    frame = protocol.encode_state(0, 0, 0, payload)
    print(f'payload: StateMatrix of {ROBOTS} robots, CDR {len(payload)} B, bridge frame '
          f'{len(frame)} B')

    if '1' in parts:
        bench_part_loopback(args.seconds, domains, payload, frame)
    if '2' in parts:
        print('\n2. sustained rate, ucla -> uc: a publishing process -> DDS -> bridge -> TLS -> '
              'bridge -> DDS (CSV rows = matrices republished)')
        for rate in (500.0, 1000.0, 2000.0, 3000.0):
            with tempfile.TemporaryDirectory() as workdir:
                bench_rate(pathlib.Path(workdir), domains, rate, 3.0)
        for rate in (2000.0, 5000.0, 10000.0):
            bench_engine_rate(3.0, rate)
    if '3' in parts:
        print('\n3. emulated internet path between two network namespaces (TUN relay)')
        bench_emulated(args.seconds, (args.domain_base + 2, args.domain_base + 3))


if __name__ == '__main__':
    main()
