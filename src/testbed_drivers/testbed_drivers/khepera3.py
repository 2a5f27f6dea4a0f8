"""Khepera III driver: a Player 3 client per robot for its position2d device.

Each Khepera III runs a Player server (TCP, default port 6665). For every robot this driver
keeps one connection, in its own thread: connect, read the 32-byte banner, subscribe to
``position2d:<index>`` (PLAYER_PLAYER_REQ_DEV, open mode), ask for push data mode, then read
PLAYER_POSITION2D_DATA_STATE (odometry) until the connection fails, and start again after
``reconnect_period_s``. Velocity commands (PLAYER_POSITION2D_CMD_VEL: forward speed and yaw
rate from the differential-drive wheel speeds) are written from the caller's thread, one
``sendall`` per message, TCP_NODELAY set.

A corrupt message on a TCP stream cannot be resynchronised: the connection is dropped and
reopened, and the error is reported.

No ROS here; the driver node calls it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
import math
import socket
import threading
import time

from testbed_drivers import player_protocol as pp
from testbed_drivers.kinematics import (clamp_wheels, differential_to_body, to_differential)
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


class PlayerConnection:
    """One robot's Player server: subscription, odometry reader, velocity commands."""

    def __init__(self, robot_id: int, address: tuple[str, int], index: int,
                 reconnect_period_s: float, timeout_s: float) -> None:
        """Prepare the connection; ``start`` runs it."""
        self.robot_id = robot_id
        self.address = address
        self.index = index
        self.reconnect_period_s = reconnect_period_s
        self.timeout_s = timeout_s
        self.error = 'not connected yet'
        self.odometry: pp.Position2dState | None = None
        self.odometry_s = -math.inf
        self.server_version = ''
        self.connects = 0
        self.commands_sent = 0
        # Why the last connections ended (the status error is cleared on reconnecting).
        self.disconnects: deque[str] = deque(maxlen=10)
        self._sock: socket.socket | None = None
        self._device = pp.DevAddr(interf=pp.POSITION2D_CODE, index=index)
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0

    @property
    def connected(self) -> bool:
        """True once subscribed, until the connection fails."""
        return self._sock is not None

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
        sock, self._sock = self._sock, None
        if reason is not None:
            self.error = f'Player {self.address[0]}:{self.address[1]}: {reason}'
            self.disconnects.append(reason)
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def _receive_exact(self, sock: socket.socket, size: int) -> bytes:
        data = bytearray()
        while len(data) < size:
            chunk = sock.recv(size - len(data))
            if not chunk:
                raise ConnectionError('server closed the connection')
            data += chunk
        return bytes(data)

    def _request(self, sock: socket.socket, reader: pp.MessageReader, subtype: int,
                 body: bytes) -> bytes:
        """Send a PLAYER_CODE request; return the ACK's body (data in between is handled)."""
        sock.sendall(pp.message(pp.Header(pp.DevAddr(interf=pp.PLAYER_CODE), pp.MSGTYPE_REQ,
                                          subtype, time.time()), body))
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            chunk = sock.recv(4096)
            if not chunk:
                raise ConnectionError('server closed the connection during a request')
            for header, reply in reader.feed(chunk):
                if header.addr.interf == pp.PLAYER_CODE and header.subtype == subtype:
                    if header.msg_type == pp.MSGTYPE_RESP_ACK:
                        return reply
                    if header.msg_type in (pp.MSGTYPE_RESP_NACK, pp.MSGTYPE_RESP_ERR):
                        raise pp.PlayerProtocolError(
                            f'request {subtype} refused (message type {header.msg_type})')
                self._handle(header, reply)
        raise TimeoutError(f'no reply to request {subtype} within {self.timeout_s:.1f} s')

    def _connect(self) -> tuple[socket.socket, pp.MessageReader]:
        sock = socket.create_connection(self.address, timeout=self.timeout_s)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.server_version = pp.parse_banner(self._receive_exact(sock, pp.BANNER_SIZE))
            reader = pp.MessageReader()
            reply = pp.DeviceRequest.unpack(self._request(
                sock, reader, pp.PLAYER_REQ_DEV,
                pp.DeviceRequest(self._device, pp.OPEN_MODE).pack()))
            if reply.access != pp.OPEN_MODE:
                raise pp.PlayerProtocolError(
                    f'position2d:{self.index} not granted (access {reply.access})')
            # Commands go to the address the server granted (it fills in host and robot).
            self._device = reply.addr
            self._request(sock, reader, pp.PLAYER_REQ_DATAMODE,
                          pp.pack_datamode(pp.DATAMODE_PUSH))
        except BaseException:
            sock.close()
            raise
        return sock, reader

    def _handle(self, header: pp.Header, body: bytes) -> None:
        if (header.msg_type == pp.MSGTYPE_DATA and header.addr.interf == pp.POSITION2D_CODE
                and header.subtype == pp.POSITION2D_DATA_STATE):
            self.odometry = pp.Position2dState.unpack(body)
            self.odometry_s = time.monotonic()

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
            self._sock = sock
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
        sock = self._sock
        if sock is None:
            return
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        data = pp.velocity_message(self._device, time.time(), self._seq, forward, 0.0,
                                   yaw_rate)
        try:
            with self._send_lock:
                sock.sendall(data)
            self.commands_sent += 1
        except OSError as error:
            self._close(f'command not sent: {error}')


class Khepera3Driver:
    """Differential-drive Khepera IIIs, each through its own Player server."""

    name = 'khepera3'
    actuation_names = ('left_mps', 'right_mps')

    def __init__(self, config: DriverConfig) -> None:
        """One Player connection per robot, ``config.hosts`` in ``robot_ids`` order."""
        if len(config.hosts) != len(config.robot_ids):
            raise DriverError(f'khepera3 driver needs one Player host per robot: '
                              f'{len(config.hosts)} hosts for {len(config.robot_ids)} robots')
        self._config = config
        self.connections = {
            robot_id: PlayerConnection(robot_id, parse_host(host), config.player_index,
                                       config.reconnect_period_s, config.connect_timeout_s)
            for robot_id, host in zip(config.robot_ids, config.hosts)}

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
        limits = self._config.differential
        for robot_id, actuation in actuations.items():
            connection = self.connections.get(robot_id)
            if connection is None:
                continue
            if actuation is None:
                connection.send_velocity(0.0, 0.0)
                continue
            left, right = clamp_wheels(actuation[0], actuation[1], limits.max_wheel_speed_mps)
            connection.send_velocity(*differential_to_body(left, right, limits.axle_length_m))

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
        return {'connects': sum(c.connects for c in self.connections.values()),
                'commands_sent': sum(c.commands_sent for c in self.connections.values())}
