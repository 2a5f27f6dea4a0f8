"""One Khepera III's Player 3 connection: subscription, odometry reader, velocity commands.

About 420 lines, one job: the connection thread and the caller's commands and requests share
one link, its locks and its failure bookkeeping; split, each half would reach into the other.

Pure module. ``PlayerConnection`` keeps one robot's connection to its Player server, in its
own thread: connect (TCP_NODELAY), read the 32-byte banner, subscribe to
``position2d:<index>`` (PLAYER_PLAYER_REQ_DEV, open mode), ask for push data mode, then read
PLAYER_POSITION2D_DATA_STATE (odometry) until the connection fails, and start again after
``reconnect_period_s``. Velocity commands (PLAYER_POSITION2D_CMD_VEL) are written from the
caller's thread, one ``sendall`` per message (header and body from one reusable buffer).
Requests from the caller's thread (odometry reset) are answered through the connection
thread, which alone reads the socket.

Odometry: on the first subscription (not on reconnections: the robot went on integrating
its odometry meanwhile) the connection sets it (PLAYER_POSITION2D_REQ_SET_ODOM) to the
robot's initial pose, or resets it to (0, 0, 0) (PLAYER_POSITION2D_REQ_RESET_ODOM) without
one, if asked to. Odometry received before the server's acknowledgement is discarded; what
arrives right behind a reply, in the same read, is kept. The recent reports are kept
(``odometry_at``) for the GPS relay, whose corrections (SET_ODOM with ``keep_odometry``) keep
the last report until the next.

A corrupt message on a TCP stream cannot be resynchronised: the connection is dropped and
reopened, and the error is reported. The first subscription produces a ``LinkEvent``, a link
that starts failing (lost, or never subscribed) one, and one more when it is subscribed
again, however many attempts came in between.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import math
import socket
import threading
import time

from testbed_drivers import player_protocol as pp
from testbed_drivers.errors import DriverConfigError, PlayerProtocolError, PlayerRequestError
from testbed_drivers.registry import LinkEvent

_REPLY_NAMES = {pp.MSGTYPE_RESP_ACK: 'RESP_ACK', pp.MSGTYPE_RESP_NACK: 'RESP_NACK',
                pp.MSGTYPE_RESP_ERR: 'RESP_ERR'}
_ODOMETRY_REQUESTS = (pp.POSITION2D_REQ_SET_ODOM, pp.POSITION2D_REQ_RESET_ODOM)
# Link events kept for a reader that never comes (a driver used without its node).
_MAX_EVENTS = 32
# Odometry reports kept for looking a fix's time up: 5 s at Player's usual 10 Hz.
_HISTORY = 50


def parse_host(text: str) -> tuple[str, int]:
    """Split ``host[:port]`` (port defaults to Player's 6665)."""
    host, separator, port = text.rpartition(':')
    if not separator:
        return text, pp.DEFAULT_PORT
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise DriverConfigError(f'bad Player address {text!r}: port must be 1..65535')
    return host, int(port)


@dataclass
class PendingReply:
    """A request sent from the caller's thread, answered through the connection thread.

    ``keep_odometry``: an odometry correction (the GPS relay's SET_ODOM): the last report
    stays until the next one (a small jump, not a new frame; no gap in the feedback).
    """

    subtype: int
    done: threading.Event = field(default_factory=threading.Event)
    msg_type: int = 0
    problem: str = ''
    keep_odometry: bool = False
    sent_s: float = 0.0


class _Inbox:
    """A connection's incoming messages, in order, for whichever loop reads them next.

    The requests made while connecting and the reading loop share it: messages that came in
    the same read as a reply (odometry pushed right behind an ACK) wait here, not lost.
    """

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._reader = pp.MessageReader()
        self._queue: deque[tuple[pp.Header, bytes]] = deque()

    def next_message(self, deadline_s: float | None = None) -> tuple[pp.Header, bytes]:
        """Return the next message; read the socket (until ``deadline_s``, monotonic) if none.

        Raises:
            TimeoutError: Nothing complete by the deadline.
            ConnectionError: The server closed the connection.
            PlayerProtocolError: A corrupt message.

        """
        while not self._queue:
            if deadline_s is not None:
                remaining_s = deadline_s - time.monotonic()
                if remaining_s <= 0.0:
                    raise TimeoutError('no complete message in time')
                self.sock.settimeout(remaining_s)
            chunk = self.sock.recv(4096)
            if not chunk:
                pending = self._reader.pending
                raise ConnectionError(
                    f'server closed the connection mid-message ({pending} bytes of a truncated '
                    'message dropped)' if pending else 'server closed the connection')
            self._queue.extend(self._reader.feed(chunk))
        return self._queue.popleft()


class PlayerConnection:
    """One robot's Player server: subscription, odometry reader, velocity commands.

    Attributes:
        error: The link's last problem ('' while subscribed and well).
        odometry: The latest odometry report (None before the first, or after a reset
            until the next), and ``odometry_s`` its arrival, monotonic s.
        connects: Successful subscriptions; ``connect_failures`` failed attempts.
        disconnects: Why the last ten connections ended.

    """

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
        # Recent reports (arrival monotonic s, report) in the current odometry frame: where
        # the robot's odometry was when a relayed fix was seen (its age back).
        self.history: deque[tuple[float, pp.Position2dState]] = deque(maxlen=_HISTORY)
        self.server_version = ''
        self.connects = 0
        self.connect_failures = 0
        self.commands_sent = 0
        self.odometry_resets = 0  # acknowledged set/reset requests
        self.disconnects: deque[str] = deque(maxlen=10)
        self._name = f'Player {address[0]}:{address[1]}'
        # The subscribed socket and its command buffer, published together once subscribed;
        # with the failure bookkeeping, under _state_lock (the caller's thread may close it).
        self._link: tuple[socket.socket, pp.VelocityMessageBuffer] | None = None
        self._state_lock = threading.Lock()
        self._failing_since_s: float | None = None
        self._failed_attempts = 0
        self._events: deque[LinkEvent] = deque(maxlen=_MAX_EVENTS)
        self._device = pp.DevAddr(interf=pp.POSITION2D_CODE, index=index)
        self._send_lock = threading.Lock()
        self._pending: dict[int, PendingReply] = {}
        self._pending_lock = threading.Lock()
        self._odometry_initialised = False
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f'player-{robot_id}')

    @property
    def connected(self) -> bool:
        """True once subscribed, until the connection fails."""
        return self._link is not None

    def start(self) -> None:
        """Start the connection thread."""
        self._thread.start()

    def stop(self) -> None:
        """Close the connection and end the thread."""
        self._stop.set()
        self._close(None)
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def link_events(self) -> list[LinkEvent]:
        """Return, and forget, this link's failures and recoveries since the last call."""
        with self._state_lock:
            events = list(self._events)
            self._events.clear()
        return events

    # Link state -------------------------------------------------------------------------

    def _start_failing(self, text: str) -> None:
        """Record the start of an outage, once (``_state_lock`` held)."""
        if self._failing_since_s is None:
            self._failing_since_s = time.monotonic()
            self._failed_attempts = 0
            self._events.append(LinkEvent(self.robot_id, True, f'robot {self.robot_id}: {text}'))

    def _subscribed(self, sock: socket.socket) -> None:
        with self._state_lock:
            self._link = (sock, pp.VelocityMessageBuffer(self._device))
            if self._failing_since_s is None and not self.connects:
                self._events.append(LinkEvent(
                    self.robot_id, False, f'robot {self.robot_id}: {self._name} subscribed '
                    f'(position2d:{self.index}, Player v{self.server_version})'))
            elif self._failing_since_s is not None:
                outage_s = time.monotonic() - self._failing_since_s
                attempts = self._failed_attempts
                self._events.append(LinkEvent(
                    self.robot_id, False,
                    f'robot {self.robot_id}: {self._name} subscribed'
                    f'{" again" if self.connects else ""} after {outage_s:.1f} s without a '
                    f'link ({attempts} failed attempt{"" if attempts == 1 else "s"})'))
                self._failing_since_s = None
        self.connects += 1
        self.error = ''

    def _connect_failed(self, error: BaseException) -> None:
        self.connect_failures += 1
        self.error = f'{self._name}: cannot subscribe: {str(error) or type(error).__name__}'
        with self._state_lock:
            self._start_failing(f'{self.error}; retrying every {self.reconnect_period_s:g} s')
            self._failed_attempts += 1

    def _close(self, reason: str | None) -> None:
        """Drop the link; ``reason`` None: on purpose (stop), else why it failed."""
        with self._state_lock:
            link, self._link = self._link, None
            if link is not None and reason is not None:
                self.error = f'{self._name}: {reason}'
                self.disconnects.append(reason)
                self._start_failing(f'{self._name} lost: {reason}; reconnecting every '
                                    f'{self.reconnect_period_s:g} s')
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

    # The connection thread --------------------------------------------------------------

    def _receive_exact(self, sock: socket.socket, size: int) -> bytes:
        data = bytearray()
        while len(data) < size:
            chunk = sock.recv(size - len(data))
            if not chunk:
                raise ConnectionError('server closed the connection')
            data += chunk
        return bytes(data)

    def _request(self, inbox: _Inbox, addr: pp.DevAddr, subtype: int, body: bytes) -> bytes:
        """Send a request to ``addr``; return the ACK's body (data in between is handled).

        Only while connecting, from the connection thread (nothing else reads the socket).
        """
        inbox.sock.sendall(
            pp.message(pp.Header(addr, pp.MSGTYPE_REQ, subtype, time.time()), body))
        deadline_s = time.monotonic() + self.timeout_s
        while True:
            try:
                header, reply = inbox.next_message(deadline_s)
            except TimeoutError:
                raise TimeoutError(f'no reply to request {subtype} within '
                                   f'{self.timeout_s:.1f} s') from None
            if header.addr.interf == addr.interf and header.subtype == subtype:
                if header.msg_type == pp.MSGTYPE_RESP_ACK:
                    return reply
                if header.msg_type in (pp.MSGTYPE_RESP_NACK, pp.MSGTYPE_RESP_ERR):
                    raise PlayerProtocolError(
                        f'request {subtype} refused ({_REPLY_NAMES[header.msg_type]})')
            self._handle(header, reply)

    def _initial_odometry(self) -> tuple[int, bytes]:
        if self.initial_pose is None:
            return pp.POSITION2D_REQ_RESET_ODOM, b''
        return pp.POSITION2D_REQ_SET_ODOM, pp.SetOdometryRequest(*self.initial_pose).pack()

    def _connect(self) -> _Inbox:
        sock = socket.create_connection(self.address, timeout=self.timeout_s)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.server_version = pp.parse_banner(self._receive_exact(sock, pp.BANNER_SIZE))
            inbox = _Inbox(sock)
            player = pp.DevAddr(interf=pp.PLAYER_CODE)
            reply = pp.DeviceRequest.unpack(self._request(
                inbox, player, pp.PLAYER_REQ_DEV,
                pp.DeviceRequest(self._device, pp.OPEN_MODE).pack()))
            if reply.access != pp.OPEN_MODE:
                raise PlayerProtocolError(
                    f'position2d:{self.index} not granted (access {reply.access})')
            # Commands go to the address the server granted (it fills in host and robot).
            self._device = reply.addr
            self._request(inbox, player, pp.PLAYER_REQ_DATAMODE,
                          pp.pack_datamode(pp.DATAMODE_PUSH))
            if self.reset_odometry_on_connect and not self._odometry_initialised:
                subtype, body = self._initial_odometry()
                try:
                    self._request(inbox, self._device, subtype, body)
                except PlayerProtocolError as error:
                    raise PlayerProtocolError(
                        f'position2d:{self.index} did not take the odometry '
                        f'{"reset" if subtype == pp.POSITION2D_REQ_RESET_ODOM else "set"}: '
                        f'{error} (reset_odometry_on_connect:=false for a server without '
                        'it)') from error
                self._odometry_initialised = True
                self.odometry_resets += 1
                self.odometry = None  # what came before the reply is in the old frame
                self.history.clear()
            sock.settimeout(None)
        except BaseException:
            sock.close()
            raise
        return inbox

    def _handle(self, header: pp.Header, body: bytes) -> None:
        if header.addr.interf != pp.POSITION2D_CODE:
            return
        if header.msg_type == pp.MSGTYPE_DATA:
            if header.subtype == pp.POSITION2D_DATA_STATE:
                self.odometry = pp.Position2dState.unpack(body)
                self.odometry_s = time.monotonic()
                self.history.append((self.odometry_s, self.odometry))
        elif header.msg_type in _REPLY_NAMES:
            with self._pending_lock:
                pending = self._pending.pop(header.subtype, None)
            if pending is None:
                return
            if header.msg_type == pp.MSGTYPE_RESP_ACK and header.subtype in _ODOMETRY_REQUESTS:
                self.history.clear()  # the next report is in the new frame
                if not pending.keep_odometry:
                    self.odometry = None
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
                inbox = self._connect()
            except (OSError, PlayerProtocolError) as error:
                self._connect_failed(error)
                self._stop.wait(self.reconnect_period_s)
                continue
            self._subscribed(inbox.sock)
            try:
                while not self._stop.is_set():
                    self._handle(*inbox.next_message())
            except (OSError, PlayerProtocolError) as error:
                if not self._stop.is_set():
                    self._close(str(error) or type(error).__name__)
                    self._stop.wait(self.reconnect_period_s)

    # The caller's thread ----------------------------------------------------------------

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

    def send_request(self, subtype: int, body: bytes = b'',
                     keep_odometry: bool = False) -> PendingReply:
        """Send a position2d request from the caller's thread; ``wait_reply`` gets its answer.

        ``keep_odometry``: a correction of the odometry (see ``PendingReply``).

        Raises:
            PlayerRequestError: Not subscribed, the same request still unanswered, or the
                write failed.

        """
        link = self._link
        if link is None:
            raise PlayerRequestError(f'robot {self.robot_id} is not connected ({self.error})')
        pending = PendingReply(subtype, keep_odometry=keep_odometry, sent_s=time.monotonic())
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

    def odometry_at(self, when_s: float) -> pp.Position2dState | None:
        """Return the last report that arrived by ``when_s`` (monotonic s), else the oldest.

        None without a report in the current odometry frame.
        """
        history = list(self.history)
        if not history:
            return None
        earlier = [report for arrived_s, report in history if arrived_s <= when_s]
        return earlier[-1] if earlier else history[0][1]

    def wait_reply(self, pending: PendingReply, deadline_s: float) -> str:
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
