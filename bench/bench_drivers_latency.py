"""testbed_drivers benchmark: command received to bytes written, and frame parser throughput.

Run from the repository root with the environment sourced:

    python bench/bench_drivers_latency.py [--seconds 10] [--robots 10] [--rate 20]
        [--pin both|fakes|none]

1. Latency, for a site of ``--robots`` robots commanded at ``--rate`` Hz: from a received
   ``swarm_msgs/CommandArray`` (conversion and validation with ``swarm_msgs_py.commands``,
   the driver core's bookkeeping, the kinematic conversion of every robot) to the return of
   the write that puts the bytes on the link. Micro-cars: one write of all cars' frames to a
   pty served by the fake firmware (another process). Khepera IIIs: one Player message per
   robot on its own TCP connection to a fake Player server (another process). Target: p99
   under 1 ms. The same is measured back to back: the gap between the two is the cost of
   waking up cold every 50 ms on a shared machine, not of the code path. As the driver
   node's ``main`` does after start-up, the objects alive before measuring are frozen out
   of the garbage collector (``driver_core.freeze_startup_objects``).
   ``--pin`` (default ``both``): the fake devices run on the last CPU and this process (the
   driver) on the others. On the testbed the robots are other machines; here each write
   wakes a fake's thread, which the kernel otherwise likes to run on the writer's CPU,
   preempting the driver mid-command (about 0.1 ms per write at the tail). ``fakes`` pins
   only the fakes; ``none`` shares every CPU, the pessimistic figure.
2. Throughput of the micro-car frame parser on a clean stream and on a stream with 5 % of
   the frames corrupted plus random garbage, and of the Player message reader.

It prints its figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import re
import select
import subprocess
import sys
import time

import numpy as np
from swarm_msgs.msg import CommandArray, RobotCommand
from swarm_msgs_py import commands as command_arrays

from testbed_drivers import microcar_protocol as mp
from testbed_drivers import player_protocol as pp
from testbed_drivers.driver_core import DriverCore, freeze_startup_objects
from testbed_drivers.registry import create_driver, DriverConfig


def cpu_split(pin: str) -> tuple[set[int] | None, set[int] | None]:
    """Return the CPUs of this process and of the fakes for ``--pin`` (None: not pinned)."""
    cpus = sorted(os.sched_getaffinity(0))
    if pin == 'none' or len(cpus) < 2:
        return None, None
    return (set(cpus[:-1]) if pin == 'both' else None), {cpus[-1]}


def start_fake(args: list[str], pattern: str, count: int,
               cpus: set[int] | None = None) -> tuple[subprocess.Popen, list]:
    """Start a fake device process (on ``cpus``); return it and the addresses it prints."""
    process = subprocess.Popen([sys.executable, '-u', '-m', *args], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT)
    if cpus is not None:
        # Before it has started any thread (it is still importing): they all inherit this.
        os.sched_setaffinity(process.pid, cpus)
    output = ''
    deadline = time.monotonic() + 15.0
    while len(re.findall(pattern, output)) < count:
        remaining = deadline - time.monotonic()
        if remaining <= 0 or process.poll() is not None:
            process.kill()
            raise RuntimeError(f'{args[0]} did not print its address:\n{output}')
        if select.select([process.stdout], [], [], remaining)[0]:
            output += os.read(process.stdout.fileno(), 4096).decode()
    return process, re.findall(pattern, output)


def command_message(ids: list[int], rng: np.random.Generator) -> CommandArray:
    """Build a CommandArray with random velocities (m/s) for ``ids``."""
    velocities = rng.uniform(-0.2, 0.2, (len(ids), 2))
    msg = CommandArray(site='bench')
    msg.header.frame_id = 'arena'
    msg.commands = [RobotCommand(id=k, vx=float(v[0]), vy=float(v[1])) for k, v in
                    zip(ids, velocities)]
    return msg


def measure(core: DriverCore, ids: list[int], rate_hz: float,
            seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Feed commands at ``rate_hz`` (0: back to back).

    Returns:
        Receive-to-written times, and the part of them spent in ``read_msg``, s.

    """
    rng = np.random.default_rng(1)
    messages = [command_message(ids, rng) for _ in range(64)]
    core.on_headings(ids, np.zeros(len(ids)), time.monotonic())
    freeze_startup_objects()  # as the node's main does once it is built
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    samples = []
    conversions = []
    next_s = time.monotonic()
    end_s = next_s + seconds
    k = 0
    while next_s < end_s:
        if period:
            time.sleep(max(0.0, next_s - time.monotonic()))
            next_s += period
        else:
            next_s = time.monotonic()
        msg = messages[k % len(messages)]
        k += 1
        start = time.perf_counter()
        commands = command_arrays.read_msg(msg)
        converted = time.perf_counter()
        now = time.monotonic()
        core.on_commands(commands.ids, commands.velocities, now)
        samples.append(time.perf_counter() - start)
        conversions.append(converted - start)
        core.on_headings(ids, np.zeros(len(ids)), now)  # keep headings fresh as states would
    return np.array(samples), np.array(conversions)


def report(name: str, measured: tuple[np.ndarray, np.ndarray]) -> None:
    """Print p50/p99/max in microseconds, and the p50 share of the message conversion."""
    samples, conversions = measured
    p50, p99 = np.percentile(samples, [50, 99]) * 1e6
    print(f'  {name:<34} n={samples.size:4d}  p50 {p50:7.1f} us  p99 {p99:7.1f} us  '
          f'max {samples.max() * 1e6:7.1f} us  (target p99 < 1000 us: '
          f'{"met" if p99 < 1000 else "NOT met"}; read_msg p50 '
          f'{np.percentile(conversions, 50) * 1e6:.0f} us)')


def latency(robots: int, rate_hz: float, seconds: float, pin: str) -> None:
    """Measure both real drivers against their fakes in other processes."""
    ids = list(range(1, robots + 1))
    driver_cpus, fake_cpus = cpu_split(pin)
    if driver_cpus is not None:
        os.sched_setaffinity(0, driver_cpus)  # the driver's threads, started later, inherit
    print(f'command received -> bytes written, {robots} robots at {rate_hz:g} Hz, '
          f'{seconds:g} s each (driver on CPUs {sorted(driver_cpus or os.sched_getaffinity(0))}'
          f', fakes on {sorted(fake_cpus) if fake_cpus else "any"}):')
    fake, urls = start_fake(['testbed_drivers.fake_microcar', '--robots',
                             ','.join(map(str, ids))], r'on port (\S+)', 1, fake_cpus)
    driver = create_driver('microcar', DriverConfig(robot_ids=tuple(ids), port=urls[0]))
    try:
        driver.connect()
        deadline = time.monotonic() + 5.0
        while not driver.link(ids[0]).connected and time.monotonic() < deadline:
            time.sleep(0.01)
        core = DriverCore(driver, ids, watchdog_timeout_s=0.5, heading_timeout_s=0.5)
        report('microcar (pty, one write)', measure(core, ids, rate_hz, seconds))
        report('  same, back to back (warm caches)', measure(core, ids, 0.0, 0.5))
        stats = driver.diagnostics()
        print(f'    frames sent {stats["frames_sent"]}, telemetry frames received '
              f'{stats["frames_received"]}, CRC errors {stats["crc_errors"]}')
    finally:
        driver.close()
        fake.terminate()
        fake.wait(timeout=10)
    fake, hosts = start_fake(['testbed_drivers.fake_player', '--robots',
                              ','.join(map(str, ids)), '--base-port', '0'],
                             r'at (\S+:\d+)', robots, fake_cpus)
    driver = create_driver('khepera3', DriverConfig(robot_ids=tuple(ids), hosts=tuple(hosts)))
    try:
        driver.connect()
        deadline = time.monotonic() + 5.0
        while (not all(driver.link(k).connected for k in ids)
               and time.monotonic() < deadline):
            time.sleep(0.01)
        core = DriverCore(driver, ids, watchdog_timeout_s=0.5, heading_timeout_s=0.5)
        report('khepera3 (Player TCP, 1 msg/robot)', measure(core, ids, rate_hz, seconds))
        report('  same, back to back (warm caches)', measure(core, ids, 0.0, 0.5))
    finally:
        driver.close()
        fake.terminate()
        fake.wait(timeout=10)


def parser_throughput(frames: int) -> None:
    """Print frames/s and MB/s of the micro-car parser and the Player reader."""
    rng = np.random.default_rng(2)
    clean = [mp.encode_frame(int(k % 10), mp.Telemetry(1.0, 2.0, 0.5, 0.2, -0.1))
             for k in range(frames)]
    noisy = []
    for frame in clean:
        if rng.random() < 0.05:
            corrupt = bytearray(frame)
            corrupt[int(rng.integers(1, len(frame)))] ^= 0x5A
            noisy.append(bytes(corrupt) + rng.bytes(int(rng.integers(1, 8))))
        else:
            noisy.append(frame)
    print(f'frame parser throughput ({frames} telemetry frames of {len(clean[0])} B, '
          '4 KiB reads):')
    for name, stream in (('clean stream', b''.join(clean)),
                         ('5 % corrupted + garbage', b''.join(noisy))):
        parser = mp.FrameParser()
        start = time.perf_counter()
        for k in range(0, len(stream), 4096):
            parser.feed(stream[k:k + 4096])
        elapsed = time.perf_counter() - start
        print(f'  {name:<34} {parser.stats.frames / elapsed / 1e3:8.1f} k frames/s  '
              f'{len(stream) / elapsed / 1e6:6.2f} MB/s  (frames {parser.stats.frames}, '
              f'CRC errors {parser.stats.crc_errors})')
    radio_frames_per_s = 115200 / 10 / len(clean[0])
    print(f'  (a 115200 bit/s radio carries at most {radio_frames_per_s:.0f} such frames/s)')
    message = pp.message(pp.Header(pp.DevAddr(), pp.MSGTYPE_DATA, pp.POSITION2D_DATA_STATE),
                         pp.Position2dState(1, 2, 3, 4, 5, 6, 0).pack())
    stream = message * frames
    reader = pp.MessageReader()
    start = time.perf_counter()
    count = 0
    for k in range(0, len(stream), 4096):
        count += len(reader.feed(stream[k:k + 4096]))
    elapsed = time.perf_counter() - start
    print(f'  {"Player reader (position2d data)":<34} {count / elapsed / 1e3:8.1f} k msgs/s  '
          f'{len(stream) / elapsed / 1e6:6.2f} MB/s')


def main() -> None:
    """Run both parts with the command line's settings."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n', 1)[0])
    parser.add_argument('--seconds', type=float, default=10.0, help='per driver')
    parser.add_argument('--robots', type=int, default=10)
    parser.add_argument('--rate', type=float, default=20.0, help='command messages per s')
    parser.add_argument('--frames', type=int, default=100000)
    parser.add_argument('--pin', choices=('both', 'fakes', 'none'), default='both',
                        help='CPU pinning of the fakes and of this process (see above)')
    args = parser.parse_args()
    latency(args.robots, args.rate, args.seconds, args.pin)
    parser_throughput(args.frames)


if __name__ == '__main__':
    main()
