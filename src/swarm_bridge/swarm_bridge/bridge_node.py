"""ROS 2 node ``bridge``: this site's ``states`` to every peer site, theirs to ``remote/states``.

The network runs on the link engine's threads (swarm_bridge.link). This node converts
messages, owns parameters, timers and QoS, and never blocks on the network: matrices go into
bounded drop-oldest queues. No matrix crosses a thread inside the bridge: each hand-off costs
a wake-up, 0.1-0.3 ms on an idle machine. Local matrices are taken on an intake thread that
waits on the subscription alone (swarm_bridge.intake), which spares them the executor's
wait-set work; that thread writes them to the peers' sockets. Received matrices are
republished and logged to CSV on the link's reader thread as they are read (rclpy
publishers may be used from any thread).

Matrices stay serialized (CDR) from the local subscription to the remote publisher: they are
validated with ``swarm_msgs_py.cdr.check`` on both sides, never converted to Python
messages or arrays (at 50 Hz each such conversion runs cold and costs ~0.1 ms; see README).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_bridge.accounting import DelayRecord, LinkCsvLog
from swarm_bridge.certs import CertificateError, TlsFiles
from swarm_bridge.host_tuning import CpuLatencyRequest, FifoScheduling, HostTuningError
from swarm_bridge.intake import RawSubscriptionThread
from swarm_bridge.link import LinkConfig, LinkEngine, LinkError, parse_peers, Received
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py import cdr
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_msgs_py.state_matrix import check_site, MalformedStateMatrix


class BridgeError(Exception):
    """The bridge cannot start as configured; the message names the parameter."""


class _RosLogHandler(logging.Handler):
    """Forward the link engine's log records to the node's ROS logger."""

    def __init__(self, node: Node) -> None:
        super().__init__()
        self._logger = node.get_logger()

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if record.levelno >= logging.ERROR:
            self._logger.error(message)
        elif record.levelno >= logging.WARNING:
            self._logger.warning(message)
        elif record.levelno >= logging.INFO:
            self._logger.info(message)
        else:
            self._logger.debug(message)


def _float_range(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=low, to_value=high, step=0.0)]


def _int_range(low: int, high: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=low, to_value=high, step=1)]


class BridgeNode(Node):
    """The site-to-site bridge of one site (see the package README)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters, open the CSV logs, start the link engine."""
        super().__init__('bridge', **kwargs)
        self._declare_parameters()
        get = self.get_parameter
        self.site: str = get('site').value
        role: str = get('role').value
        if not self.site:
            raise BridgeError('parameter site is empty')
        if role not in ('server', 'client'):
            raise BridgeError(f'parameter role is {role!r}, expected "server" or "client"')
        tls = self._tls_files()
        try:
            config = LinkConfig(
                site=self.site, peers=parse_peers(get('peers').value or []), tls=tls,
                listen_host=get('listen_host').value,
                listen_port=get('listen_port').value if role == 'server' else None,
                heartbeat_period_s=get('heartbeat_period_s').value,
                dead_timeout_s=get('dead_timeout_s').value,
                connect_timeout_s=get('connect_timeout_s').value,
                handshake_timeout_s=get('handshake_timeout_s').value,
                backoff_initial_s=get('backoff_initial_s').value,
                backoff_max_s=get('backoff_max_s').value,
                send_queue_size=get('send_queue_size').value,
                receive_queue_size=get('receive_queue_size').value,
                max_frame_bytes=get('max_frame_bytes').value)
            self._engine = LinkEngine(config, on_receive=self._republish_received)
        except (LinkError, CertificateError) as error:
            raise BridgeError(str(error)) from None
        log_dir = os.path.expanduser(get('log_dir').value)
        try:
            self._logs = {peer: LinkCsvLog(os.path.join(log_dir, f'link_{self.site}_from_'
                                                                 f'{peer}.csv'))
                          for peer in self._engine.peer_names}
        except OSError as error:
            raise BridgeError(f'parameter log_dir {log_dir!r}: {error}') from None
        # Reader threads publish and log received matrices; the timers flush the logs.
        self._republish_lock = threading.Lock()
        self._rejected_local = 0
        self._missed_local = 0
        self._last_local_seq: int | None = None
        # With send_rate_hz > 0: the newest local matrix, from the intake thread to the timer.
        self._latest: tuple[bytes, cdr.Layout, int] | None = None
        self._latest_lock = threading.Lock()
        self._handler = _RosLogHandler(self)
        link_logger = logging.getLogger('swarm_bridge.link')
        link_logger.addHandler(self._handler)
        link_logger.setLevel(logging.INFO)

        self._remote_pub = self.create_publisher(StateMatrix, 'remote/states', STATE_QOS)
        self._stats_pub = self.create_publisher(LinkStats, 'bridge/link_stats', STATUS_QOS)
        # Before any thread of ours starts: those started later inherit the policy.
        self._fifo = self._set_realtime_priority(get('realtime_priority').value)
        self._intake = RawSubscriptionThread(self, StateMatrix, 'states', STATE_QOS,
                                             self._on_local_states, 'bridge-intake')
        self._local_sub = self._intake.subscription
        self.local_publishers: list[str] = []
        self._send_timer = None
        self._set_send_rate(get('send_rate_hz').value)
        self.create_timer(get('stats_period_s').value, self._publish_stats)
        self.create_timer(1.0, self._flush_logs)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._cpu_latency = self._request_cpu_latency(get('cpu_wakeup_latency_us').value)
        try:
            self._engine.start()
        except LinkError as error:
            self._intake.stop()
            self._close_logs()
            self._release_host_settings()
            raise BridgeError(str(error)) from None
        listening = (f' listening on port {self._engine.bound_port}'
                     if self._engine.bound_port is not None else '')
        self.get_logger().info(
            f'bridge of site {self.site} ({role}{listening}) to '
            f'{", ".join(self._engine.peer_names)}; CSV logs in {log_dir}')

    @property
    def engine(self) -> LinkEngine:
        """Link engine of this bridge: tests read its bound port and counters."""
        return self._engine

    @property
    def cpu_latency(self) -> CpuLatencyRequest | None:
        """The PM QoS request held (cpu_wakeup_latency_us), None if none."""
        return self._cpu_latency

    @property
    def fifo_scheduling(self) -> FifoScheduling | None:
        """The SCHED_FIFO setting held (realtime_priority), None if none."""
        return self._fifo

    def _declare_parameters(self) -> None:
        ro = True
        specs: list[tuple[str, Any, str, dict[str, Any]]] = [
            ('site', '', 'this site, e.g. ucla; also the name in its TLS certificate', {}),
            ('role', 'server', 'server (listens for peers) or client (only dials)', {}),
            ('listen_host', '0.0.0.0', 'address the server listens on', {}),
            ('listen_port', 9540, 'TCP port the server listens on (0 = any free port)',
             {'integer_range': _int_range(0, 65535)}),
            ('peers', Parameter.Type.STRING_ARRAY,
             'peer sites: "name" = may dial us (server), "name@host:port" = we dial it', {}),
            ('tls.enabled', True, 'TLS with mutual certificate authentication; false = '
             'plain TCP (only for tests on a trusted network)', {}),
            ('tls.ca', '', 'PEM file of the CA that signed every site (make_certs)', {}),
            ('tls.cert', '', 'PEM certificate of this site', {}),
            ('tls.key', '', 'PEM private key of this site', {}),
            ('heartbeat_period_s', 0.1, 'period of heartbeats (clock echoes), s',
             {'floating_point_range': _float_range(0.01, 5.0)}),
            ('dead_timeout_s', 1.0, 'a link with no frame for this long is dead, s',
             {'floating_point_range': _float_range(0.05, 60.0)}),
            ('connect_timeout_s', 0.5, 'give up one TCP connect attempt after, s',
             {'floating_point_range': _float_range(0.05, 60.0)}),
            ('handshake_timeout_s', 2.0, 'TLS handshake and hello must finish within, s',
             {'floating_point_range': _float_range(0.1, 60.0)}),
            ('backoff_initial_s', 0.05, 'first wait between failed dials, s',
             {'floating_point_range': _float_range(0.0, 60.0)}),
            ('backoff_max_s', 0.5, 'longest wait between dials (doubling from initial), s',
             {'floating_point_range': _float_range(0.0, 300.0)}),
            ('send_queue_size', 100, 'matrices buffered per peer; full = drop oldest',
             {'integer_range': _int_range(1, 100000)}),
            ('receive_queue_size', 100, 'received matrices buffered for ROS; full = drop '
             'oldest', {'integer_range': _int_range(1, 100000)}),
            ('max_frame_bytes', 1 << 20, 'larger frames are a protocol error, bytes',
             {'integer_range': _int_range(1024, 1 << 26)}),
            ('log_dir', '~/.ros/swarm_bridge', 'directory of the per-link CSV delay logs', {}),
            ('stats_period_s', 1.0, 'period of bridge/link_stats, s',
             {'floating_point_range': _float_range(0.05, 60.0)}),
            ('cpu_wakeup_latency_us', -1, '-1 = leave the host as it is; >= 0 = hold a Linux '
             'PM QoS request (/dev/cpu_dma_latency, needs root) that keeps idle CPUs able to '
             'wake within this many us while the bridge runs (0 = they poll: lowest latency, '
             'most power), us', {'integer_range': _int_range(-1, 2_000_000_000)}),
            ('realtime_priority', 0, '0 = normal scheduling; 1-99 = every thread of the bridge '
             'under SCHED_FIFO at this priority (needs CAP_SYS_NICE or an rtprio limit)',
             {'integer_range': _int_range(0, 99)}),
        ]
        for name, default, description, ranges in specs:
            self.declare_parameter(name, default, ParameterDescriptor(
                description=description, read_only=ro, **ranges))
        self.declare_parameter('send_rate_hz', 0.0, ParameterDescriptor(
            description='0 = send every matrix as published; > 0 = send the latest at this '
            'rate, Hz (live)', floating_point_range=_float_range(0.0, 1000.0)))

    def _set_realtime_priority(self, priority: int) -> FifoScheduling | None:
        if priority == 0:
            return None
        try:
            scheduling = FifoScheduling(priority)
        except HostTuningError as error:
            self.get_logger().error(f'parameter realtime_priority {priority}: {error}; running '
                                    'under normal scheduling')
            return None
        self.get_logger().info(f'every thread under SCHED_FIFO, priority {priority}')
        return scheduling

    def _request_cpu_latency(self, latency_us: int) -> CpuLatencyRequest | None:
        if latency_us < 0:
            return None
        try:
            request = CpuLatencyRequest(latency_us)
        except HostTuningError as error:
            # Latency suffers, nothing else: serve on without it.
            self.get_logger().error(f'parameter cpu_wakeup_latency_us {latency_us}: {error}; '
                                    "running with the host's idle states as they are")
            return None
        self.get_logger().info(f'holding a CPU wake-up latency request of {latency_us} us '
                               f'({request.device})')
        return request

    def _release_host_settings(self) -> None:
        for setting in (self._cpu_latency, self._fifo):
            if setting is not None:
                setting.release()

    def _tls_files(self) -> TlsFiles | None:
        if not self.get_parameter('tls.enabled').value:
            self.get_logger().warning(
                'tls.enabled is false: the link is PLAIN TCP, unauthenticated and readable by '
                'anyone on the path')
            return None
        files = TlsFiles(ca=os.path.expanduser(self.get_parameter('tls.ca').value),
                         cert=os.path.expanduser(self.get_parameter('tls.cert').value),
                         key=os.path.expanduser(self.get_parameter('tls.key').value))
        try:
            files.check()
        except CertificateError as error:
            raise BridgeError(f'{error} (make them with make_certs, or set '
                              'tls.enabled:=false explicitly)') from None
        return files

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == 'send_rate_hz':
                value = parameter.value
                if not isinstance(value, float) or not math.isfinite(value) or value < 0:
                    return SetParametersResult(
                        successful=False, reason=f'send_rate_hz must be >= 0, got {value}')
                self._set_send_rate(value)
        return SetParametersResult(successful=True)

    def _set_send_rate(self, rate_hz: float) -> None:
        if self._send_timer is not None:
            self.destroy_timer(self._send_timer)
            self._send_timer = None
        if rate_hz > 0:
            self._send_timer = self.create_timer(1.0 / rate_hz, self._send_latest)

    def _on_local_states(self, data: bytes, info: dict[str, int]) -> None:
        # The local publish time (the DDS source timestamp, this host's clock) starts the
        # publish-to-publish delay; a middleware that gives none falls back to now.
        source_ns = info.get('source_timestamp') or time.time_ns()
        try:
            layout = cdr.check(data)
            check_site(layout.site, self.site)
        except MalformedStateMatrix as error:
            self._rejected_local += 1
            self.get_logger().error(f'local states not sent: {error} '
                                    f'({self._rejected_local} rejected so far)',
                                    throttle_duration_sec=5.0)
            return
        last, self._last_local_seq = self._last_local_seq, layout.seq
        if last is not None and layout.seq > last + 1:
            # Lost before the bridge saw them (DDS history overflow, a slow bridge): say so.
            self._missed_local += layout.seq - last - 1
            self.get_logger().warning(
                f'local states seq {last + 1}..{layout.seq - 1} never reached the bridge '
                f'({self._missed_local} so far)', throttle_duration_sec=5.0)
        if self._send_timer is None:
            self._engine.submit_serialized(data, layout, source_ns)
        else:
            with self._latest_lock:
                self._latest = (data, layout, source_ns)

    def _send_latest(self) -> None:
        with self._latest_lock:
            latest, self._latest = self._latest, None
        if latest is not None:
            self._engine.submit_serialized(*latest)

    def _republish_received(self) -> None:
        # Called on a link's reader thread after each received matrix. One lock around the
        # drain and the publications: with several peers, a reader must not publish an
        # older matrix of another peer after that peer's newer one.
        with self._republish_lock:
            for item in self._engine.inbound.drain():
                self._republish(item)

    def _flush_logs(self) -> None:
        with self._republish_lock:
            for log in self._logs.values():
                log.flush()

    def _close_logs(self) -> None:
        with self._republish_lock:
            for log in self._logs.values():
                log.close()

    def _republish(self, item: Received) -> None:
        offset_ns = round(item.clock_offset_s * 1e9)
        # Move the measurement stamp into the local clock: peer stamp minus offset.
        self._remote_pub.publish(cdr.restamp(item.payload, item.layout.stamp_ns - offset_ns))
        publish_ns = time.time_ns()
        self._logs[item.peer].write(DelayRecord(
            seq=item.link_seq, send_ns=item.send_ns, recv_ns=item.recv_ns,
            stamp_ns=item.layout.stamp_ns, delay_s=item.delay_s,
            publish_delay_s=(publish_ns - (item.source_ns - offset_ns)) * 1e-9,
            rtt_s=item.rtt_s, clock_offset_s=item.clock_offset_s,
            connected_epoch=item.connected_epoch))

    def _check_local_publishers(self) -> None:
        # One site, one source of states (tracker or fleet_sim): two mean another graph on
        # this ROS_DOMAIN_ID or a second tracker, and both would be forwarded as this site.
        self.local_publishers = sorted(
            f'{info.node_namespace.rstrip("/")}/{info.node_name}'
            for info in self.get_publishers_info_by_topic(self._local_sub.topic_name))
        if len(self.local_publishers) > 1:
            self.get_logger().warning(
                f'{len(self.local_publishers)} publishers on {self._local_sub.topic_name} '
                f'({", ".join(self.local_publishers)}): another graph on this ROS_DOMAIN_ID, '
                'or two trackers? Every matrix of both is sent to the peers as this site',
                throttle_duration_sec=30.0)

    def _publish_stats(self) -> None:
        self._check_local_publishers()
        now = self.get_clock().now().to_msg()
        for snap in self._engine.snapshot():
            msg = LinkStats()
            msg.header.stamp = now
            msg.site = self.site
            msg.peer = snap.peer
            msg.connected = snap.connected
            msg.sent, msg.received = snap.sent, snap.received
            msg.lost, msg.duplicates, msg.reordered = snap.lost, snap.duplicates, snap.reordered
            msg.dropped_overflow = snap.dropped_overflow
            msg.connects = snap.connects
            msg.delay_last, msg.delay_mean = snap.delay.last, snap.delay.mean
            msg.delay_p50, msg.delay_p95 = snap.delay.p50, snap.delay.p95
            msg.delay_max = snap.delay.maximum
            msg.rtt, msg.clock_offset = snap.rtt_s, snap.clock_offset_s
            self._stats_pub.publish(msg)

    def destroy_node(self) -> None:
        """Stop the intake and the links, flush and close the logs, then destroy the node."""
        if not self._intake.stop():
            self.get_logger().error('the intake thread did not stop within 5 s')
        if self._missed_local or self._rejected_local:
            self.get_logger().warning(
                f'local states: {self._missed_local} never reached the bridge (seq gaps), '
                f'{self._rejected_local} refused')
        self._engine.stop()
        self._republish_received()  # What arrived while the engine stopped.
        self._close_logs()
        self._release_host_settings()
        logging.getLogger('swarm_bridge.link').removeHandler(self._handler)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the bridge until interrupted; exit status 1 if it cannot start."""
    rclpy.init(args=args)
    try:
        node = BridgeNode()
    except BridgeError as error:
        print(f'bridge: cannot start: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
