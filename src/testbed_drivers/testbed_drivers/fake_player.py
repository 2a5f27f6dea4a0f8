"""Fake Player 3 servers for Khepera IIIs: one TCP server per simulated robot.

Pure module (no ROS). Each server speaks the subset of ``player_protocol`` a Player server
with a Khepera III position2d driver would: it sends the banner, grants
``position2d:<index>`` subscriptions (other devices get RESP_NACK), acknowledges data-mode
requests, answers PLAYER_PLAYER_REQ_DATA in pull mode, applies PLAYER_POSITION2D_CMD_VEL to a
simulated differential-drive robot (wheel speeds clamped to the Khepera's limit; no watchdog:
the last command holds until the next, the worst case the driver node's watchdog must cover),
acknowledges PLAYER_POSITION2D_REQ_RESET_ODOM / REQ_SET_ODOM and moves its odometry frame
accordingly (other position2d requests get RESP_NACK), and pushes
PLAYER_POSITION2D_DATA_STATE (odometry, started at the given arena pose) at ``data_hz``.

``python -m testbed_drivers.fake_player`` (the ``fake_player`` executable) starts one server
per robot on consecutive ports and prints each robot's ``host:port``. With
``--contacts-site`` the robots' bodies (the ``khepera3`` profile's footprint at their true
poses) are watched for contacts, published like fleet_sim's (``contact_report``).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
import math
import signal
import socket
import sys
import threading
import time

from swarm_msgs_py.angles import wrap_angle
from swarm_msgs_py.errors import SwarmnetError
from swarm_msgs_py.kinematics import (approach, body_to_differential, clamp_wheels,
                                      differential_to_body, DifferentialLimits, Pose,
                                      step_unicycle)

from testbed_drivers import player_protocol as pp
from testbed_drivers.body_watch import add_watch_options, watch_from_args
from testbed_drivers.errors import FakeDeviceError, PlayerProtocolError
from testbed_drivers.fake_microcar import parse_ids, parse_poses
from testbed_drivers.profiles import KHEPERA3_LIMITS, profile


class _Client:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.reader = pp.MessageReader()
        self.subscribed = False
        self.mode = pp.DATAMODE_PUSH
        self.lock = threading.Lock()

    def send(self, data: bytes) -> bool:
        try:
            with self.lock:
                self.sock.sendall(data)
            return True
        except OSError:
            return False


class FakePlayerServer:
    """One simulated Khepera III behind a Player-protocol TCP server.

    Attributes:
        pose: The robot's true pose in the arena frame (m, m, rad).
        wheels: Actual (left, right) wheel speeds, m/s; ``target_wheels`` the commanded ones.
        commands: Velocity commands applied.
        odometry_requests: Acknowledged PLAYER_POSITION2D_REQ_RESET_ODOM / REQ_SET_ODOM.

    """

    def __init__(self, pose: Pose, limits: DifferentialLimits | None = None,
                 listen: tuple[str, int] = ('127.0.0.1', 0), index: int = 0,
                 rate_hz: float = 50.0, data_hz: float = 10.0) -> None:
        """Bind the listener now (``address`` is known); ``start`` runs the robot.

        Raises:
            FakeDeviceError: A rate that is not positive, or the listener could not be bound
                (address in use, port out of range, ...).

        """
        if not rate_hz > 0.0 or not data_hz > 0.0:
            raise FakeDeviceError(f'rates must be > 0 Hz, got rate_hz={rate_hz}, '
                                  f'data_hz={data_hz}')
        self.pose = pose
        self.limits = limits or KHEPERA3_LIMITS
        self.index = index
        self.wheels = (0.0, 0.0)
        self.target_wheels = (0.0, 0.0)
        self.commands = 0
        self.connections = 0
        self.nacks = 0
        self.odometry_requests = 0
        # The odometry frame: odometry = rotate(pose, _odom_a) + (_odom_x, _odom_y).
        self._odom_x = self._odom_y = self._odom_a = 0.0
        self._period = 1.0 / rate_hz
        self._data_period = 1.0 / data_hz
        try:
            self._listener = socket.create_server(listen)
        except (OSError, OverflowError) as error:
            raise FakeDeviceError(
                f'cannot listen on {listen[0]}:{listen[1]}: {error}') from error
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> FakePlayerServer:
        """Start accepting clients and simulating; return self."""
        for target, name in ((self._accept_loop, 'accept'), (self._sim_loop, 'sim')):
            thread = threading.Thread(target=target, daemon=True, name=f'fake-player-{name}')
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        """Close the listener and every client (the robot's server vanishes)."""
        self._stop.set()
        try:
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        with self._lock:
            clients, self._clients = self._clients, []
        for client in clients:
            self._drop(client)
        for thread in self._threads:
            thread.join(timeout=2.0)

    def inject(self, data: bytes) -> None:
        """Send raw bytes to every connected client (corrupt messages in tests)."""
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            client.send(data)

    def disconnect_clients(self) -> None:
        """Close every client connection, keep listening (a Player server restart)."""
        with self._lock:
            clients, self._clients = self._clients, []
        for client in clients:
            self._drop(client)

    @property
    def subscribers(self) -> int:
        """Clients subscribed to the position2d device."""
        with self._lock:
            return sum(client.subscribed for client in self._clients)

    def true_pose(self) -> Pose:
        """Return the robot's true pose now (arena frame)."""
        with self._lock:
            return replace(self.pose)

    def odometry(self) -> Pose:
        """Return the pose the odometry reports: the true pose in the odometry frame."""
        with self._lock:
            return self._odometry()

    def _odometry(self) -> Pose:
        cos, sin = math.cos(self._odom_a), math.sin(self._odom_a)
        pose = self.pose
        return Pose(self._odom_x + cos * pose.x - sin * pose.y,
                    self._odom_y + sin * pose.x + cos * pose.y,
                    wrap_angle(pose.theta + self._odom_a))

    def _set_odometry(self, x: float, y: float, yaw: float) -> None:
        """Move the odometry frame so that the odometry reads (x, y, yaw) now (lock held)."""
        pose = self.pose
        self._odom_a = yaw - pose.theta
        cos, sin = math.cos(self._odom_a), math.sin(self._odom_a)
        self._odom_x = x - (cos * pose.x - sin * pose.y)
        self._odom_y = y - (sin * pose.x + cos * pose.y)

    def _drop(self, client: _Client) -> None:
        try:
            client.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        client.sock.close()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._listener.accept()
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock)
            with self._lock:
                self._clients.append(client)
                self.connections += 1
            client.send(pp.make_banner())
            threading.Thread(target=self._serve, args=(client,), daemon=True,
                             name='fake-player-client').start()

    def _serve(self, client: _Client) -> None:
        try:
            while not self._stop.is_set():
                chunk = client.sock.recv(4096)
                if not chunk:
                    break
                for header, body in client.reader.feed(chunk):
                    self._dispatch(client, header, body)
        except (OSError, PlayerProtocolError):
            pass
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
        self._drop(client)

    def _reply(self, client: _Client, header: pp.Header, msg_type: int, body: bytes) -> None:
        client.send(pp.message(pp.Header(header.addr, msg_type, header.subtype, time.time(),
                                         header.seq), body))

    def _my_addr(self) -> pp.DevAddr:
        return pp.DevAddr(0x7F000001, self.address[1], pp.POSITION2D_CODE, self.index)

    def _dispatch(self, client: _Client, header: pp.Header, body: bytes) -> None:
        if header.msg_type == pp.MSGTYPE_REQ and header.addr.interf == pp.PLAYER_CODE:
            if header.subtype == pp.PLAYER_REQ_DEV:
                request = pp.DeviceRequest.unpack(body)
                if (request.addr.interf, request.addr.index) != (pp.POSITION2D_CODE,
                                                                 self.index):
                    self.nacks += 1
                    self._reply(client, header, pp.MSGTYPE_RESP_NACK, b'')
                    return
                client.subscribed = request.access == pp.OPEN_MODE
                self._reply(client, header, pp.MSGTYPE_RESP_ACK, pp.DeviceRequest(
                    self._my_addr(), request.access, b'khepera').pack())
            elif header.subtype == pp.PLAYER_REQ_DATAMODE:
                client.mode = pp.unpack_datamode(body)
                self._reply(client, header, pp.MSGTYPE_RESP_ACK, b'')
            elif header.subtype == pp.PLAYER_REQ_DATA:
                self._reply(client, header, pp.MSGTYPE_RESP_ACK, b'')
                self._send_data(client)
                client.send(pp.message(pp.Header(pp.DevAddr(interf=pp.PLAYER_CODE),
                                                 pp.MSGTYPE_SYNCH, pp.PLAYER_SYNCH_OK,
                                                 time.time())))
            else:
                self.nacks += 1
                self._reply(client, header, pp.MSGTYPE_RESP_NACK, b'')
        elif (header.msg_type == pp.MSGTYPE_CMD and header.addr.interf == pp.POSITION2D_CODE
              and header.subtype == pp.POSITION2D_CMD_VEL and client.subscribed):
            command = pp.VelocityCommand.unpack(body)
            left, right = body_to_differential(command.vx, command.va, self.limits.axle_length_m)
            with self._lock:
                self.target_wheels = (clamp_wheels(left, right, self.limits.max_wheel_speed_mps)
                                      if command.state else (0.0, 0.0))
                self.commands += 1
        elif (header.msg_type == pp.MSGTYPE_REQ and header.addr.interf == pp.POSITION2D_CODE
              and header.addr.index == self.index and client.subscribed):
            self._position2d_request(client, header, body)
        elif header.msg_type == pp.MSGTYPE_REQ:
            self.nacks += 1
            self._reply(client, header, pp.MSGTYPE_RESP_NACK, b'')

    def _position2d_request(self, client: _Client, header: pp.Header, body: bytes) -> None:
        if header.subtype == pp.POSITION2D_REQ_RESET_ODOM and not body:
            pose = (0.0, 0.0, 0.0)
        elif (header.subtype == pp.POSITION2D_REQ_SET_ODOM
              and len(body) == pp.SET_ODOMETRY_SIZE):
            request = pp.SetOdometryRequest.unpack(body)
            pose = (request.x, request.y, request.yaw)
        else:
            # Another request, or one with the wrong body size (Player's drivers refuse it).
            self.nacks += 1
            self._reply(client, header, pp.MSGTYPE_RESP_NACK, b'')
            return
        # Under the lock that also covers computing and sending pushed data: no report in
        # the old frame can follow the acknowledgement on the stream.
        with self._lock:
            self._set_odometry(*pose)
            self.odometry_requests += 1
            self._reply(client, header, pp.MSGTYPE_RESP_ACK, b'')

    def _data_message(self) -> bytes:
        """Return PLAYER_POSITION2D_DATA_STATE with the odometry now (lock held)."""
        forward, yaw_rate = differential_to_body(*self.wheels, self.limits.axle_length_m)
        odometry = self._odometry()
        return pp.message(
            pp.Header(self._my_addr(), pp.MSGTYPE_DATA, pp.POSITION2D_DATA_STATE, time.time()),
            pp.Position2dState(odometry.x, odometry.y, odometry.theta, forward, 0.0, yaw_rate,
                               0).pack())

    def _send_data(self, client: _Client) -> None:
        with self._lock:
            client.send(self._data_message())

    def _sim_loop(self) -> None:
        last = time.monotonic()
        next_data = last
        while not self._stop.wait(self._period):
            now = time.monotonic()
            dt, last = now - last, now
            with self._lock:
                rate = self.limits.max_accel_mps2
                self.wheels = (approach(self.wheels[0], self.target_wheels[0], rate, dt),
                               approach(self.wheels[1], self.target_wheels[1], rate, dt))
                forward, yaw_rate = differential_to_body(*self.wheels,
                                                         self.limits.axle_length_m)
                self.pose = step_unicycle(self.pose, forward, yaw_rate, dt)
                clients = [c for c in self._clients if c.subscribed and
                           c.mode == pp.DATAMODE_PUSH]
            if now >= next_data:
                next_data = now + self._data_period
                for client in clients:
                    self._send_data(client)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one fake Player server per robot until SIGINT/SIGTERM; print their addresses."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--robots', default='0', help='robot ids, e.g. 1,2,3')
    parser.add_argument('--host', default='127.0.0.1')
    parser.add_argument('--base-port', type=int, default=pp.DEFAULT_PORT,
                        help='first port; robot k listens on base-port + k (0: any free)')
    parser.add_argument('--poses', default='', help="'x,y,theta;...' per robot (m, m, rad)")
    parser.add_argument('--max-wheel-speed', type=float,
                        default=KHEPERA3_LIMITS.max_wheel_speed_mps,
                        help='m/s (default: the khepera3 profile)')
    parser.add_argument('--axle-length', type=float, default=KHEPERA3_LIMITS.axle_length_m,
                        help='m')
    parser.add_argument('--data-hz', type=float, default=10.0)
    add_watch_options(parser, 'robots')
    args = parser.parse_args(argv)
    servers = []
    try:
        ids = parse_ids(args.robots)
        poses = parse_poses(args.poses, len(ids))
        limits = replace(KHEPERA3_LIMITS, axle_length_m=args.axle_length,
                         max_wheel_speed_mps=args.max_wheel_speed)
        watch = watch_from_args(args, profile('khepera3').footprint)
        for k, pose in enumerate(poses):
            port = args.base_port + k if args.base_port else 0
            servers.append(FakePlayerServer(pose, limits, (args.host, port),
                                            data_hz=args.data_hz))
    except SwarmnetError as error:
        print(f'fake_player: {error}', file=sys.stderr)
        for server in servers:
            server.stop()
        return 1
    done = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: done.set())
    for robot_id, server in zip(ids, servers):
        server.start()
        print(f'fake_player: robot {robot_id} at {server.address[0]}:{server.address[1]}',
              flush=True)
    if args.contacts_site:
        # ROS only when asked: the fake itself stays a plain program.
        from testbed_drivers.contact_report import report_until
        report_until(done, 'fake_player', args.contacts_site, watch,
                     lambda: {robot_id: server.true_pose()
                              for robot_id, server in zip(ids, servers)},
                     {'robot_profile': 'khepera3', 'footprint': watch.footprint.describe()})
    else:
        done.wait()
    for robot_id, server in zip(ids, servers):
        server.stop()
        # What the driver asked of the odometry: the set on connecting, then the GPS relay's.
        print(f'fake_player: robot {robot_id}: {server.commands} velocity commands, '
              f'{server.odometry_requests} odometry requests', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
