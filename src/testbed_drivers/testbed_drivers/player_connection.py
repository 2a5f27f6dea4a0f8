"""Khepera III driver: a Player 3 client per robot for its position2d device.

Each Khepera III runs a Player server (TCP, default port 6665). For every robot this driver
keeps one connection, in its own thread: connect, read the 32-byte banner, subscribe to
``position2d:<index>`` (PLAYER_PLAYER_REQ_DEV, open mode), ask for push data mode, then read
PLAYER_POSITION2D_DATA_STATE (odometry) until the connection fails, and start again after
``reconnect_period_s``. Velocity commands (PLAYER_POSITION2D_CMD_VEL: forward speed and yaw
rate from the differential-drive wheel speeds) are written from the caller's thread, one
``sendall`` per message (header and body from one reusable buffer), TCP_NODELAY set.

Odometry: on the first subscription to a robot (not on reconnections: the robot went on
integrating its odometry meanwhile) the driver sets it (PLAYER_POSITION2D_REQ_SET_ODOM) to
the robot's ``initial_poses`` entry, or resets it to (0, 0, 0)
(PLAYER_POSITION2D_REQ_RESET_ODOM) without one, unless ``reset_odometry_on_connect`` is
off; ``reset_odometry`` resets every robot's on demand. Odometry received before the
server's acknowledgement is discarded.

A corrupt message on a TCP stream cannot be resynchronised: the connection is dropped and
reopened, and the error is reported.

No ROS here; the driver node calls it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
import math
import socket
import threading
import time

from testbed_drivers import player_protocol as pp
from swarm_msgs_py.kinematics import (clamp_wheels, differential_to_body, to_differential)
from testbed_drivers.registry import (Actuation, DriverConfig, DriverError, Feedback,
                                      LinkState)


def parse_host(text: str) -> tuple[str, int]:
    """Split ``host[:port]`` (port defaults to Player's 6665)."""
    host, separator, port = text.rpartition(':')
    if not separator:
        return text, pp.DEFAULT_PORT
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise DriverError(f'bad Player address {text!r}: port must be 1..65535')
    return host, int(port)


class PlayerRequestError(RuntimeError):
    """A request to a robot's Player server that could not be made or was refused."""


@dataclass
class _PendingReply:
    """A request sent from the caller's thread, answered through the connection thread."""

    subtype: int
    done: threading.Event = field(default_factory=threading.Event)
    msg_type: int = 0
    problem: str = ''


_REPLY_NAMES = {pp.MSGTYPE_RESP_ACK: 'RESP_ACK', pp.MSGTYPE_RESP_NACK: 'RESP_NACK',
                pp.MSGTYPE_RESP_ERR: 'RESP_ERR'}
_ODOMETRY_REQUESTS = (pp.POSITION2D_REQ_SET_ODOM, pp.POSITION2D_REQ_RESET_ODOM)


class PlayerConnection:
    """One robot's Player server: subscription, odometry reader, velocity commands."""

    def __init__(self, robot_id: int, address: tuple[str, int], index: int,
                 reconnect_period_s: float, timeout_s: float,
                 reset_odometry_on_connect: bool = False,
                 initial_pose: tuple[float, float, float] | None = None) -> None:
        """Prepare the connection; ``start`` runs it.

        Args:
            robot_id: The robot.
            address: Its Player server (host, port).
            index: The position2d device index.
            reconnect_period_s: Pause before reconnecting after a failure, s.
            timeout_s: Bound on connecting and on waiting for a reply, s.
            reset_odometry_on_connect: On the first subscription, set the odometry to
                ``initial_pose`` (or reset it to zero without one).
            initial_pose: The robot's pose (x m, y m, yaw rad) in the frame the odometry
                should report, e.g. the arena frame.

        """
        self.robot_id = robot_id
        self.address = address
        self.index = index
        self.reconnect_period_s = reconnect_period_s
        self.timeout_s = timeout_s
        self.reset_odometry_on_connect = reset_odometry_on_connect
        self.initial_pose = initial_pose
        self.error = 'not connected yet'
        self.odometry: pp.Position2dState | None = None
        self.odometry_s = -math.inf
        self.server_version = ''
        self.connects = 0
        self.commands_sent = 0
        self.odometry_resets = 0  # acknowledged set/reset requests
        # Why the last connections ended (the status error is cleared on reconnecting).
        self.disconnects: deque[str] = deque(maxlen=10)
        # The subscribed socket and its command buffer, published together once subscribed.
        self._link: tuple[socket.socket, pp.VelocityMessageBuffer] | None = None
        self._device = pp.DevAddr(interf=pp.POSITION2D_CODE, index=index)
        self._send_lock = threading.Lock()
        self._pending: dict[int, _PendingReply] = {}
        self._pending_lock = threading.Lock()
        self._odometry_initialised = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0

    @property
    def connected(self) -> bool:
        """True once subscribed, until the connection fails."""
        return self._link is not None

    def start(self) -> None:
        """Start the connection thread."""
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f'player-{self.robot_id}')
        self._thread.start()

    def stop(self) -> None:
        """Close the connection and end the thread."""
        self._stop.set()
        self._close(None)
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _close(self, reason: str | None) -> None:
        link, self._link = self._link, None
        if reason is not None:
            self.error = f'Player {self.address[0]}:{self.address[1]}: {reason}'
            self.disconnects.append(reason)
        with self._pending_lock:
            pending, self._pending = self._pending, {}
        for reply in pending.values():
            reply.problem = 'the connection closed before the reply'
            reply.done.set()
        if link is not None:
            try:
                link[0].shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            link[0].close()

    def _receive_exact(self, sock: socket.socket, size: int) -> bytes:
        data = bytearray()
        while len(data) < size:
            chunk = sock.recv(size - len(data))
            if not chunk:
                raise ConnectionError('server closed the connection')
            data += chunk
        return bytes(data)

    def _request(self, sock: socket.socket, reader: pp.MessageReader, addr: pp.DevAddr,
                 subtype: int, body: bytes) -> bytes:
        """Send a request to ``addr``; return the ACK's body (data in between is handled).

        Only while connecting, from the connection thread (nothing else reads the socket).
        """
        sock.sendall(pp.message(pp.Header(addr, pp.MSGTYPE_REQ, subtype, time.time()), body))
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            chunk = sock.recv(4096)
            if not chunk:
                raise ConnectionError('server closed the connection during a request')
            for header, reply in reader.feed(chunk):
                if header.addr.interf == addr.interf and header.subtype == subtype:
                    if header.msg_type == pp.MSGTYPE_RESP_ACK:
                        return reply
                    if header.msg_type in (pp.MSGTYPE_RESP_NACK, pp.MSGTYPE_RESP_ERR):
                        raise pp.PlayerProtocolError(
                            f'request {subtype} refused ({_REPLY_NAMES[header.msg_type]})')
                self._handle(header, reply)
        raise TimeoutError(f'no reply to request {subtype} within {self.timeout_s:.1f} s')

    def _initial_odometry(self) -> tuple[int, bytes]:
        if self.initial_pose is None:
            return pp.POSITION2D_REQ_RESET_ODOM, b''
        return pp.POSITION2D_REQ_SET_ODOM, pp.SetOdometryRequest(*self.initial_pose).pack()

    def _connect(self) -> tuple[socket.socket, pp.MessageReader]:
        sock = socket.create_connection(self.address, timeout=self.timeout_s)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.server_version = pp.parse_banner(self._receive_exact(sock, pp.BANNER_SIZE))
            reader = pp.MessageReader()
            player = pp.DevAddr(interf=pp.PLAYER_CODE)
            reply = pp.DeviceRequest.unpack(self._request(
                sock, reader, player, pp.PLAYER_REQ_DEV,
                pp.DeviceRequest(self._device, pp.OPEN_MODE).pack()))
            if reply.access != pp.OPEN_MODE:
                raise pp.PlayerProtocolError(
                    f'position2d:{self.index} not granted (access {reply.access})')
            # Commands go to the address the server granted (it fills in host and robot).
            self._device = reply.addr
            self._request(sock, reader, player, pp.PLAYER_REQ_DATAMODE,
                          pp.pack_datamode(pp.DATAMODE_PUSH))
            if self.reset_odometry_on_connect and not self._odometry_initialised:
                subtype, body = self._initial_odometry()
                try:
                    self._request(sock, reader, self._device, subtype, body)
                except pp.PlayerProtocolError as error:
                    raise pp.PlayerProtocolError(
                        f'position2d:{self.index} did not take the odometry '
                        f'{"reset" if subtype == pp.POSITION2D_REQ_RESET_ODOM else "set"}: '
                        f'{error} (reset_odometry_on_connect:=false for a server without '
                        'it)') from error
                self._odometry_initialised = True
                self.odometry_resets += 1
                self.odometry = None  # what came before the reply is in the old frame
        except BaseException:
            sock.close()
            raise
        return sock, reader

    def _handle(self, header: pp.Header, body: bytes) -> None:
        if header.addr.interf != pp.POSITION2D_CODE:
            return
        if header.msg_type == pp.MSGTYPE_DATA:
            if header.subtype == pp.POSITION2D_DATA_STATE:
                self.odometry = pp.Position2dState.unpack(body)
                self.odometry_s = time.monotonic()
        elif header.msg_type in _REPLY_NAMES:
            with self._pending_lock:
                pending = self._pending.pop(header.subtype, None)
            if pending is None:
                return
            if header.msg_type == pp.MSGTYPE_RESP_ACK and header.subtype in _ODOMETRY_REQUESTS:
                self.odometry = None  # the next report is in the new frame
                self.odometry_resets += 1
            pending.msg_type = header.msg_type
            pending.done.set()

    def _run(self) -> None:
        try:
            self._serve_forever()
        except BaseException as error:
            # A bug, not a link problem: make it visible in the status, then let it raise.
            self._close(f'connection thread stopped by {type(error).__name__}: {error}')
            self.error = f'connection thread stopped by {type(error).__name__}: {error}'
            raise

    def _serve_forever(self) -> None:
        while not self._stop.is_set():
            try:
                sock, reader = self._connect()
            except (OSError, pp.PlayerProtocolError) as error:
                self.error = (f'Player {self.address[0]}:{self.address[1]}: cannot subscribe: '
                              f'{error or type(error).__name__}')
                self._stop.wait(self.reconnect_period_s)
                continue
            sock.settimeout(None)
            self._link = (sock, pp.VelocityMessageBuffer(self._device))
            self.connects += 1
            self.error = ''
            try:
                while not self._stop.is_set():
                    chunk = sock.recv(4096)
                    if not chunk:
                        raise ConnectionError(
                            f'server closed the connection mid-message ({reader.pending} '
                            'bytes of a truncated message dropped)' if reader.pending
                            else 'server closed the connection')
                    for header, body in reader.feed(chunk):
                        self._handle(header, body)
            except (OSError, pp.PlayerProtocolError) as error:
                if not self._stop.is_set():
                    self._close(str(error) or type(error).__name__)
                    self._stop.wait(self.reconnect_period_s)

    def send_velocity(self, forward: float, yaw_rate: float) -> None:
        """Send PLAYER_POSITION2D_CMD_VEL (m/s, rad/s), motors on; record a failure."""
        link = self._link
        if link is None:
            return
        try:
            with self._send_lock:
                self._seq = seq = (self._seq + 1) & 0xFFFFFFFF
                link[0].sendall(link[1].fill(time.time(), seq, forward, 0.0, yaw_rate))
            self.commands_sent += 1
        except OSError as error:
            self._close(f'command not sent: {error}')

    def send_request(self, subtype: int, body: bytes = b'') -> _PendingReply:
        """Send a position2d request from the caller's thread; ``wait_reply`` gets its answer.

        Raises:
            PlayerRequestError: Not subscribed, the same request still unanswered, or the
                write failed.

        """
        link = self._link
        if link is None:
            raise PlayerRequestError(f'robot {self.robot_id} is not connected ({self.error})')
        pending = _PendingReply(subtype)
        with self._pending_lock:
            if subtype in self._pending:
                raise PlayerRequestError(
                    f'robot {self.robot_id}: request {subtype} still waits for its reply')
            self._pending[subtype] = pending  # before sending: the reply may come at once
        try:
            with self._send_lock:
                self._seq = seq = (self._seq + 1) & 0xFFFFFFFF
                link[0].sendall(pp.message(pp.Header(self._device, pp.MSGTYPE_REQ, subtype,
                                                     time.time(), seq), body))
        except OSError as error:
            self._close(f'request not sent: {error}')
            raise PlayerRequestError(
                f'robot {self.robot_id}: request {subtype} not sent: {error}') from error
        return pending

    def wait_reply(self, pending: _PendingReply, deadline_s: float) -> str:
        """Wait until ``deadline_s`` (monotonic, s); return '' for an ACK, else the problem."""
        if not pending.done.wait(max(0.0, deadline_s - time.monotonic())):
            with self._pending_lock:
                if self._pending.get(pending.subtype) is pending:
                    del self._pending[pending.subtype]
            return (f'robot {self.robot_id}: no reply to request {pending.subtype} within '
                    f'{self.timeout_s:.1f} s')
        if pending.problem:
            return f'robot {self.robot_id}: {pending.problem}'
        if pending.msg_type != pp.MSGTYPE_RESP_ACK:
            return (f'robot {self.robot_id}: request {pending.subtype} refused '
                    f'({_REPLY_NAMES.get(pending.msg_type, pending.msg_type)})')
        return ''


class Khepera3Driver:
    """Differential-drive Khepera IIIs, each through its own Player server."""

    name = 'khepera3'
    actuation_names = ('left_mps', 'right_mps')

    def __init__(self, config: DriverConfig) -> None:
        """One Player connection per robot, ``config.hosts`` in ``robot_ids`` order."""
        if len(config.hosts) != len(config.robot_ids):
            raise DriverError(f'khepera3 driver needs one Player host per robot: '
                              f'{len(config.hosts)} hosts for {len(config.robot_ids)} robots')
        if config.initial_poses and len(config.initial_poses) != len(config.robot_ids):
            raise DriverError(
                f'{len(config.initial_poses)} initial poses for {len(config.robot_ids)} robots')
        self._config = config
        self._max_wheel_speed = config.differential.max_wheel_speed_mps
        self._axle_length = config.differential.axle_length_m
        poses: list[tuple[float, float, float] | None] = (
            list(config.initial_poses) if config.initial_poses else [None] * len(config.hosts))
        self.connections = {
            robot_id: PlayerConnection(robot_id, parse_host(host), config.player_index,
                                       config.reconnect_period_s, config.connect_timeout_s,
                                       config.reset_odometry_on_connect, pose)
            for robot_id, host, pose in zip(config.robot_ids, config.hosts, poses)}

    def connect(self) -> None:
        """Start every robot's connection thread."""
        for connection in self.connections.values():
            connection.start()

    def close(self) -> None:
        """Send zero velocity to every robot, then disconnect."""
        self.send(dict.fromkeys(self.connections))
        for connection in self.connections.values():
            connection.stop()

    def convert(self, robot_id: int, vx: float, vy: float, theta: float) -> Actuation:
        """Return (left, right) wheel speeds, m/s, within the wheel limit."""
        return to_differential(vx, vy, theta, self._config.differential, self._config.tracking)

    def send(self, actuations: Mapping[int, Actuation | None]) -> None:
        """Send each robot its velocity (zero for None), wheel limits enforced again."""
        connections = self.connections
        max_wheel_speed = self._max_wheel_speed
        axle_length = self._axle_length
        for robot_id, actuation in actuations.items():
            connection = connections.get(robot_id)
            if connection is None:
                continue
            if actuation is None:
                connection.send_velocity(0.0, 0.0)
                continue
            left, right = clamp_wheels(actuation[0], actuation[1], max_wheel_speed)
            connection.send_velocity(*differential_to_body(left, right, axle_length))

    def reset_odometry(self) -> dict[int, str]:
        """Reset every robot's odometry to (0, 0, 0) (PLAYER_POSITION2D_REQ_RESET_ODOM).

        The requests go out together; the replies are awaited until one
        ``connect_timeout_s`` after the last was sent.

        Returns:
            Robot id -> '' when its server acknowledged, else what went wrong.

        """
        results: dict[int, str] = {}
        pending = {}
        for robot_id, connection in self.connections.items():
            try:
                pending[robot_id] = connection.send_request(pp.POSITION2D_REQ_RESET_ODOM)
            except PlayerRequestError as error:
                results[robot_id] = str(error)
        deadline_s = time.monotonic() + self._config.connect_timeout_s
        for robot_id, reply in pending.items():
            results[robot_id] = self.connections[robot_id].wait_reply(reply, deadline_s)
        return {robot_id: results[robot_id] for robot_id in self.connections}

    def relay_fixes(self, fixes: Mapping[int, tuple[float, float, float, float]]) -> None:
        """Ignore fixes: Khepera IIIs use their odometry."""

    def link(self, robot_id: int) -> LinkState:
        """Return whether ``robot_id``'s Player connection is subscribed, with its last error."""
        connection = self.connections.get(robot_id)
        if connection is None:
            return LinkState(False, f'robot {robot_id} has no Player host')
        return LinkState(connection.connected, connection.error)

    def feedback(self) -> Mapping[int, Feedback]:
        """Return each robot's latest odometry, velocity rotated into the odometry frame."""
        reports = {}
        for robot_id, connection in self.connections.items():
            odometry = connection.odometry
            if odometry is None:
                continue
            cos, sin = math.cos(odometry.yaw), math.sin(odometry.yaw)
            reports[robot_id] = Feedback(
                odometry.x, odometry.y, odometry.yaw,
                cos * odometry.vx - sin * odometry.vy, sin * odometry.vx + cos * odometry.vy,
                connection.odometry_s)
        return reports

    def diagnostics(self) -> Mapping[str, int]:
        """Return connection and command counters summed over the robots."""
        connections = self.connections.values()
        return {'connects': sum(c.connects for c in connections),
                'commands_sent': sum(c.commands_sent for c in connections),
                'odometry_resets': sum(c.odometry_resets for c in connections)}
