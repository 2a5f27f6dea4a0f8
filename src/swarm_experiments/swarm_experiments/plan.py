"""Which sites an experiment brings up, and the processes of each (from ``scripts/site.sh``).

Pure module (no rclpy). ``scripts/site.sh --print`` is the one description of a site's
processes; the runner reads its plan here and starts the same commands itself, so a site
brought up by hand and one started by the runner are the same.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import os
import pathlib
import shlex
import socket
import subprocess

from swarm_experiments.supervisor import ProcessSpec

EXPERIMENTS = ('1', '2', '3', 'netem', 'sweep')

# Stop order: the state sources first; after a pause (see SETTLE_AFTER_SOURCES_S) the rest,
# so the bridges publish link statistics that count every matrix; the recorder last, so the
# bag holds the last message of every other node.
STOP_ORDER = {'fleet_sim': 0, 'driver': 0, 'fake_microcar': 0, 'recorder': 2}
DEFAULT_STOP_ORDER = 1
# The recorder logs this once its bag is open; the runner starts the other nodes after it.
RECORDER_READY = 'bag open:'
# Longer than the bridge's stats_period_s (1 s): its last link_stats come after the last matrix.
SETTLE_AFTER_SOURCES_S = 1.5


class PlanError(Exception):
    """An experiment or site that cannot be planned; the message says why."""


@dataclass(frozen=True)
class SiteConfig:
    """One site of an experiment.

    Attributes:
        name: Site name (namespace ``/<name>``), e.g. ``ucla``.
        domain: Its ROS_DOMAIN_ID.
        role: Bridge role: ``server``, ``client`` or ``none``.
        testbed: ``virtual`` (fleet_sim), ``microcar`` (driver + fake micro-cars) or ``fake``.
        robots: Follower ids, as site.sh takes them (``1-10``).
        leader: The leader's id on this site, or None.
        netns: Network namespace to run in, or None for the host's.
        options: Further site.sh options (``--listen``, ``--peers``...).

    """

    name: str
    domain: int
    role: str
    testbed: str = 'virtual'
    robots: str = ''
    leader: int | None = None
    netns: str | None = None
    options: tuple[str, ...] = field(default_factory=tuple)

    def site_args(self, run_dir: pathlib.Path, certs: pathlib.Path) -> list[str]:
        """Return the site.sh arguments of this site."""
        args = [self.name, '--domain', str(self.domain), '--role', self.role,
                '--testbed', self.testbed, '--run-dir', str(run_dir), '--certs', str(certs),
                '--leader', 'none' if self.leader is None else str(self.leader)]
        if self.robots:
            args += ['--robots', self.robots]
        return args + list(self.options)


@dataclass(frozen=True)
class Step:
    """One line of a site plan: a one-shot command (``once``) or a node to keep running."""

    kind: str
    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str]

    def process(self, netns: str | None) -> ProcessSpec:
        """Return the process to start, inside ``netns`` when given."""
        prefix = ('ip', 'netns', 'exec', netns) if netns else ()
        node = self.name.rsplit('/', 1)[-1]
        return ProcessSpec(self.name, prefix + self.argv, dict(self.env),
                           stop_order=STOP_ORDER.get(node, DEFAULT_STOP_ORDER))


def parse_plan(text: str) -> list[Step]:
    """Parse ``site.sh --print`` output: ``kind<TAB>name<TAB>command`` per line."""
    steps = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split('\t', 2)
        if len(parts) != 3 or parts[0] not in ('once', 'node'):
            raise PlanError(f'site plan line {number} is not kind<TAB>name<TAB>command: {line!r}')
        kind, name, command = parts
        words = shlex.split(command)
        env: dict[str, str] = {}
        if words and words[0] == 'env':
            words.pop(0)
            while words and '=' in words[0] and not words[0].startswith('-'):
                key, value = words.pop(0).split('=', 1)
                env[key] = value
        if not words:
            raise PlanError(f'site plan line {number} has no command: {line!r}')
        steps.append(Step(kind, name, tuple(words), env))
    return steps


def site_plan(site_script: pathlib.Path, site: SiteConfig, run_dir: pathlib.Path,
              certs: pathlib.Path, env: Mapping[str, str] | None = None) -> list[Step]:
    """Ask ``site.sh --print`` for the steps of ``site``; raise PlanError if it refuses."""
    result = subprocess.run(
        ['bash', str(site_script), *site.site_args(run_dir, certs), '--print'],
        capture_output=True, text=True, timeout=60,
        env=dict(os.environ, **(env or {})))
    if result.returncode != 0:
        raise PlanError(f'{site_script} refused site {site.name}: {result.stderr.strip()}')
    return parse_plan(result.stdout)


def find_site_script(start: pathlib.Path | None = None) -> pathlib.Path:
    """``$SWARMNET_ROOT/scripts/site.sh``, else the first ``scripts/site.sh`` above ``start``."""
    root = os.environ.get('SWARMNET_ROOT')
    candidates = [pathlib.Path(root) / 'scripts' / 'site.sh'] if root else []
    here = (start or pathlib.Path.cwd()).resolve()
    candidates += [parent / 'scripts' / 'site.sh' for parent in (here, *here.parents)]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise PlanError('scripts/site.sh not found: source scripts/env.sh (sets SWARMNET_ROOT)')


def free_tcp_port(host: str = '127.0.0.1') -> int:
    """Return a TCP port nobody listens on now (the bridge server binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def experiment_sites(experiment: str, domain_base: int, port: int,
                     server_host: str = '127.0.0.1', netns: Sequence[str] = (),
                     uc_testbed: str = 'virtual',
                     ucla_testbed: str | None = None) -> list[SiteConfig]:
    """Return the sites of ``experiment`` ('1', '2', '3' or 'netem').

    UCLA (client, followers 1-10, leader 0) on ``domain_base + 1``; UC (server, followers
    101-110) on ``domain_base + 2``, listening on ``server_host:port``. ``netns`` gives the
    namespaces of UCLA and UC for 'netem'; ``uc_testbed`` UC's testbed (``virtual`` or
    ``khepera3``: the real Khepera III driver against fake Player servers); ``ucla_testbed``
    UCLA's (default ``microcar`` for '3', else ``virtual``; ``tracked``: fleet_sim's true
    poses seen by the real tracker through its synthetic camera).
    """
    if uc_testbed not in ('virtual', 'khepera3'):
        raise PlanError(f'UC testbed {uc_testbed!r} is not virtual or khepera3')
    if ucla_testbed is None:
        ucla_testbed = 'microcar' if experiment == '3' else 'virtual'
    if ucla_testbed not in ('virtual', 'tracked', 'microcar'):
        raise PlanError(f'UCLA testbed {ucla_testbed!r} is not virtual, tracked or microcar')
    if experiment not in ('1', '2', '3', 'netem'):
        raise PlanError(f'experiment {experiment!r} is not one of 1, 2, 3, netem')
    if experiment == 'netem' and len(netns) != 2:
        raise PlanError('experiment netem needs two network namespaces (UCLA, UC)')
    for domain in (domain_base + 1, domain_base + 2):
        if not 0 <= domain <= 232:
            raise PlanError(f'ROS domain {domain} is outside 0..232 (domain base {domain_base})')
    if experiment == '1':
        return [SiteConfig('ucla', domain_base + 1, 'none', testbed=ucla_testbed,
                           robots='1-10', leader=0)]
    address = f'{server_host}:{port}'
    ucla_ns, uc_ns = (netns[0], netns[1]) if experiment == 'netem' else (None, None)
    ucla = SiteConfig('ucla', domain_base + 1, 'client',
                      testbed=ucla_testbed,
                      robots='1-10', leader=0, netns=ucla_ns,
                      options=('--peers', f'uc@{address}'))
    uc = SiteConfig('uc', domain_base + 2, 'server', testbed=uc_testbed, robots='101-110',
                    netns=uc_ns, options=('--listen', address))
    # The server first, so the client's first dial finds it listening.
    return [uc, ucla]
