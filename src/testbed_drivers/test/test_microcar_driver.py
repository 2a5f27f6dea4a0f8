"""The micro-car driver against the fake firmware, over a pty and over TCP (socket://).

(Over 400 lines: one driver against one fake, over both of its transports.)
"""

import math
import os
import random
import re
import socket
import threading

import pytest
import serial
import serial.rfc2217
from swarm_msgs_py.kinematics import BicycleLimits, Pose
from swarm_testing.waiting import wait_for

from testbed_drivers import microcar_protocol as mp
from testbed_drivers.errors import FakeDeviceError
from testbed_drivers.fake_microcar import FakeFirmware, FakeMicrocarServer
from testbed_drivers.registry import create_driver, DriverConfig

LIMITS = BicycleLimits(wheelbase_m=0.1, max_speed_mps=0.3, max_steering_rad=0.5)


def make_server(transport, **kwargs):
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.0)}, LIMITS,
                                   watchdog_timeout_s=0.5)
    return FakeMicrocarServer(firmware, transport=transport, **kwargs).start()


@pytest.fixture(params=['pty', 'tcp'])
def link(request):
    server = make_server(request.param)
    driver = create_driver('microcar', DriverConfig(
        robot_ids=(1, 2), port=server.url, bicycle=LIMITS, reconnect_period_s=0.05))
    driver.connect()
    wait_for(lambda: driver.link(1).connected, 5.0, 'the radio port to open')
    yield server, driver
    driver.close()
    server.stop()


def test_commands_reach_each_car_with_the_bicycle_actuation(link):
    server, driver = link
    actuation = driver.convert(1, 0.2, 0.05, 0.0)
    driver.send({1: actuation, 2: None})
    cars = server.firmware.cars
    wait_for(lambda: cars[1].drives >= 1 and cars[2].stops >= 1, 2.0, 'frames at the cars')
    assert cars[1].target_speed == pytest.approx(actuation[0], abs=1e-3)
    assert cars[1].target_steering == pytest.approx(actuation[1], abs=1e-3)
    assert cars[2].target_speed == 0.0
    assert server.firmware.parser.stats.crc_errors == 0


def test_telemetry_comes_back_as_feedback(link):
    server, driver = link
    wait_for(lambda: set(driver.feedback()) == {1, 2}, 2.0, 'telemetry of both cars')
    report = driver.feedback()[2]
    assert (report.x, report.y, report.theta) == pytest.approx((1.0, 0.5, 0.0), abs=1e-3)


def test_gps_fixes_are_relayed_to_each_car(link):
    server, driver = link
    driver.relay_fixes({1: (1.25, 0.75, -0.5, 0.03), 2: (2.0, 1.0, 3.0, 0.0),
                        9: (0.0, 0.0, 0.0, 0.0)})
    cars = server.firmware.cars
    wait_for(lambda: cars[1].fixes and cars[2].fixes, 2.0, 'GPS frames at the cars')
    assert cars[1].last_fix == mp.Gps(1.25, 0.75, -0.5, 0.03)


def test_clamping_at_the_limits_reaches_the_car(link):
    server, driver = link
    speed, steering = driver.convert(1, 3.0, 3.0, 0.0)
    assert (speed, steering) == (LIMITS.max_speed_mps, LIMITS.max_steering_rad)
    driver.send({1: (speed, steering)})
    car = server.firmware.cars[1]
    wait_for(lambda: car.drives >= 1, 2.0, 'the drive frame')
    assert (car.target_speed, car.target_steering) == pytest.approx((0.3, 0.5))


def test_garbage_crc_errors_and_truncated_frames_are_counted_and_survived(link):
    server, driver = link
    good = mp.encode_frame(1, mp.Telemetry(2.0, 1.0, 0.25, 0.0, 0.0))
    corrupt = bytearray(good)
    corrupt[6] ^= 0xFF
    wait_for(lambda: driver.diagnostics()['frames_received'] > 0, 2.0, 'first telemetry')
    server.inject(b'\x00\xff\xa5noise' + bytes(corrupt) + good[:7])
    wait_for(lambda: driver.diagnostics()['truncated_frames'] >= 1
             or driver.diagnostics()['crc_errors'] >= 2, 2.0, 'the bad frames to be counted')
    server.inject(good)
    stats = driver.diagnostics()
    assert stats['crc_errors'] >= 1
    assert stats['discarded_bytes'] >= len(b'\x00\xff\xa5noise')
    before = stats['frames_received']
    wait_for(lambda: driver.diagnostics()['frames_received'] > before + 2, 2.0,
             'telemetry after the noise')
    assert driver.link(1).connected


def test_firmware_watchdog_stops_a_car_when_commands_stop(link):
    server, driver = link
    driver.send({1: (0.2, 0.0)})
    car = server.firmware.cars[1]
    wait_for(lambda: car.speed > 0.1, 2.0, 'the car to move')
    wait_for(lambda: car.watchdog_stopped and car.speed == 0.0, 2.0,
             'the firmware watchdog to stop the car')


def test_tcp_port_vanishing_and_coming_back_reconnects():
    server = make_server('tcp')
    host, port = server.url.removeprefix('socket://').split(':')
    driver = create_driver('microcar', DriverConfig(
        robot_ids=(1, 2), port=server.url, reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: driver.link(1).connected, 5.0, 'the first connection')
        server.stop()
        wait_for(lambda: not driver.link(1).connected, 5.0, 'the loss to be noticed')
        assert 'lost' in driver.link(1).error or 'cannot open' in driver.link(1).error
        driver.send({1: (0.1, 0.0)})  # into a dead link: recorded, not raised
        server = make_server('tcp', listen=(host, int(port)))
        wait_for(lambda: driver.link(1).connected, 5.0, 'the reconnection')
        driver.send({1: (0.1, 0.0)})
        wait_for(lambda: server.firmware.cars[1].drives >= 1, 2.0, 'a command after reconnect')
        assert driver.diagnostics()['opens'] == 2
        assert driver.diagnostics()['link_losses'] == 1
    finally:
        driver.close()
        server.stop()


def test_pty_vanishing_and_coming_back_at_the_same_link(tmp_path):
    link_path = str(tmp_path / 'microcar0')
    server = make_server('pty', link=link_path)
    driver = create_driver('microcar', DriverConfig(
        robot_ids=(1, 2), port=link_path, reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: driver.link(1).connected, 5.0, 'the pty to open')
        server.stop()
        assert not os.path.lexists(link_path)
        wait_for(lambda: not driver.link(1).connected, 5.0, 'the loss to be noticed')
        server = make_server('pty', link=link_path)
        wait_for(lambda: driver.link(1).connected, 5.0, 'the pty to reopen')
        driver.send({2: (0.1, -0.2)})
        car = server.firmware.cars[2]
        wait_for(lambda: car.drives >= 1, 2.0, 'a command after reopening')
        assert car.target_steering == pytest.approx(-0.2)
    finally:
        driver.close()
        server.stop()


def test_missing_port_is_reported_and_retried(tmp_path):
    missing = str(tmp_path / 'no-such-radio')
    driver = create_driver('microcar', DriverConfig(robot_ids=(1,), port=missing,
                                                    reconnect_period_s=0.05))
    driver.connect()
    try:
        wait_for(lambda: 'cannot open radio' in driver.link(1).error, 2.0, 'the error')
        assert missing in driver.link(1).error and not driver.link(1).connected
        driver.send({1: (0.1, 0.0)})
        assert driver.diagnostics()['frames_sent'] == 0
    finally:
        driver.close()


def test_loop_url_echoes_our_own_frames_as_foreign():
    driver = create_driver('microcar', DriverConfig(robot_ids=(1,), port='loop://',
                                                    telemetry_timeout_s=0.1))
    driver.connect()
    try:
        wait_for(lambda: driver.port_open, 2.0, 'loop:// to open')
        driver.send({1: (0.1, math.radians(10))})
        wait_for(lambda: driver.diagnostics()['foreign_frames'] >= 1, 2.0, 'the echo')
        assert driver.diagnostics()['crc_errors'] == 0
        # Our own DRIVE frame echoed back, addressed to car 1, is not car 1 talking.
        assert not driver.link(1).connected
        assert driver.link(1).error.startswith('car 1 silent: no telemetry in the ')
    finally:
        driver.close()


def silent_seconds(error, car):
    match = re.search(rf'car {car} silent for (\d+\.\d) s', error)
    return float(match.group(1)) if match else None


def test_a_car_is_connected_only_while_its_telemetry_is_fresh():
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.0)}, LIMITS,
                                   silent=[2])
    server = FakeMicrocarServer(firmware, transport='pty', telemetry_hz=20.0).start()
    driver = create_driver('microcar', DriverConfig(
        robot_ids=(1, 2), port=server.url, telemetry_timeout_s=0.3))
    driver.connect()
    try:
        wait_for(lambda: driver.link(1).connected, 5.0, 'telemetry from car 1')
        # The radio is open and car 1 talks, but car 2 never did.
        assert driver.port_open and not driver.link(2).connected
        assert re.match(r'car 2 silent: no telemetry in the \d+\.\d s since the radio '
                        r'opened', driver.link(2).error), driver.link(2).error
        assert 'car 2' not in driver.link(1).error
        firmware.silent.discard(2)
        wait_for(lambda: driver.link(2).connected, 2.0, 'car 2 answering')
        assert driver.link(2).error == ''
        firmware.silent.add(2)
        wait_for(lambda: not driver.link(2).connected, 2.0, 'car 2 falling silent')
        wait_for(lambda: (silent_seconds(driver.link(2).error, 2) or 0.0) >= 0.5, 3.0,
                 'the silence to grow')
        assert 'no telemetry within telemetry_timeout_s = 0.3 s' in driver.link(2).error
        assert driver.link(1).connected
        # A silent car still gets its commands: only its radio's return path is dead.
        driver.send({2: (0.1, 0.0)})
        wait_for(lambda: firmware.cars[2].drives >= 1, 2.0, 'the drive frame at car 2')
    finally:
        driver.close()
        server.stop()


def test_silent_cars_must_exist():
    with pytest.raises(FakeDeviceError, match=r'silent cars \[7\] are not among the cars \[1\]'):
        FakeFirmware.create({1: Pose(0.0, 0.0, 0.0)}, silent=[7])


def test_firmware_parser_survives_garbage_from_the_host():
    firmware = FakeFirmware.create({3: Pose(0.0, 0.0, 0.0)})
    drive = mp.encode_frame(3, mp.Drive(0.1, 0.2))
    corrupt = bytearray(drive)
    corrupt[4] ^= 1
    firmware.receive(b'\xa5\xa5\x00' + bytes(corrupt) + drive[:3], 1.0)
    firmware.receive(drive[3:] + mp.encode_frame(mp.BROADCAST, mp.Stop()), 1.0)
    car = firmware.cars[3]
    assert firmware.parser.stats.crc_errors >= 1
    # The drive frame split across two reads, right after the garbage, is still found.
    assert car.drives == 1 and car.stops == 1
    assert firmware.parser.stats.discarded_bytes >= 3 + 1
    firmware.receive(drive, 1.5)
    assert car.drives == 2 and car.target_steering == pytest.approx(0.2)


class Rfc2217Bridge:
    """An RFC 2217 server (pyserial's PortManager) in front of the fake firmware.

    Bridged to the firmware's TCP transport: a pty has no modem lines to report.
    """

    def __init__(self, device):
        self.serial = serial.serial_for_url(device, timeout=0.05)
        self.listener = socket.create_server(('127.0.0.1', 0))
        self.url = f'rfc2217://127.0.0.1:{self.listener.getsockname()[1]}'
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self):
        self.listener.settimeout(5.0)
        connection, _ = self.listener.accept()
        connection.settimeout(0.05)
        manager = serial.rfc2217.PortManager(self.serial, connection_writer(connection))

        def to_client():
            while not self.stop_event.is_set():
                data = self.serial.read(self.serial.in_waiting or 1)
                if data:
                    connection.sendall(b''.join(manager.escape(data)))

        pump = threading.Thread(target=to_client, daemon=True)
        pump.start()
        while not self.stop_event.is_set():
            try:
                data = connection.recv(1024)
            except socket.timeout:
                continue
            if not data:
                break
            self.serial.write(b''.join(manager.filter(data)))
        self.stop_event.set()
        pump.join(timeout=2.0)
        connection.close()

    def close(self):
        self.stop_event.set()
        self.thread.join(timeout=5.0)
        self.listener.close()
        self.serial.close()


def connection_writer(connection):
    class Writer:
        def write(self, data):
            connection.sendall(data)
    return Writer()


def test_rfc2217_url_reaches_the_cars_through_a_port_server():
    server = make_server('tcp')
    bridge = Rfc2217Bridge(server.url)
    driver = create_driver('microcar', DriverConfig(robot_ids=(1, 2), port=bridge.url))
    driver.connect()
    try:
        wait_for(lambda: driver.link(1).connected, 10.0, 'the rfc2217 port to open')
        driver.send({1: (0.15, 0.1)})
        car = server.firmware.cars[1]
        wait_for(lambda: car.drives >= 1, 5.0, 'the drive frame through RFC 2217')
        assert (car.target_speed, car.target_steering) == pytest.approx((0.15, 0.1))
        wait_for(lambda: 2 in driver.feedback(), 5.0, 'telemetry back through RFC 2217')
    finally:
        driver.close()
        bridge.close()
        server.stop()


class NoisyRadio:
    """A TCP relay between the driver and the fake firmware that flips random bits."""

    def __init__(self, target_url, flip_probability, seed):
        host, port = target_url.removeprefix('socket://').split(':')
        self.target = (host, int(port))
        self.probability = flip_probability
        self.rng = random.Random(seed)
        self.rng_lock = threading.Lock()
        self.flipped = 0
        self.listener = socket.create_server(('127.0.0.1', 0))
        self.url = f'socket://127.0.0.1:{self.listener.getsockname()[1]}'
        self.sockets = []
        threading.Thread(target=self.accept, daemon=True).start()

    def accept(self):
        try:
            client, _ = self.listener.accept()
        except OSError:
            return
        upstream = socket.create_connection(self.target)
        self.sockets += [client, upstream]
        for source, sink in ((client, upstream), (upstream, client)):
            threading.Thread(target=self.pump, args=(source, sink), daemon=True).start()

    def corrupt(self, data):
        data = bytearray(data)
        with self.rng_lock:
            for k in range(len(data)):
                if self.rng.random() < self.probability:
                    data[k] ^= 1 << self.rng.randrange(8)
                    self.flipped += 1
        return bytes(data)

    def pump(self, source, sink):
        try:
            while True:
                data = source.recv(4096)
                if not data:
                    break
                sink.sendall(self.corrupt(data))
        except OSError:
            pass

    def close(self):
        self.listener.close()
        for sock in self.sockets:
            sock.close()


def test_noisy_radio_never_lets_a_corrupt_command_through():
    server = make_server('tcp')
    radio = NoisyRadio(server.url, flip_probability=0.004, seed=7)
    driver = create_driver('microcar', DriverConfig(robot_ids=(1, 2), port=radio.url))
    commanded = {(round(0.01 * k, 3), round(-0.02 * k, 3)) for k in range(1, 21)}
    seen = []
    original = server.firmware._apply

    def record(car, message, now_s):
        if isinstance(message, mp.Drive):
            seen.append((message.speed_mps, message.steering_rad))
        original(car, message, now_s)

    server.firmware._apply = record
    driver.connect()
    try:
        wait_for(lambda: driver.link(1).connected, 5.0, 'the relay connection')
        for _ in range(15):
            for speed, steering in sorted(commanded):
                driver.send({1: (speed, steering), 2: (speed, steering)})
        wait_for(lambda: len(seen) > 400 and driver.diagnostics()['crc_errors'] > 0, 10.0,
                 'commands through the noise, and telemetry CRC errors')
        stats = server.firmware.parser.stats
        assert radio.flipped > 0 and stats.crc_errors > 0
        wrong = [drive for drive in seen if drive not in commanded]
        # CRC-16 passes a corrupt frame with odds 1/65536: at most a freak one in a run.
        assert len(wrong) <= 1, wrong
        assert driver.link(1).connected
        wait_for(lambda: len(driver.feedback()) == 2, 5.0, 'telemetry of both cars')
    finally:
        driver.close()
        radio.close()
        server.stop()


def test_telemetry_at_the_moment_of_connecting_is_all_counted():
    """Issue 18: data at the earliest moment, while the reader thread has just opened the port.

    The fake sends five rounds (ten frames) the moment the driver's connection is accepted and
    nothing else. Bytes that arrive while the port is being opened are the port's to discard
    (pyserial's open, as any serial open, flushes its input), so the burst follows the accept
    as seen from the fake: every one of the ten frames must be parsed.
    """
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0), 2: Pose(1.0, 0.5, 0.0)}, LIMITS)
    server = FakeMicrocarServer(firmware, transport='tcp', telemetry_hz=0.0).start()
    driver = create_driver('microcar', DriverConfig(robot_ids=(1, 2), port=server.url))
    driver.connect()
    wait_for(lambda: server.connections == 1, 5.0, 'the fake accepting the driver')
    for _ in range(5):
        server.inject(firmware.telemetry())
    try:
        wait_for(lambda: driver.diagnostics()['frames_received'] == 10, 5.0, 'the burst')
        assert set(driver.feedback()) == {1, 2}
        counters = driver.diagnostics()
        assert counters['crc_errors'] == counters['discarded_bytes'] == 0
        assert counters['decode_errors'] == counters['foreign_frames'] == 0
    finally:
        driver.close()
        server.stop()


@pytest.mark.parametrize('transport', ['pty', 'tcp'])
def test_commands_written_before_the_firmware_starts_reach_the_car(transport):
    """Issue 18: the host already writing when the fake firmware's thread starts."""
    firmware = FakeFirmware.create({1: Pose(0.5, 0.5, 0.0)}, LIMITS)
    server = FakeMicrocarServer(firmware, transport=transport)  # transport open, not started
    if transport == 'pty':
        host = serial.Serial(server.url, timeout=1.0)
        write = host.write
    else:
        address, port = server.url.removeprefix('socket://').rsplit(':', 1)
        host = socket.create_connection((address, int(port)), timeout=5.0)
        write = host.sendall
    try:
        write(mp.encode_frame(1, mp.Drive(0.2, 0.1)))
        server.start()
        car = firmware.cars[1]
        wait_for(lambda: car.drives == 1, 5.0, 'the drive frame sent before the start')
        assert (car.target_speed, car.target_steering) == pytest.approx((0.2, 0.1))
    finally:
        host.close()
        server.stop()
