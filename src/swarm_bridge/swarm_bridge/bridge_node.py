"""ROS 2 node ``bridge``: this site's ``states`` to every peer site, each one's back.

Each peer site's matrices are republished on ``remote/<peer>/states`` (one topic per peer,
so that a reader with a history of one, the controller, never loses one site's newest
matrix to another's) and on ``remote/states`` (every peer's, for viewers).

(Over 400 lines: one node, whose parameter table alone takes 80 of them.)

The network runs on the transport's threads, behind ``swarm_bridge.transport.Transport``: the
TLS/TCP link engine (swarm_bridge.link, ``transport:=tls``, the default) or Zenoh
(swarm_bridge.zenoh_link, ``transport:=zenoh``). This node converts
messages, owns parameters, timers and QoS, and never blocks on the network: matrices go into
bounded drop-oldest queues. No matrix crosses a thread inside the bridge: each hand-off costs
a wake-up. Local matrices are taken on an intake thread that waits on the subscription alone
(swarm_bridge.intake), which spares them the executor's wait-set work; that thread writes
them to the peers' sockets. Received matrices are republished and logged to CSV on the
link's reader thread as they are read (rclpy publishers may be used from any thread).

Matrices stay serialized (CDR) from the local subscription to the remote publisher: they are
validated with ``swarm_msgs_py.cdr.check`` (linear in the frame size) on both
sides, never converted to Python messages or arrays (each such conversion runs cold at 50 Hz).
Every matrix the site published counts in the peers' sequence, sent or not: those the bridge
never got (seq gaps) or refused are counted lost by the receiver.

Start-up order (issue 18): every piece of state first, then the link engine's threads, then
the intake thread, so that no callback ever sees a half-built node. The accounting, CSV log
and LinkStats are the same whatever the transport.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import logging
import math
import os
import threading
import time
from typing import Any, TypeVar

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from swarm_bridge.certs import TlsFiles
from swarm_bridge.errors import BridgeError, CertificateError, HostTuningError, LinkError
from swarm_bridge.host_tuning import CpuLatencyRequest, DEVICE, FifoScheduling
from swarm_bridge.intake import RawSubscriptionThread
from swarm_bridge.link import LinkConfig, LinkEngine, parse_peers, Received
from swarm_bridge.transport import Transport, TRANSPORTS
from swarm_msgs.msg import LinkStats, StateMatrix
from swarm_msgs_py import cdr
from swarm_msgs_py.fault_log import FaultLog, log_events
from swarm_msgs_py.link_log import DelayRecord, link_log_name, LinkCsvLog
from swarm_msgs_py.node_kit import declare, Param, run, Values
from swarm_msgs_py.qos import STATE_QOS, STATUS_QOS
from swarm_msgs_py.state_matrix import check_site, MalformedStateMatrix

PARAMETERS = (
    Param('site', '', 'this site, e.g. ucla; also the name in its TLS certificate'),
    Param('transport', TRANSPORTS[0], 'how matrices cross the network: tls (TLS/TCP links, '
          'peers and role below) or zenoh (Zenoh peers or clients of a router, zenoh.*)',
          choices=TRANSPORTS),
    Param('zenoh.mode', 'peer', 'zenoh: peer (listens on zenoh.listen, connects to '
          'zenoh.connect) or client (of the routers in zenoh.connect)',
          choices=('peer', 'client')),
    Param('zenoh.connect', Parameter.Type.STRING_ARRAY,
          'zenoh: endpoints to connect to, e.g. tls/192.0.2.1:7447 (routers or peers)'),
    Param('zenoh.listen', Parameter.Type.STRING_ARRAY,
          'zenoh: endpoints to listen on (peer mode), e.g. tls/0.0.0.0:7447'),
    Param('zenoh.reliable', True, 'zenoh: publish reliably; false = latest-value mode: best '
          'effort (QUIC datagrams on a quic/...?mixed_rel=1 endpoint), no matrix republished '
          'after a newer one'),
    Param('role', 'server', 'server (listens for peers) or client (only dials)',
          choices=('server', 'client')),
    Param('listen_host', '0.0.0.0', 'address the server listens on'),
    Param('listen_port', 9540, 'TCP port the server listens on (0 = any free port)',
          low=0, high=65535),
    Param('peers', Parameter.Type.STRING_ARRAY,
          'peer sites: "name" = may dial us (server), "name@host:port" = we dial it; '
          'zenoh: names only'),
    Param('datagrams', False, 'tls: matrices as UDP datagrams sealed with per-connection keys '
          'given over the TLS link (the latest-value mode: none waits for a lost one, none is '
          'republished after a newer one), on links whose peer has them too; UDP on '
          "listen_port's number; false = every matrix on the TLS stream"),
    Param('max_datagram_bytes', 1200, 'tls, datagrams: the longest datagram sent or taken; a '
          'larger matrix goes on the TLS stream, bytes', low=256, high=65507),
    Param('tls.enabled', True, 'TLS with mutual certificate authentication; false = plain '
          'TCP (only for tests on a trusted network)'),
    Param('tls.ca', '', 'PEM file of the CA that signed every site (make_certs)'),
    Param('tls.cert', '', 'PEM certificate of this site'),
    Param('tls.key', '', 'PEM private key of this site'),
    Param('send_rate_hz', 0.0, '0 = send every matrix as published; > 0 = send the latest at '
          'this rate, Hz', low=0.0, high=1000.0, live=True),
    Param('heartbeat_period_s', 0.1, 'period of heartbeats (clock echoes), s',
          low=0.01, high=5.0),
    Param('dead_timeout_s', 1.0, 'a link with no frame for this long is dead, at least; more '
          'on a long path (one heartbeat + 3 x the round-trip timeout), s', low=0.05, high=60.0),
    Param('dead_timeout_max_s', 10.0, 'the dead-link timeout at most, whatever the round '
          'trip: a dead path is declared dead within this, s', low=0.05, high=60.0),
    Param('connect_timeout_s', 0.5, 'one TCP connect attempt on a measured path gets its '
          'round-trip timeout (smoothed RTT + 4 x its variation), at least this, s',
          low=0.05, high=60.0),
    Param('connect_timeout_initial_s', 2.0, 'one TCP connect attempt on a path never measured '
          '(first contact), and at least every 8th in a row that timed out on a measured '
          'one, s', low=0.05, high=60.0),
    Param('connect_timeout_max_s', 4.0, 'one TCP connect attempt at most (on a path never '
          "measured, each that times out doubles the next one's timeout), s",
          low=0.05, high=60.0),
    Param('handshake_timeout_s', 2.0, 'TLS handshake and hello must finish within at least '
          'this (dialling: 2 x the round-trip timeout; accepting: 1 x), s',
          low=0.1, high=60.0),
    Param('handshake_timeout_max_s', 10.0, 'the handshake timeout at most, s',
          low=0.1, high=60.0),
    Param('pre_handshake_timeout_s', 0.5, 'an accepted connection that sends nothing for this '
          'long is closed, s (at most handshake_timeout_s)', low=0.05, high=60.0),
    Param('max_pending_connections', 64, 'accepted connections not yet authenticated, at '
          'most; a newcomer pushes one out (from the address holding the most)',
          low=1, high=4096),
    Param('max_pending_per_source', 8, 'of those, at most this many from one address; a '
          "newcomer pushes out one of its own address's", low=1, high=4096),
    Param('backoff_initial_s', 0.05, 'first wait between failed dials, s', low=0.0, high=60.0),
    Param('backoff_max_s', 0.5, 'longest wait between dials (doubling from initial), s',
          low=0.0, high=300.0),
    Param('send_queue_size', 100, 'matrices buffered per peer (zenoh: in front of its sender '
          'thread, for all peers); full = drop oldest, counted in dropped_overflow',
          low=1, high=100000),
    Param('receive_queue_size', 100, 'received matrices buffered for ROS; full = drop oldest',
          low=1, high=100000),
    Param('max_frame_bytes', 1 << 20, 'larger frames are a protocol error, bytes',
          low=1024, high=1 << 26),
    Param('log_dir', '~/.ros/swarm_bridge', 'directory of the per-link CSV delay logs'),
    Param('stats_period_s', 1.0, 'period of bridge/link_stats, s', low=0.05, high=60.0),
    Param('cpu_wakeup_latency_us', -1, '-1 = leave the host as it is; >= 0 = hold a Linux PM '
          'QoS request (/dev/cpu_dma_latency, needs root) that keeps idle CPUs able to wake '
          'within this many us while the bridge runs (0 = they poll: lowest latency, most '
          'power), us', low=-1, high=2_000_000_000),
    Param('realtime_priority', 0, '0 = normal scheduling; 1-99 = every thread of the bridge '
          'under SCHED_FIFO at this priority (needs CAP_SYS_NICE or an rtprio limit)',
          low=0, high=99),
)
LINK_LOGGER = 'swarm_bridge.link'
ZENOH_LOGGER = 'swarm_bridge.zenoh_link'
# A local seq jumping further ahead than this is a restarted counter, not that many lost
# (at 50 Hz, over half an hour of matrices).
MAX_LOCAL_GAP = 100_000
# The source of the local sequence's faults (gaps, restarts) in the log lines.
_LOCAL_SEQ = 'local states seq'
CSV_FLUSH_PERIOD_S = 0.1
_UINT64_MAX = 2**64 - 1
_Held = TypeVar('_Held', CpuLatencyRequest, FifoScheduling)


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


def _open_logs(log_dir: str, site: str, peers: list[str]) -> dict[str, LinkCsvLog]:
    """Open the CSV log of each peer's link; raise BridgeError naming log_dir if one fails."""
    logs: dict[str, LinkCsvLog] = {}
    try:
        for peer in peers:
            logs[peer] = LinkCsvLog(os.path.join(log_dir, link_log_name(site, peer)))
    except OSError as error:
        for log in logs.values():
            log.close()
        raise BridgeError(f'parameter log_dir {log_dir!r}: {error}') from None
    return logs


class BridgeNode(Node):
    """The site-to-site bridge of one site (see the package README)."""

    def __init__(self, **kwargs: Any) -> None:
        """Build everything, then start the link engine and the intake thread, in that order.

        Raises:
            BridgeError: A parameter, certificate or file makes the start impossible (the
                message names it); nothing of the bridge is left running.
            ParameterError: A parameter is out of its range or not one of its choices.

        """
        super().__init__('bridge', **kwargs)
        values = declare(self, PARAMETERS)
        self.site: str = values.site
        if not self.site:
            raise BridgeError('parameter site is empty')
        role = values.role
        self.transport: str = values.transport
        self._engine: Transport = (
            self._zenoh_engine(values) if self.transport == 'zenoh'
            else LinkEngine(self._link_config(values, role),
                            on_receive=self._republish_received))
        log_dir = os.path.expanduser(values.log_dir)
        self._logs = _open_logs(log_dir, self.site, self._engine.peer_names)
        # Reader threads publish and log received matrices; the timers flush the logs.
        self._republish_lock = threading.Lock()
        self._rejected_local = 0
        # Local matrices refused or missed, received ones not republished or logged, per
        # cause: a line when each starts and when it ends.
        self._faults = FaultLog()
        # Two publishers of this site's states, seen every stats period: reminded less often.
        self._graph_faults = FaultLog(repeat_s=30.0)
        self._missed_local = 0
        self._unpublishable = 0
        self._csv_errors = 0
        self._last_local_seq: int | None = None
        # With send_rate_hz > 0: the newest local matrix, from the intake thread to the timer.
        self._latest: tuple[bytes, cdr.Layout, int] | None = None
        self._latest_lock = threading.Lock()
        self._send_timer: Timer | None = None
        self.local_publishers: list[str] = []
        self._remote_pub = self.create_publisher(StateMatrix, 'remote/states', STATE_QOS)
        self._peer_pubs = {peer: self.create_publisher(StateMatrix, f'remote/{peer}/states',
                                                       STATE_QOS)
                           for peer in self._engine.peer_names}
        self._stats_pub = self.create_publisher(LinkStats, 'bridge/link_stats', STATUS_QOS)
        # Subscribed now; matrices wait in its history until the intake thread starts.
        self._intake = RawSubscriptionThread(self, StateMatrix, 'states', STATE_QOS,
                                             self._on_local_states, 'bridge-intake')
        self._local_sub = self._intake.subscription
        self._handler = _RosLogHandler(self)
        for name in (LINK_LOGGER, ZENOH_LOGGER):
            link_logger = logging.getLogger(name)
            link_logger.addHandler(self._handler)
            link_logger.setLevel(logging.INFO)
        # Before any thread of ours starts: those started later inherit the policy.
        priority, latency_us = values.realtime_priority, values.cpu_wakeup_latency_us
        self._fifo = self._hold(
            'realtime_priority', priority, FifoScheduling, 'running under normal scheduling',
            f'every thread under SCHED_FIFO, priority {priority}') if priority > 0 else None
        self._cpu_latency = self._hold(
            'cpu_wakeup_latency_us', latency_us, CpuLatencyRequest,
            "running with the host's idle states as they are",
            f'holding a CPU wake-up latency request of {latency_us} us ({DEVICE})'
        ) if latency_us >= 0 else None
        # Timers and parameter changes run only under the executor, once this returns.
        self._set_send_rate(values.send_rate_hz)
        self.create_timer(values.stats_period_s, self._publish_stats)
        self.create_timer(CSV_FLUSH_PERIOD_S, self._flush_logs)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        try:
            self._engine.start()
        except LinkError:
            self._release()
            super().destroy_node()
            raise
        self._intake.start()
        listening = (f' listening on port {self._engine.bound_port}'
                     if self._engine.bound_port is not None else '')
        how = role if self.transport == 'tls' else f'zenoh {values["zenoh.mode"]}'
        self.get_logger().info(
            f'bridge of site {self.site} ({how}{listening}) to '
            f'{", ".join(self._engine.peer_names)}; CSV logs in {log_dir}')

    @property
    def engine(self) -> Transport:
        """Transport of this bridge: tests read its bound port and counters."""
        return self._engine

    @property
    def cpu_latency(self) -> CpuLatencyRequest | None:
        """The PM QoS request held (cpu_wakeup_latency_us), None if none."""
        return self._cpu_latency

    @property
    def fifo_scheduling(self) -> FifoScheduling | None:
        """The SCHED_FIFO setting held (realtime_priority), None if none."""
        return self._fifo

    def _link_config(self, values: Values, role: str) -> LinkConfig:
        try:
            peers = parse_peers(values.peers)
        except LinkError as error:
            raise LinkError(f'parameter peers: {error}') from None
        return LinkConfig(
            site=self.site, peers=peers, tls=self._tls_files(values),
            listen_host=values.listen_host,
            listen_port=values.listen_port if role == 'server' else None,
            heartbeat_period_s=values.heartbeat_period_s,
            dead_timeout_s=values.dead_timeout_s,
            dead_timeout_max_s=values.dead_timeout_max_s,
            connect_timeout_s=values.connect_timeout_s,
            connect_timeout_initial_s=values.connect_timeout_initial_s,
            connect_timeout_max_s=values.connect_timeout_max_s,
            handshake_timeout_s=values.handshake_timeout_s,
            handshake_timeout_max_s=values.handshake_timeout_max_s,
            pre_handshake_timeout_s=values.pre_handshake_timeout_s,
            max_pending_connections=values.max_pending_connections,
            max_pending_per_source=values.max_pending_per_source,
            backoff_initial_s=values.backoff_initial_s, backoff_max_s=values.backoff_max_s,
            send_queue_size=values.send_queue_size,
            receive_queue_size=values.receive_queue_size,
            max_frame_bytes=values.max_frame_bytes, datagrams=values.datagrams,
            max_datagram_bytes=values.max_datagram_bytes)

    def _zenoh_engine(self, values: Values) -> Transport:
        try:
            from swarm_bridge.zenoh_link import ZenohEngine, ZenohLinkConfig
        except ImportError as error:  # eclipse-zenoh is a pip dependency (README).
            raise BridgeError(f'parameter transport zenoh: {error} (pip install '
                              'eclipse-zenoh, see requirements/python.txt)') from None
        peers = list(values.peers)
        for peer in peers:
            if '@' in peer:
                raise LinkError(f'parameter peers: {peer!r}: with transport zenoh, peers are '
                                'site names (the endpoints are zenoh.connect)')
        config = ZenohLinkConfig(
            site=self.site, peers=tuple(peers), tls=self._tls_files(values),
            mode=values['zenoh.mode'], connect=tuple(values['zenoh.connect']),
            listen=tuple(values['zenoh.listen']), reliable=values['zenoh.reliable'],
            heartbeat_period_s=values.heartbeat_period_s,
            dead_timeout_s=values.dead_timeout_s,
            dead_timeout_max_s=values.dead_timeout_max_s,
            receive_queue_size=values.receive_queue_size,
            send_queue_size=values.send_queue_size,
            max_frame_bytes=values.max_frame_bytes)
        return ZenohEngine(config, on_receive=self._republish_received)

    def _hold(self, parameter: str, value: int, setting: Callable[[int], _Held],
              without: str, held: str) -> _Held | None:
        """Make a host setting; if the host refuses, log why and serve on without it."""
        try:
            made = setting(value)
        except HostTuningError as error:  # Latency suffers, nothing else.
            self.get_logger().error(f'parameter {parameter} {value}: {error}; {without}')
            return None
        self.get_logger().info(held)
        return made

    def _release(self) -> None:
        """Close the logs, give the host settings back, detach from the link's logger."""
        self._close_logs()
        for setting in (self._cpu_latency, self._fifo):
            if setting is not None:
                setting.release()
        for name in (LINK_LOGGER, ZENOH_LOGGER):
            logging.getLogger(name).removeHandler(self._handler)

    def _tls_files(self, values: Values) -> TlsFiles | None:
        if not values['tls.enabled']:
            self.get_logger().warning(
                'tls.enabled is false: the link is PLAIN TCP, unauthenticated and readable by '
                'anyone on the path')
            return None
        files = TlsFiles(ca=os.path.expanduser(values['tls.ca']),
                         cert=os.path.expanduser(values['tls.cert']),
                         key=os.path.expanduser(values['tls.key']))
        try:
            files.check()
        except CertificateError as error:
            raise CertificateError(f'{error} (make them with make_certs, or set '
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
            log_events(self.get_logger(), [self._faults.occurred(
                'local states', f'malformed {error.field}',
                f'not sent: {error} ({self._rejected_local} rejected so far)')])
            with contextlib.suppress(MalformedStateMatrix):
                found = cdr.layout(data)
                if found.site == self.site:  # This site's, refused: the peers count it lost.
                    self._follow_local_seq(found.seq)
                    self._engine.skip(1)
            return
        log_events(self.get_logger(), self._faults.resolved('local states'))
        self._follow_local_seq(layout.seq)
        if self._send_timer is None:
            self._engine.submit_serialized(data, layout, source_ns)
        else:
            with self._latest_lock:
                self._latest = (data, layout, source_ns)

    def _follow_local_seq(self, seq: int) -> None:
        """Count the local matrices the bridge never got, before ``seq``, as lost."""
        last, self._last_local_seq = self._last_local_seq, seq
        if last is not None and last + 1 < seq <= last + 1 + MAX_LOCAL_GAP:
            # Lost before the bridge saw them (DDS history overflow, a slow or paused
            # bridge): say so, and let the peers count them lost too.
            missed = seq - last - 1
            self._missed_local += missed
            self._engine.skip(missed)
            log_events(self.get_logger(), [self._faults.occurred(
                _LOCAL_SEQ, 'never reached the bridge',
                f'local states seq {last + 1}..{seq - 1} never reached the bridge '
                f'({self._missed_local} so far; counted lost by the peers)')])
        elif last is not None and seq > last + 1:
            log_events(self.get_logger(), [self._faults.occurred(
                _LOCAL_SEQ, 'restarted counter',
                f'local states seq jumped from {last} to {seq}: taken as a restarted '
                'counter, not as lost matrices')])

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
        try:
            restamped = cdr.restamp(item.payload, item.layout.stamp_ns - offset_ns)
        except MalformedStateMatrix as error:  # A peer clock decades off: no ROS stamp.
            self._unpublishable += 1
            log_events(self.get_logger(), [self._faults.occurred(
                f'matrices of {item.peer}', 'not republished',
                f'matrix {item.link_seq} not republished: {error} (clock offset '
                f'{item.clock_offset_s:.3f} s; {self._unpublishable} so far)')])
            return
        try:
            self._peer_pubs[item.peer].publish(restamped)
            self._remote_pub.publish(restamped)
        except RuntimeError:  # rclpy's RCLError: "publisher's context is invalid".
            if self.context.ok():
                raise
            # SIGINT shut the context down before destroy_node stopped the links: stopping.
            return
        publish_ns = time.time_ns()
        try:
            self._write_row(item, offset_ns, publish_ns)
        except OSError as error:  # Disk full, say: the link carries on.
            self._csv_errors += 1
            log_events(self.get_logger(), [self._faults.occurred(
                f'CSV log of {item.peer}', 'write failed',
                f'{error} ({self._csv_errors} rows lost so far)')])

    def _write_row(self, item: Received, offset_ns: int, publish_ns: int) -> None:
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
        topic = self._local_sub.topic_name
        if len(self.local_publishers) > 1:
            log_events(self.get_logger(), [self._graph_faults.occurred(
                topic, 'several publishers',
                f'{len(self.local_publishers)} publishers ({", ".join(self.local_publishers)})'
                ': another graph on this ROS_DOMAIN_ID, or two trackers? Every matrix of '
                'both is sent to the peers as this site')])
        else:
            log_events(self.get_logger(), self._graph_faults.resolved(topic))

    def _publish_stats(self) -> None:
        log_events(self.get_logger(), self._faults.expire())
        self._check_local_publishers()
        now = self.get_clock().now().to_msg()
        for snap in self._engine.snapshot():
            msg = LinkStats()
            msg.header.stamp = now
            msg.site = self.site
            msg.peer = snap.peer
            msg.connected = snap.connected
            # Saturated: a peer's link_seq jumps could push a total past uint64.
            msg.sent, msg.received = _u64(snap.sent), _u64(snap.received)
            msg.lost, msg.duplicates = _u64(snap.lost), _u64(snap.duplicates)
            msg.reordered = _u64(snap.reordered)
            msg.dropped_overflow = _u64(snap.dropped_overflow)
            msg.connects = min(snap.connects, 2**32 - 1)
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
        self._release()
        super().destroy_node()


def _u64(value: int) -> int:
    return min(value, _UINT64_MAX)


def main(args: list[str] | None = None) -> None:
    """Run the bridge until interrupted; exit status 1 if it cannot start."""
    run(BridgeNode, args)


if __name__ == '__main__':
    main()
