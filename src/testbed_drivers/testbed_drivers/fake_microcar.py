"""Fake UCLA micro-car firmware: simulated cars behind a pty or a TCP socket.

(About 400 lines: the fake firmware, its pty/TCP server and its command line are one fake,
which the tests and experiment 3 start as one.)

Pure module (no ROS). It speaks the radio protocol of ``microcar_protocol`` exactly as the
cars do, so the real ``microcar`` driver runs against it:

- DRIVE sets the car's target speed and steering (clamped to the car's limits; the servo
  slews at ``max_steering_rate_rps``, the motor at ``max_accel_mps2``);
- STOP, or no DRIVE for ``watchdog_timeout_s`` (the firmware's own watchdog), stops it;
- GPS fixes are counted and kept (``last_fix``), as the car's firmware would use them;
- every car sends TELEMETRY (its simulated pose) at ``telemetry_hz``, which lets the driver
  node publish the site's states in the mixed experiment (see README.md) and tells the driver
  which cars are alive; a car in ``silent`` (``--silent``) sends none (a dead radio on
  that car: it still obeys commands).

With ``--contacts-site`` the cars' bodies (the ``microcar`` profile's footprint at their
true poses) are watched for contacts, published like fleet_sim's (``contact_report``).

``python -m testbed_drivers.fake_microcar`` (the ``fake_microcar`` executable) prints the
port to give the driver: a pty path (optionally also a stable symlink, ``--link``) or
``socket://host:port``.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
import os
import selectors
import signal
import socket
import sys
import threading
import time
import tty
from typing import Any

from swarm_msgs_py.errors import SwarmnetError
from swarm_msgs_py.kinematics import approach, BicycleLimits, clamp, Pose, step_bicycle

from testbed_drivers.body_watch import add_watch_options, watch_from_args
from testbed_drivers.errors import FakeDeviceError, RadioFrameError
from testbed_drivers.microcar_protocol import (BROADCAST, Drive, encode_frame,
                                               FLAG_WATCHDOG_STOPPED, FrameParser, Gps, Stop,
                                               Telemetry)
from testbed_drivers.profiles import MICROCAR_LIMITS, profile


@dataclass
class FakeCar:
    """One simulated car: true pose, actual and target speed/steering, firmware state."""

    address: int
    pose: Pose
    speed: float = 0.0
    steering: float = 0.0
    target_speed: float = 0.0
    target_steering: float = 0.0
    last_drive_s: float = -1e9
    watchdog_stopped: bool = True
    drives: int = 0
    stops: int = 0
    fixes: int = 0
    last_fix: Gps | None = None


@dataclass
class FakeFirmware:
    """The cars behind one radio, without any transport: feed bytes in, take bytes out.

    Attributes:
        limits: Every car's geometry and limits (default: the ``microcar`` profile's).
        watchdog_timeout_s: The firmware stops a car with no DRIVE for this long, s.
        cars: The simulated cars by address.
        parser: Frame parser of the host-to-car stream (its stats count CRC errors, ...).
        silent: Addresses of cars that send no telemetry (may change while running).

    """

    limits: BicycleLimits
    watchdog_timeout_s: float
    cars: dict[int, FakeCar]
    parser: FrameParser = field(default_factory=FrameParser)
    decode_errors: int = 0
    silent: set[int] = field(default_factory=set)

    @classmethod
    def create(cls, poses: dict[int, Pose], limits: BicycleLimits | None = None,
               watchdog_timeout_s: float = 0.5,
               silent: Iterable[int] = ()) -> FakeFirmware:
        """Build cars at ``poses`` (address -> pose); the ``silent`` ones send no telemetry."""
        silent = set(silent)
        unknown = silent - set(poses)
        if unknown:
            raise FakeDeviceError(f'silent cars {sorted(unknown)} are not among the cars '
                                  f'{sorted(poses)}')
        return cls(limits or MICROCAR_LIMITS, watchdog_timeout_s,
                   {address: FakeCar(address, pose) for address, pose in poses.items()},
                   silent=silent)

    def receive(self, data: bytes, now_s: float) -> None:
        """Handle bytes from the host."""
        for frame in self.parser.feed(data):
            targets = (self.cars.values() if frame.address == BROADCAST
                       else [self.cars[frame.address]] if frame.address in self.cars else [])
            try:
                message = frame.decode()
            except RadioFrameError:
                self.decode_errors += 1
                continue
            for car in targets:
                self._apply(car, message, now_s)

    def _apply(self, car: FakeCar, message: Any, now_s: float) -> None:
        limits = self.limits
        if isinstance(message, Drive):
            car.target_speed = clamp(message.speed_mps, -limits.max_speed_mps,
                                     limits.max_speed_mps)
            car.target_steering = clamp(message.steering_rad, -limits.max_steering_rad,
                                        limits.max_steering_rad)
            car.last_drive_s = now_s
            car.watchdog_stopped = False
            car.drives += 1
        elif isinstance(message, Stop):
            car.target_speed = 0.0
            car.target_steering = 0.0
            car.stops += 1
        elif isinstance(message, Gps):
            car.fixes += 1
            car.last_fix = message

    def step(self, dt: float, now_s: float) -> None:
        """Advance every car by ``dt`` seconds (firmware watchdog first)."""
        limits = self.limits
        for car in self.cars.values():
            if not car.watchdog_stopped and now_s - car.last_drive_s > self.watchdog_timeout_s:
                car.watchdog_stopped = True
                car.target_speed = 0.0
            car.speed = approach(car.speed, car.target_speed, limits.max_accel_mps2, dt)
            car.steering = approach(car.steering, car.target_steering,
                                    limits.max_steering_rate_rps, dt)
            car.pose = step_bicycle(car.pose, car.speed, car.steering, limits.wheelbase_m, dt)

    def telemetry(self) -> bytes:
        """Return one TELEMETRY frame per car that is not silent, concatenated."""
        return b''.join(
            encode_frame(car.address, Telemetry(
                car.pose.x, car.pose.y, car.pose.theta, car.speed, car.steering,
                FLAG_WATCHDOG_STOPPED if car.watchdog_stopped else 0))
            for car in self.cars.values() if car.address not in self.silent)


class FakeMicrocarServer:
    """Runs a ``FakeFirmware`` behind a pty or a TCP listener, in a background thread.

    ``url`` is what the driver's ``port`` parameter takes. ``inject`` writes raw bytes to
    the driver (garbage, corrupt or truncated frames in tests); ``stop`` closes the
    transport, which the driver sees as the port vanishing.
    """

    def __init__(self, firmware: FakeFirmware, transport: str = 'pty',
                 listen: tuple[str, int] = ('127.0.0.1', 0), link: str | None = None,
                 rate_hz: float = 50.0, telemetry_hz: float = 10.0) -> None:
        """Create the transport now (so ``url`` is known); ``start`` runs it.

        Raises:
            FakeDeviceError: Unknown transport, a rate out of range, or the pty, the link or
                the listener could not be made (the message names it).

        """
        if transport not in ('pty', 'tcp'):
            raise FakeDeviceError(f'transport must be pty or tcp, got {transport!r}')
        if not rate_hz > 0.0 or not telemetry_hz >= 0.0:
            raise FakeDeviceError(f'rate_hz must be > 0 and telemetry_hz >= 0, got {rate_hz} '
                                  f'and {telemetry_hz}')
        self.firmware = firmware
        self.transport = transport
        self._period = 1.0 / rate_hz
        self._telemetry_period = 1.0 / telemetry_hz if telemetry_hz > 0 else 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._selector = selectors.DefaultSelector()
        self._link = link
        self._client: socket.socket | None = None
        self._master = -1
        self._slave = -1
        self._listener: socket.socket | None = None
        self.connections = 0
        try:
            self.url = self._open_pty(link) if transport == 'pty' else self._listen(listen)
        except (OSError, OverflowError) as error:
            self._close_transport()
            where = (f'pty{f" with link {link}" if link else ""}' if transport == 'pty'
                     else f'listener on {listen[0]}:{listen[1]}')
            raise FakeDeviceError(f'cannot open the {where}: {error}') from error

    def _open_pty(self, link: str | None) -> str:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        path = os.ttyname(self._slave)
        if link:
            if os.path.lexists(link):
                os.unlink(link)
            os.symlink(path, link)
        self._selector.register(self._master, selectors.EVENT_READ, 'master')
        return link or path

    def _listen(self, listen: tuple[str, int]) -> str:
        self._listener = socket.create_server(listen, reuse_port=False)
        self._listener.setblocking(False)
        host, port = self._listener.getsockname()[:2]
        self._selector.register(self._listener, selectors.EVENT_READ, 'listener')
        return f'socket://{host}:{port}'

    def start(self) -> FakeMicrocarServer:
        """Start the firmware thread; return self."""
        self._thread = threading.Thread(target=self._run, name='fake-microcar', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the transport (the driver's port vanishes)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_transport()

    def _close_transport(self) -> None:
        self._selector.close()
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        for sock in (self._client, self._listener):
            if sock is not None:
                sock.close()
        if self._link and os.path.islink(self._link):
            os.unlink(self._link)

    def poses(self) -> dict[int, Pose]:
        """Return every car's true pose now (rear axle), by address."""
        with self._lock:
            return {address: replace(car.pose) for address, car in self.firmware.cars.items()}

    def inject(self, data: bytes) -> None:
        """Write raw bytes to the driver's side of the link."""
        with self._lock:
            self._send(data)

    def _send(self, data: bytes) -> None:
        try:
            if self._master >= 0:
                os.write(self._master, data)
            elif self._client is not None:
                self._client.sendall(data)
        except (BlockingIOError, BrokenPipeError, ConnectionError, OSError):
            pass  # nobody listening: a radio transmits into the void

    def _run(self) -> None:
        last = time.monotonic()
        next_telemetry = last
        while not self._stop.is_set():
            for key, _ in self._selector.select(timeout=self._period):
                if key.data == 'listener':
                    self._accept()
                else:
                    self._read(key)
            now = time.monotonic()
            with self._lock:
                if now - last >= self._period:
                    self.firmware.step(now - last, now)
                    last = now
                if self._telemetry_period and now >= next_telemetry:
                    next_telemetry = now + self._telemetry_period
                    self._send(self.firmware.telemetry())

    def _accept(self) -> None:
        if self._listener is None:
            return
        try:
            client, _ = self._listener.accept()
        except BlockingIOError:
            return
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client.setblocking(False)
        if self._client is not None:
            # One radio, one host: a new connection replaces the old one (as ser2net does).
            self._selector.unregister(self._client)
            self._client.close()
        self._client = client
        self.connections += 1
        self._selector.register(client, selectors.EVENT_READ, 'client')

    def _read(self, key: Any) -> None:
        try:
            data = os.read(self._master, 4096) if key.data == 'master' else key.fileobj.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = b''
        if not data:
            if key.data == 'client':
                self._selector.unregister(key.fileobj)
                key.fileobj.close()
                self._client = None
            return
        with self._lock:
            self.firmware.receive(data, time.monotonic())


def parse_poses(text: str, count: int) -> list[Pose]:
    """Parse ``'x,y,theta;x,y,theta'`` (m, m, rad), or a row along x 0.3 m apart if empty."""
    if not text:
        return [Pose(0.3 * k, 0.0, 0.0) for k in range(count)]
    poses = []
    for item in text.split(';'):
        try:
            values = [float(value) for value in item.split(',')]
        except ValueError:
            values = []
        if len(values) != 3:
            raise FakeDeviceError(f'--poses: {item!r} is not x,y,theta')
        poses.append(Pose(*values))
    if len(poses) != count:
        raise FakeDeviceError(f'--poses: {len(poses)} poses for {count} robots')
    return poses


def parse_ids(text: str, option: str = '--robots') -> list[int]:
    """Parse ``'1,2,3'`` into robot ids (``option`` names the option in the error)."""
    try:
        return [int(value) for value in text.split(',') if value.strip()]
    except ValueError:
        raise FakeDeviceError(f'{option}: {text!r} is not a list of integer ids') from None


def parse_address(text: str, option: str) -> tuple[str, int]:
    """Parse ``host:port`` (port 0: any free one)."""
    host, _, port = text.rpartition(':')
    if not port.isdigit() or int(port) > 65535:
        raise FakeDeviceError(f'{option}: {text!r} is not host:port')
    return host, int(port)


def main(argv: Sequence[str] | None = None) -> int:
    """Run fake micro-cars until SIGINT/SIGTERM; print the port for the driver first."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--robots', default='0', help='car addresses, e.g. 1,2,3')
    parser.add_argument('--transport', choices=('pty', 'tcp'), default='pty')
    parser.add_argument('--listen', default='127.0.0.1:0', help='tcp: host:port')
    parser.add_argument('--link', default=None, help='pty: also make this symlink to it')
    parser.add_argument('--poses', default='', help="'x,y,theta;...' per car (m, m, rad)")
    parser.add_argument('--wheelbase', type=float, default=MICROCAR_LIMITS.wheelbase_m,
                        help='m (default: the microcar profile)')
    parser.add_argument('--max-speed', type=float, default=MICROCAR_LIMITS.max_speed_mps,
                        help='m/s')
    parser.add_argument('--max-steering', type=float,
                        default=MICROCAR_LIMITS.max_steering_rad, help='rad')
    parser.add_argument('--watchdog', type=float, default=0.5, help='firmware watchdog, s')
    parser.add_argument('--telemetry-hz', type=float, default=10.0)
    parser.add_argument('--silent', default='',
                        help='cars that send no telemetry, e.g. 3 or 3,4 (a dead car radio)')
    add_watch_options(parser, 'cars')
    args = parser.parse_args(argv)
    try:
        ids = parse_ids(args.robots)
        poses = parse_poses(args.poses, len(ids))
        limits = replace(MICROCAR_LIMITS, wheelbase_m=args.wheelbase,
                         max_speed_mps=args.max_speed, max_steering_rad=args.max_steering)
        server = FakeMicrocarServer(
            FakeFirmware.create(dict(zip(ids, poses)), limits, args.watchdog,
                                parse_ids(args.silent, '--silent')),
            transport=args.transport, listen=parse_address(args.listen, '--listen'),
            link=args.link, telemetry_hz=args.telemetry_hz)
        watch = watch_from_args(args, profile('microcar').footprint)
    except SwarmnetError as error:
        print(f'fake_microcar: {error}', file=sys.stderr)
        return 1
    done = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: done.set())
    server.start()
    silent = sorted(server.firmware.silent)
    print(f'fake_microcar: cars {ids} on port {server.url}'
          + (f' (silent, no telemetry: {silent})' if silent else ''), flush=True)
    if args.contacts_site:
        # ROS only when asked: the fake itself stays a plain program.
        from testbed_drivers.contact_report import report_until
        report_until(done, 'fake_microcar', args.contacts_site, watch, server.poses,
                     {'robot_profile': 'microcar',
                      'footprint': watch.footprint.describe()})
    else:
        done.wait()
    server.stop()
    return 0


if __name__ == '__main__':
    sys.exit(main())
