"""UCLA micro-car driver: one serial radio link to every car of the site.

The port is opened with ``serial.serial_for_url``, so a USB radio (``/dev/ttyUSB0``), a pty
of the fake firmware, ``socket://host:port`` (a radio behind ser2net or the fake's TCP mode),
``rfc2217://host:port`` and ``loop://`` all work. A background thread reads the link, parses
telemetry frames (resynchronising after garbage, counting CRC errors, dropping frames left
unfinished by a quiet gap) and reopens the port when it drops. Writes come from the caller's
thread: all cars' frames of one command go out in a single write.

Liveness: the radio is shared, so an open port says nothing about one car. A car is
connected only while its last TELEMETRY frame is at most ``telemetry_timeout_s`` old; a
silent car's link error names it and how long it has been silent.

No ROS here; the driver node calls it.
"""

from __future__ import annotations

from collections.abc import Mapping
import math
import socket
import threading
import time
from typing import Any

import serial

from swarm_msgs_py.kinematics import to_bicycle

from testbed_drivers.errors import DriverConfigError, RadioFrameError
from testbed_drivers.microcar_protocol import (BROADCAST, Drive, encode_frame, FrameParser,
                                               Gps, Stop, Telemetry)
from testbed_drivers.registry import Actuation, DriverConfig, Feedback, LinkState

# A partial frame older than this was cut short by the sender (the radio's frames take
# < 4 ms at 115200 bit/s): drop it.
PARTIAL_FRAME_TIMEOUT_S = 0.05
READ_TIMEOUT_S = 0.02


class MicrocarDriver:
    """Bicycle-model cars on a shared serial radio, addressed by robot id."""

    name = 'microcar'
    actuation_names = ('speed_mps', 'steering_rad')

    def __init__(self, config: DriverConfig) -> None:
        """Check the configuration; ``connect`` starts the link."""
        if not config.port:
            raise DriverConfigError('microcar driver needs a serial port URL (parameter port)')
        bad = [robot_id for robot_id in config.robot_ids if not 0 <= robot_id < BROADCAST]
        if bad:
            raise DriverConfigError(
                f'micro-car radio addresses are 0..254; robot ids {bad} are not')
        self._config = config
        self._robot_ids = set(config.robot_ids)
        self._port: Any = None
        self._port_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._parser = FrameParser()
        self._feedback: dict[int, Feedback] = {}
        self._feedback_lock = threading.Lock()
        self._error = 'not opened yet'
        # Monotonic arrival time of each car's last telemetry, and of the last port opening.
        self._heard: dict[int, float] = {}
        self._opened_s = -math.inf
        self.counters = {'opens': 0, 'link_losses': 0, 'write_errors': 0, 'frames_sent': 0,
                         'bytes_sent': 0, 'decode_errors': 0, 'foreign_frames': 0}

    # --- link management -------------------------------------------------------------

    def connect(self) -> None:
        """Start the reader thread, which opens (and later reopens) the port."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name='microcar-radio',
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        """Stop every car (broadcast STOP plus one per car), then close the port."""
        self.send(dict.fromkeys(self._robot_ids))
        self._write(encode_frame(BROADCAST, Stop()), 1)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._drop_port(None)

    def _open_port(self) -> Any:
        # pyserial's rfc2217 client refuses a write timeout (NotImplementedError on open);
        # there the TCP send buffer bounds a write instead.
        write_timeout = (None if self._config.port.startswith('rfc2217://')
                         else self._config.connect_timeout_s)
        port = serial.serial_for_url(
            self._config.port, baudrate=self._config.baudrate, timeout=READ_TIMEOUT_S,
            write_timeout=write_timeout)
        raw_socket = getattr(port, '_socket', None)
        if isinstance(raw_socket, socket.socket):
            # socket:// frames are small and written once each: never let Nagle hold them.
            raw_socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return port

    def _drop_port(self, reason: str | None) -> None:
        with self._port_lock:
            port, self._port = self._port, None
        if port is not None:
            if reason is not None:
                self.counters['link_losses'] += 1
                self._error = f'radio link {self._config.port} lost: {reason}'
            try:
                port.close()
            except (OSError, serial.SerialException):
                pass

    def _run(self) -> None:
        try:
            self._read_forever()
        except BaseException as error:
            # A bug, not a link problem: make it visible in the status, then let it raise.
            self._drop_port(f'radio reader stopped by {type(error).__name__}: {error}')
            self._error = f'radio reader stopped by {type(error).__name__}: {error}'
            raise

    def _read_forever(self) -> None:
        last_data_s = time.monotonic()
        while not self._stop.is_set():
            port = self._port
            if port is None:
                try:
                    port = self._open_port()
                except (OSError, serial.SerialException, ValueError,
                        NotImplementedError) as error:
                    self._error = f'cannot open radio {self._config.port}: {error}'
                    self._stop.wait(self._config.reconnect_period_s)
                    continue
                self._opened_s = time.monotonic()
                with self._port_lock:
                    self._port = port
                self._parser = FrameParser(stats=self._parser.stats)
                self.counters['opens'] += 1
                self._error = ''
            try:
                data = port.read(max(1, port.in_waiting))
            except (OSError, serial.SerialException, TypeError, AttributeError) as error:
                # TypeError/AttributeError: pyserial's handlers when the port closes under them.
                if not self._stop.is_set():
                    self._drop_port(str(error) or type(error).__name__)
                continue
            now = time.monotonic()
            if data:
                last_data_s = now
                self._handle(self._parser.feed(data), now)
            elif self._parser.pending and now - last_data_s > PARTIAL_FRAME_TIMEOUT_S:
                self._handle(self._parser.drop_partial(), now)

    def _handle(self, frames: list[Any], now: float) -> None:
        for frame in frames:
            try:
                message = frame.decode()
            except RadioFrameError:
                self.counters['decode_errors'] += 1
                continue
            if not isinstance(message, Telemetry) or frame.address not in self._robot_ids:
                self.counters['foreign_frames'] += 1
                continue
            report = Feedback(message.x_m, message.y_m, message.theta_rad,
                              message.speed_mps * math.cos(message.theta_rad),
                              message.speed_mps * math.sin(message.theta_rad), now)
            self._heard[frame.address] = now
            with self._feedback_lock:
                self._feedback[frame.address] = report

    def _write(self, data: bytes, frames: int) -> None:
        with self._port_lock:
            port = self._port
        if port is None:
            return
        try:
            with self._write_lock:
                port.write(data)
        except (OSError, serial.SerialException, TypeError, AttributeError) as error:
            self.counters['write_errors'] += 1
            self._drop_port(f'write failed: {error}')
            return
        self.counters['frames_sent'] += frames
        self.counters['bytes_sent'] += len(data)

    # --- RobotDriver -----------------------------------------------------------------

    def convert(self, robot_id: int, vx: float, vy: float, theta: float) -> Actuation:
        """Return (speed m/s, steering rad) from the bicycle model, within the limits."""
        return to_bicycle(vx, vy, theta, self._config.bicycle, self._config.tracking)

    def send(self, actuations: Mapping[int, Actuation | None]) -> None:
        """Write one DRIVE (or STOP, for None) frame per car, all in one write."""
        frames = [encode_frame(robot_id, Stop() if actuation is None
                               else Drive(actuation[0], actuation[1]))
                  for robot_id, actuation in actuations.items() if robot_id in self._robot_ids]
        if frames:
            self._write(b''.join(frames), len(frames))

    def relay_fixes(self, fixes: Mapping[int, tuple[float, float, float, float]]) -> None:
        """Write one GPS frame per car with a fix (x m, y m, theta rad, age s), in one write."""
        frames = []
        for robot_id, (x, y, theta, age) in fixes.items():
            if robot_id not in self._robot_ids:
                continue
            try:
                frames.append(encode_frame(robot_id, Gps(x, y, theta, age)))
            except RadioFrameError as error:
                self._error = f'GPS fix for car {robot_id} not relayed: {error}'
        if frames:
            self._write(b''.join(frames), len(frames))

    @property
    def port_open(self) -> bool:
        """Whether the shared radio port is open (says nothing about any one car)."""
        return self._port is not None

    def link(self, robot_id: int) -> LinkState:
        """Report a car: connected while the port is open and its telemetry is fresh.

        The error names a silent car and for how long it has been silent (since its last
        telemetry, or since the port opened if it never answered), followed by the radio's
        own last problem, if any.
        """
        if robot_id not in self._robot_ids:
            return LinkState(False, f'car {robot_id} is not served by this radio')
        if self._port is None:
            return LinkState(False, self._error)
        timeout_s = self._config.telemetry_timeout_s
        heard_s = self._heard.get(robot_id)
        now_s = time.monotonic()
        if heard_s is not None and now_s - heard_s <= timeout_s:
            return LinkState(True, self._error)
        if heard_s is None:
            silence = (f'car {robot_id} silent: no telemetry in the '
                       f'{now_s - self._opened_s:.1f} s since the radio opened')
        else:
            silence = (f'car {robot_id} silent for {now_s - heard_s:.1f} s (no telemetry '
                       f'within telemetry_timeout_s = {timeout_s:g} s)')
        return LinkState(False, '; '.join(text for text in (silence, self._error) if text))

    def feedback(self) -> Mapping[int, Feedback]:
        """Return each car's latest telemetry (arena frame for the fake firmware)."""
        with self._feedback_lock:
            return dict(self._feedback)

    def diagnostics(self) -> Mapping[str, int]:
        """Return link and parser counters."""
        stats = self._parser.stats
        return {**self.counters, 'frames_received': stats.frames,
                'crc_errors': stats.crc_errors, 'length_errors': stats.length_errors,
                'discarded_bytes': stats.discarded_bytes, 'truncated_frames': stats.truncated}
