"""Child processes of an experiment: started in their own process groups, always stopped.

Pure module (no rclpy). Each child runs in a new session, so a signal to its group reaches
everything it started (``ip netns exec`` wrappers, shells) and a Ctrl-C in the terminal reaches
only the runner, which then stops the children in order: SIGINT (ROS nodes shut down cleanly,
the recorder writes metadata.yaml), then SIGTERM, then SIGKILL, each with a deadline.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import os
import pathlib
import signal
import subprocess
import time
from types import TracebackType
from typing import IO

from swarm_experiments.errors import SupervisorError

# A child that died is reported with this many of its last log lines.
LOG_TAIL_LINES = 20


@dataclass(frozen=True)
class ProcessSpec:
    """One child process.

    Attributes:
        name: Short unique name, e.g. ``ucla/controller``; names the log file.
        argv: Command line.
        env: Variables set on top of the runner's environment.
        stop_order: Children with a lower value are stopped first (e.g. the bridge before the
            recorder, so the recorder sees the last link statistics).

    """

    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict)
    stop_order: int = 0


@dataclass
class Child:
    """A started child: its spec, process and log file."""

    spec: ProcessSpec
    process: subprocess.Popen[bytes]
    log_path: pathlib.Path
    log: IO[bytes]

    @property
    def running(self) -> bool:
        """Whether the process has not exited yet."""
        return self.process.poll() is None

    def death_report(self, lines: int = LOG_TAIL_LINES) -> str:
        """Say how this child ended, with the last ``lines`` lines of its log."""
        returncode = self.process.poll()
        ended = 'is still running' if returncode is None else describe_exit(returncode)
        last = tail(self.log_path, lines)
        if not last:
            return f'{self.spec.name} {ended}; its log {self.log_path} is empty'
        which = 'last line' if len(last) == 1 else f'last {len(last)} lines'
        return '\n'.join([f'{self.spec.name} {ended}; {which} of {self.log_path}:',
                          *(f'    {line}' for line in last)])


def describe_exit(returncode: int) -> str:
    """Say how a child ended: ``exited with status N`` or ``was killed by SIGNAME``."""
    if returncode >= 0:
        return f'exited with status {returncode}'
    try:
        return f'was killed by {signal.Signals(-returncode).name}'
    except ValueError:
        return f'was killed by signal {-returncode}'


def _signal_group(process: subprocess.Popen[bytes], signum: int) -> None:
    try:
        os.killpg(process.pid, signum)
    except ProcessLookupError:
        pass


def stop_processes(processes: Sequence[subprocess.Popen[bytes]], *, sigint_s: float = 8.0,
                   sigterm_s: float = 3.0) -> list[int]:
    """Stop process groups: SIGINT, then SIGTERM, then SIGKILL; return the escalations used.

    Each process must lead its own group (``start_new_session=True``). The returned list holds
    the signal that finally stopped each process (SIGINT, SIGTERM or SIGKILL; 0 if it had
    already exited).
    """
    used = [0 if p.poll() is not None else int(signal.SIGINT) for p in processes]
    for signum, wait_s in ((signal.SIGINT, sigint_s), (signal.SIGTERM, sigterm_s),
                           (signal.SIGKILL, 5.0)):
        alive = [i for i, p in enumerate(processes) if p.poll() is None]
        if not alive:
            break
        for i in alive:
            used[i] = int(signum)
            _signal_group(processes[i], signum)
        deadline = time.monotonic() + wait_s
        for i in alive:
            try:
                processes[i].wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for process in processes:
        # The leader has exited; anything left in its group (a grandchild) goes too.
        _signal_group(process, signal.SIGKILL)
    return used


class Supervisor:
    """Starts children with logs under ``log_dir`` and stops all of them on exit."""

    def __init__(self, log_dir: pathlib.Path) -> None:
        """Keep child logs in ``log_dir`` (created)."""
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: list[Child] = []

    def start(self, spec: ProcessSpec) -> Child:
        """Start ``spec`` in a new session, stdout and stderr to ``<log_dir>/<name>.log``."""
        if any(c.spec.name == spec.name for c in self.children):
            raise SupervisorError(f'a child named {spec.name} was already started')
        log_path = self.log_dir / (spec.name.replace('/', '_') + '.log')
        log = open(log_path, 'ab')
        env = dict(os.environ)
        env.update(spec.env)
        try:
            process = subprocess.Popen(
                list(spec.argv), stdin=subprocess.DEVNULL, stdout=log,
                stderr=subprocess.STDOUT, env=env, start_new_session=True)
        except OSError as error:
            log.close()
            raise SupervisorError(f'cannot start {spec.name} ({spec.argv[0]}): {error}') \
                from None
        child = Child(spec, process, log_path, log)
        self.children.append(child)
        return child

    def dead(self) -> list[Child]:
        """Children that have exited (they should run until stopped)."""
        return [c for c in self.children if not c.running]

    def check_alive(self) -> None:
        """Raise SupervisorError naming every child that exited: how, and its last log lines."""
        dead = self.dead()
        if dead:
            raise SupervisorError('\n'.join(c.death_report() for c in dead))

    def stop(self, names: Sequence[str] | None = None,
             pause_after: Mapping[int, float] | None = None) -> None:
        """Stop the named children (all when None) in ``stop_order`` groups.

        Args:
            names: Children to stop; None stops all.
            pause_after: Seconds to let the others run on after stopping a group, per
                ``stop_order`` (e.g. for a last statistics message).

        """
        chosen = [c for c in self.children if names is None or c.spec.name in names]
        orders = sorted({c.spec.stop_order for c in chosen})
        for order in orders:
            group = [c for c in chosen if c.spec.stop_order == order]
            stop_processes([c.process for c in group])
            pause = (pause_after or {}).get(order, 0.0)
            if pause > 0 and order != orders[-1]:
                time.sleep(pause)
        for child in chosen:
            if not child.log.closed:
                child.log.close()

    def __enter__(self) -> Supervisor:
        """Return self."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        """Stop every child, whatever happened."""
        self.stop()


def tail(path: pathlib.Path, lines: int = LOG_TAIL_LINES) -> list[str]:
    """Return the last ``lines`` non-blank lines of a log file (none if it cannot be read)."""
    try:
        text = path.read_text(errors='replace').splitlines()
    except OSError:
        return []
    return [line.rstrip() for line in text if line.strip()][-lines:]
