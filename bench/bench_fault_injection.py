"""Benchmark: the fault-injection figures of issue 17, against their targets.

  python bench/bench_fault_injection.py [--rounds 1] [--stops 3] [--kills 3] [--only PART ...]
                                        (from the repo root, scripts/env.sh sourced)

Runs the fault-injection cases of the tests (``-s``, their printed figures collected) and
measures what the tests only bound generously:

- ``bridge``: swarm_bridge test_hostile.py: the legit link's matrices/s during every attack
  (target > 45/s), a listed peer's reconnect time during a connection flood and a burst
  (target <= 1 s);
- ``controller``: swarm_control test_controller_bad_input.py: how long after bad input stops
  the controller commands again (target: within one control period): from the first good
  matrix's stamp to the first command computed from it, trip to the controller included;
- ``recorder``: bench_recorder_crash.py: what a recorder killed with SIGKILL loses (target
  <= 1 s);
- ``stops``: every node of test_every_node_stops.py started as installed, up, sent SIGINT,
  ``--stops`` times each: how long it takes to exit (target 2 s), and the CPU time it spent
  stopping (what a loaded machine does not inflate).

Each part prints its raw figures, then one summary line per figure with PASS or MISS.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
MIN_RATE_HZ = 45.0
RECONNECT_S = 1.0
STOP_S = 2.0
RECORDER_LOSS_S = 1.0


def run_tests(package: str, tests: str, rounds: int) -> str:
    """Run ``tests`` of ``package`` ``rounds`` times with -s; return their output."""
    output = ''
    for _ in range(rounds):
        result = subprocess.run(
            [sys.executable, '-m', 'pytest', '-q', '-s', '-p', 'no:cacheprovider', tests],
            cwd=ROOT / 'src' / package, capture_output=True, text=True, timeout=1800)
        output += result.stdout + result.stderr
        if result.returncode != 0:
            print(f'{package} {tests}: FAILED (exit {result.returncode})')
            print(result.stdout[-3000:])
    return output


def verdict(ok: bool) -> str:
    """Return PASS or MISS."""
    return 'PASS' if ok else 'MISS'


def bridge(rounds: int) -> list[str]:
    """Return the summary lines of the bridge's attacks."""
    output = run_tests('swarm_bridge', 'test/test_hostile.py', rounds)
    lines = []
    rates: dict[str, list[float]] = {}
    for attack, rate in re.findall(r'\n(.+?): legit link ([\d.]+) matrices/s', output):
        rates.setdefault(attack, []).append(float(rate))
        print(f'  {attack}: legit link {rate} matrices/s')
    for attack, values in rates.items():
        lines.append(f'legit link during "{attack}": min {min(values):.1f} matrices/s over '
                     f'{len(values)} run(s) (target > {MIN_RATE_HZ:g}) '
                     f'{verdict(min(values) > MIN_RATE_HZ)}')
    for attack, times in re.findall(r'reconnection during a (\w+) of silent connections: '
                                    r'([\d., ]+) s', output):
        values = [float(t) for t in times.split(', ')]
        print(f'  reconnect during a {attack}: {times} s')
        lines.append(f'listed peer reconnects during a {attack}: max {max(values):.3f} s, '
                     f'median {statistics.median(values):.3f} s (target <= {RECONNECT_S:g} s)'
                     f' {verdict(max(values) <= RECONNECT_S)}')
    return lines


def controller(rounds: int) -> list[str]:
    """Return the summary line of the controller's resumption after bad input."""
    sys.path.insert(0, str(ROOT / 'src' / 'swarm_control' / 'test'))
    from test_controller_bad_input import PERIOD_S
    output = run_tests('swarm_control', 'test/test_controller_bad_input.py', rounds)
    delays = [float(d) for d in re.findall(r'commands resumed ([\d.]+) s after', output)]
    if not delays:
        return ['controller: no resumption figure printed MISS']
    print(f'  commands resumed after: {", ".join(f"{d:.3f}" for d in delays)} s')
    for line in re.findall(r'commands went on; .+', output):
        print(f'  {line}')
    return [f'controller commands again after bad input stops: max {max(delays):.3f} s over '
            f'{len(delays)} case(s), one period is {PERIOD_S:g} s '
            f'{verdict(max(delays) <= PERIOD_S)}']


def recorder(kills: int) -> list[str]:
    """Return the summary line of the recorder's loss when killed."""
    result = subprocess.run([sys.executable, str(ROOT / 'bench' / 'bench_recorder_crash.py'),
                             '--kills', str(kills)], capture_output=True, text=True,
                            timeout=600)
    print('  ' + result.stdout.strip().replace('\n', '\n  '))
    match = re.search(r'loss window median ([\d.]+) s, max ([\d.]+) s', result.stdout)
    if match is None:
        return [f'recorder: no figure (exit {result.returncode}) MISS']
    worst = float(match.group(2))
    return [f'a killed recorder loses at most {worst:.2f} s (median {match.group(1)} s, '
            f'{kills} kills; target <= {RECORDER_LOSS_S:g} s) '
            f'{verdict(worst <= RECORDER_LOSS_S)}']


def _cpu_s(pid: int) -> float:
    """Return the CPU time (user + system) process ``pid`` has used so far, s."""
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def interrupt_measured(node, timeout_s: float) -> tuple[float, float]:
    """SIGINT ``node`` (a test's ``Started``); return (wall s, CPU s) until it exited.

    The CPU time is the one figure a loaded machine does not inflate: the wall time of a stop
    is that times how many processes share the cores.
    """
    pid = node.process.pid
    before = _cpu_s(pid)
    sent = time.monotonic()
    node.process.send_signal(signal.SIGINT)
    deadline = sent + timeout_s
    while time.monotonic() < deadline:
        done, status, usage = os.wait4(pid, os.WNOHANG)
        if done:
            took = time.monotonic() - sent
            node.process.returncode = os.waitstatus_to_exitcode(status)
            while node.read(time.monotonic()):
                pass
            node.process.stdout.close()
            return took, usage.ru_utime + usage.ru_stime - before
        node.read(min(deadline, time.monotonic() + 0.01))
    node.interrupt(0.0)  # Kills it.
    return float('inf'), float('inf')


def stops(count: int, domain: int) -> list[str]:
    """Return the summary lines of every node's stop time on SIGINT."""
    sys.path.insert(0, str(ROOT / 'src' / 'swarm_experiments' / 'test'))
    from test_every_node_stops import installed_executables, NODES, READY_TIMEOUT_S, Started
    executables = installed_executables()
    times: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix='bench_fault_injection_') as tmp:
        env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_LOG_DIR': tmp,
               'MPLBACKEND': 'Agg'}
        for name, (arguments, ready) in sorted(NODES.items()):
            for k in range(count):
                work = pathlib.Path(tmp) / f'{name}{k}'
                work.mkdir()
                node = Started(executables[name], arguments.format(tmp=work).split(), env)
                try:
                    node.wait_ready(ready, READY_TIMEOUT_S)
                finally:
                    took, cpu_s = interrupt_measured(node, 10.0)
                clean = node.process.returncode in (0, -2, 130) and 'Traceback' not in node.output
                times.setdefault(name, []).append(took if clean else float('inf'))
                cpu.setdefault(name, []).append(cpu_s)
            print(f'  {name}: ' + ', '.join(f'{t:.3f}' for t in times[name]) + ' s (CPU '
                  + ', '.join(f'{t:.3f}' for t in cpu[name]) + ' s)', flush=True)
    worst = {name: max(values) for name, values in times.items()}
    lines = [f'stop on SIGINT, {name}: max {worst[name]:.3f} s, median '
             f'{statistics.median(times[name]):.3f} s (CPU max {max(cpu[name]):.3f} s; '
             f'target {STOP_S:g} s) {verdict(worst[name] <= STOP_S)}' for name in sorted(times)]
    slowest = max(worst, key=worst.get)
    lines.append(f'every node stops within {worst[slowest]:.3f} s of SIGINT (slowest: '
                 f'{slowest}; {count} stops each) {verdict(worst[slowest] <= STOP_S)}')
    return lines


def main() -> None:
    """Run the parts asked for and print their figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rounds', type=int, default=1, help='runs of each test file')
    parser.add_argument('--stops', type=int, default=3, help='SIGINT stops per node')
    parser.add_argument('--kills', type=int, default=3, help='recorder kills')
    parser.add_argument('--domain', type=int, default=64, help='ROS_DOMAIN_ID of the stops')
    parser.add_argument('--only', nargs='+', default=['bridge', 'controller', 'recorder',
                                                        'stops'],
                        choices=['bridge', 'controller', 'recorder', 'stops'])
    args = parser.parse_args()
    summary = []
    for part in args.only:
        print(f'== {part}', flush=True)
        if part == 'bridge':
            summary += bridge(args.rounds)
        elif part == 'controller':
            summary += controller(args.rounds)
        elif part == 'recorder':
            summary += recorder(args.kills)
        else:
            summary += stops(args.stops, args.domain)
    print(f'== summary (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)')
    for line in summary:
        print(line)


if __name__ == '__main__':
    main()
